"""The 4-marker kernels of the perception terms (cpp/src/perception_kernels.cpp) against the plain
per-marker evaluation and numpy, through both the dispatched (AVX2/FMA when present) and the
generic kernels: marker counts around multiples of 4, masked markers (lambda 0 or NaN)."""

from __future__ import annotations

import numpy as np
import pytest
from scipy.spatial.transform import Rotation

from pcnmpc import _core

KERNELS = [False, True]  # generic?


@pytest.fixture
def generic(request):
    name = _core._perception_kernels(request.param)
    assert name == "generic" or not request.param
    yield request.param
    _core._perception_kernels(False)


def _camera() -> _core.CameraGeometry:
    cam = _core.CameraGeometry()
    cam.R_BC = Rotation.from_rotvec([np.pi - 0.2, 0.1, 0.05]).as_matrix()
    cam.p_BC = np.array([0.05, 0.01, -0.03])
    return cam


def _markers(rng: np.random.Generator, m: int) -> tuple[_core.MarkerSet, np.ndarray, np.ndarray]:
    P = np.vstack([rng.uniform(-2.0, 2.0, (2, m)), rng.uniform(-0.2, 0.2, (1, m))])
    lam = rng.uniform(0.1, 1.0, m)
    if m >= 3:
        lam[1] = 0.0  # masked: no term
    if m >= 6:
        lam[5] = np.nan  # masked as well (not > 0), its position not read
        P[:, 5] = np.nan
    mk = _core.MarkerSet(16)
    mk.set(P, lam, np.zeros((3, 0)))
    return mk, P, lam


@pytest.mark.parametrize("generic", KERNELS, indirect=True)
@pytest.mark.parametrize("m", [0, 1, 3, 4, 5, 8, 10, 13, 16])
def test_bearing_sums_equal_the_per_marker_terms(generic, m) -> None:
    rng = np.random.default_rng(100 + m)
    cam = _camera()
    mk, P, lam = _markers(rng, m)
    w = 3.0
    for _ in range(10):
        R = Rotation.random(random_state=int(rng.integers(2**31))).as_matrix()
        p = rng.uniform(-1.0, 1.0, 3) + [0.0, 0.0, 1.5]
        cost, H, g = _core._bearing_cost(cam, mk, w, R, p)
        cost0, H0, g0 = _core._bearing_cost(cam, mk, w, R, p, plain=True)
        assert np.array_equal(H, H.T)  # exactly symmetric
        scale = max(1.0, np.abs(H0).max())
        assert np.abs(H - H0).max() <= 1e-13 * scale
        assert np.abs(g - g0).max() <= 1e-13 * max(1.0, np.abs(g0).max())
        assert abs(cost - cost0) <= 1e-13 * max(1.0, abs(cost0))
        # numpy from the stacked residuals (their Jacobians are checked by finite differences in
        # test_perception.py): J'J and J'r over the markers with a weight.
        keep = lam > 0
        if keep.any():
            sub = _core.MarkerSet(16)
            sub.set(P[:, keep], lam[keep], np.zeros((3, 0)))
            r, J = _core.bearing_residuals(cam, sub, w, R, p)
            assert np.abs(H - J.T @ J).max() <= 1e-12 * scale
            assert np.abs(g - J.T @ r).max() <= 1e-12 * max(1.0, np.abs(g).max())
            assert cost == pytest.approx(r @ r, rel=1e-12, abs=1e-15)
        else:
            assert cost == 0.0 and not H.any() and not g.any()


def test_generic_and_dispatched_kernels_agree_to_rounding() -> None:
    rng = np.random.default_rng(7)
    cam = _camera()
    mk, _, _ = _markers(rng, 10)
    R = Rotation.from_rotvec([0.2, -0.1, 0.4]).as_matrix()
    p = np.array([0.3, -0.2, 1.4])
    out = []
    for generic in KERNELS:
        _core._perception_kernels(generic)
        out.append(_core._bearing_cost(cam, mk, 2.0, R, p))
    _core._perception_kernels(False)
    for a, b in zip(out[0], out[1], strict=True):
        np.testing.assert_allclose(a, b, rtol=1e-14, atol=1e-15)


def _faced_markers(rng: np.random.Generator, m: int, spread: float) -> _core.MarkerSet:
    P = np.vstack([rng.uniform(-spread, spread, (2, m)), rng.uniform(-0.3, 0.3, (1, m))])
    N = np.zeros((3, m))
    N[:, ::3] = rng.normal(size=(3, len(range(0, m, 3)))) + [[0], [0], [2.0]]
    mk = _core.MarkerSet(64)
    mk.set(P, np.ones(m), N)
    return mk


@pytest.mark.parametrize("generic", KERNELS, indirect=True)
@pytest.mark.parametrize("m", [1, 4, 7, 16, 17, 40, 64])
def test_margins_and_count_are_the_plain_ones_bit_for_bit(generic, m) -> None:
    """The 4-marker algebra and the plain pass agree exactly, near and far markers (the sigmoids'
    shortcuts), with and without the FoV shrink."""
    rng = np.random.default_rng(300 + m)
    cam = _camera()
    vis = _core.VisibilitySettings()
    for spread, shrink in [(1.0, False), (6.0, True), (20.0, False)]:
        mk = _faced_markers(rng, m, spread)
        if shrink:
            vis.margin, vis.marker_radius = 0.05, 0.08
        for _ in range(8):
            R = (
                Rotation.from_rotvec([np.pi, 0, 0]).as_matrix()
                @ Rotation.from_rotvec(rng.normal(scale=0.4, size=3)).as_matrix()
            )
            p = np.array([*rng.uniform(-1.0, 1.0, 2), rng.uniform(0.2, 3.0)])
            for count_plain in (True, False):
                n, g = _core._margins_and_count(cam, vis, count_plain, mk, R, p)
                n0, g0 = _core._margins_and_count(cam, vis, count_plain, mk, R, p, plain=True)
                assert n == n0 and np.array_equal(g, g0)


def test_sigmoid_shortcuts_give_the_full_expression() -> None:
    import math

    for x in np.concatenate([np.linspace(-800, 800, 4001), [-37.0, -36.999, 37.0, 37.001]]):
        x = float(x)
        e = math.exp(-x) if x >= 0 else math.exp(x)
        full = 1.0 / (1.0 + e) if x >= 0 else e / (1.0 + e)
        assert _core.sigmoid(x) == full, x


def _select(g: np.ndarray, need: int) -> list[int]:
    """RtiController::build_count_rows' partial selection sort (the first need places)."""
    order = list(range(len(g)))
    for j in range(need):
        best = j
        for i in range(j + 1, len(g)):
            if g[order[i]] > g[order[best]]:
                best = i
        order[j], order[best] = order[best], order[j]
    return order


@pytest.mark.parametrize("generic", KERNELS, indirect=True)
@pytest.mark.parametrize("m", [3, 10, 17, 64])
def test_ranked_margins_select_the_same_markers(generic, m) -> None:
    """need >= 0: the margins that cannot be among the need largest hold upper bounds below those
    (no exp): the selection sort of the rows picks the same markers in the same order, with the
    same values, and the count is the same."""
    rng = np.random.default_rng(500 + m)
    cam = _camera()
    vis = _core.VisibilitySettings()
    skipped = 0
    for spread in (0.5, 2.0, 6.0):
        mk = _faced_markers(rng, m, spread)
        for _ in range(10):
            R = (
                Rotation.from_rotvec([np.pi, 0, 0]).as_matrix()
                @ Rotation.from_rotvec(rng.normal(scale=0.4, size=3)).as_matrix()
            )
            p = np.array([*rng.uniform(-1.0, 1.0, 2), rng.uniform(0.2, 3.0)])
            n0, g0 = _core._margins_and_count(cam, vis, True, mk, R, p, plain=True)
            for need in range(0, min(m, 8) + 1):
                n, g = _core._margins_and_count(cam, vis, True, mk, R, p, need=need)
                assert n == n0
                assert np.all(g >= g0)  # exact or an upper bound
                o, o0 = _select(g, need), _select(g0, need)
                assert o == o0
                assert np.array_equal(g[o[:need]], g0[o0[:need]])
                skipped += int(np.sum(g != g0))
    assert skipped > 0  # some margins were bounds


@pytest.mark.parametrize("generic", KERNELS, indirect=True)
@pytest.mark.parametrize("m", [5, 17])
def test_margin_jacobians_from_the_pass_points(generic, m) -> None:
    """margin_jacobian (the count rows' Jacobians from the pass's camera points and softmin
    weights) equals marker_margin's to rounding, and central differences of the margins."""
    from test_perception import pose_fd

    rng = np.random.default_rng(700 + m)
    cam = _camera()
    vis = _core.VisibilitySettings()
    vis.margin, vis.marker_radius = 0.03, 0.05
    mk = _faced_markers(rng, m, 1.5)
    for _ in range(6):
        R = (
            Rotation.from_rotvec([np.pi, 0, 0]).as_matrix()
            @ Rotation.from_rotvec(rng.normal(scale=0.3, size=3)).as_matrix()
        )
        p = np.array([*rng.uniform(-0.5, 0.5, 2), rng.uniform(0.8, 2.0)])
        g, J = _core._margin_jacobians(cam, vis, mk, R, p)
        Jfd = pose_fd(lambda RR, pp: _core._margin_jacobians(cam, vis, mk, RR, pp)[0], R, p)
        for i in range(m):
            gi, Ji = _core.marker_margin(cam, vis, mk, i, R, p)
            assert g[i] == pytest.approx(gi, rel=1e-13, abs=1e-14)
            scale = max(1.0, np.abs(Ji).max())
            assert np.abs(J[i] - Ji).max() <= 1e-12 * scale
            assert np.abs(J[i] - Jfd[i]).max() <= 1e-6 * scale
