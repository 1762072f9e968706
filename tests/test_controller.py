"""RTI N-MPC (paper eq. 19): tangent-space linearisation, closed loop on the C++ model as plant,
run-time tuning, and the safety of the command."""

from __future__ import annotations

import numpy as np
import pytest

from pcnmpc import _core
from pcnmpc.control.controller import Controller

from conftest import central_diff

RATE = 100.0


def quat_from_axis_angle(axis, angle_deg):
    axis = np.asarray(axis, float) / np.linalg.norm(axis)
    a = np.radians(angle_deg)
    return np.concatenate([[np.cos(a / 2)], np.sin(a / 2) * axis])


def hover_state(platform, position=(0, 0, 1), q=(1, 0, 0, 0)):
    return np.concatenate([position, q, np.zeros(6), platform.hover_thrusts()])


class ModelPlant:
    """The C++ model as plant: over one control period the thrusts ramp linearly to the command
    (the controller's own motor model, gamma' = u), RK4 in 1 ms substeps."""

    def __init__(self, platform, x0):
        self.m = platform.model()
        self.data = _core.PlatformData(self.m)
        self.x = np.array(x0, float)
        self.lo, self.hi = platform.thrust.min, platform.thrust.max

    def step(self, cmd, period=1.0 / RATE, sub=10):
        cmd = np.asarray(cmd, float)
        assert np.all(np.isfinite(cmd)) and np.all(cmd >= self.lo - 1e-12)
        assert np.all(cmd <= self.hi + 1e-12)
        u = (cmd - self.x[13:]) / period
        for _ in range(sub):
            self.x = self.m.rk4(self.data, self.x, u, period / sub)[0]
            self.x[3:7] /= np.linalg.norm(self.x[3:7])
        self.x[13:] = cmd  # exact end point of the ramp


def run(ctl, plant, duration, t0=0.0, record=None):
    n = int(round(duration * RATE))
    for i in range(n):
        t = t0 + i / RATE
        cmd = ctl.step(t, plant.x)
        if record is not None:
            record(t, ctl, plant, cmd)
        plant.step(cmd)
    return t0 + n / RATE


def tilt_deg(q):
    # angle between body z and world z
    w, x, y, z = q
    return np.degrees(np.arccos(np.clip(1 - 2 * (x * x + y * y), -1, 1)))


@pytest.fixture(params=["quadrotor", "hexarotor"])
def platform(request):
    return request.getfixturevalue(request.param)


def test_tangent_linearisation_matches_finite_differences(platform):
    ctl = Controller(platform, {"perception": False})
    core = ctl.core
    m = platform.model()
    data = _core.PlatformData(m)
    rng = np.random.default_rng(0)
    for _ in range(5):
        x = hover_state(platform, rng.normal(size=3), quat_from_axis_angle(rng.normal(size=3), 40))
        x[7:13] = rng.normal(size=6)
        x[13:] += rng.uniform(-1, 1, ctl.np)
        u = rng.normal(size=ctl.np) * 5
        # a node near (not at) the integrated state
        xn = core.retract(m.rk4(data, x, u, core.dt)[0], rng.normal(size=core.ndx) * 0.05)
        b, A, B = core.linearize_dynamics(x, u, xn)

        def f_dx(dx, u=u, x=x, xn=xn):
            return core.difference(m.rk4(data, core.retract(x, dx), u, core.dt)[0], xn)

        def f_du(du, u=u, x=x, xn=xn):
            return core.difference(m.rk4(data, x, u + du, core.dt)[0], xn)

        assert np.allclose(b, f_dx(np.zeros(core.ndx)), atol=1e-12)
        assert np.abs(A - central_diff(f_dx, np.zeros(core.ndx))).max() < 1e-6
        assert np.abs(B - central_diff(f_du, np.zeros(ctl.np))).max() < 1e-6


def test_retract_difference_roundtrip(quadrotor):
    core = Controller(quadrotor).core
    rng = np.random.default_rng(1)
    x = hover_state(quadrotor, q=quat_from_axis_angle([1, 2, 3], 70))
    dx = rng.normal(size=core.ndx) * 0.3
    y = core.retract(x, dx)
    assert np.linalg.norm(y[3:7]) == pytest.approx(1.0)
    assert np.allclose(core.difference(y, x), dx, atol=1e-12)


def test_hover_is_held(platform):
    ctl = Controller(platform, {"perception": False}, thrust_state="measured")
    ctl.set_reference([0, 0, 1.0])
    plant = ModelPlant(platform, hover_state(platform))
    run(ctl, plant, 3.0)
    assert np.linalg.norm(plant.x[:3] - [0, 0, 1]) < 1e-3
    assert ctl.stats.ok and ctl.stats.qp_iterations < 30
    assert np.allclose(ctl.thrust_command, platform.hover_thrusts(), atol=1e-3)


def test_step_of_two_metres_reaches_goal_within_5cm(platform):
    ctl = Controller(platform, {"perception": False})
    ctl.set_reference([2.0, 0.0, 1.0])
    plant = ModelPlant(platform, hover_state(platform))
    lo, hi = platform.thrust.min, platform.thrust.max
    seen = []

    def rec(t, c, p, cmd):
        seen.append(cmd)
        assert c.stats.ok, c.stats.message

    run(ctl, plant, 6.0, record=rec)
    assert np.linalg.norm(plant.x[:3] - [2, 0, 1]) < 0.05
    cmds = np.array(seen)
    assert cmds.min() >= lo and cmds.max() <= hi


def test_aggressive_step_saturates_but_respects_thrust_and_rate_bounds(platform):
    ctl = Controller(platform, {"perception": False})
    ctl.weights.position = 100.0
    ctl.weights.velocity = 0.5
    ctl.set_reference([3.0, 0.0, 1.0])
    plant = ModelPlant(platform, hover_state(platform))
    lo, hi = platform.thrust.min, platform.thrust.max
    seen, planned = [], []

    def rec(t, c, p, cmd):
        seen.append(cmd)
        planned.append(c.predicted_states()[:, 13:])
        assert c.stats.ok, c.stats.message

    run(ctl, plant, 5.0, record=rec)
    assert np.linalg.norm(plant.x[:3] - [3, 0, 1]) < 0.05
    cmds, plans = np.array(seen), np.array(planned)
    # the bounds are reached (so they are really enforced), never exceeded
    assert plans.max() > hi - 1e-4 or plans.min() < lo + 1e-4
    assert plans.min() >= lo - 1e-6 and plans.max() <= hi + 1e-6
    # rate bounds: consecutive commands differ by at most rate / control rate, and are reached
    dg = np.diff(cmds, axis=0) * RATE
    assert dg.max() <= platform.thrust.rate_max + 1e-6
    assert dg.min() >= platform.thrust.rate_min - 1e-6
    assert dg.max() > platform.thrust.rate_max - 1e-3 or dg.min() < platform.thrust.rate_min + 1e-3


def test_recovers_from_30_degree_tilt(platform):
    ctl = Controller(platform, {"perception": False})
    ctl.set_reference([0.0, 0.0, 1.5])
    x0 = hover_state(platform, (0, 0, 1.5), quat_from_axis_angle([1, 1, 0], 30))
    plant = ModelPlant(platform, x0)
    run(ctl, plant, 4.0)
    assert tilt_deg(plant.x[3:7]) < 1.0
    assert np.linalg.norm(plant.x[:3] - [0, 0, 1.5]) < 0.05


def test_weight_change_between_steps_changes_next_solution(quadrotor):
    a = Controller(quadrotor, {"perception": False})
    b = Controller(quadrotor, {"perception": False})
    x = hover_state(quadrotor)
    for c in (a, b):
        c.set_reference([1.0, 0.0, 1.0])
        c.step(0.0, x)
    assert np.allclose(a.predicted_states(), b.predicted_states())
    b.weights.position = [40.0, 40.0, 40.0]  # live view
    assert np.allclose(b.weights.position, 40.0)
    ua, ub = a.step(0.01, x), b.step(0.01, x)
    assert not np.allclose(ua, ub, atol=1e-4)
    # a stiffer position weight plans a faster approach
    assert b.predicted_states()[10, 0] > a.predicted_states()[10, 0] + 0.01
    a.set_weight("position", 40.0)
    assert np.allclose(a.weights.position, 40.0)
    with pytest.raises(ValueError, match="unknown weight"):
        a.set_weight("speed", 1.0)
    with pytest.raises(ValueError):
        a.weights.input = 0.0


def test_sqp_iterations_converge(quadrotor):
    """Repeated RTI steps at a fixed time are a Gauss-Newton SQP: the gaps close."""
    ctl = Controller(quadrotor, {"perception": False})
    ctl.set_reference([1.0, 0.5, 1.5], yaw=0.5)
    x = hover_state(quadrotor)
    core = ctl.core
    core.initialize(x)
    for _ in range(15):
        core.prepare(0.0)
        core.feedback(x)
    core.prepare(0.0)
    assert core.stats.defect_max < 1e-8
    cmd = core.feedback(x)
    assert np.abs(core.stats.res_eq) < 1e-6
    core.prepare(0.0)
    assert np.allclose(core.feedback(x), cmd, atol=1e-9)


def _safe(cmd, platform):
    return (
        np.all(np.isfinite(cmd))
        and np.all(cmd >= platform.thrust.min)
        and np.all(cmd <= platform.thrust.max)
    )


def test_nan_marker_gives_safe_command_from_previous_plan(quadrotor):
    ctl = Controller(quadrotor)
    ctl.set_reference([0.5, 0.0, 1.0])
    ctl.set_markers(np.array([[0, 0, 0], [0.3, 0, 0], [0, 0.3, 0.0]]))
    plant = ModelPlant(quadrotor, hover_state(quadrotor))
    run(ctl, plant, 0.3)
    assert ctl.stats.ok
    plan_u = ctl.predicted_inputs().copy()
    ctl.core.set_markers(np.array([[0, 0, 0], [np.nan, 0, 0], [0, 0.3, 0.0]]).T)
    cmd = ctl.step(0.3, plant.x)
    st = ctl.stats
    assert st.status == "non_finite" and st.fallback and not st.ok
    assert _safe(cmd, quadrotor)
    # the previous plan shifted by one period, first input
    alpha = 0.01 / ctl.dt
    u_shift = (1 - alpha) * plan_u[0] + alpha * plan_u[1]
    expected = np.clip(plant.x[13:] + u_shift / RATE, quadrotor.thrust.min, quadrotor.thrust.max)
    assert np.allclose(cmd, expected, atol=1e-9)
    # repairs itself when the markers are fixed
    ctl.set_markers(np.array([[0, 0, 0], [0.3, 0, 0], [0, 0.3, 0.0]]))
    plant.step(cmd)
    ctl.step(0.31, plant.x)
    assert ctl.stats.ok


def test_infeasible_qp_is_reported_and_command_stays_in_bounds(quadrotor):
    ctl = Controller(quadrotor, {"perception": False})
    x = hover_state(quadrotor)
    ctl.step(0.0, x)
    # measured thrusts far below the bound: node 1 cannot get back within the rate limits
    ctl.thrust_state = "measured"
    bad = x.copy()
    bad[13:] = -20.0
    cmd = ctl.step(0.01, bad)
    assert ctl.stats.status == "qp_failure" and ctl.stats.fallback
    assert _safe(cmd, quadrotor)


def test_non_finite_state_and_invalid_settings(quadrotor):
    ctl = Controller(quadrotor, {"perception": False})
    x = hover_state(quadrotor)
    bad = x.copy()
    bad[0] = np.nan
    cmd = ctl.step(0.0, bad)  # no plan yet: towards hover at a bounded rate
    assert ctl.stats.status == "invalid_input" and _safe(cmd, quadrotor)
    ctl.step(0.01, x)
    assert ctl.stats.ok
    s = ctl.core.settings
    s.N = 10  # sizes are fixed at construction
    ctl.core.settings = s
    cmd = ctl.step(0.02, x)
    assert ctl.stats.status == "invalid_input" and _safe(cmd, quadrotor)
    assert "fixed" in ctl.stats.message


def test_without_plan_moves_to_hover_at_bounded_rate(quadrotor):
    ctl = Controller(quadrotor)
    x = hover_state(quadrotor)
    x[13:] = [0.5, 5.9, 0.5, 5.9]
    ctl.core.set_markers(np.array([[np.nan, 0, 0]]).T)
    cmd = ctl.step(0.0, x)
    assert ctl.stats.fallback and _safe(cmd, quadrotor)
    step = 40.0 / RATE
    expected = x[13:] + np.clip(quadrotor.hover_thrusts() - x[13:], -step, step)
    assert np.allclose(cmd, expected)


def test_state_without_thrusts_uses_last_command(quadrotor):
    ctl = Controller(quadrotor, {"perception": False})
    x = hover_state(quadrotor)
    c1 = ctl.step(0.0, x[:13])
    assert ctl.stats.ok and _safe(c1, quadrotor)
    with pytest.raises(ValueError, match="13"):
        ctl.step(0.01, x[:10])


def test_settings_from_mapping_are_validated(quadrotor):
    from pcnmpc.errors import ConfigError

    with pytest.raises(ConfigError, match="nodes"):
        Controller(quadrotor, {"nodes": 0})
    ctl = Controller(quadrotor, {"nodes": 10, "horizon": 1.0, "min_visible": 3, "steepness": 50})
    assert ctl.N == 10 and ctl.dt == pytest.approx(0.1)
    assert ctl.min_visible == 3 and ctl.steepness == 50 and ctl.max_visible is None
    ctl.max_visible = 5
    assert ctl.max_visible == 5
    with pytest.raises(ValueError):
        ctl.min_visible = 6


def test_perception_tunables_from_python(quadrotor):
    ctl = Controller(quadrotor, {"perception": True}, marker_size=0.2)
    assert ctl.marker_radius == pytest.approx(0.2 / np.sqrt(2))
    assert ctl.count_model == "margin" and ctl.fov_margin == pytest.approx(0.03)
    ctl.fov_margin, ctl.marker_radius, ctl.reach, ctl.view_rate_weight = 0.05, 0.1, 0.8, 2.0
    s = ctl.core.settings
    assert (s.visibility.margin, s.visibility.marker_radius, s.reach, s.view_rate_weight) == (
        pytest.approx(0.05),
        pytest.approx(0.1),
        pytest.approx(0.8),
        pytest.approx(2.0),
    )
    for name, bad in (("fov_margin", -0.1), ("marker_radius", np.nan), ("reach", 0.0)):
        with pytest.raises(ValueError):
            setattr(ctl, name, bad)
    with pytest.raises(ValueError):
        ctl.view_rate_weight = -1.0
    with pytest.raises(ValueError):
        Controller(quadrotor, {"perception": True}, marker_size=-1.0)
    # the C++ side rejects what Python would not let through either
    s = ctl.core.settings
    s.count_rows = 7  # fixed at construction
    ctl.core.settings = s
    ctl.step(0.0, hover_state(quadrotor))
    assert ctl.stats.status == "invalid_input" and "count_rows" in ctl.stats.message
    assert ctl.stats.fallback


def test_tunables_snapshot_equals_the_properties(quadrotor):
    ctl = Controller(quadrotor, {"perception": True, "max_visible": 4}, marker_size=0.2)
    changes = {
        "min_visible": 1.5,
        "steepness": 7.0,
        "quality_decay": 3.0,
        "count_model": "sigmoid",
        "fov_margin": 0.07,
        "marker_radius": 0.11,
        "reach": 0.9,
        "depth_steepness": 4.0,
        "min_depth": 0.3,
        "view_rate_weight": 1.5,
        "tilt_limit": (35.0, 2.0),
        "slack_penalty": (50.0, 5.0),
    }
    for stage in ("defaults", "changed"):
        if stage == "changed":
            for k, v in changes.items():
                setattr(ctl, k, v)
            ctl.weights.position = [1.0, 2.0, 3.0]
            ctl.weights.vision = 4.5
            ctl.perception = False
        snap = ctl.tunables()
        props = {k: getattr(ctl, k) for k in snap if k != "weights"}
        assert snap.keys() - {"weights"} == props.keys()
        for k, v in props.items():
            assert np.array_equal(np.asarray(snap[k]), np.asarray(v)), (stage, k)
        for k, v in ctl.weights.as_dict().items():
            assert np.array_equal(snap["weights"][k], v), (stage, k)
    assert snap["count_model"] == "sigmoid" and snap["weights"]["vision"] == 4.5
    assert snap["tilt_limit"] == pytest.approx((35.0, 2.0)) and snap["perception"] is False


def test_thrust_and_rate_bounds_sit_on_every_node(platform):
    """Eq. 19f on every node 1..N and the rate bounds on every input 0..N-1 of the QP, as
    deviations from the plan it is built around: a bound lost or loosened on one node shows here,
    also on nodes the closed loop never drives to a bound."""
    ctl = Controller(platform, {"perception": False})
    ctl.set_reference([1.0, 0.5, 1.5], yaw=0.3)
    x0 = hover_state(platform)
    for _ in range(3):
        ctl.step(0.0, x0)
    core = ctl.core
    core.prepare(0.0)  # the QP of the next feedback, around the current plan
    X, U = ctl.predicted_states(), ctl.predicted_inputs()
    th, npr = platform.thrust, core.nu
    assert core.qp_stage(0)["lbx"].size == 0 and core.qp_stage(core.N)["lbu"].size == 0
    for k in range(core.N + 1):
        st = core.qp_stage(k)
        if k >= 1:
            np.testing.assert_array_equal(st["idxbx"], 12 + np.arange(npr))  # thrust deviations
            np.testing.assert_allclose(st["lbx"], th.min - X[k, 13:], atol=1e-12)
            np.testing.assert_allclose(st["ubx"], th.max - X[k, 13:], atol=1e-12)
        if k < core.N:
            np.testing.assert_allclose(st["lbu"], th.rate_min - U[k], atol=1e-12)
            np.testing.assert_allclose(st["ubu"], th.rate_max - U[k], atol=1e-12)


def _qmul(a, b):
    return np.r_[a[0] * b[0] - a[1:] @ b[1:], a[0] * b[1:] + b[0] * a[1:] + np.cross(a[1:], b[1:])]


def _slerp(qa, qb, alpha):
    """qa Exp(alpha Log(qa^-1 qb)), the geodesic from qa to qb."""
    d = _qmul(np.r_[qa[0], -qa[1:]], qb)
    d = d if d[0] >= 0 else -d
    ang = 2.0 * np.arctan2(np.linalg.norm(d[1:]), d[0])
    axis = d[1:] / np.linalg.norm(d[1:])
    return _qmul(qa, np.r_[np.cos(alpha * ang / 2), np.sin(alpha * ang / 2) * axis])


def test_shift_by_a_fraction_of_a_node_interpolates_the_plan(quadrotor):
    """The warm start of the next cycle (prepare(dt_shift), dt_shift = alpha dt): node k moves to
    the point alpha of the way to node k + 1, linearly and along the geodesic for the attitude."""
    ctl = Controller(quadrotor, {"perception": False})
    ctl.set_reference([1.0, 0.5, 1.5], yaw=0.8)  # a turning plan: the attitude changes per node
    x = hover_state(quadrotor)
    core = ctl.core
    core.initialize(x)
    for _ in range(5):
        core.prepare(0.0)
        core.feedback(x)
    X0, U0 = np.array(core.states).T, np.array(core.inputs).T
    alpha = 0.3
    core.prepare(alpha * core.dt)
    X1, U1 = np.array(core.states).T, np.array(core.inputs).T
    turned = [
        np.linalg.norm(_qmul(np.r_[a[0], -a[1:]], b)[1:])
        for a, b in zip(X0[:-1, 3:7], X0[1:, 3:7], strict=True)
    ]
    assert max(turned) > 1e-3
    for k in range(core.N):
        np.testing.assert_allclose(
            X1[k, :3], (1 - alpha) * X0[k, :3] + alpha * X0[k + 1, :3], atol=1e-12
        )
        q = _slerp(X0[k, 3:7], X0[k + 1, 3:7], alpha)
        assert abs(abs(q @ X1[k, 3:7]) - 1.0) < 1e-12, k
    for k in range(core.N - 1):
        np.testing.assert_allclose(U1[k], (1 - alpha) * U0[k] + alpha * U0[k + 1], atol=1e-12)


@pytest.mark.parametrize("dz", [0.1, -0.1])
def test_feedback_answers_a_state_off_the_plan(quadrotor, dz):
    """The measured state enters through its deviation from the plan's first node: measured higher
    than planned (at hover, on the reference) the thrust drops, lower it rises."""
    ctl = Controller(quadrotor, {"perception": False})
    ctl.set_reference([0.0, 0.0, 1.0])
    x = hover_state(quadrotor)
    core = ctl.core
    core.initialize(x)
    for _ in range(3):
        core.prepare(0.0)
        core.feedback(x)
    core.prepare(0.0)
    hover = np.array(core.feedback(x)).sum()
    assert core.stats.status_name == "success"
    core.prepare(0.0)
    cmd = np.array(core.feedback(hover_state(quadrotor, (0.0, 0.0, 1.0 + dz))))
    assert core.stats.status_name == "success" and not core.stats.fallback
    assert np.sign(hover - cmd.sum()) == np.sign(dz) and abs(hover - cmd.sum()) > 1e-2
