"""pcnmpc: perception-constrained N-MPC and ESKF-SLAM for multirotors that keep markers in view.

Start here
----------
Run a bundled scenario (the paper's Fig. 2, upper) and its baseline, with figures::

    from pcnmpc import run_scenario

    res = run_scenario("fig2_upper", out="runs/fig2", plot=True)   # log.npz, summary.json, *.png
    base = run_scenario("fig2_upper", perception=False)            # the same controller, no perception
    print(res.summary["min_visible"], base.summary["min_visible"])

Change the controller while it flies: ``on_control(loop, t)`` runs before every control cycle,
with the :class:`ClosedLoop` (world, camera, filter, controller) in hand::

    def tune(loop, t):
        if t > 6.0:
            loop.controller.min_visible = 1

    res = run_scenario("fig2_lower", on_control=tune)

``ClosedLoop(load_scenario(path), on_control=tune).run()`` is the same loop without the run folder.

The bundled scenarios, platforms and scripts: ``pcnmpc examples`` (or
:func:`pcnmpc.resources.list_examples`), and ``pcnmpc examples --copy DIR`` to start from a copy.
The command line: ``pcnmpc run NAME|FILE [--plot] [--out DIR]``, ``pcnmpc demo``, ``pcnmpc validate``,
``pcnmpc sweep``, ``pcnmpc bench``, ``pcnmpc --version``. File formats: ``docs/formats.md``.

The pieces, built from the same platform file: :class:`Controller` (RTI N-MPC), :class:`Estimator`
(ESKF-SLAM), :class:`RenderedCamera` / :class:`GeometricCamera`, :class:`World` (MuJoCo).

Layout
------
``pcnmpc._core`` is the private C++ extension. The subpackages follow the data path of the loop:
:mod:`pcnmpc.sim` (MuJoCo world, markers), :mod:`pcnmpc.vision` (cameras, detector, pose path),
:mod:`pcnmpc.estimation` (ESKF-SLAM), :mod:`pcnmpc.control` (RTI N-MPC, QP), :mod:`pcnmpc.loop`
(closed loop, metrics, run folders), :mod:`pcnmpc.experiments` (sweeps), :mod:`pcnmpc.apps` (runs
with figures, demo, command line) and :mod:`pcnmpc.bench`.
"""

from __future__ import annotations

import os as _os

# MuJoCo reads MUJOCO_GL once, at import: headless EGL (Mesa llvmpipe on CPU) unless the user chose.
_os.environ.setdefault("MUJOCO_GL", "egl")

from .apps import run_scenario  # noqa: E402
from .config import PlatformConfig, ScenarioConfig, load_platform, load_scenario  # noqa: E402
from .control import Controller, ControllerStats, WaypointTrajectory  # noqa: E402
from .errors import ConfigError, PcnmpcError  # noqa: E402
from .estimation import Estimator  # noqa: E402
from .loop import ClosedLoop, RunResult  # noqa: E402
from .sim import World  # noqa: E402
from .vision import GeometricCamera, MarkerObservation, RenderedCamera  # noqa: E402

__version__ = "0.1.0"

__all__ = [
    "ClosedLoop",
    "ConfigError",
    "Controller",
    "ControllerStats",
    "Estimator",
    "GeometricCamera",
    "MarkerObservation",
    "PcnmpcError",
    "PlatformConfig",
    "RenderedCamera",
    "RunResult",
    "ScenarioConfig",
    "WaypointTrajectory",
    "World",
    "__version__",
    "load_platform",
    "load_scenario",
    "run_scenario",
]
