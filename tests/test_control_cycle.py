"""The closed loop's control cycle in one C++ call (``_core.ControlCycle``, issue 16) against the
Python path it replaces in the default loop (``ClosedLoop._control``): the same log, column by
column and in the same order, and the same summary, for the same seed."""

from __future__ import annotations

import numpy as np
import pytest

from pcnmpc import _core
from pcnmpc.config import load_scenario
from pcnmpc.loop.closed_loop import ClosedLoop

from conftest import EXAMPLES

TIMING = {"solve_us", "prepare_us", "feedback_us"}


def _python_path(sc) -> ClosedLoop:
    """A loop on the Python path: any on_control callback selects it."""
    lp = ClosedLoop(sc, on_control=lambda lp, t: None)
    assert lp._cycle is None
    return lp


def _assert_same_log(fast: dict, slow: dict) -> None:
    assert list(fast) == list(slow)  # the same columns in the same order
    for k, want in slow.items():
        got = fast[k]
        assert got.dtype == want.dtype and got.shape == want.shape, k
        if k in TIMING:
            continue
        if want.dtype.kind == "f":
            # Equal up to rounding: the same operations in the same order give the same bits here.
            np.testing.assert_allclose(got, want, rtol=1e-12, atol=1e-12, err_msg=k)
        elif want.dtype != object:
            np.testing.assert_array_equal(got, want, err_msg=k)


@pytest.mark.parametrize(
    ("case", "count_model"),
    [("fig2_upper", "margin"), ("fig2_lower", "sigmoid"), ("fig4_hexarotor", "margin")],
)
def test_cycle_flies_what_the_python_path_flies(case: str, count_model: str) -> None:
    sc = load_scenario(EXAMPLES / f"{case}.yaml").with_changes(duration=1.5)
    sc = sc.with_controller(count_model=count_model)
    fast_loop = ClosedLoop(sc)
    assert fast_loop._cycle is not None  # the default loop takes the C++ cycle
    fast, slow = fast_loop.run(), _python_path(sc).run()
    assert int(fast.log["markers_known"].max()) > 0  # the map and its weights were exercised
    _assert_same_log(fast.log, slow.log)
    skip = ("wall", "real_time", "rtf", "_us", "time_s")
    for k, v in slow.summary.items():
        if not any(s in k for s in skip) and not isinstance(v, dict):
            assert fast.summary[k] == v, k


def test_a_callback_set_mid_flight_moves_the_loop_to_the_python_path() -> None:
    sc = load_scenario(EXAMPLES / "fig2_upper.yaml").with_changes(duration=0.6)
    lp = ClosedLoop(sc)
    lp.step(0.3)
    assert lp._cycle is not None and lp.cycles == 30
    seen: list[float] = []
    lp.on_control = lambda loop, t: seen.append(t)
    res = lp.run()
    assert lp._cycle is None and len(seen) == 30  # the rest of the flight on the Python path
    assert lp.cycles == 60 and len(res.log["t"]) == 60
    ref = _python_path(sc).run()
    _assert_same_log(res.log, ref.log)


def test_weights_written_between_steps_are_logged_and_flown() -> None:
    sc = load_scenario(EXAMPLES / "fig2_upper.yaml").with_changes(duration=0.5)
    runs = []
    for lp in (ClosedLoop(sc), _python_path(sc)):
        lp.step(0.2)
        lp.controller.weights.vision = 9.0
        lp.controller.quality_decay = 3.0
        runs.append(lp.run())
    fast, slow = runs
    assert fast.log["weight_vision"][19] != 9.0 and fast.log["weight_vision"][20] == 9.0
    assert fast.log["mu"][-1] == 3.0
    _assert_same_log(fast.log, slow.log)


def test_bad_calls_get_one_clear_error() -> None:
    sc = load_scenario(EXAMPLES / "fig2_upper.yaml").with_changes(duration=0.1)
    lp = ClosedLoop(sc)
    ctl, ref = lp.controller, lp.reference
    ids = lp.marker_ids_true.astype(np.int32)

    def make(capacity: int = 1, hover=ctl._hover, knots=ref._y):
        return _core.ControlCycle(
            lp.estimator.core, ctl.core, ref.times, knots, ref._v, hover, ids, True, capacity
        )

    cyc = make()
    state, seen = lp.world.state(), np.zeros(len(ids), dtype=bool)
    with pytest.raises(ValueError, match="x_true"):
        cyc.run(0.0, state[:13], seen)
    with pytest.raises(ValueError, match="detected"):
        cyc.run(0.0, state, seen[:-1])
    cmd = cyc.run(0.0, state, seen)
    th = lp.platform.thrust
    assert np.isfinite(cmd).all() and (cmd >= th.min).all() and (cmd <= th.max).all()
    with pytest.raises(ValueError, match="log is full"):
        cyc.run(0.01, state, seen)
    assert cyc.rows == 1 and cyc.log().shape == (1, cyc.columns[-1][1] + 1)
    with pytest.raises(ValueError, match="hover_thrust"):
        make(hover=ctl._hover[:-1])
    with pytest.raises(ValueError, match="knots"):
        make(knots=ref._y[:, :3])
