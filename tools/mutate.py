#!/usr/bin/env python3
"""Mutation check of the core and the loop (issue 20): plant one small bug at a time, rebuild,
run the tests that should catch it, revert. Not part of ``make test``: ``make mutate``.

The mutants are plain text substitutions listed in tools/mutants.toml (file, original text, mutated
text, the targeted tests). Each one is applied, the extension rebuilt in-tree when a C++ file
changed (incremental ``cmake --build build/mutate -j2``, copied into python/pcnmpc as the developer
loop does), its targeted tests run with a per-mutant timeout, and the file reverted, always
(try/finally, also on Ctrl-C or SIGTERM); afterwards the tree is checked to be exactly as before
and the extension of the unmutated tree is put back. A mutant is *killed* when its tests fail (or
time out), *survives* when they pass. The tool refuses to run on a dirty tree, and exits 1 when a
mutant survives.

    python tools/mutate.py                     # all mutants, report on stdout and in JSON
    python tools/mutate.py --list              # the table
    python tools/mutate.py --only reset,loop-imu-stamp-world-time   # ids or kinds
    python tools/mutate.py --suite-rev main    # the tests as they are at another revision
    python tools/mutate.py --compare-rev main  # both suites on the same builds
    python tools/mutate.py --all               # also the mutants marked extended

``--suite-rev REV`` runs the targeted tests of REV (tests/, models/, examples/ and pyproject.toml
extracted to a temporary directory) against the mutated package of this tree: the survival rate of
an older suite. Targeted tests that do not exist at REV are left out (a mutant without any test
left survives). ``--compare-rev REV`` runs this tree's tests and those of REV on every mutant, with
one build per mutant: before and after a change of the suite in one run.
"""

from __future__ import annotations

import argparse
import json
import os
import shutil
import signal
import subprocess
import sys
import tempfile
import time
from dataclasses import dataclass, field
from pathlib import Path

try:
    import tomllib
except ModuleNotFoundError:  # Python 3.10: the backport, if installed
    try:
        import tomli as tomllib
    except ModuleNotFoundError:
        tomllib = None

ROOT = Path(__file__).resolve().parents[1]
TABLE = ROOT / "tools" / "mutants.toml"
CXX_SUFFIXES = {".cpp", ".hpp", ".h", ".cc"}


@dataclass(frozen=True)
class Mutant:
    id: str
    kind: str
    file: str
    original: str
    mutated: str
    tests: tuple[str, ...]
    note: str = ""
    extended: bool = False  # only with --all (or --only): keeps the default run short

    @property
    def cxx(self) -> bool:
        return Path(self.file).suffix in CXX_SUFFIXES


@dataclass
class Outcome:
    """A mutant under one suite."""

    status: str  # killed | survived | timeout | error
    tests: list[str]
    test_s: float = 0.0
    detail: str = ""


@dataclass
class Result:
    id: str
    kind: str
    file: str
    status: str  # of the main suite: killed | survived | timeout | build_error | error
    build_s: float = 0.0
    suites: dict[str, Outcome] = field(default_factory=dict)
    detail: str = ""


class Abort(RuntimeError):
    pass


def load_table(path: Path) -> list[Mutant]:
    if tomllib is None:
        raise Abort("reading tools/mutants.toml needs Python >= 3.11 (or the tomli package)")
    data = tomllib.loads(path.read_text())
    out = []
    seen = set()
    for i, m in enumerate(data.get("mutant", [])):
        try:
            mut = Mutant(
                id=m["id"],
                kind=m["kind"],
                file=m["file"],
                original=m["original"],
                mutated=m["mutated"],
                tests=tuple(m["tests"]),
                note=m.get("note", ""),
                extended=bool(m.get("extended", False)),
            )
        except KeyError as e:
            raise Abort(f"{path}: mutant #{i + 1}: missing field {e}") from None
        if mut.id in seen:
            raise Abort(f"{path}: duplicate mutant id {mut.id!r}")
        if mut.original == mut.mutated:
            raise Abort(f"{path}: mutant {mut.id}: mutated text equals the original")
        if not mut.tests:
            raise Abort(f"{path}: mutant {mut.id}: no targeted tests")
        seen.add(mut.id)
        out.append(mut)
    return out


def check_applicable(mutants: list[Mutant]) -> None:
    """Every original text occurs exactly once in its file, every targeted test file exists."""
    problems = []
    for m in mutants:
        p = ROOT / m.file
        if not p.is_file():
            problems.append(f"{m.id}: no file {m.file}")
            continue
        n = p.read_text().count(m.original)
        if n != 1:
            problems.append(f"{m.id}: original text found {n} times in {m.file} (must be 1)")
        for t in m.tests:
            if not (ROOT / t.split("::")[0]).is_file():
                problems.append(f"{m.id}: no test file {t.split('::')[0]}")
    if problems:
        raise Abort("stale mutant table (tools/mutants.toml):\n  " + "\n  ".join(problems))


def git(*args: str) -> str:
    return subprocess.run(
        ["git", "-C", str(ROOT), *args], check=True, capture_output=True, text=True
    ).stdout


def tree_status() -> str:
    """Porcelain status: tracked changes and untracked files (ignored files do not count)."""
    return git("status", "--porcelain", "--untracked-files=all")


# ------------------------------------------------------------------------------------ build


def ext_path() -> Path | None:
    found = sorted((ROOT / "python" / "pcnmpc").glob("_core*.so"))
    return found[0] if found else None


def build(build_dir: Path, py: str, timeout: float) -> tuple[bool, float, str]:
    """Incremental in-tree build of the extension, copied into python/pcnmpc (as the developer
    loop does, in a build directory of its own)."""
    t0 = time.perf_counter()
    cmds = []
    if not (build_dir / "CMakeCache.txt").is_file():
        pb = subprocess.run(
            [py, "-m", "pybind11", "--cmakedir"], check=True, capture_output=True, text=True
        ).stdout.strip()
        cmds.append(
            [
                "cmake",
                "-S",
                str(ROOT),
                "-B",
                str(build_dir),
                "-DCMAKE_BUILD_TYPE=Release",
                # Its own build directory without link-time optimisation: a mutant recompiles one
                # file and relinks in seconds (the LTO link of build/dev alone takes ~30 s here).
                "-DCMAKE_INTERPROCEDURAL_OPTIMIZATION=OFF",
                f"-DPython_EXECUTABLE={py}",
                f"-Dpybind11_DIR={pb}",
            ]
        )
    cmds.append(["cmake", "--build", str(build_dir), "-j2"])
    for cmd in cmds:
        try:
            code, out = run_group(cmd, timeout, cwd=ROOT)
        except TimeoutError:
            return False, time.perf_counter() - t0, f"build timed out after {timeout:.0f} s"
        if code != 0:
            return False, time.perf_counter() - t0, out[-2000:]
    built = sorted(build_dir.glob("_core*.so"))
    if not built:
        return False, time.perf_counter() - t0, "no _core*.so in the build directory"
    shutil.copy2(built[0], ROOT / "python" / "pcnmpc" / built[0].name)
    return True, time.perf_counter() - t0, ""


def run_group(
    cmd: list[str], timeout: float, cwd: Path, env: dict | None = None
) -> tuple[int, str]:
    """Run cmd in its own process group; kill the whole group on timeout or interruption.
    Returns (exit code, combined output); raises TimeoutError on timeout."""
    proc = subprocess.Popen(
        cmd,
        cwd=cwd,
        env=env,
        stdout=subprocess.PIPE,
        stderr=subprocess.STDOUT,
        text=True,
        start_new_session=True,
    )
    try:
        out, _ = proc.communicate(timeout=timeout)
    except subprocess.TimeoutExpired:
        kill_group(proc)
        raise TimeoutError(" ".join(cmd)) from None
    except BaseException:
        kill_group(proc)
        raise
    return proc.returncode, out


def kill_group(proc: subprocess.Popen) -> None:
    try:
        os.killpg(proc.pid, signal.SIGKILL)
    except ProcessLookupError:
        pass
    proc.wait()


# ------------------------------------------------------------------------------------ tests


class Suite:
    """Where the targeted tests come from: this tree, or REV extracted to a temporary directory."""

    def __init__(self, rev: str | None) -> None:
        self.rev = rev
        self.name = rev or "HEAD"
        self.tmp: tempfile.TemporaryDirectory | None = None
        self.root = ROOT
        if rev is not None:
            self.tmp = tempfile.TemporaryDirectory(prefix="pcnmpc-suite-")
            self.root = Path(self.tmp.name)
            paths = [p for p in ("tests", "models", "examples", "pyproject.toml") if self._has(p)]
            archive = subprocess.run(
                ["git", "-C", str(ROOT), "archive", rev, *paths], check=True, capture_output=True
            ).stdout
            subprocess.run(["tar", "-x", "-C", str(self.root)], input=archive, check=True)

    def _has(self, path: str) -> bool:
        r = subprocess.run(
            ["git", "-C", str(ROOT), "cat-file", "-e", f"{self.rev}:{path}"], capture_output=True
        )
        return r.returncode == 0

    def available(self, test: str) -> bool:
        """Whether a targeted test (file or file::function) exists in this suite."""
        path, _, name = test.partition("::")
        p = self.root / path
        if not p.is_file():
            return False
        func = name.split("::")[-1].split("[")[0]
        return not func or f"def {func}(" in p.read_text()

    def close(self) -> None:
        if self.tmp is not None:
            self.tmp.cleanup()


def run_tests(suite: Suite, tests: list[str], py: str, timeout: float) -> tuple[str, float, str]:
    """(status, seconds, tail of the output): passed | failed | timeout | error."""
    env = dict(os.environ)
    env["PYTHONPATH"] = str(ROOT / "python")
    env.setdefault("MUJOCO_GL", "egl")
    env["PYTHONDONTWRITEBYTECODE"] = "1"
    cmd = [py, "-m", "pytest", "-x", "-q", "-p", "no:cacheprovider", "--no-header", *tests]
    if suite.rev is not None:
        cmd += ["-c", str(suite.root / "pyproject.toml"), "--rootdir", str(suite.root)]
    t0 = time.perf_counter()
    try:
        code, out = run_group(cmd, timeout, cwd=suite.root, env=env)
    except TimeoutError:
        return "timeout", time.perf_counter() - t0, f"timed out after {timeout:.0f} s"
    dt = time.perf_counter() - t0
    tail = "\n".join(out.strip().splitlines()[-3:])
    if code == 0:
        return "passed", dt, tail
    if code in (1, 2):  # failures, or errors during collection (a broken import kills too)
        return "failed", dt, tail
    return "error", dt, f"pytest exit {code}: {tail}"


# ------------------------------------------------------------------------------------ main


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--table", type=Path, default=TABLE)
    ap.add_argument("--only", help="comma-separated mutant ids (or kinds)")
    ap.add_argument("--list", action="store_true", help="print the table and exit")
    ap.add_argument("--all", action="store_true", help="also the extended mutants of the table")
    ap.add_argument("--timeout", type=float, default=240.0, help="per-mutant test timeout, s")
    ap.add_argument("--build-timeout", type=float, default=900.0)
    ap.add_argument(
        "--build-dir",
        type=Path,
        default=ROOT / "build" / "mutate",
        help="CMake build directory (configured on first use: Release, no LTO)",
    )
    ap.add_argument("--suite-rev", help="run the targeted tests as they are at this revision")
    ap.add_argument(
        "--compare-rev",
        help="also run the targeted tests of this revision on every mutant (same builds): "
        "the survival rates of two suites in one run",
    )
    ap.add_argument("--json", type=Path, default=ROOT / "build" / "mutate" / "report.json")
    ap.add_argument("--no-baseline", action="store_true", help="skip the unmutated test run")
    args = ap.parse_args(argv)

    try:
        mutants = load_table(args.table)
        if not args.all and not args.only:
            mutants = [m for m in mutants if not m.extended]
        if args.only:
            want = {s.strip() for s in args.only.split(",") if s.strip()}
            mutants = [m for m in mutants if m.id in want or m.kind in want]
            missing = want - {m.id for m in mutants} - {m.kind for m in mutants}
            if missing:
                raise Abort(f"unknown mutant ids or kinds: {', '.join(sorted(missing))}")
        if args.list:
            for m in mutants:
                print(f"{m.id:32s} {m.kind:18s} {m.file}  -> {' '.join(m.tests)}")
            print(f"{len(mutants)} mutants")
            return 0
        check_applicable(mutants)
        status0 = tree_status()
        if status0.strip():
            raise Abort("refusing to run on a dirty tree (commit or stash first):\n" + status0)
        return run(mutants, args, status0)
    except Abort as e:
        print(f"mutate: {e}", file=sys.stderr)
        return 2


def object_of(build_dir: Path, source: str) -> Path | None:
    """The object file of a C++ source in the build directory (Makefile or Ninja layout)."""
    found = [p for p in build_dir.rglob(Path(source).name + ".o") if source in p.as_posix()]
    return found[0] if len(found) == 1 else None


def run(mutants: list[Mutant], args: argparse.Namespace, status0: str) -> int:
    py = sys.executable  # the venv that runs this script runs the tests and the build
    # Order by file: consecutive mutants of one file recompile one object only.
    order = {f: i for i, f in enumerate(dict.fromkeys(m.file for m in mutants))}
    mutants = sorted(mutants, key=lambda m: (not m.cxx, order[m.file]))
    originals = {m.file: (ROOT / m.file).read_bytes() for m in mutants}
    need_build = any(m.cxx for m in mutants)
    so_backup: Path | None = None
    objects: dict[str, tuple[Path, bytes]] = {}  # unmutated objects, restored after a revert

    def backup_extension() -> Path | None:
        so = ext_path()
        if so is None:
            return None
        fd, name = tempfile.mkstemp(prefix="pcnmpc-core-", suffix=".so")
        os.close(fd)
        shutil.copy2(so, name)
        return Path(name)

    def restore_object(source: str) -> None:
        # The reverted source would compile to the saved object: put it back, newer than the
        # source, so that the next build only relinks (no second compile per file switch).
        if source in objects:
            obj, data = objects.pop(source)
            obj.write_bytes(data)
            os.utime(obj)

    def on_term(signum, frame):  # SIGTERM like Ctrl-C: unwind through the finally blocks
        raise KeyboardInterrupt

    old_term = signal.signal(signal.SIGTERM, on_term)
    suites = [Suite(args.suite_rev)]
    if args.compare_rev:
        suites.append(Suite(args.compare_rev))
    results: list[Result] = []
    t_start = time.perf_counter()
    interrupted = False
    baseline_s: dict[str, float] = {}
    mutant_built = False  # build_dir holds objects of a mutant
    try:
        if need_build:
            ok, dt, out = build(args.build_dir, py, args.build_timeout)
            print(f"[build] unmutated tree: {'ok' if ok else 'FAILED'} ({dt:.0f} s)", flush=True)
            if not ok:
                raise Abort("the unmutated tree does not build:\n" + out)
        so_backup = backup_extension()
        targeted = {
            (su.name, m.id): [t for t in m.tests if su.available(t)]
            for su in suites
            for m in mutants
        }
        if not args.no_baseline:
            for su in suites:
                union = sorted({t for m in mutants for t in targeted[su.name, m.id]})
                st, baseline_s[su.name], tail = run_tests(su, union, py, 4 * args.timeout)
                print(
                    f"[baseline] suite {su.name}, {len(union)} targets: {st} "
                    f"({baseline_s[su.name]:.0f} s)",
                    flush=True,
                )
                if st != "passed":
                    raise Abort(f"the targeted tests of {su.name} fail unmutated:\n" + tail)
        for i, m in enumerate(mutants, 1):
            res = Result(m.id, m.kind, m.file, "error")
            path = ROOT / m.file
            try:
                if m.cxx and m.file not in objects and path.suffix == ".cpp":
                    obj = object_of(args.build_dir, m.file)
                    if obj is not None:
                        objects[m.file] = (obj, obj.read_bytes())
                path.write_text(originals[m.file].decode().replace(m.original, m.mutated, 1))
                if m.cxx:
                    mutant_built = True
                    ok, res.build_s, out = build(args.build_dir, py, args.build_timeout)
                    if not ok:
                        res.status, res.detail = "build_error", out[-500:]
                if res.status != "build_error":
                    for su in suites:
                        tests = targeted[su.name, m.id]
                        oc = Outcome("survived", tests, detail="no targeted test in this suite")
                        if tests:
                            st, oc.test_s, oc.detail = run_tests(su, tests, py, args.timeout)
                            oc.status = {"passed": "survived", "failed": "killed"}.get(st, st)
                        res.suites[su.name] = oc
                    res.status = res.suites[suites[0].name].status
            finally:
                path.write_bytes(originals[m.file])
                nxt = mutants[i].file if i < len(mutants) else None
                if nxt != m.file:
                    restore_object(m.file)
            results.append(res)
            line = "  ".join(
                f"{name}: {oc.status:8s} {oc.test_s:4.0f} s" for name, oc in res.suites.items()
            )
            print(
                f"[{i}/{len(mutants)}] {m.id:40s} build {res.build_s:4.0f} s  {line or res.status}",
                flush=True,
            )
    except KeyboardInterrupt:
        interrupted = True
        print("\nmutate: interrupted, reverting", file=sys.stderr)
    finally:
        for f, data in originals.items():
            if (ROOT / f).read_bytes() != data:  # still mutated (interrupted mid-mutant)
                (ROOT / f).write_bytes(data)  # newer than its mutant object: make rebuilds it
        for f in list(objects):
            restore_object(f)
        so = ext_path()
        if so_backup is not None and so is not None:
            shutil.copy2(so_backup, so)  # the unmutated extension, as before the run
            so_backup.unlink()
        if mutant_built:
            # No extension of a mutant may be copied from the build directory (relinked next
            # time, from the unmutated objects or sources).
            for f in args.build_dir.glob("_core*.so"):
                f.unlink()
        for su in suites:
            su.close()
        signal.signal(signal.SIGTERM, old_term)
        status1 = tree_status()
        if status1 != status0:
            print(f"mutate: THE TREE IS NOT CLEAN after reverting:\n{status1}", file=sys.stderr)
    if status1 != status0:
        return 3
    total = time.perf_counter() - t_start
    return report(results, [su.name for su in suites], args, total, baseline_s, interrupted)


def suite_summary(results: list[Result], name: str) -> dict:
    oc = {r.id: r.suites[name] for r in results if name in r.suites}
    counted = [i for i, o in oc.items() if o.status in ("killed", "survived", "timeout")]
    survivors = [i for i in counted if oc[i].status == "survived"]
    return {
        "counted": len(counted),
        "killed": sum(oc[i].status == "killed" for i in counted),
        "timeout": sum(oc[i].status == "timeout" for i in counted),
        "survived": len(survivors),
        "error": sum(o.status == "error" for o in oc.values()),
        "survival_rate": len(survivors) / len(counted) if counted else None,
        "survivors": survivors,
        "test_s": round(sum(o.test_s for o in oc.values()), 1),
    }


def report(
    results: list[Result],
    suites: list[str],
    args: argparse.Namespace,
    total: float,
    baseline_s: dict[str, float],
    interrupted: bool,
) -> int:
    per_suite = {name: suite_summary(results, name) for name in suites}
    build_s = sum(r.build_s for r in results)
    summary = {
        "commit": git("rev-parse", "HEAD").strip(),
        "suite": suites[0],
        "mutants": len(results),
        "build_error": [r.id for r in results if r.status == "build_error"],
        "run_time_s": round(total, 1),
        "build_s": round(build_s, 1),
        "baseline_s": {k: round(v, 1) for k, v in baseline_s.items()},
        "interrupted": interrupted,
        "suites": per_suite,
        "results": [
            {
                **{k: v for k, v in r.__dict__.items() if k != "suites"},
                "suites": {n: o.__dict__ for n, o in r.suites.items()},
            }
            for r in results
        ],
    }
    args.json.parent.mkdir(parents=True, exist_ok=True)
    tmp = args.json.with_name(f".{args.json.name}.tmp")
    tmp.write_text(json.dumps(summary, indent=2) + "\n")
    os.replace(tmp, args.json)
    print()
    for name, ps in per_suite.items():
        rate = ps["survival_rate"]
        print(
            f"suite {name}: {ps['counted']} mutants counted, {ps['killed']} killed, "
            f"{ps['timeout']} timed out, {ps['survived']} survived; survival rate "
            + (f"{rate:.1%}" if rate is not None else "n/a")
            + f" (tests {ps['test_s']:.0f} s)"
        )
        for i in ps["survivors"]:
            r = next(r for r in results if r.id == i)
            print(f"  survived: {r.id} ({r.kind}, {r.file})")
    for r in results:
        if r.status == "build_error":
            print(f"  build error: {r.id}: {r.detail.splitlines()[-1] if r.detail else ''}")
        for name, o in r.suites.items():
            if o.status == "error":
                print(f"  error ({name}): {r.id}: {o.detail.splitlines()[-1] if o.detail else ''}")
    print(f"run time {total:.0f} s (builds {build_s:.0f} s); JSON: {args.json}")
    if interrupted:
        return 130
    # A check: it fails when a mutant survives the main suite (or could not be judged).
    main = per_suite[suites[0]]
    return 1 if main["survived"] or main["error"] or summary["build_error"] else 0


if __name__ == "__main__":
    sys.exit(main())
