"""The paper's scenarios closed loop (MuJoCo, IMU, camera, ESKF, RTI N-MPC), geometric camera.

Issue 7's acceptance: with perception every case keeps >= 2 markers truly in view for the whole run,
does not crash, keeps its thrusts within bounds and estimates its position to 5 cm RMS; the goal is
reached, except in Fig. 2 (lower) where the vehicle holds above it. Without perception (the same
controller, the baseline) cases 1, 2 and 4 lose sight of their markers.
"""

import numpy as np
import pytest

from pcnmpc import run_scenario
from pcnmpc.config import load_scenario

from conftest import EXAMPLES

CASES = ["fig2_upper", "fig2_lower", "fig3_hexarotor", "fig4_quadrotor", "fig4_hexarotor"]
_cache: dict = {}


def run_case(name, perception=True, camera=None):
    key = (name, perception, camera)
    if key not in _cache:
        _cache[key] = run_scenario(EXAMPLES / f"{name}.yaml", perception=perception, camera=camera)
    return _cache[key]


def check_guarantees(s):
    assert s["completed"] and not s["crashed"], s.get("crash_reason")
    assert s["min_visible"] >= 2, s
    assert s["visible_time_below_min_s"] == 0.0
    assert s["thrust_within_bounds"]
    assert s["estimation_position_rmse_m"] <= 0.05, s["estimation_position_rmse_m"]
    assert s["qp_failures"] == 0


@pytest.mark.slow
@pytest.mark.parametrize("name", CASES)
def test_paper_case_with_perception(name):
    res = run_case(name)
    s = res.summary
    check_guarantees(s)
    goal = load_scenario(EXAMPLES / f"{name}.yaml").waypoints[-1].position
    final = res.log["p_true"][-1]
    if name == "fig2_lower":
        # A single marker is visible from the goal: the vehicle holds above it instead.
        assert final[2] > goal[2] + 0.25, final
        assert np.linalg.norm(final[:2] - goal[:2]) < 0.5, final
    else:
        assert s["final_position_error_m"] < 0.15, s["final_position_error_m"]
    assert np.isfinite(res.log["thrust_cmd"]).all()


@pytest.mark.slow
@pytest.mark.parametrize("name", ["fig2_upper", "fig2_lower", "fig4_quadrotor", "fig4_hexarotor"])
def test_baseline_loses_the_markers(name):
    s = run_case(name, perception=False).summary
    assert s["completed"] and not s["crashed"]
    assert s["min_visible"] < 2
    assert s["visible_time_below_min_s"] > 0.1


@pytest.mark.slow
def test_perception_climbs_in_fig2_upper():
    """The quadrotor flies upwards to keep the left markers, then descends (paper Sec. V-B)."""
    log = run_case("fig2_upper").log
    z = log["p_true"][:, 2]
    assert z.max() > 1.15
    assert z[-1] < z.max() - 0.1


@pytest.mark.slow
def test_hexarotor_pitches_instead_of_translating():
    """Fig. 3: the tilted hexarotor tilts to keep its markers and stays near its path."""
    from pcnmpc.apps.plots import roll_pitch_deg

    log = run_case("fig3_hexarotor").log
    _, pitch = roll_pitch_deg(log["q_true"])
    dev = np.linalg.norm(log["p_true"][:, 1:] - log["p_ref"][:, 1:], axis=1)
    assert np.abs(pitch).max() > 5.0
    assert dev.max() < 0.35


@pytest.mark.slow
def test_case1_rendered_end_to_end():
    """Fig. 2 (upper) with rendered images and real AprilTag detection, same guarantees."""
    res = run_scenario(EXAMPLES / "fig2_upper.yaml", camera="rendered")
    s = res.summary
    assert s["camera_mode"] == "rendered"
    check_guarantees(s)
    assert s["final_position_error_m"] < 0.15
    assert s["detections"] > 0
