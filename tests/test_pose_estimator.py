"""The C++ pose path (``_core.PoseEstimator``, issue 16) against the Python path it replaces
(``PoseEstimator(..., backend="python")``, kept as the reference): the same observations and
rejections up to floating-point rounding, and the tilt floor's quadrature against a fine grid and
the former 257-point grid."""

from __future__ import annotations

import math
from types import SimpleNamespace

import numpy as np
import pytest
from scipy.spatial.transform import Rotation

from pcnmpc import _core, vision
from pcnmpc.config.platform import PixelNoiseTable
from pcnmpc.rotations import matrix_to_quat
from pcnmpc.vision import pose as pose_mod
from pcnmpc.vision.detector import Detection
from pcnmpc.vision.observation import CameraStats

SIZE = 0.2


def _fine_lobe(a: float, phi: float) -> float:
    """The lobe's variance by the trapezoidal rule on 200001 points (an independent reference)."""
    x = np.linspace(0.0, 0.5 * math.pi, 200001)
    lw = -a * (np.cos(x) - math.cos(phi)) ** 2
    w = np.exp(lw - lw.max())
    w[0] *= 0.5
    w[-1] *= 0.5
    return float(w @ (x - phi) ** 2 / w.sum())


@pytest.fixture(scope="module")
def core_est() -> _core.PoseEstimator:
    return vision.PoseEstimator(vision.default_camera_params(), SIZE)._core


@pytest.mark.parametrize("s", [4.0, 16.0, 48.0, 100.0, 400.0])
def test_lobe_quadrature_matches_a_fine_grid(core_est, s: float) -> None:
    a = 0.125 * s * s
    for deg in (0.0, 0.5, 2.0, 5.0, 12.0, 25.0, 45.0, 70.0, 89.0, 90.0):
        phi = math.radians(deg)
        ref = _fine_lobe(a, phi)
        got = core_est.lobe_variance(a, phi)
        assert got == pytest.approx(ref, rel=1e-6), (s, deg)
        assert pose_mod._lobe(a, phi) == pytest.approx(got, rel=1e-12), (s, deg)


def test_tilt_variance_against_the_former_grid(core_est) -> None:
    """Where both floor the tilt the quadrature is within the former grid's own error of it (the
    grid over-weights its end point at frontal: up to a few % for big tags); the floor/no-floor
    verdicts agree but for a thin band at the regime's edge. The Python and C++ versions agree to
    rounding."""
    agree = total = 0
    worst = 0.0
    for s in np.linspace(8.0, 200.0, 25):
        for deg in np.linspace(0.0, 60.0, 31):
            c = math.cos(math.radians(deg))
            got = core_est.tilt_variance(s, c)
            assert vision.tilt_variance(s, c) == pytest.approx(got, rel=1e-12, abs=1e-300)
            old = vision.tilt_variance(s, c, lobe=pose_mod._lobe_grid)
            total += 1
            agree += (got > 0.0) == (old > 0.0)
            if got > 0.0 and old > 0.0:
                worst = max(worst, abs(got / old - 1.0))
    assert worst < 0.03, worst
    assert agree / total >= 0.97, (agree, total)


# ----------------------------------------------------------------------------- C++ vs Python


def _views(rng: np.random.Generator, n: int, f: float, R_BC: np.ndarray, p_BC: np.ndarray):
    """Noisy corners of random tags (6-150 px, 0-85 deg, anywhere in the image and beyond its
    border), their true body pose and a prediction (none, without S, with S, near the mirror)."""
    geom = _core.CameraModel(vision.default_camera_params(), 0.01)
    out = []
    while len(out) < n:
        px = rng.uniform(6.0, 150.0)
        depth = f * SIZE / px
        p = np.array([*rng.uniform(-0.9, 0.9, 2), 1.0])
        p *= depth / np.linalg.norm(p)
        z = -p / depth
        x = np.cross([0.0, 1.0, 0.0], z)
        x /= np.linalg.norm(x)
        inc = rng.choice([rng.uniform(0.0, 8.0), rng.uniform(0.0, 85.0)])
        tilt = Rotation.from_euler("zxz", [rng.uniform(0, 2 * math.pi), inc, 0], True)
        spin = Rotation.from_euler("z", rng.uniform(0, 2 * math.pi))
        R_CM = np.column_stack([x, np.cross(z, x), z]) @ tilt.as_matrix() @ spin.as_matrix()
        status, c, _ = geom.project_marker(SIZE, p, R_CM)
        if status != _core.CameraStatus.ok:
            continue
        noise = rng.choice([0.3, 1.0, 1.0, 4.0])
        corners = c.reshape(4, 2) + rng.normal(0.0, noise, (4, 2))
        p_BM, R_BM = R_BC @ p + p_BC, R_BC @ R_CM
        kind = rng.integers(4)
        if kind == 0:
            pred = None
        else:
            S = np.diag([0.02**2] * 3 + [math.radians(4.0) ** 2] * 3)
            d = rng.multivariate_normal(np.zeros(6), S)
            if kind == 3:  # a prediction far off (a mirror-like orientation)
                d[3:] += rng.normal(0.0, 0.6, 3)
            q = matrix_to_quat(R_BM @ Rotation.from_rotvec(d[3:]).as_matrix())
            pred = (p_BM + d[:3], q) if kind == 1 else (p_BM + d[:3], q, S)
        out.append((corners, pred))
    return out


def _same(a: np.ndarray | None, b: np.ndarray | None, what: str) -> None:
    assert (a is None) == (b is None), what
    if a is None:
        return
    a, b = np.asarray(a), np.asarray(b)
    assert np.linalg.norm(a - b) <= 1e-9 * max(1.0, np.linalg.norm(b)) + 1e-12, (what, a, b)


def _compare(cpp: vision.PoseEstimator, py: vision.PoseEstimator, views) -> dict[str, int]:
    seen: dict[str, int] = {}
    for corners, pred in views:
        oc, rc, ac = cpp.estimate(0.5, 7, corners, pred)
        op, rp, ap = py.estimate(0.5, 7, corners, pred)
        assert (rc, ac) == (rp, ap)
        key = rc or ("ambiguous" if ac else "ok")
        seen[key] = seen.get(key, 0) + 1
        assert (oc is None) == (op is None)
        if oc is None:
            continue
        assert (oc.id, oc.t) == (op.id, op.t)
        np.testing.assert_array_equal(oc.corners, op.corners)
        for f in ("p_B", "q_B", "cov", "mode_cov", "alt_p_B", "alt_q_B", "alt_cov"):
            _same(getattr(oc, f), getattr(op, f), f)
        for f in ("reprojection_error", "alt_weight", "alt_corner_weight"):
            assert getattr(oc, f) == pytest.approx(getattr(op, f), rel=1e-9, abs=1e-12), f
    return seen


@pytest.mark.parametrize("settings", [{}, {"tilt_floor": False, "refine": False}])
def test_cpp_path_matches_the_python_path(settings) -> None:
    params = vision.default_camera_params()
    st = vision.PoseSettings(**settings)
    cpp = vision.PoseEstimator(params, SIZE, st)
    py = vision.PoseEstimator(params, SIZE, st, backend="python")
    R_BC, p_BC = np.asarray(params.R_BC), np.asarray(params.p_BC)
    views = _views(np.random.default_rng(3), 600, cpp.intrinsics.f, R_BC, p_BC)
    seen = _compare(cpp, py, views)
    # Every branch was exercised: observations with and without the other mode, each rejection.
    for key in ("ok", "ambiguous", "border", "small", "oblique", "reprojection"):
        assert seen.get(key, 0) >= 3, seen


def test_cpp_path_matches_with_a_noise_table_and_through_estimate_all() -> None:
    base = vision.default_camera_params()
    table = PixelNoiseTable((10.0, 40.0, 120.0), (1.6, 0.9, 0.5), None)
    params = SimpleNamespace(
        **{k: getattr(base, k) for k in ("p_BC", "R_BC", "fov_h", "width", "height", "rate")},
        pixel_noise=1.0,
        pixel_noise_table=table,
    )
    cpp = vision.PoseEstimator(params, SIZE)
    py = vision.PoseEstimator(params, SIZE, backend="python")
    assert cpp.noise_table is table
    R_BC, p_BC = np.asarray(base.R_BC), np.asarray(base.p_BC)
    views = _views(np.random.default_rng(4), 200, cpp.intrinsics.f, R_BC, p_BC)
    _compare(cpp, py, views)
    # Frames of several tags through estimate_all: the same observations and counters.
    rng = np.random.default_rng(5)
    stats_c, stats_p = CameraStats(), CameraStats()
    start = 0
    while start < len(views):
        m = int(rng.integers(0, 9))  # 0 to 8 tags in a frame
        frame, start = views[start : start + m], start + max(m, 1)
        dets = [Detection(i, c) for i, (c, _) in enumerate(frame)]
        pred = {i: p for i, (_, p) in enumerate(frame) if p is not None}
        got = cpp.estimate_all(1.0, dets, pred, stats_c)
        ref = py.estimate_all(1.0, dets, pred, stats_p)
        assert [o.id for o in got] == [o.id for o in ref]
        for a, b in zip(got, ref, strict=True):
            _same(a.cov, b.cov, "cov")
            _same(a.q_B, b.q_B, "q_B")
    assert stats_c == stats_p
    assert stats_c.observations > 50 and sum(stats_c.rejected.values()) > 10
