"""prepare() by structure (tangent RK4 sensitivities, the bearing cost summed in the body frame,
one pass over the markers per node) builds the same QP as the plain evaluation it replaced
(`_reference_prepare`: full RK4 sensitivities times the tangent map, J'J per marker, every
perception term on its own), up to rounding, along closed loops of both vehicles."""

from __future__ import annotations

import subprocess
import sys

import numpy as np
import pytest

from pcnmpc import _core
from pcnmpc.control.controller import Controller
from pcnmpc.control.reference import WaypointTrajectory
from test_controller import ModelPlant, hover_state
from test_platform import _ring_platform

# Two markers in view at the start, two ahead; the last two face the camera (facing factor).
MARKERS = np.array(
    [[-0.1, 0.3, 0.0], [0.1, -0.3, 0.0], [2.1, 0.3, 0.0], [1.9, -0.3, 0.0], [1.0, 0.2, 0.0]]
)
NORMALS = np.array([[0, 0, 0], [0, 0, 0], [0, 0, 1.0], [0.3, 0, 1.0], [0, 0, 1.0]])
NAMES = ("A", "B", "b", "Q", "R", "q", "r", "C", "lg", "ug", "lbx", "ubx", "zl", "Zl")


def _qp_arrays(ctl: Controller) -> dict[str, list[np.ndarray]]:
    qp = ctl.core.qp_copy()
    return {n: [np.array(m) for m in getattr(qp, n)] for n in NAMES}


def _close(fast: dict, ref: dict, rtol: float) -> None:
    for name in NAMES:
        for k, (a, b) in enumerate(zip(fast[name], ref[name], strict=True)):
            assert a.shape == b.shape
            fin = np.isfinite(b)
            assert np.array_equal(fin, np.isfinite(a)), (name, k)
            scale = max(1.0, np.abs(b[fin]).max()) if fin.any() else 1.0
            err = np.abs(a[fin] - b[fin]).max() if fin.any() else 0.0
            assert err <= rtol * scale, (name, k, err, scale)
            assert np.array_equal(a[~fin], b[~fin]), (name, k)


@pytest.mark.parametrize("perception", [True, False])
@pytest.mark.parametrize("name", ["quadrotor", "hexarotor"])
def test_structured_prepare_builds_the_plain_qp(request, name, perception) -> None:
    platform = request.getfixturevalue(name)
    ctl = Controller(platform, {"perception": perception, "min_visible": 2})
    ctl.set_markers(MARKERS, traces=np.array([0.01, 0.02, 0.5, 0.3, 0.1]), normals=NORMALS)
    ctl.set_reference_function(
        WaypointTrajectory([0.0, 2.0, 4.0], [[0, 0, 1.5], [2, 0, 1.5], [2, 0, 1.5]])
    )
    core = ctl.core
    assert not core._reference_prepare
    plant = ModelPlant(platform, hover_state(platform, position=(0, 0, 1.5)))
    core.initialize(plant.x)
    rows = 0
    for i in range(120):
        t = i / 100.0
        ctl.prepare(t)
        fast = _qp_arrays(ctl)
        # The same plan again (dt_shift 0: no shift) by the plain evaluation.
        core._reference_prepare = True
        core.prepare(0.0)
        core._reference_prepare = False
        ref = _qp_arrays(ctl)
        _close(fast, ref, 1e-12)
        rows += sum(int(np.isfinite(lg).sum()) for lg in ref["lg"])
        cmd = ctl.feedback(plant.x)
        assert ctl.stats.status == "success"
        plant.step(cmd)
    assert rows > (200 if perception else -1)  # the perception rows were built and compared
    assert np.linalg.norm(plant.x[:3] - [1.2, 0, 1.5]) < 1.0  # it flew the reference


@pytest.mark.parametrize("n", [4, 5, 6, 8])
def test_tangent_linearisation_by_structure_equals_the_plain_one(n) -> None:
    """linearize_dynamics on the fixed-size tangent path (np 4, 6, 8; np 5: dynamic sizes) and by
    the full sensitivities times the tangent map agree to rounding."""
    m = _ring_platform(n, hover=True)
    core = _core.RtiController(m, _core.RtiSettings())
    data = _core.PlatformData(m)
    rng = np.random.default_rng(n)
    for _ in range(5):
        q = rng.normal(size=4)
        x = np.concatenate(
            [rng.normal(size=3), q / np.linalg.norm(q), rng.normal(size=6), rng.uniform(1, 5, n)]
        )
        u = rng.normal(size=n) * 5
        xn = core.retract(m.rk4(data, x, u, core.dt)[0], rng.normal(size=core.ndx) * 0.05)
        fast = core.linearize_dynamics(x, u, xn)
        core._reference_prepare = True
        ref = core.linearize_dynamics(x, u, xn)
        core._reference_prepare = False
        for a, b in zip(fast, ref, strict=True):
            np.testing.assert_allclose(a, b, rtol=0, atol=1e-13 * max(1.0, np.abs(b).max()))


_COUNTER_PY = r"""
import ctypes, sys
import numpy as np
from pcnmpc.config import load_platform
from pcnmpc.control.controller import Controller
lib = ctypes.CDLL(sys.argv[1])
lib.count_stop.restype = ctypes.c_long
counts = []
for path, ref in ((sys.argv[2], False), (sys.argv[3], False), (sys.argv[2], True)):
    plat = load_platform(path)
    ctl = Controller(plat, {"perception": True, "min_visible": 2})
    ctl.set_markers(np.array(sys.argv[4:], float).reshape(-1, 3), normals=None)
    core = ctl.core
    core._reference_prepare = ref
    x = np.concatenate([[0, 0, 1.2, 1, 0, 0, 0], np.zeros(6), plat.hover_thrusts()])
    ctl.step(0.0, x)
    core.prepare(0.01)
    for n in (1, 6):
        lib.count_start()
        for _ in range(n):
            core.prepare(0.004)
        counts.append(lib.count_stop())
print(*counts)
"""


@pytest.mark.skipif(not sys.platform.startswith("linux"), reason="glibc LD_PRELOAD")
def test_prepare_does_not_allocate(tmp_path) -> None:
    """No heap allocation inside prepare() (the structured and the plain path): 1 and 6 calls
    allocate the same (whatever the Python call itself needs)."""
    from test_qp import counting_allocator

    from conftest import MODELS

    lib, env = counting_allocator(tmp_path)
    script = tmp_path / "run.py"
    script.write_text(_COUNTER_PY)
    markers = [str(v) for v in MARKERS.ravel()]
    paths = [str(MODELS / "quadrotor.yaml"), str(MODELS / "hexarotor_tilted.yaml")]
    out = subprocess.run(
        [sys.executable, str(script), str(lib), *paths, *markers],
        env=env,
        check=True,
        capture_output=True,
        text=True,
    )
    c = list(map(int, out.stdout.split()))
    assert len(c) == 6
    assert c[1] == c[0] and c[3] == c[2] and c[5] == c[4], c
