"""A sweep on Ray (``pcnmpc sweep FILE --executor ray [--address ADDR]``, extra ``pcnmpc[ray]``).

One Ray task per run, declaring one CPU and no GPU. The task runs the scenario in a scratch folder
of whichever node it lands on and returns its files (``summary.json``, ``log.npz``, ...) to the
driver, which writes them atomically into the sweep's folder: the results land in the same layout
as with the local process pool, and resume works the same way (the driver skips runs that have a
``summary.json``). A run that raises is recorded with its error; a run whose worker dies (killed,
out of memory, a segfault) is recorded as failed with Ray's reason; neither stops the others.

Without ``address`` a local Ray instance is started for the sweep and stopped after it; with one
(``auto`` or ``HOST:PORT``) the driver joins a running cluster (``ray start --head`` on one machine,
``ray start --address HOST:PORT`` on the others; see docs/sweep.md).
"""

from __future__ import annotations

import os
import shutil
import tempfile
from collections.abc import Callable, Sequence
from dataclasses import replace
from pathlib import Path
from typing import Any

from ..errors import PcnmpcError
from ..io import atomic_write
from .sweep import _WORKER_ENV, SweepTask, _write_record, run_task

__all__ = ["RayExecutor", "run_task_returning_files"]

TaskRunner = Callable[[SweepTask], dict[str, Any]]


def run_task_returning_files(task: SweepTask) -> dict[str, Any]:
    """Run one task in a scratch folder of this node; return its summary and its files' bytes."""
    for k, v in _WORKER_ENV.items():  # Ray sets OMP_NUM_THREADS for its workers already
        os.environ.setdefault(k, v)
    scratch = Path(tempfile.mkdtemp(prefix=f"pcnmpc_{task.run_id}_"))
    try:
        summary = run_task(replace(task, out_dir=str(scratch)))
        files = {
            p.relative_to(scratch).as_posix(): p.read_bytes()
            for p in sorted(scratch.rglob("*"))
            if p.is_file() and not p.name.startswith(".")
        }
        return {"summary": summary, "files": files}
    finally:
        shutil.rmtree(scratch, ignore_errors=True)


class RayExecutor:
    """Runs each task as a Ray task (1 CPU, 0 GPU, no retries), results written on the driver.

    Args:
        address: a running cluster (``"auto"``, ``"HOST:PORT"``, ``"ray://HOST:10001"``); None
            starts a local instance for the duration of :meth:`run`.
        num_cpus: CPUs of the local instance (None: all of this machine's); ignored with an address.
        runner: what a Ray worker calls for a task; the default runs the scenario and returns its
            files. Tests pass one that kills its worker.
    """

    def __init__(
        self,
        address: str | None = None,
        *,
        num_cpus: int | None = None,
        runner: TaskRunner | None = None,
    ) -> None:
        if num_cpus is not None and int(num_cpus) < 1:
            raise PcnmpcError(f"RayExecutor: num_cpus must be >= 1, got {num_cpus}")
        self.address = address
        self.num_cpus = num_cpus
        self.runner = runner or run_task_returning_files

    def run(
        self, tasks: Sequence[SweepTask], on_done: Callable[[SweepTask, dict[str, Any]], None]
    ) -> None:
        if not tasks:
            return
        try:
            import ray
        except ImportError:  # pragma: no cover - depends on the extra
            raise PcnmpcError("the ray executor needs Ray: pip install 'pcnmpc[ray]'") from None
        started = not ray.is_initialized()
        if started:
            kw: dict[str, Any] = {
                "include_dashboard": False,
                "log_to_driver": False,
                "configure_logging": False,
            }
            if self.address is not None:
                kw["address"] = self.address
            elif self.num_cpus is not None:
                kw["num_cpus"] = int(self.num_cpus)
            try:
                ray.init(**kw)
            except (ConnectionError, RuntimeError, ValueError) as exc:
                where = self.address or "a local instance"
                raise PcnmpcError(f"ray: cannot start or join {where}: {exc}") from None
        remote = ray.remote(num_cpus=1, num_gpus=0, max_retries=0)(self.runner)
        pending: dict[Any, SweepTask] = {}
        try:
            pending = {remote.remote(t): t for t in tasks}
            while pending:
                done, _ = ray.wait(list(pending), num_returns=1)
                for ref in done:
                    task = pending.pop(ref)
                    on_done(task, self._collect(ray, ref, task))
        finally:
            for ref in pending:  # interrupted: stop what is still running
                ray.cancel(ref, force=True)
            if started:
                ray.shutdown()

    @staticmethod
    def _collect(ray: Any, ref: Any, task: SweepTask) -> dict[str, Any]:
        out = Path(task.out_dir)
        try:
            payload = ray.get(ref)
        except ray.exceptions.RayError as exc:  # the worker died, or the task raised in Ray itself
            reason = str(exc).strip().splitlines()[0] if str(exc).strip() else type(exc).__name__
            summary = {
                "status": "failed",
                "error": f"ray task failed ({type(exc).__name__}): {reason}",
                "run_id": task.run_id,
                "seed": task.seed,
                "overrides": task.overrides,
            }
            try:
                _write_record(out, summary)
            except OSError:  # the folder itself may be what failed: keep the record in the table
                pass
            return summary
        # Files first, summary.json last: a sweep interrupted in between redoes the run (resume).
        files = dict(payload["files"])
        summary_bytes = files.pop("summary.json", None)
        for name, data in files.items():
            atomic_write(out / name, lambda fh, data=data: fh.write(data))
        if summary_bytes is not None:
            atomic_write(out / "summary.json", lambda fh: fh.write(summary_bytes))
        else:
            _write_record(out, payload["summary"])
        return payload["summary"]
