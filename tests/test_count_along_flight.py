"""Issue 12: the visible count holds along the flown trajectory, judged at the controller rate and
at every camera frame (ground truth), not only at the plan's nodes; the count-row slack that is
logged is the QP's."""

import numpy as np
import pytest

from pcnmpc.config import load_scenario
from pcnmpc.loop.run import run_closed_loop
from pcnmpc.scenes import scene_scenario


def _qp_count_slack(core):
    """Largest slack of the count rows in the last QP, read from the QP's own solution."""
    sigma = max(1.0, core.settings.slack_l1 / 10.0)
    best = 0.0
    for k in range(1, core.N + 1):
        st, sol = core.qp_stage(k), core.qp_solution_stage(k)
        rows = np.isfinite(st["lg"]) | np.isfinite(st["ug"])
        if rows.any():
            best = max(best, float(np.max(np.maximum(sol["sl"], sol["su"])[rows])) / sigma)
            # The slack is that of the row: the soft row C dx + s >= lg is tight where s > 0.
            resid = st["lg"][rows] - st["C"][rows] @ sol["x"]
            s = sol["sl"][rows]
            active = s > 1e-4 * sigma
            assert np.allclose(s[active], resid[active], rtol=1e-3, atol=1e-5 * sigma)
    return best


@pytest.mark.slow
@pytest.mark.parametrize("platform,seed", [("quadrotor", 1), ("hexarotor_tilted", 2)])
def test_count_holds_at_control_rate_and_every_frame(platform, seed):
    sc = load_scenario(scene_scenario(seed, platform)).with_changes(duration=5.0)
    seen = []

    def hook(loop, t):
        # Before each step: the stats and the QP are those of the previous step.
        if t > 0.0:
            st = loop.controller.stats
            seen.append((st.count_slack_max, _qp_count_slack(loop.controller.core)))

    res = run_closed_loop(sc, on_control=hook)
    log, s = res.log, res.summary
    assert s["completed"] and not s["crashed"]
    n_min = sc.controller.min_visible
    # Ground truth along the flight: at the controller rate and at every camera frame.
    assert log["visible_count"].min() >= n_min
    assert log["frame_visible_count"].min() >= n_min
    assert len(log["frame_t"]) == pytest.approx(sc.duration * sc.platform.camera.rate, abs=2)
    assert s["min_visible_frames"] == log["frame_visible_count"].min()
    assert s["visible_time_below_min_s"] == 0.0 and s["visible_time_below_min_frames_s"] == 0.0
    # The logged slack is the QP's count-row slack, step by step, and its maximum is summarised.
    stats, qp = np.array(seen).T
    assert np.allclose(stats, qp, rtol=1e-9, atol=1e-12)
    assert np.allclose(log["count_slack"][:-1], stats, rtol=1e-9, atol=1e-12)
    assert s["count_slack_max"] == pytest.approx(float(log["count_slack"].max()), abs=1e-6)
