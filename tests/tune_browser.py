"""A headless Chromium driven over the DevTools protocol (tests and figures of ``pcnmpc tune``).

Debian's ``chromium`` without a GPU draws WebGL with SwiftShader (``--enable-unsafe-swiftshader
--use-angle=swiftshader``). Every host name but this machine's resolves to nothing
(``--host-resolver-rules``) and every request the page makes is recorded, so a test sees that the
page needs nothing from outside.
"""

from __future__ import annotations

import base64
import contextlib
import json
import os
import shutil
import signal
import subprocess
import tempfile
import time
import urllib.request
from pathlib import Path
from typing import Any

import numpy as np

CHROMIUM_FLAGS = (
    "--headless=new",
    "--no-sandbox",
    "--enable-unsafe-swiftshader",
    "--use-angle=swiftshader",
    "--no-first-run",
    "--disable-extensions",
    "--disable-background-networking",
    "--disable-component-update",
    "--disable-sync",
    "--disable-default-apps",
    "--host-resolver-rules=MAP * ~NOTFOUND , EXCLUDE 127.0.0.1, EXCLUDE localhost",
)


def chromium_path() -> str | None:
    for name in ("chromium", "chromium-browser", "google-chrome"):
        path = shutil.which(name)
        if path:
            return path
    return None


# Counts the animation frames in which a WebGL draw call was made (instrumented before the page runs).
COUNT_DRAWN_FRAMES_JS = """
(() => {
  window.__pcnmpcFrames = 0;
  let drew = false;
  for (const C of [window.WebGLRenderingContext, window.WebGL2RenderingContext]) {
    if (!C) continue;
    for (const m of ['drawArrays', 'drawElements', 'drawArraysInstanced', 'drawElementsInstanced']) {
      const f = C.prototype[m];
      if (!f) continue;
      C.prototype[m] = function (...a) { drew = true; return f.apply(this, a); };
    }
  }
  function tick() { if (drew) { window.__pcnmpcFrames++; drew = false; } requestAnimationFrame(tick); }
  requestAnimationFrame(tick);
})();
"""


class Browser:
    """One headless Chromium with one page; ``call`` sends a DevTools command."""

    def __init__(self, width: int = 1500, height: int = 1000, timeout: float = 60.0) -> None:
        from websockets.sync.client import connect

        exe = chromium_path()
        if exe is None:
            raise RuntimeError("chromium not found (apt-get install chromium)")
        self._profile = tempfile.TemporaryDirectory(
            prefix="pcnmpc-chromium-", ignore_cleanup_errors=True
        )
        self.proc = subprocess.Popen(
            [
                exe,
                *CHROMIUM_FLAGS,
                f"--window-size={width},{height}",
                "--remote-debugging-port=0",
                f"--user-data-dir={self._profile.name}",
                "about:blank",
            ],
            stdout=subprocess.DEVNULL,
            stderr=subprocess.DEVNULL,
            start_new_session=True,  # its helper processes in one group, stopped together
        )
        port_file = Path(self._profile.name) / "DevToolsActivePort"
        deadline = time.monotonic() + timeout
        while not port_file.is_file() or not port_file.read_text().strip():
            if time.monotonic() > deadline or self.proc.poll() is not None:
                self.close()
                raise RuntimeError("chromium did not start its DevTools endpoint")
            time.sleep(0.1)
        port = int(port_file.read_text().split()[0])
        pages: list[dict[str, Any]] = []
        while not pages:
            with urllib.request.urlopen(f"http://127.0.0.1:{port}/json/list", timeout=10) as r:
                pages = [p for p in json.load(r) if p.get("type") == "page"]
            if not pages:
                time.sleep(0.1)
        # No keepalive pings: a busy software-rendering browser answers them late.
        self.ws = connect(
            pages[0]["webSocketDebuggerUrl"],
            max_size=64 * 2**20,
            open_timeout=20,
            ping_interval=None,
        )
        self._id = 0
        self.events: list[dict[str, Any]] = []
        for domain in ("Page", "Runtime", "Network"):
            self.call(f"{domain}.enable")
        self.call("Page.addScriptToEvaluateOnNewDocument", source=COUNT_DRAWN_FRAMES_JS)

    def call(self, method: str, timeout: float = 60.0, **params: Any) -> dict[str, Any]:
        self._id += 1
        self.ws.send(json.dumps({"id": self._id, "method": method, "params": params}))
        deadline = time.monotonic() + timeout
        while True:
            msg = json.loads(self.ws.recv(timeout=max(0.1, deadline - time.monotonic())))
            if msg.get("id") == self._id:
                if "error" in msg:
                    raise RuntimeError(f"{method}: {msg['error']}")
                return msg.get("result", {})
            self.events.append(msg)

    def evaluate(self, expression: str, timeout: float = 60.0) -> Any:
        r = self.call(
            "Runtime.evaluate",
            timeout=timeout,
            expression=expression,
            awaitPromise=True,
            returnByValue=True,
        )
        if "exceptionDetails" in r:
            raise RuntimeError(f"page: {r['exceptionDetails']}")
        return r["result"].get("value")

    def wait_for(self, expression: str, timeout: float = 90.0) -> float:
        """Poll until ``expression`` is truthy; returns the seconds it took."""
        t0 = time.monotonic()
        while not self.evaluate(expression):
            if time.monotonic() - t0 > timeout:
                raise TimeoutError(f"page: {expression!r} still false after {timeout} s")
            time.sleep(0.25)
        return time.monotonic() - t0

    def frames_drawn_per_second(self, seconds: float = 3.0) -> float:
        """Frames in which the page drew with WebGL, per second (viser renders on demand)."""
        n0 = self.evaluate("window.__pcnmpcFrames")
        t0 = time.monotonic()
        time.sleep(seconds)
        n1 = self.evaluate("window.__pcnmpcFrames")
        return (n1 - n0) / (time.monotonic() - t0)

    def frames_per_second(self, seconds: float = 3.0) -> float:
        """Frames the page draws per second (requestAnimationFrame callbacks)."""
        ms = int(seconds * 1000)
        return float(
            self.evaluate(
                "new Promise(r => { let n = 0; const t0 = performance.now();"
                f" function f(t) {{ n++; if (t - t0 < {ms}) requestAnimationFrame(f);"
                " else r(1000 * n / (t - t0)); } requestAnimationFrame(f); })",
                timeout=seconds + 30,
            )
        )

    def screenshot(self) -> np.ndarray:
        """The page as an RGB array."""
        import cv2

        png = base64.b64decode(self.call("Page.captureScreenshot", format="png")["data"])
        return cv2.cvtColor(
            cv2.imdecode(np.frombuffer(png, np.uint8), cv2.IMREAD_COLOR), cv2.COLOR_BGR2RGB
        )

    def request_urls(self) -> list[str]:
        return [
            e["params"]["request"]["url"]
            for e in self.events
            if e.get("method") == "Network.requestWillBeSent"
        ]

    def close(self) -> None:
        ws = getattr(self, "ws", None)
        if ws is not None:
            ws.close()
        if self.proc.poll() is None:
            self.proc.terminate()
            try:
                self.proc.wait(10)
            except subprocess.TimeoutExpired:
                self.proc.kill()
                self.proc.wait()
        # Chromium's helpers (renderer, GPU, crash handler) can outlive the browser process for a
        # moment and still write into the profile: stop the whole group, then remove the profile
        # (retrying while a straggler's last write lands).
        with contextlib.suppress(ProcessLookupError, PermissionError):
            os.killpg(self.proc.pid, signal.SIGKILL)
        for _ in range(50):
            try:
                shutil.rmtree(self._profile.name)
                break
            except FileNotFoundError:
                break
            except OSError:
                time.sleep(0.1)
        self._profile.cleanup()

    def __enter__(self) -> Browser:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()


# ---------------------------------------------------------------- the page, for tests and figures
SCENE_DREW_JS = (
    "(() => { const cs = [...document.querySelectorAll('canvas')];"
    " if (!cs.length) return null;"
    " const r = cs.map(c => c.getBoundingClientRect())"
    ".sort((a, b) => b.width * b.height - a.width * a.height)[0];"
    " return [r.left, r.top, r.width, r.height]; })()"
)
HIDE_NOTIFICATIONS_JS = (
    "document.querySelectorAll('[class*=Notification-root]').forEach(e => e.remove()); true"
)


def open_page(b: Browser, url: str, timeout: float = 120.0) -> float:
    """Load the tuning page and wait until it is connected and its GUI panel is filled."""
    b.call("Page.navigate", url=url)
    return b.wait_for(
        "!!document.body && document.body.innerText.includes('Connected')"
        " && document.body.innerText.includes('Step one cycle')"
        " && document.body.innerText.includes('cycles/s')",
        timeout=timeout,
    )


def scene_region(b: Browser) -> tuple[int, int, int, int]:
    """(left, top, width, height) of the 3D canvas, in CSS pixels."""
    rect = b.evaluate(SCENE_DREW_JS)
    if rect is None:
        raise AssertionError("the page has no canvas")
    return tuple(int(round(v)) for v in rect)  # type: ignore[return-value]


def panel_region(b: Browser) -> tuple[int, int, int, int] | None:
    """(left, top, width, height) of the GUI panel (the element that holds the Pause button)."""
    return b.evaluate(
        "(() => { const btn = [...document.querySelectorAll('button')]"
        ".find(e => e.innerText.trim() === 'Step one cycle'); if (!btn) return null;"
        " let e = btn; for (let i = 0; i < 40 && e.parentElement; i++) { e = e.parentElement;"
        " const r = e.getBoundingClientRect(); if (r.height > 300) return [r.left, r.top,"
        " r.width, r.height]; } return null; })()"
    )


def click_slider(b: Browser, label: str, fraction: float) -> None:
    """Click on the track of the slider labelled ``label`` at ``fraction`` of its width."""
    find = (
        "(() => { for (const s of document.querySelectorAll('.mantine-Slider-root')) {"
        " let e = s; for (let i = 0; i < 6 && e; i++) { e = e.parentElement;"
        f" if (e && e.textContent.trim().startsWith({label!r})) {{ %s }} }} }}"
        " return null; })()"
    )
    b.evaluate(find % "s.scrollIntoView({block: 'center'}); return true;")
    time.sleep(1.0)
    rect = b.evaluate(
        find % "const r = s.getBoundingClientRect(); return [r.left, r.top, r.width, r.height];"
    )
    if rect is None:
        raise AssertionError(f"no slider labelled {label!r}")
    x = rect[0] + fraction * rect[2]
    y = rect[1] + 0.5 * rect[3]
    for kind in ("mousePressed", "mouseReleased"):
        b.call("Input.dispatchMouseEvent", type=kind, x=x, y=y, button="left", clickCount=1)


def serve_in_thread(factory: Any) -> tuple[Any, Any, Any]:
    """Build a TuneApp with ``factory()``, serve it and close it, all in a new thread (the rendered
    camera's OpenGL context belongs to the thread that made it). Returns (app, stop, thread): set
    ``stop`` and join ``thread`` to end it."""
    import queue
    import threading

    made: queue.Queue = queue.Queue()
    stop = threading.Event()

    def run() -> None:
        try:
            app = factory()
        except BaseException as exc:  # handed to the caller
            made.put(exc)
            return
        made.put(app)
        try:
            app.serve(stop)
        finally:
            app.close()

    th = threading.Thread(target=run, daemon=True)
    th.start()
    app = made.get(timeout=300)
    if isinstance(app, BaseException):
        raise app
    return app, stop, th


def _measure(seconds: float = 6.0) -> dict[str, object]:
    """Frames per second on the page, control cycles per second while serving and the time from a
    slider click in the page to the controller using the value, per camera mode."""
    import os
    import platform
    import sys

    from pcnmpc.apps.tune import TuneApp
    from pcnmpc.config import load_scenario

    root = Path(__file__).resolve().parents[1]
    scenario = load_scenario(root / "examples" / "fig2_lower.yaml").with_changes(duration=600.0)
    out: dict[str, object] = {
        "machine": f"{platform.processor() or 'cpu'}, {os.cpu_count()} cores",
        "load_average": os.getloadavg(),
    }
    for mode in ("geometric", "rendered"):
        app, stop, th = serve_in_thread(lambda m=mode: TuneApp(scenario, camera_mode=m, port=0))
        try:
            with Browser() as b:
                connect_s = open_page(b, f"http://127.0.0.1:{app.port}/")
                time.sleep(3.0)
                c0, w0 = app.loop.cycles, time.perf_counter()
                fps = b.frames_drawn_per_second(seconds)
                cps = (app.loop.cycles - c0) / (time.perf_counter() - w0)
                lat = []
                n_server = len(app.apply_latency_s)
                for frac in (0.8, 0.6, 0.7, 0.5, 0.9):
                    n = len(app.applied_at)
                    t_click = time.perf_counter()
                    click_slider(b, "vision", frac)
                    t_end = time.monotonic() + 30
                    while len(app.applied_at) == n and time.monotonic() < t_end:
                        time.sleep(0.001)
                    if len(app.applied_at) > n:
                        lat.append(1e3 * (app.applied_at[n] - t_click))
                    time.sleep(0.5)
                print(mode, fps, cps, lat, file=sys.stderr, flush=True)
                out[mode] = {
                    "page_connect_s": round(connect_s, 1),
                    "page_frames_per_s": round(fps, 2),
                    "control_cycles_per_s": round(cps, 1),
                    "slider_to_controller_ms": sorted(round(v, 1) for v in lat),
                    "server_callback_to_controller_ms": sorted(
                        round(1e3 * v, 1) for v in app.apply_latency_s[n_server:]
                    ),
                    "real_time_factor": round(cps * app.loop.control_period, 3),
                }
        finally:
            stop.set()
            th.join()
        # The same app without a browser, as fast as it goes (speed 0), for comparison.
        app, stop, th = serve_in_thread(
            lambda m=mode: TuneApp(scenario, camera_mode=m, port=0, speed=0.0)
        )
        try:
            time.sleep(3.0)
            c0, w0 = app.loop.cycles, time.perf_counter()
            time.sleep(seconds)
            out[mode]["no_browser_speed0_cycles_per_s"] = round(
                (app.loop.cycles - c0) / (time.perf_counter() - w0), 1
            )
        finally:
            stop.set()
            th.join()
    out["load_average_end"] = os.getloadavg()
    return out


def _docs_screenshot(path: str, at_time: float = 5.0) -> None:
    """The README's picture: the page mid-flight (fig2_lower, rendered camera), paused at
    ``at_time`` so the picture does not depend on the machine's speed."""
    import threading

    import cv2

    from pcnmpc.apps.tune import TuneApp
    from pcnmpc.config import load_scenario

    root = Path(__file__).resolve().parents[1]
    app = TuneApp(
        load_scenario(root / "examples" / "fig2_lower.yaml"), camera_mode="rendered", port=0
    )
    app.loop.paused = True
    while app.loop.time < at_time - 1e-9:
        app.loop.step()
    app.publish(force=True)
    stop = threading.Event()
    th = threading.Thread(target=app.serve, args=(stop,), daemon=True)
    th.start()
    try:
        with Browser(width=1600, height=1300) as b:
            open_page(b, f"http://127.0.0.1:{app.port}/")
            time.sleep(8.0)
            b.evaluate(HIDE_NOTIFICATIONS_JS)
            time.sleep(1.0)
            shot = b.screenshot()
            cv2.imwrite(path, cv2.cvtColor(shot, cv2.COLOR_RGB2BGR))
    finally:
        stop.set()
        th.join()


if __name__ == "__main__":
    import sys

    if "--measure" in sys.argv:
        print(json.dumps(_measure(), indent=2))
    if "--screenshot" in sys.argv:
        _docs_screenshot(sys.argv[sys.argv.index("--screenshot") + 1])
