"""The controller on the MuJoCo world (1 kHz physics, first-order motor lag), true state fed back."""

from __future__ import annotations

import numpy as np
import pytest

from pcnmpc.control.controller import Controller
from pcnmpc.control.reference import WaypointTrajectory
from test_controller import quat_from_axis_angle, tilt_deg
from test_controller_perception import FORWARD_MARKERS, true_count

pytest.importorskip("mujoco")


def fly(world, ctl, duration, record=None):
    steps = int(round(duration * ctl.rate))
    sub = int(round(1.0 / (ctl.rate * world.timestep)))
    lo, hi = world.platform.thrust.min, world.platform.thrust.max
    for _ in range(steps):
        x = world.state()
        cmd = ctl.step(world.time, x)
        assert np.all(np.isfinite(cmd)) and cmd.min() >= lo and cmd.max() <= hi
        if record is not None:
            record(x, ctl)
        world.step(cmd, n=sub)


@pytest.fixture(params=["quadrotor", "hexarotor"])
def platform(request):
    return request.getfixturevalue(request.param)


def test_hover_and_recovery_from_tilt_on_mujoco(platform):
    from pcnmpc.sim.world import World

    world = World(platform, initial_position=(0, 0, 1.0), imu_noise=False)
    ctl = Controller(platform, {"perception": False})
    ctl.set_reference([0, 0, 1.0])
    fly(world, ctl, 3.0)
    assert np.linalg.norm(world.position() - [0, 0, 1]) < 0.01
    world.reset((0, 0, 1.5), quaternion=quat_from_axis_angle([1, 1, 0], 30))
    ctl.reset()
    ctl.set_reference([0, 0, 1.5])
    fly(world, ctl, 4.0)
    assert tilt_deg(world.quaternion()) < 1.0
    assert np.linalg.norm(world.position() - [0, 0, 1.5]) < 0.05


@pytest.mark.parametrize("perception", [True, False])
def test_forward_flight_on_mujoco_keeps_markers_only_with_perception(quadrotor, perception):
    from pcnmpc.sim.world import World

    world = World(quadrotor, initial_position=(0, 0, 1.0), imu_noise=False)
    ctl = Controller(quadrotor, {"perception": perception, "min_visible": 2})
    ctl.set_markers(FORWARD_MARKERS)
    ctl.set_reference_function(WaypointTrajectory([0, 4], [[0, 0, 1], [2, 0, 1]]))
    counts = []
    fly(world, ctl, 7.0, lambda x, c: counts.append(true_count(quadrotor, x, FORWARD_MARKERS)))
    assert np.linalg.norm(world.position()[:2] - [2, 0]) < 0.1
    assert (min(counts) >= 2) if perception else (min(counts) < 2)


@pytest.mark.parametrize("perception", [True, False])
def test_partial_case_holds_the_two_markers_it_has(perception):
    """Fig. 2 (upper) with n_min = 3 while only the two markers near the start are reachable (the
    others moved 30 m away), ESKF in the loop: the vehicle keeps the two it has instead of
    following its reference out of their view (the constraint degrades to what is reachable, the
    deficit is reported); without perception it loses them."""
    import dataclasses

    from pcnmpc.config import load_scenario
    from pcnmpc.loop import ClosedLoop

    from conftest import EXAMPLES

    sc = load_scenario(EXAMPLES / "fig2_upper.yaml")
    far = np.array([30.0, 0.0, 0.0])
    items = tuple(
        it if it.id < 2 else dataclasses.replace(it, position=it.position + far)
        for it in sc.markers.items
    )
    sc = sc.with_changes(markers=dataclasses.replace(sc.markers, items=items))
    sc = sc.with_controller(min_visible=3, perception=perception)
    res = ClosedLoop(sc).run()
    s, log = res.summary, res.log
    assert s["completed"] and not s["crashed"], s["crash_reason"]
    if not perception:
        assert s["min_visible"] < 2
        return
    assert s["min_visible"] >= 2 and s["estimation_position_rmse_m"] <= 0.05
    assert s["qp_failures"] == 0
    assert log["slack"][-100:].min() >= 0.99  # n_min = 3 cannot be met: reported
    # held back: it never went where the two markers leave the view (x = 2, z = 1)
    goal = np.array([2.0, 0.0, 1.0])
    assert np.linalg.norm(log["p_true"][-1] - goal) > 0.3
