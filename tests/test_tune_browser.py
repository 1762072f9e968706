"""``pcnmpc tune`` in a real browser: Debian's chromium, headless, software WebGL (SwiftShader).

The command is started as a user would start it; the page is loaded with every outside host name
unresolvable; the test waits for the scene, takes a screenshot and checks that the page connected
(status text), drew (non-uniform pixels in the 3D canvas) and shows the GUI panel, and that every
request it made went to this machine. Set ``PCNMPC_TUNE_SCREENSHOT=path.png`` to keep the picture.
"""

from __future__ import annotations

import os
import shutil
import signal
import socket
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pytest

from conftest import EXAMPLES, child_env

pytest.importorskip("viser")
pytest.importorskip("websockets")

from tune_browser import (  # noqa: E402
    HIDE_NOTIFICATIONS_JS,
    Browser,
    chromium_path,
    open_page,
    panel_region,
    scene_region,
)

pytestmark = pytest.mark.slow


def _free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


@pytest.fixture
def served():
    if chromium_path() is None:
        if os.environ.get("CI"):
            pytest.fail("chromium is not installed (.ci/sysdeps.sh installs it)")
        pytest.skip("chromium is not installed (apt-get install chromium)")
    port = _free_port()
    env = child_env()
    cmd = [sys.executable, "-m", "pcnmpc", "tune", str(EXAMPLES / "fig2_lower.yaml")]
    p = subprocess.Popen(
        [*cmd, "--port", str(port), "--speed", "0.5"],
        stdout=subprocess.PIPE,
        stderr=subprocess.PIPE,
        text=True,
        env=env,
    )
    try:
        assert p.stdout.readline().strip() == f"http://localhost:{port}"
        yield p, port
    finally:
        if p.poll() is None:
            p.send_signal(signal.SIGINT)
            try:
                p.wait(60)
            except subprocess.TimeoutExpired:
                p.kill()
        p.communicate()  # reaps the child and closes its pipes, pass or fail


def test_page_connects_draws_the_scene_and_shows_the_panel(served, tmp_path):
    proc, port = served
    with Browser(width=1500, height=1000) as b:
        open_page(b, f"http://localhost:{port}/")
        text = b.evaluate("document.body.innerText")
        for needle in ("Connected", "fig2_lower", "Perception", "n_min", "vision", "Save"):
            assert needle in text, needle
        b.evaluate(HIDE_NOTIFICATIONS_JS)
        left, top, width, height = scene_region(b)
        assert width > 600 and height > 400
        panel = panel_region(b)
        assert panel is not None and panel[2] > 200 and panel[3] > 300
        # Wait until the scene is drawn: textures and geometry arrive after the connection.
        deadline = time.monotonic() + 120.0
        while True:
            shot = b.screenshot()
            dpr = shot.shape[1] / float(b.evaluate("window.innerWidth"))
            x1 = int(min(left + width, panel[0]) * dpr)  # the 3D view left of the panel
            region = shot[int(top * dpr) : int((top + height) * dpr), int(left * dpr) : x1]
            colors = len(np.unique(region.reshape(-1, 3)[::7], axis=0))
            if region.std() > 8.0 and colors > 50 or time.monotonic() > deadline:
                break
            time.sleep(2.0)
        assert region.std() > 8.0 and colors > 50, (region.std(), colors)
        # The panel drew too (text, buttons, the camera image, plots).
        px = shot[
            int(panel[1] * dpr) : int((panel[1] + panel[3]) * dpr),
            int(panel[0] * dpr) : int((panel[0] + panel[2]) * dpr),
        ]
        assert px.std() > 8.0
        # Nothing fetched from outside: the client and its assets come from the wheel.
        urls = b.request_urls()
        assert urls, "no request recorded"
        local = ("http://localhost:", "http://127.0.0.1:", "ws://", "data:", "blob:")
        assert all(u.startswith(local) for u in urls), [u[:80] for u in urls]
        import cv2

        path = tmp_path / "tune.png"
        cv2.imwrite(str(path), cv2.cvtColor(shot, cv2.COLOR_RGB2BGR))
        keep = os.environ.get("PCNMPC_TUNE_SCREENSHOT")
        if keep:
            shutil.copyfile(path, keep)
    proc.send_signal(signal.SIGINT)
    out, err = proc.communicate(timeout=60)
    assert proc.returncode == 0 and err.strip() == "stopped", err
    assert Path(path).stat().st_size > 10_000
