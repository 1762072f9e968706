"""prepare() on two threads (RtiSettings.prepare_threads = 2): the nodes' linearisation and cost
shared with a helper thread give the same QP and the same plan, bit for bit, as one thread."""

from __future__ import annotations

import numpy as np
import pytest

from pcnmpc.control.controller import Controller
from pcnmpc.control.reference import WaypointTrajectory
from test_controller import ModelPlant, hover_state

MARKERS = np.array([[-0.1, 0.3, 0.0], [0.1, -0.3, 0.0], [2.1, 0.3, 0.0], [1.9, -0.3, 0.0]])


def _controller(platform, threads: int, perception: bool) -> Controller:
    ctl = Controller(platform, {"perception": perception, "min_visible": 2})
    if perception:
        ctl.set_markers(MARKERS, traces=np.array([0.01, 0.02, 0.5, 0.3]))
    ctl.set_reference_function(
        WaypointTrajectory([0.0, 2.0, 4.0], [[0, 0, 1.5], [2, 0, 1.5], [2, 0, 1.5]])
    )
    ctl.prepare_threads = threads
    assert ctl.core.settings.prepare_threads == threads
    return ctl


def _qp_arrays(ctl: Controller) -> list[np.ndarray]:
    qp = ctl.core.qp_copy()
    out = []
    for name in ("A", "B", "b", "Q", "R", "q", "r", "C", "lg", "ug", "lbx", "ubx", "zl", "Zl"):
        out.extend(np.array(m) for m in getattr(qp, name))
    return out


@pytest.mark.parametrize("perception", [True, False])
@pytest.mark.parametrize("name", ["quadrotor", "hexarotor"])
def test_two_threads_give_the_one_thread_plan_bit_for_bit(request, name, perception) -> None:
    platform = request.getfixturevalue(name)
    one, two = _controller(platform, 1, perception), _controller(platform, 2, perception)
    x0 = hover_state(platform, position=(0, 0, 1.5))
    plants = [ModelPlant(platform, x0), ModelPlant(platform, x0)]
    for i in range(120):
        t = i / 100.0
        cmds = [c.step(t, p.x) for c, p in zip((one, two), plants, strict=True)]
        np.testing.assert_array_equal(cmds[0], cmds[1])
        np.testing.assert_array_equal(one.predicted_states(), two.predicted_states())
        assert one.stats.qp_iterations == two.stats.qp_iterations
        assert one.core.stats.prepare_helper_nodes == 0
        assert 0 <= two.core.stats.prepare_helper_nodes <= 2 * one.N + 1  # the nodes of 2 loops
        assert one.stats.status == two.stats.status == "success"
        if i % 40 == 0:
            for a, b in zip(_qp_arrays(one), _qp_arrays(two), strict=True):
                np.testing.assert_array_equal(a, b)
        for p, c in zip(plants, cmds, strict=True):
            p.step(c)
    assert np.linalg.norm(plants[0].x[:3] - [1.2, 0, 1.5]) < 1.0  # it flew the reference


def test_threads_switch_on_and_off_between_steps_and_are_validated(quadrotor) -> None:
    ctl = _controller(quadrotor, 1, True)
    ref = _controller(quadrotor, 1, True)
    x = hover_state(quadrotor, position=(0, 0, 1.5))
    for i, threads in enumerate([1, 2, 2, 1, 2, 1, 1, 2]):
        s = ctl.core.settings
        s.prepare_threads = threads
        ctl.core.settings = s
        np.testing.assert_array_equal(ctl.step(i / 100.0, x), ref.step(i / 100.0, x))
    with pytest.raises(ValueError, match="prepare_threads"):
        ctl.prepare_threads = 3
    s = ctl.core.settings  # the raw settings are checked by prepare()
    s.prepare_threads = 3
    ctl.core.settings = s
    cmd = ctl.step(0.1, x)
    assert ctl.stats.status == "invalid_input" and "prepare_threads" in ctl.stats.message
    assert np.all(np.isfinite(cmd))


_FORKED: dict[str, object] = {}


def test_a_forked_child_prepares_without_the_helper(quadrotor) -> None:
    import gc
    import multiprocessing as mp

    x = hover_state(quadrotor, position=(0, 0, 1.5))
    _FORKED["ctl"] = _controller(quadrotor, 2, True)
    _FORKED["ctl"].step(0.0, x)  # the helper thread runs in this process now
    q = mp.get_context("fork").SimpleQueue()

    def child() -> None:
        c = _FORKED.pop("ctl")
        q.put(c.step(0.01, x))
        del c  # the last reference: the destructor must not wait for the parent's thread
        gc.collect()
        q.put("destroyed")

    p = mp.get_context("fork").Process(target=child)
    p.start()
    p.join(timeout=60)
    if p.is_alive():  # hung in the destructor: do not leave it behind
        p.kill()
        p.join()
    ctl = _FORKED.pop("ctl")
    assert p.exitcode == 0
    cmd = q.get()
    assert q.get() == "destroyed"
    np.testing.assert_array_equal(cmd, ctl.step(0.01, x))
