"""``pcnmpc tune`` in-process, without a browser: the GUI handles are driven from Python (setting a
handle's value runs its callbacks as a page would), the serving loop is ticked by hand. And the
stepping API of ClosedLoop that the page is built on."""

from __future__ import annotations

import signal
import socket
import subprocess
import sys
import time
import urllib.request
from pathlib import Path

import numpy as np
import pytest

from pcnmpc.config import load_scenario
from pcnmpc.loop import ClosedLoop, run_closed_loop

from conftest import EXAMPLES, child_env

pytest.importorskip("viser")

from pcnmpc.apps.tune import TuneApp  # noqa: E402

SCENARIO = EXAMPLES / "fig2_lower.yaml"


def _same_log(a: dict, b: dict, n: int | None = None) -> None:
    for k in ("t", "p_true", "q_true", "thrust_cmd", "p_est"):
        x, y = np.asarray(a[k]), np.asarray(b[k])
        if n is not None:
            x, y = x[:n], y[:n]
        assert x.shape == y.shape, k
        np.testing.assert_array_equal(x, y, err_msg=k)


@pytest.fixture(scope="module")
def scenario():
    return load_scenario(SCENARIO).with_changes(duration=0.6)


@pytest.fixture
def app(scenario):
    a = TuneApp(scenario, port=0, speed=1.0)
    yield a
    a.close()


# ---------------------------------------------------------------- ClosedLoop stepping API
def test_any_sequence_of_steps_flies_what_run_flies(scenario):
    ref = ClosedLoop(scenario).run()
    loop = ClosedLoop(scenario)
    rng = np.random.default_rng(3)
    calls = 0
    while not loop.done:
        if rng.random() < 0.3:
            assert loop.step() in (0, 1)
        else:
            loop.step(float(rng.uniform(0.0, 0.037)))
        calls += 1
    assert calls > 20
    res = loop.result()
    assert len(res.log["t"]) == len(ref.log["t"]) == round(0.6 * scenario.controller.rate)
    _same_log(ref.log, res.log)
    assert res.summary["completed"] and ref.summary["completed"]


def test_step_paused_reset(scenario):
    loop = ClosedLoop(scenario)
    period = loop.control_period
    assert loop.step(2.5 * period) == 2  # the half cycle is carried over
    assert loop.step(0.5 * period) == 1
    assert loop.cycles == 3 and loop.time == pytest.approx(3 * period)
    loop.paused = True
    assert loop.step(1.0) == 0 and loop.cycles == 3  # time held
    assert loop.step() == 1 and loop.time == pytest.approx(4 * period)  # one cycle, paused or not
    loop.reset()
    assert loop.paused and loop.cycles == 0 and loop.time == 0.0
    loop.paused = False
    _same_log(ClosedLoop(scenario).run().log, loop.run().log)
    with pytest.raises(ValueError):
        loop.step(-1.0)


# ---------------------------------------------------------------- the app, driven from Python
def test_slider_reaches_the_controller_at_the_next_cycle(app):
    ctl = app.loop.controller
    app.gui["pause"].value = True
    for _ in range(3):
        app.gui["step"].value = True  # a click
    app.tick()
    assert app.loop.cycles == 3
    assert ctl.weights.vision == pytest.approx(1.0)
    app.gui["weights.vision"].value = 1.0  # log10: w = 10
    app.gui["weights.position.z"].value = 0.5  # w_z = 3.16
    app.gui["min_visible"].value = 1
    app.gui["steepness"].value = 1.5  # nu = 31.6
    app.gui["count_model"].value = "sigmoid"
    app.gui["perception"].value = False
    # Recorded, not yet applied: the controller is mid-flight and only changes between cycles.
    assert ctl.weights.vision == pytest.approx(1.0) and ctl.min_visible == 2
    rows_before = app.loop.cycles
    app.gui["step"].value = True
    app.tick()
    assert app.loop.cycles == rows_before + 1
    assert ctl.weights.vision == 10.0
    assert ctl.weights.position[2] == pytest.approx(3.16)
    assert ctl.weights.position[0] == pytest.approx(20.0)  # the others untouched
    assert ctl.min_visible == 1 and ctl.steepness == pytest.approx(31.6)
    assert ctl.count_model == "sigmoid" and not ctl.perception
    # The cycle that used them logged the new n_min: applied before its solve.
    assert app.loop.log.rows["n_min"][-1] == 1 and app.loop.log.rows["n_min"][-2] == 2
    assert len(app.apply_latency_s) == 1 and 0.0 <= app.apply_latency_s[0] < 10.0
    # No callback inside the loop: it kept its C++ cycles (and geometric frames) throughout.
    assert app.loop._cycle is not None and app.loop._runner is not None


def test_pause_stops_time_and_step_advances_one_cycle(app):
    t0 = time.perf_counter()
    app.tick(t0)
    n0 = app.loop.cycles
    app.tick(t0 + 0.1)  # 0.1 s of wall time at speed 1: ten cycles
    assert app.loop.cycles == n0 + 10
    app.gui["pause"].value = True
    assert app.loop.paused and app.gui["pause"].label == "Resume"
    t_sim, n = app.loop.time, app.loop.cycles
    app.tick(t0 + 1.1)  # a second of wall time, paused
    assert app.loop.time == t_sim and app.loop.cycles == n
    app.gui["step"].value = True
    app.tick(t0 + 2.1)
    assert app.loop.cycles == n + 1
    assert app.loop.time == pytest.approx(t_sim + app.loop.control_period)
    app.gui["pause"].value = True
    assert not app.loop.paused
    app.tick(t0 + 2.15)
    assert app.loop.cycles == n + 6


def test_reset_reproduces_the_first_run(app, scenario):
    app.speed = 0.0  # as fast as it goes
    while not app.loop.done:
        app.tick()
    first = app.loop.result().log
    _same_log(ClosedLoop(scenario).run().log, first)
    app.gui["reset"].value = True
    app.tick()
    assert app.loop.cycles < len(first["t"])  # back near the start
    while not app.loop.done:
        app.tick()
    _same_log(first, app.loop.result().log)


def test_save_round_trips_and_flies_identically(app, scenario, tmp_path):
    app.gui["weights.vision"].value = 0.3
    app.gui["weights.velocity.y"].value = -4.0  # leftmost: 0
    app.gui["max_visible_on"].value = True
    app.gui["max_visible"].value = 3
    app.gui["quality_decay"].value = -0.5
    app.gui["save_path"].value = str(tmp_path / "sub" / "tuned.yaml")
    app.gui["save"].value = True
    path = tmp_path / "sub" / "tuned.yaml"
    assert path.is_file() and "saved" in app.gui["save_message"].content
    saved = load_scenario(path)
    c = saved.controller
    assert c.weights.vision == pytest.approx(10**0.3, rel=1e-2)
    assert c.weights.velocity.tolist() == [1.0, 0.0, 1.0]
    assert c.max_visible == 3 and c.quality_decay == pytest.approx(10**-0.5, rel=1e-2)
    assert (c.horizon, c.nodes, c.rate) == (2.0, 25, 100.0)
    assert saved.markers.ids == scenario.markers.ids and saved.seed == scenario.seed
    # The page's values from the start (a reset) against `pcnmpc run` of the saved file.
    app.gui["reset"].value = True
    app.speed = 0.0
    while not app.loop.done:
        app.tick()
    tuned = app.loop.result().log
    assert app.loop.controller.weights.vision == c.weights.vision
    ran = run_closed_loop(path).log
    _same_log(tuned, ran)
    assert not np.array_equal(tuned["thrust_cmd"], ClosedLoop(scenario).run().log["thrust_cmd"])


def test_camera_image_and_scene_in_both_modes(scenario):
    from pcnmpc.apps.tune_scene import camera_image

    for mode in ("geometric", "rendered"):
        a = TuneApp(scenario, camera_mode=mode, port=0, speed=0.0)
        try:
            for _ in range(3):
                a.gui["step"].value = True
            a.tick()
            a.loop.step(0.2)
            img = camera_image(a.loop)
            assert img.shape == (480, 480, 3) and img.dtype == np.uint8
            assert img.std() > 10.0  # tags drawn or rendered, not a flat image
            obs = a.loop.last_observations
            assert obs, mode  # fig2_lower starts with markers in view
            # The detected corners are drawn in green.
            c = np.round(obs[0].corners[0]).astype(int)
            patch = img[max(c[1] - 3, 0) : c[1] + 4, max(c[0] - 3, 0) : c[0] + 4]
            assert (patch[..., 1] > 150).any() or (patch[..., 0] > 200).any()
            a.publish(force=True)
            assert a.scene.trail.points.shape[1:] == (2, 3)
            assert len(a.scene.horizon.points) == a.loop.controller.N
        finally:
            a.close()


# ---------------------------------------------------------------- the command
def _cli(*args: str) -> subprocess.Popen:
    env = child_env()
    return subprocess.Popen(
        [sys.executable, "-m", "pcnmpc", "tune", *args],
        stdout=subprocess.PIPE,
        stderr=subprocess.PIPE,
        text=True,
        env=env,
    )


def test_cli_port_in_use_is_one_line_and_exit_2():
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        s.listen(1)
        port = s.getsockname()[1]
        p = _cli(str(SCENARIO), "--port", str(port))
        out, err = p.communicate(timeout=120)
    assert p.returncode == 2, err
    assert err.strip().count("\n") == 0 and f"port {port}" in err and "in use" in err
    assert out == ""


def test_cli_serves_on_localhost_and_ctrl_c_is_one_line_and_exit_0():
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        port = s.getsockname()[1]
    p = _cli(str(SCENARIO), "--port", str(port), "--speed", "0")
    try:
        line = p.stdout.readline().strip()
        assert line == f"http://localhost:{port}"
        with urllib.request.urlopen(f"http://127.0.0.1:{port}/", timeout=30) as r:
            page = r.read()
        assert r.status == 200 and b"<html" in page[:500].lower()
        # Listening on the loopback address only (the kernel's socket table, no traffic).
        assert _listening_addresses(port) == {"127.0.0.1"}
        p.send_signal(signal.SIGINT)
        out, err = p.communicate(timeout=60)
    finally:
        if p.poll() is None:
            p.kill()
        p.communicate()  # reaps the child and closes its pipes, pass or fail
    assert p.returncode == 0, err
    assert out == "" and err.strip() == "stopped"


def _listening_addresses(port: int) -> set[str]:
    """Local addresses of the TCP sockets listening on ``port`` (from /proc/net/tcp, tcp6)."""
    out = set()
    for name in ("tcp", "tcp6"):
        path = Path("/proc/net") / name
        if not path.is_file():
            continue
        for line in path.read_text().splitlines()[1:]:
            local, state = line.split()[1], line.split()[3]
            addr, port_hex = local.split(":")
            if state != "0A" or int(port_hex, 16) != port:
                continue
            if len(addr) == 8:
                out.add(socket.inet_ntop(socket.AF_INET, bytes.fromhex(addr)[::-1]))
            else:
                words = [bytes.fromhex(addr[i : i + 8])[::-1] for i in range(0, 32, 8)]
                out.add(socket.inet_ntop(socket.AF_INET6, b"".join(words)))
    return out


def test_cli_bad_scenario_is_one_line_and_exit_2(tmp_path):
    bad = tmp_path / "bad.yaml"
    bad.write_text("name: x\n")
    p = _cli(str(bad), "--port", "1")
    out, err = p.communicate(timeout=60)
    assert p.returncode == 2 and err.strip().count("\n") == 0 and "bad.yaml" in err


def test_saved_file_names_its_platform_from_its_own_folder(app, tmp_path):
    out = app.save(tmp_path / "deep" / "er" / "t.yaml")
    text = Path(out).read_text()
    assert "platform: ../../" in text or "platform: /" in text
    assert load_scenario(out).platform.name == app.loop.platform.name


def test_reset_keeps_the_callbacks(scenario):
    seen = {"control": 0, "camera": 0}

    def on_control(loop, t):
        seen["control"] += 1

    def on_camera(loop, t, obs):
        seen["camera"] += 1

    loop = ClosedLoop(scenario, on_control=on_control, on_camera=on_camera)
    loop.step(0.1)
    loop.reset()
    before = dict(seen)
    loop.step(0.1)
    assert seen["control"] == before["control"] + 10 and seen["camera"] > before["camera"]
    assert loop.on_control is on_control and loop.on_camera is on_camera


def test_drawn_projection_matches_the_rendered_image(scenario):
    """The geometric mode's drawn camera image against MuJoCo's render of the same state: the
    tags land on the same pixels with the same orientation (a flipped drawing correlates ~0)."""
    from pcnmpc.apps.tune_scene import _drawn_projection

    loop = ClosedLoop(scenario.with_changes(camera_mode="rendered"))
    try:
        loop.step(0.5)
        rendered = loop.camera.render().astype(float)
        drawn = _drawn_projection(loop, 1.0, (480, 480))[:, :, 0].astype(float)
        tags = drawn != 96
        assert tags.sum() > 2000
        assert np.corrcoef(rendered[tags], drawn[tags])[0, 1] > 0.7
        flipped = np.flipud(drawn)
        sel = flipped != 96
        assert abs(np.corrcoef(rendered[sel], flipped[sel])[0, 1]) < 0.4
    finally:
        loop.camera.close()
