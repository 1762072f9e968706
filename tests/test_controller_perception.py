"""Perception terms in the closed loop (paper Sec. IV), with the C++ model as plant and the true
state fed back: visibility constraint, bearing cost, marker weights, infeasible n_min."""

from __future__ import annotations

import numpy as np
import pytest

from pcnmpc.control.controller import Controller
from pcnmpc.control.reference import WaypointTrajectory
from test_controller import (
    RATE,
    ModelPlant,
    central_diff,
    hover_state,
    quat_from_axis_angle,
    run,
    tilt_deg,
)


def rotation(q):
    w, x, y, z = q
    return np.array(
        [
            [1 - 2 * (y * y + z * z), 2 * (x * y - z * w), 2 * (x * z + y * w)],
            [2 * (x * y + z * w), 1 - 2 * (x * x + z * z), 2 * (y * z - x * w)],
            [2 * (x * z - y * w), 2 * (y * z + x * w), 1 - 2 * (x * x + y * y)],
        ]
    )


def camera_points(platform, x, markers):
    cam = platform.camera
    R = rotation(x[3:7])
    return (cam.R_BC.T @ (R.T @ (markers.T - x[:3, None]) - cam.position[:, None])).T


def true_count(platform, x, markers):
    """Markers truly inside the FoV and in front of the camera (eq. 14b)."""
    H, V = platform.camera.tan_half_h, platform.camera.tan_half_v
    C = camera_points(platform, x, markers)
    return int(sum(c[2] > 0 and abs(c[0] / c[2]) <= H and abs(c[1] / c[2]) <= V for c in C))


# Two markers near the start, two near the goal: flying straight at z = 1 loses them in between.
FORWARD_MARKERS = np.array([[-0.1, 0.3, 0], [0.1, -0.3, 0], [2.1, 0.3, 0], [1.9, -0.3, 0]])


@pytest.mark.parametrize("perception", [True, False])
def test_forward_flight_keeps_two_markers_only_with_perception(quadrotor, perception):
    ctl = Controller(quadrotor, {"perception": perception, "min_visible": 2})
    ctl.set_markers(FORWARD_MARKERS)
    ctl.set_reference_function(WaypointTrajectory([0, 4], [[0, 0, 1], [2, 0, 1]]))
    plant = ModelPlant(quadrotor, hover_state(quadrotor))
    counts, z = [], []

    def rec(t, c, p, cmd):
        counts.append(true_count(quadrotor, p.x, FORWARD_MARKERS))
        z.append(p.x[2])
        assert c.stats.ok, c.stats.message

    run(ctl, plant, 6.0, record=rec)
    assert np.linalg.norm(plant.x[:2] - [2, 0]) < 0.15
    if perception:
        assert min(counts) >= 2
        assert max(z) > 1.1  # it climbs to see more ground
    else:
        assert min(counts) < 2
        assert max(z) < 1.01


def test_tilted_hexarotor_pitches_in_place_quadrotor_cannot(quadrotor, hexarotor):
    """Markers just outside the view of the hovering vehicle: the fully actuated hexarotor pitches
    to see them and stays within 10 cm of its reference; the quadrotor cannot tilt in place."""
    markers = np.array([[1.45, 0.2, 0], [1.55, -0.2, 0]])
    result = {}
    for name, plat in (("quad", quadrotor), ("hex", hexarotor)):
        ctl = Controller(plat, {"perception": True, "min_visible": 2})
        ctl.weights.vision = 1.0
        ctl.set_markers(markers)
        ctl.set_reference([0, 0, 1.0])
        plant = ModelPlant(plat, hover_state(plat))
        t = run(ctl, plant, 3.0)
        log = []

        def rec(t, c, p, cmd, plat=plat, log=log):
            err = np.linalg.norm(p.x[:3] - [0, 0, 1])
            log.append((err, tilt_deg(p.x[3:7]), true_count(plat, p.x, markers)))

        run(ctl, plant, 1.0, t0=t, record=rec)
        result[name] = np.array(log)
    hex_log = result["hex"]
    assert hex_log[:, 0].max() < 0.1 and hex_log[:, 1].min() > 5.0 and hex_log[:, 2].min() == 2
    quad = result["quad"]
    assert np.any((quad[:, 2] < 2) | (quad[:, 0] > 0.1))


def barycentre_angle_deg(platform, x, markers, lambdas):
    C = camera_points(platform, x, markers)
    b = C / np.linalg.norm(C, axis=1, keepdims=True)
    m = (lambdas[:, None] * b).sum(0)
    return np.degrees(np.arccos(m[2] / np.linalg.norm(m)))


def settle(ctl, plat, x0, duration=3.0):
    plant = ModelPlant(plat, x0)
    run(ctl, plant, duration)
    return plant.x


def test_vision_weight_pulls_bearings_to_the_optical_axis(quadrotor):
    markers = np.array([[0.5, 0.3, 0], [0.7, 0.1, 0], [0.4, -0.1, 0]])
    lam = np.array([1.0, 0.5, 0.8])
    angles = []
    for w in (0.0, 2.0, 10.0, 50.0):
        ctl = Controller(quadrotor, {"perception": True, "min_visible": 0})
        ctl.weights.vision = w
        ctl.set_markers(markers, lambdas=lam)
        ctl.set_reference([0, 0, 1.0])
        x = settle(ctl, quadrotor, hover_state(quadrotor))
        angles.append(barycentre_angle_deg(quadrotor, x, markers, lam))
    assert all(a > b + 0.5 for a, b in zip(angles, angles[1:], strict=False)), angles


def test_marker_with_large_covariance_gets_no_weight(quadrotor):
    good = np.array([[0.4, 0.2, 0], [0.3, -0.2, 0]])
    bad = np.array([[-0.8, 0.5, 0]])
    finals = []
    for markers, traces in ((good, [0.01, 0.01]), (np.vstack([good, bad]), [0.01, 0.01, 50.0])):
        ctl = Controller(quadrotor, {"perception": True, "min_visible": 0, "quality_decay": 1.0})
        ctl.set_markers(markers, traces=np.array(traces))
        ctl.set_reference([0, 0, 1.0])
        finals.append(settle(ctl, quadrotor, hover_state(quadrotor))[:3])
        lam = ctl.marker_weights
        assert lam[0] == pytest.approx(np.exp(-0.01))
    assert lam[2] < 1e-20
    assert np.linalg.norm(finals[0] - finals[1]) < 1e-4
    assert np.linalg.norm(finals[0][:2]) > 0.02  # the good ones do pull


def test_unreachable_min_visible_stays_feasible_and_reports_slack(quadrotor):
    far = np.array([[40.0, 0, 0], [0, 40.0, 0], [-40.0, 0, 0]])
    ctl = Controller(quadrotor, {"perception": True, "min_visible": 2})
    ctl.weights.vision = 0.0
    ctl.set_markers(far)
    ctl.set_reference([0, 0, 1.0])
    plant = ModelPlant(quadrotor, hover_state(quadrotor))
    slack = []

    def rec(t, c, p, cmd):
        assert c.stats.ok, c.stats.message
        slack.append(c.stats.slack_max)

    run(ctl, plant, 2.0, record=rec)
    assert min(slack) > 1.9  # the deficit is reported
    assert np.linalg.norm(plant.x[:3] - [0, 0, 1]) < 0.05  # and it keeps flying


def test_hovers_higher_to_keep_two_markers_then_descends_when_n_min_is_lowered(quadrotor):
    """Paper Fig. 2 (lower): from the goal only one marker is visible at the reference height."""
    markers = np.array([[0.0, 0.0, 0.0], [1.5, 0.0, 0.0]])
    ctl = Controller(quadrotor, {"perception": True, "min_visible": 2})
    ctl.weights.vision = 0.0
    ctl.set_markers(markers)
    ctl.set_reference([1.5, 0.0, 1.0])
    plant = ModelPlant(quadrotor, hover_state(quadrotor, (0.75, 0.0, 1.2)))
    counts = []

    def rec(t, c, p, cmd):
        counts.append(true_count(quadrotor, p.x, markers))

    t = run(ctl, plant, 5.0, record=rec)
    assert min(counts) >= 2
    assert plant.x[2] > 1.15  # higher than the goal
    ctl.min_visible = 1  # live
    run(ctl, plant, 5.0, t0=t)
    assert np.linalg.norm(plant.x[:3] - [1.5, 0, 1.0]) < 0.05


def test_sixty_four_markers(quadrotor):
    rng = np.random.default_rng(0)
    markers = np.column_stack([rng.uniform(-3, 3, (64, 2)), np.zeros(64)])
    ctl = Controller(quadrotor, {"perception": True, "min_visible": 3}, max_markers=64)
    ctl.set_markers(markers, traces=rng.uniform(0, 1, 64))
    ctl.set_reference([0.5, 0, 1.0])
    plant = ModelPlant(quadrotor, hover_state(quadrotor))
    run(ctl, plant, 1.0)
    assert ctl.stats.ok and ctl.stats.visible_now >= 3
    with pytest.raises(ValueError, match="capacity"):
        ctl.set_markers(np.zeros((65, 3)))


def test_perception_off_is_the_same_controller_without_markers(quadrotor):
    a = Controller(quadrotor, {"perception": False})
    b = Controller(quadrotor, {"perception": True})
    b.perception = False  # live switch
    b.set_markers(FORWARD_MARKERS)
    x = hover_state(quadrotor)
    for c in (a, b):
        c.set_reference([1.0, 0.5, 1.2])
    for i in range(5):
        assert np.allclose(a.step(i / RATE, x), b.step(i / RATE, x), atol=1e-12)
    b.perception = True
    assert not np.allclose(a.step(0.05, x), b.step(0.05, x), atol=1e-6)


def plan_rotation(x):
    return rotation(x[3:7] / np.linalg.norm(x[3:7]))


def test_margin_rows_hold_the_best_markers_within_reach(quadrotor):
    """Margin model: at every node one soft row g_i + J_i dx >= 0 per needed marker, for the
    markers with the largest margins; markers out of reach (now and at the node) get none."""
    from pcnmpc import _core

    markers = np.array(
        [[0.1, 0.1, 0], [-0.3, 0.2, 0], [0.4, -0.2, 0], [0.9, 0.0, 0], [30.0, 0, 0], [0, -30, 0]]
    )
    ctl = Controller(quadrotor, {"perception": True, "min_visible": 3, "max_visible": 4})
    ctl.set_markers(markers)
    ctl.set_reference([0.2, 0.0, 1.0])
    core = ctl.core
    x0 = hover_state(quadrotor)
    core.initialize(x0)
    core.prepare(0.0)
    cam, vis = core.camera, core.settings.visibility
    mk = _core.MarkerSet(16)
    mk.set(markers.T)
    sigma = core.settings.slack_l1 / 10.0
    X = np.array(core.states)
    for k in range(1, core.N + 1):
        st = core.qp_stage(k)
        R, p = plan_rotation(X[:, k]), X[:3, k]
        g = np.array([_core.marker_margin(cam, vis, mk, i, R, p)[0] for i in range(len(markers))])
        order = np.argsort(-g)
        low = np.isfinite(st["lg"])
        assert low.sum() == 3  # ceil(n_min) rows on the lower side
        for row, i in zip(np.flatnonzero(low), order[:3], strict=True):
            gi, Ji = _core.marker_margin(cam, vis, mk, int(i), R, p)
            assert st["lg"][row] == pytest.approx(-sigma * gi)
            assert np.allclose(st["C"][row, :6], sigma * Ji)
            assert st["zl"][row] == pytest.approx(core.settings.slack_l1 / sigma)
        # at most n_max = 4 in view: the 5th largest margin <= 0 (upper side)
        up = np.flatnonzero(np.isfinite(st["ug"]))
        assert up.size == 1
        assert st["ug"][up[0]] == pytest.approx(-sigma * g[order[4]])
        assert np.isfinite(g[order[4]]) and g[order[4]] < -1.0  # a far marker: already out
    # no row for markers out of reach: with n_min = 6 still 4 rows (3 + 1 reachable), 1 upper
    ctl.max_visible = None
    ctl.min_visible = 6
    core.prepare(0.0)
    for k in range(1, core.N + 1):
        st = core.qp_stage(k)
        assert np.isfinite(st["lg"]).sum() == 4 and not np.isfinite(st["ug"]).any()


def test_sigmoid_model_is_the_paper_row(quadrotor):
    from pcnmpc import _core

    ctl = Controller(quadrotor, {"perception": True, "min_visible": 2})
    ctl.count_model = "sigmoid"
    assert ctl.count_model == "sigmoid"
    ctl.set_markers(FORWARD_MARKERS)
    ctl.set_reference([0.5, 0.0, 1.0])
    core = ctl.core
    core.initialize(hover_state(quadrotor))
    core.prepare(0.0)
    cam, vis = core.camera, core.settings.visibility
    mk = _core.MarkerSet(16)
    mk.set(FORWARD_MARKERS.T)
    sigma = core.settings.slack_l1 / 10.0
    X = np.array(core.states)
    for k in range(1, core.N + 1):
        st = core.qp_stage(k)
        n, J = _core.visible_count(cam, vis, mk, plan_rotation(X[:, k]), X[:3, k])
        assert np.isfinite(st["lg"]).sum() == 1
        assert st["lg"][0] == pytest.approx(sigma * (2.0 - n))
        assert np.allclose(st["C"][0, :6], sigma * J)
    with pytest.raises(ValueError):
        ctl.count_model = "chord"


@pytest.mark.parametrize("model", ["margin", "sigmoid"])
def test_forward_flight_keeps_two_markers_with_either_count_model(quadrotor, model):
    ctl = Controller(quadrotor, {"perception": True, "min_visible": 2})
    ctl.count_model = model
    ctl.set_markers(FORWARD_MARKERS)
    ctl.set_reference_function(WaypointTrajectory([0, 4], [[0, 0, 1], [2, 0, 1]]))
    plant = ModelPlant(quadrotor, hover_state(quadrotor))
    counts = []
    run(
        ctl,
        plant,
        6.0,
        record=lambda t, c, p, cmd: counts.append(true_count(quadrotor, p.x, FORWARD_MARKERS)),
    )
    assert min(counts) >= 2
    assert np.linalg.norm(plant.x[:2] - [2, 0]) < 0.15


def test_tilt_cap_bounds_the_tilt_bought_for_visibility(hexarotor):
    """The hexarotor pitches in place to see markers just outside its view; with a tilt cap of 4
    degrees the perception terms cannot buy more than that (it degrades to what it can see)."""
    markers = np.array([[1.45, 0.2, 0], [1.55, -0.2, 0]])
    tilts = {}
    for cap in (None, 4.0):
        ctl = Controller(hexarotor, {"perception": True, "min_visible": 2})
        if cap is not None:
            ctl.tilt_limit = (cap, 1e6)
            assert ctl.tilt_limit == pytest.approx((cap, 1e6))
        ctl.set_markers(markers)
        ctl.set_reference([0, 0, 1.0])
        plant = ModelPlant(hexarotor, hover_state(hexarotor))
        log = []
        run(ctl, plant, 4.0, record=lambda t, c, p, cmd, log=log: log.append(tilt_deg(p.x[3:7])))
        tilts[cap] = max(log[100:])
    assert tilts[None] > 8.0
    assert tilts[4.0] < 5.0
    with pytest.raises(ValueError):
        ctl.tilt_limit = (0.0, 1.0)


def test_perception_regularisation_enters_the_qp(quadrotor):
    """View-rate weight on w at every node, terminal acceleration residual (eq. 2) at node N:
    the QP's Hessian and gradient change by exactly 2 w J'J and 2 w J'r (J by central
    differences of the platform dynamics)."""
    ctl = Controller(quadrotor, {"perception": True, "min_visible": 2})
    ctl.set_markers(FORWARD_MARKERS)
    ctl.set_reference([0.5, 0.2, 1.1], velocities=[0.3, 0.0, 0.0])
    core = ctl.core
    rng = np.random.default_rng(3)
    x0 = hover_state(quadrotor)
    x0[10:13] = rng.normal(size=3) * 0.3
    x0[3:7] = quat_from_axis_angle([1, 2, 0], 12.0)
    core.initialize(x0)

    def stage(w_rate, w_term, k):
        s = core.settings
        s.view_rate_weight, s.terminal_accel_weight = w_rate, w_term
        core.settings = s
        core.prepare(0.0)
        st = core.qp_stage(k)
        return st["Q"], st["q"]

    Q1, q1 = stage(0.0, 0.0, 5)
    Q2, q2 = stage(2.5, 0.0, 5)
    dQ = Q2 - Q1
    assert np.allclose(dQ[9:12, 9:12], 2 * 2.5 * np.eye(3)) and np.abs(dQ).sum() == pytest.approx(
        15.0
    )
    w = np.array(core.states)[10:13, 5]
    assert np.allclose((q2 - q1)[9:12], 2 * 2.5 * w)

    N = core.N
    model = quadrotor.model()
    xN = np.array(core.states)[:, N].copy()
    ref = core.reference
    a_ref = (ref["velocity"][:, N] - ref["velocity"][:, N - 1]) / core.dt

    def residual(dx):
        x = core.retract(xN, dx)
        xdot = model.dynamics(x, np.zeros(4))[0]
        return np.concatenate([xdot[7:10] - a_ref, xdot[10:13]])

    r0 = residual(np.zeros(core.ndx))
    J = central_diff(residual, np.zeros(core.ndx), h=1e-6)
    Q1, q1 = stage(0.0, 0.0, N)
    Q2, q2 = stage(0.0, 7.0, N)
    assert np.allclose(Q2 - Q1, 2 * 7.0 * J.T @ J, atol=1e-5 * np.abs(J.T @ J).max())
    assert np.allclose(q2 - q1, 2 * 7.0 * J.T @ r0, atol=1e-6 * max(1.0, np.abs(J.T @ r0).max()))


def test_margin_rows_fade_between_half_reach_and_reach(quadrotor):
    """A marker between reach / 2 and reach outside the shrunk FoV gets its row with the L1 and
    quadratic slack weights scaled by the smoothstep fade of its margin (the larger of now and at
    the node); a marker in view keeps the full weights."""
    from pcnmpc import _core

    markers = np.array([[0.1, 0.1, 0.0], [1.15, 0.0, 0.0]])
    # The rows at the nodes themselves (no swing term), where the fade is all there is.
    ctl = Controller(quadrotor, {"perception": True, "min_visible": 2, "count_swing": 0.0})
    ctl.set_markers(markers)
    ctl.set_reference([0.2, 0.0, 1.0])
    core = ctl.core
    core.initialize(hover_state(quadrotor))
    core.prepare(0.0)
    s, cam, vis = core.settings, core.camera, core.settings.visibility
    mk = _core.MarkerSet(16)
    mk.set(markers.T)
    sigma = s.slack_l1 / 10.0
    X = np.array(core.states)

    def margins(k):
        R, p = plan_rotation(X[:, k]), X[:3, k]
        return np.array([_core.marker_margin(cam, vis, mk, i, R, p)[0] for i in range(2)])

    def fade(g):
        u = np.clip((g + s.reach) / (0.5 * s.reach), 0.0, 1.0)
        return u * u * (3.0 - 2.0 * u)

    g0 = margins(0)
    faded = []
    for k in range(1, core.N + 1):
        st = core.qp_stage(k)
        f = np.maximum(fade(margins(k)), fade(g0))
        rows = np.flatnonzero(np.isfinite(st["lg"]))
        assert rows.size == 2
        for row in rows:
            i = int(np.argmin(np.abs(st["lg"][row] + sigma * margins(k))))
            assert st["lg"][row] == pytest.approx(-sigma * margins(k)[i])
            assert st["zl"][row] == pytest.approx(f[i] * s.slack_l1 / sigma)
            assert st["Zl"][row] == pytest.approx(f[i] * s.slack_l2 / sigma**2)
        faded.append(f[1])
    assert fade(g0)[0] == 1.0 and 0.05 < min(faded) and max(faded) < 0.95  # really in the band


def _exp_so3(w):
    a = np.linalg.norm(w)
    K = np.array([[0, -w[2], w[1]], [w[2], 0, -w[0]], [-w[1], w[0], 0]])
    if a < 1e-12:
        return np.eye(3) + K
    return np.eye(3) + np.sin(a) / a * K + (1 - np.cos(a)) / a**2 * K @ K


def test_margin_rows_hold_between_the_nodes(quadrotor):
    """Each margin row is g - h |g'| >= 0 with h = swing T/N and g' the margin's rate along the
    node's velocity and angular velocity (checked against a central difference of the margin
    along the motion); its Jacobian w.r.t. dv and dw is -h sgn(g') J_g. swing = 0: the old rows."""
    from pcnmpc import _core

    markers = np.array([[0.1, 0.1, 0], [-0.3, 0.2, 0], [0.4, -0.2, 0], [0.9, 0.0, 0]])
    ctl = Controller(quadrotor, {"perception": True, "min_visible": 2})
    assert ctl.swing == 0.5
    ctl.set_markers(markers)
    ctl.set_reference([0.2, 0.0, 1.0])
    core = ctl.core
    x0 = hover_state(quadrotor)
    x0[7:10] = [0.6, -0.3, 0.1]  # moving and turning: the margins change between the nodes
    x0[10:13] = [1.5, -2.6, 0.4]
    core.initialize(x0)
    cam, vis = core.camera, core.settings.visibility
    mk = _core.MarkerSet(16)
    mk.set(markers.T)
    sigma = core.settings.slack_l1 / 10.0
    for swing in (0.5, 0.0):
        ctl.swing = swing
        core.prepare(0.0)
        X = np.array(core.states)
        checked = 0
        for k in range(1, core.N + 1):
            st = core.qp_stage(k)
            R, p, v, w = plan_rotation(X[:, k]), X[:3, k], X[7:10, k], X[10:13, k]
            g = np.array([_core.marker_margin(cam, vis, mk, i, R, p)[0] for i in range(4)])
            for row, i in zip(np.flatnonzero(np.isfinite(st["lg"])), np.argsort(-g), strict=False):
                gi, Ji = _core.marker_margin(cam, vis, mk, int(i), R, p)
                gd = Ji @ np.concatenate([v, w])

                def along(eps, i=int(i), R=R, p=p, v=v, w=w):
                    return _core.marker_margin(cam, vis, mk, i, R @ _exp_so3(w * eps), p + v * eps)[
                        0
                    ]

                assert gd == pytest.approx((along(1e-5) - along(-1e-5)) / 2e-5, rel=1e-4, abs=1e-6)
                a = np.sqrt(gd * gd + 1e-4)
                want = gi - swing * core.dt * (a - 1e-2)
                assert st["lg"][row] == pytest.approx(-sigma * want, rel=1e-9, abs=1e-9)
                sgn = gd / a if swing > 0 else 0.0
                assert np.allclose(st["C"][row, :6], sigma * Ji)
                assert np.allclose(st["C"][row, 6:9], -sigma * swing * core.dt * sgn * Ji[:3])
                assert np.allclose(st["C"][row, 9:12], -sigma * swing * core.dt * sgn * Ji[3:])
                checked += abs(gd) > 0.1
        assert checked > 10  # the rates are not negligible: the test sees the swing term
    with pytest.raises(ValueError):
        ctl.swing = -1.0
