"""``pcnmpc tune SCENARIO``: fly a scenario closed loop and tune the controller from a browser page.

The page (viser; its client ships in the wheel, nothing is fetched at run time) shows the 3D scene,
the onboard camera with the detected corners and ids, live plots (markers in view against n_min, z
and its reference, solver time against the control period) and the controls: every weight of the
objective, n_min / n_max, nu, mu, the perception switch and the count model, pause, step one
control cycle, reset (to the start, same seed) and save (the scenario with the tuned values, a file
``pcnmpc run`` flies identically).

Threads: the closed loop, the pacing and the drawing run in one thread (:meth:`TuneApp.tick`);
the GUI callbacks (viser's threads) only record what changed, under a lock. The changes reach the
controller in that thread before each ``loop.step`` call, between two control cycles (so the loop
keeps its C++ path: no callback runs inside it). With the rendered
camera, build, tick and close the app in one thread: its OpenGL context belongs to that thread.

From Python (no browser needed)::

    app = TuneApp(load_scenario("examples/fig2_lower.yaml"), port=8080)
    app.serve()            # until Ctrl-C; or call app.tick() yourself
"""

from __future__ import annotations

import contextlib
import io
import math
import socket
import sys
import threading
import time
from collections import deque
from pathlib import Path
from typing import Any

import numpy as np

from ..config import ScenarioConfig, load_scenario
from ..errors import PcnmpcError
from ..loop.closed_loop import ClosedLoop
from ..loop.metrics import true_visible_log
from .tune_scene import SceneView, camera_image
from .tune_settings import SCALAR_WEIGHTS, VECTOR_WEIGHTS, TuneSettings, save_tuned_scenario

__all__ = ["PortInUseError", "TuneApp", "tune_cli"]

EXIT_USER_ERROR = 2
TICK_S = 1.0 / 60.0  # pacing period of the serving loop
SCENE_PERIOD_S = 1.0 / 30.0  # 3D scene updates
IMAGE_PERIOD_S = 1.0 / 10.0  # camera image
PLOT_PERIOD_S = 1.0 / 5.0  # plots and status
MAX_SIM_PER_TICK_S = 0.1  # a loop slower than asked falls behind instead of piling up work
PLOT_WINDOW_S = 20.0
_LOG_MIN, _LOG_MAX = -4.0, 3.0  # weight sliders: log10 of the weight; the minimum means 0
_AXES = ("x", "y", "z")


class PortInUseError(PcnmpcError):
    pass


def _sig(x: float, digits: int = 3) -> float:
    """``x`` rounded to ``digits`` significant digits (slider values read as people write them)."""
    if x == 0.0 or not math.isfinite(x):
        return x
    return float(f"{x:.{digits}g}")


def _log_slider_value(w: float) -> float:
    return _LOG_MIN if w <= 0.0 else min(_LOG_MAX, max(_LOG_MIN, math.log10(w)))


def _check_port(host: str, port: int) -> None:
    """Raise PortInUseError if ``host:port`` cannot be bound (viser would silently take the next)."""
    try:
        infos = socket.getaddrinfo(host, port, type=socket.SOCK_STREAM, flags=socket.AI_PASSIVE)
    except socket.gaierror as exc:
        raise PcnmpcError(f"--host {host}: {exc.strerror}") from None
    for family, kind, proto, _, addr in infos:
        with socket.socket(family, kind, proto) as s:
            s.setsockopt(socket.SOL_SOCKET, socket.SO_REUSEADDR, 1)
            try:
                s.bind(addr)
            except OSError:
                raise PortInUseError(
                    f"port {port} on {host} is in use (choose another with --port)"
                ) from None


class TuneApp:
    """The tuning page of one scenario: a :class:`ClosedLoop`, a viser server, the scene and the
    controls. ``port=0`` picks a free port (tests).

    Attributes:
        loop: the closed loop (``loop.paused``, ``loop.step()``, ``loop.reset()``).
        settings: the tunables as the page shows them (:class:`TuneSettings`).
        gui: the GUI handles by name (``gui["weights.vision"]``, ``gui["pause"]``...).
        apply_latency_s: wall time from a control's change to the controller using it, per change.
    """

    def __init__(
        self,
        scenario: ScenarioConfig,
        *,
        camera_mode: str | None = None,
        speed: float = 1.0,
        host: str = "127.0.0.1",
        port: int = 8080,
        save_path: str | Path | None = None,
    ) -> None:
        import viser

        if not (math.isfinite(speed) and speed >= 0.0):
            raise PcnmpcError(f"--speed must be >= 0 (0: as fast as it goes), got {speed}")
        if camera_mode is not None:
            scenario = scenario.with_changes(camera_mode=camera_mode)
        self.base_scenario = scenario
        self.settings = TuneSettings.from_config(scenario.controller)
        self.speed = float(speed)
        self._lock = threading.Lock()
        self._pending: TuneSettings | None = None
        self._pending_since = 0.0
        self._step_requests = 0
        self._reset_requested = False
        self.apply_latency_s: list[float] = []
        self.applied_at: list[float] = []  # perf_counter when each change reached the controller
        self.message = ""
        self.loop = ClosedLoop(scenario)
        if port:
            _check_port(host, port)
        # viser prints a banner and "server stopped" on standard output: the CLI prints its own line.
        with contextlib.redirect_stdout(io.StringIO()):
            self.server = viser.ViserServer(host=host, port=port, verbose=False)
        if port and self.server.get_port() != port:  # lost a race for the port
            self.close()
            raise PortInUseError(f"port {port} on {host} is in use (choose another with --port)")
        self.port = self.server.get_port()
        self.host = host
        self.server.gui.configure_theme(
            control_width="large", dark_mode=False, show_share_button=False
        )
        self.scene = SceneView(self.server, self.loop)
        self.gui: dict[str, Any] = {}
        default_save = Path.cwd() / f"{scenario.name}_tuned.yaml"
        self._build_gui(Path(save_path) if save_path else default_save)
        self._plot_from = 0
        self._plot: dict[str, deque] = {k: deque() for k in ("t", "vis", "nmin", "z", "zr", "ms")}
        now = time.perf_counter()
        self._last_tick = now
        self._due = {"scene": 0.0, "image": 0.0, "plot": 0.0}
        self._rate = deque([(now, 0)], maxlen=120)  # (wall, cycles) for the cycles/s figure
        self.publish(force=True)

    # ------------------------------------------------------------------ GUI
    def _build_gui(self, save_path: Path) -> None:
        gui = self.server.gui
        g = self.gui
        s = self.settings
        sc = self.base_scenario
        g["status"] = gui.add_markdown("starting")
        g["pause"] = gui.add_button("Pause")
        g["step"] = gui.add_button("Step one cycle")
        g["reset"] = gui.add_button("Reset (t = 0, same seed)")
        g["speed"] = gui.add_slider(
            "Speed (x real time, 0 = max)", 0.0, 4.0, 0.25, min(self.speed, 4.0)
        )
        g["pause"].on_click(lambda _: self._toggle_pause())
        g["step"].on_click(lambda _: self._request_step())
        g["reset"].on_click(lambda _: self._request_reset())
        g["speed"].on_update(lambda e: setattr(self, "speed", float(e.target.value)))
        g["camera"] = gui.add_image(
            np.zeros((360, 480, 3), np.uint8), label="onboard camera", format="jpeg"
        )
        self._build_plots()
        n_markers = len(sc.markers.items)
        with gui.add_folder("Perception"):
            g["perception"] = gui.add_checkbox("perception terms", s.perception)
            g["count_model"] = gui.add_dropdown(
                "count model", ("margin", "sigmoid"), initial_value=s.count_model
            )
            g["min_visible"] = gui.add_slider("n_min", 0, max(n_markers, 1), 1, s.min_visible)
            g["max_visible_on"] = gui.add_checkbox("n_max bound", s.max_visible is not None)
            g["max_visible"] = gui.add_slider(
                "n_max",
                0,
                max(n_markers, 1),
                1,
                s.max_visible if s.max_visible is not None else max(n_markers, 1),
                disabled=s.max_visible is None,
            )
            g["steepness"] = gui.add_slider(
                "nu (log10)", 0.0, 3.5, 0.05, math.log10(s.steepness), hint="nu of eq. 15"
            )
            g["quality_decay"] = gui.add_slider(
                "mu (log10)", -3.0, 2.0, 0.05, math.log10(s.quality_decay), hint="mu of eq. 17"
            )
            g["perception_values"] = gui.add_markdown(self._perception_text())
        g["perception"].on_update(lambda e: self._set("perception", bool(e.target.value)))
        g["count_model"].on_update(lambda e: self._set("count_model", str(e.target.value)))
        g["min_visible"].on_update(lambda e: self._set_min_visible(int(e.target.value)))
        g["max_visible_on"].on_update(lambda e: self._set_max_visible())
        g["max_visible"].on_update(lambda e: self._set_max_visible())
        g["steepness"].on_update(
            lambda e: self._set("steepness", _sig(10.0 ** float(e.target.value)))
        )
        g["quality_decay"].on_update(
            lambda e: self._set("quality_decay", _sig(10.0 ** float(e.target.value)))
        )
        marks = tuple((float(v), f"{v:g}") for v in range(int(_LOG_MIN), int(_LOG_MAX) + 1, 2))
        with gui.add_folder("Weights (log10; leftmost = 0)"):
            for k in VECTOR_WEIGHTS:
                for j, ax in enumerate(_AXES):
                    name = f"weights.{k}.{ax}"
                    g[name] = gui.add_slider(
                        f"{k} {ax}",
                        _LOG_MIN,
                        _LOG_MAX,
                        0.05,
                        _log_slider_value(float(s.weights[k][j])),
                        marks=marks if ax == "z" else None,
                    )
                    g[name].on_update(lambda e, k=k, j=j: self._set_weight(k, j, e.target.value))
            for k in SCALAR_WEIGHTS:
                name = f"weights.{k}"
                lo = _LOG_MIN + 0.05 if k == "input" else _LOG_MIN  # input must stay > 0
                g[name] = gui.add_slider(
                    k, lo, _LOG_MAX, 0.05, _log_slider_value(float(s.weights[k])), marks=marks
                )
                g[name].on_update(lambda e, k=k: self._set_weight(k, None, e.target.value))
            g["weight_values"] = gui.add_markdown(self._weights_text())
        with gui.add_folder("Save"):
            g["save_path"] = gui.add_text("file", str(save_path))
            g["save"] = gui.add_button("Save scenario with these values")
            g["save_message"] = gui.add_markdown("")
        g["save"].on_click(lambda _: self.save())

    def _build_plots(self) -> None:
        gui = self.server.gui
        g = self.gui
        empty = (np.zeros(1), np.zeros(1))

        def series(label: str, color: str, dash: bool = False) -> dict[str, Any]:
            out: dict[str, Any] = {"label": label, "stroke": color, "width": 2}
            if dash:
                out["dash"] = [6, 4]
            return out

        t_series = {"label": "t (s)"}
        g["plot_visible"] = gui.add_uplot(
            (*empty, np.zeros(1)),
            (t_series, series("in view", "#1f77b4"), series("n_min", "#d62728", True)),
            title="markers in view (truth) vs n_min",
            aspect=2.2,
            scales={"x": {"time": False}},
        )
        g["plot_z"] = gui.add_uplot(
            (*empty, np.zeros(1)),
            (t_series, series("z", "#2ca02c"), series("z ref", "#7f7f7f", True)),
            title="height z and its reference (m)",
            aspect=2.2,
            scales={"x": {"time": False}},
        )
        g["plot_solver"] = gui.add_uplot(
            (*empty, np.zeros(1)),
            (t_series, series("solve", "#9467bd"), series("period", "#d62728", True)),
            title="solver time (ms) vs control period",
            aspect=2.2,
            scales={"x": {"time": False}},
        )

    def _perception_text(self) -> str:
        s = self.settings
        nmax = "none" if s.max_visible is None else s.max_visible
        return f"nu = {s.steepness:g}, mu = {s.quality_decay:g}, n_min = {s.min_visible}, n_max = {nmax}"

    def _weights_text(self) -> str:
        w = self.settings.weights
        rows = [f"{k}: [{', '.join(f'{v:g}' for v in w[k])}]" for k in VECTOR_WEIGHTS]
        rows += [f"{k}: {w[k]:g}" for k in SCALAR_WEIGHTS]
        return "  \n".join(rows)

    # ------------------------------------------------------------------ GUI callbacks
    def _changed(self) -> None:
        """Called with the lock held after ``self.settings`` changed: the next cycle applies it."""
        self._pending = self.settings.copy()
        self._pending_since = time.perf_counter()

    def _set(self, field: str, value: Any) -> None:
        with self._lock:
            setattr(self.settings, field, value)
            self._changed()
        self.gui["perception_values"].content = self._perception_text()

    def _set_weight(self, name: str, axis: int | None, log_value: float) -> None:
        lo = float(self.gui[f"weights.{name}" + ("" if axis is None else f".{_AXES[axis]}")].min)
        value = 0.0 if float(log_value) <= lo + 1e-9 and name != "input" else None
        if value is None:
            value = _sig(10.0 ** float(log_value))
        with self._lock:
            if axis is None:
                self.settings.weights[name] = value
            else:
                self.settings.weights[name] = np.array(self.settings.weights[name], dtype=float)
                self.settings.weights[name][axis] = value
            self._changed()
        self.gui["weight_values"].content = self._weights_text()

    def _set_min_visible(self, n: int) -> None:
        with self._lock:
            self.settings.min_visible = n
            if self.settings.max_visible is not None and self.settings.max_visible < n:
                self.settings.max_visible = n
            self._changed()
        if self.settings.max_visible is not None and self.gui["max_visible"].value < n:
            self.gui["max_visible"].value = n
        self.gui["perception_values"].content = self._perception_text()

    def _set_max_visible(self) -> None:
        on = bool(self.gui["max_visible_on"].value)
        self.gui["max_visible"].disabled = not on
        n = int(self.gui["max_visible"].value)
        with self._lock:
            if on and n < self.settings.min_visible:
                n = self.settings.min_visible
            self.settings.max_visible = n if on else None
            self._changed()
        if on and int(self.gui["max_visible"].value) != n:
            self.gui["max_visible"].value = n
        self.gui["perception_values"].content = self._perception_text()

    def _toggle_pause(self) -> None:
        self.loop.paused = not self.loop.paused
        self.gui["pause"].label = "Resume" if self.loop.paused else "Pause"

    def _request_step(self) -> None:
        with self._lock:
            self._step_requests += 1

    def _request_reset(self) -> None:
        with self._lock:
            self._reset_requested = True

    def save(self, path: str | Path | None = None) -> Path:
        """Write the scenario with the tuned values (default: the path in the page's Save box)."""
        target = Path(path) if path is not None else Path(str(self.gui["save_path"].value))
        with self._lock:
            settings = self.settings.copy()
        try:
            out = save_tuned_scenario(self.base_scenario, settings, target)
        except (PcnmpcError, OSError) as exc:
            self.gui["save_message"].content = f"not saved: {exc}"
            raise
        self.gui["save_message"].content = f"saved {out}"
        return out

    # ------------------------------------------------------------------ the loop
    def _apply_pending(self, loop: ClosedLoop) -> None:
        """Between two control cycles (before a ``loop.step``): hand the page's changes to the
        controller."""
        with self._lock:
            pending, since = self._pending, self._pending_since
            self._pending = None
        if pending is not None:
            pending.apply(loop.controller)
            now = time.perf_counter()
            self.applied_at.append(now)
            self.apply_latency_s.append(now - since)

    def tuned_scenario(self) -> ScenarioConfig:
        """The scenario with the page's values (what reset and save fly)."""
        with self._lock:
            return self.settings.scenario(self.base_scenario)

    def tick(self, now: float | None = None) -> int:
        """One pass of the serving loop: requests (reset, step), the paced control cycles, the
        drawing that is due. Returns the control cycles run. ``now``: wall time (perf_counter)."""
        now = time.perf_counter() if now is None else now
        wall_dt, self._last_tick = max(0.0, now - self._last_tick), now
        with self._lock:
            steps, self._step_requests = self._step_requests, 0
            reset, self._reset_requested = self._reset_requested, False
            if reset:
                self._pending = None  # the new controller is built with the page's values
        loop = self.loop
        force = False
        if reset:
            loop.reset(self.tuned_scenario())
            self.scene.clear()
            self._plot_from = 0
            for d in self._plot.values():
                d.clear()
            self._rate.clear()
            force = True
        before = loop.cycles
        for _ in range(steps):
            self._apply_pending(loop)
            loop.step()
            force = True
        if not loop.paused and not loop.done:
            if self.speed > 0.0:
                self._apply_pending(loop)
                loop.step(min(wall_dt * self.speed, MAX_SIM_PER_TICK_S))
            else:  # as fast as it goes, drawing in between
                t_end = time.perf_counter() + TICK_S
                while not loop.done and time.perf_counter() < t_end:
                    self._apply_pending(loop)
                    loop.step()
        self._rate.append((time.perf_counter(), loop.cycles))
        self.publish(force=force)
        return loop.cycles - before

    def cycles_per_second(self) -> float:
        """Control cycles per wall second over the last ~2 s of serving."""
        if len(self._rate) < 2:
            return 0.0
        (w0, c0), (w1, c1) = self._rate[0], self._rate[-1]
        while len(self._rate) > 2 and w1 - self._rate[0][0] > 2.0:
            self._rate.popleft()
            w0, c0 = self._rate[0]
        return (c1 - c0) / (w1 - w0) if w1 > w0 else 0.0

    # ------------------------------------------------------------------ drawing
    def publish(self, force: bool = False) -> None:
        """Send what is due to the page (everything with ``force``)."""
        now = time.perf_counter()
        due = self._due
        loop = self.loop
        with self.server.atomic():
            if force or now >= due["scene"]:
                due["scene"] = now + SCENE_PERIOD_S
                self.scene.update(loop)
            if force or now >= due["image"]:
                due["image"] = now + IMAGE_PERIOD_S
                self.gui["camera"].image = camera_image(loop)
            if force or now >= due["plot"]:
                due["plot"] = now + PLOT_PERIOD_S
                self._update_plots()
                self.gui["status"].content = self._status_text()

    def _status_text(self) -> str:
        loop = self.loop
        if loop.crashed:
            state = f"crashed: {loop.crash_reason} (reset to fly again)"
        elif loop.done:
            state = "end of the scenario (reset to fly again)"
        elif loop.paused:
            state = "paused"
        else:
            state = "flying"
        rows = loop.log.rows
        vis = int(self._plot["vis"][-1]) if self._plot["vis"] else 0
        ms = rows["solve_us"][-1] / 1e3 if rows.get("solve_us") else 0.0
        return (
            f"**{loop.scenario.name}** ({loop.scenario.camera_mode} camera): {state}  \n"
            f"t = {loop.time:.2f} / {loop.scenario.duration:g} s, cycle {loop.cycles}, "
            f"{self.cycles_per_second():.0f} cycles/s  \n"
            f"in view {vis} (n_min {loop.controller.min_visible:g}), solve {ms:.2f} ms"
        )

    def _update_plots(self) -> None:
        loop = self.loop
        rows = loop.log.rows
        n = len(rows.get("t", ()))
        i0 = self._plot_from
        if n > i0:
            t = np.asarray(rows["t"][i0:n])
            P = np.asarray(rows["p_true"][i0:n])
            Q = np.asarray(rows["q_true"][i0:n])
            vis = true_visible_log(P, Q, *loop._vis_args, loop.marker_positions_true).sum(axis=1)
            p_ref = np.asarray(loop.reference(t)[0]).reshape(-1, 3)
            d = self._plot
            d["t"].extend(t.tolist())
            d["vis"].extend(vis.tolist())
            d["nmin"].extend(float(v) for v in rows["n_min"][i0:n])
            d["z"].extend(P[:, 2].tolist())
            d["zr"].extend(p_ref[:, 2].tolist())
            d["ms"].extend(v / 1e3 for v in rows["solve_us"][i0:n])
            self._plot_from = n
            t_min = d["t"][-1] - PLOT_WINDOW_S
            while d["t"] and d["t"][0] < t_min:
                for q in d.values():
                    q.popleft()
        d = self._plot
        if not d["t"]:
            return
        step = max(1, len(d["t"]) // 800)
        arr = {k: np.asarray(v, dtype=float)[::step] for k, v in d.items()}
        period = np.full_like(arr["t"], 1e3 * loop.control_period)
        self.gui["plot_visible"].data = (arr["t"], arr["vis"], arr["nmin"])
        self.gui["plot_z"].data = (arr["t"], arr["z"], arr["zr"])
        self.gui["plot_solver"].data = (arr["t"], arr["ms"], period)

    # ------------------------------------------------------------------ serving
    def serve(self, stop: threading.Event | None = None) -> None:
        """Tick until ``stop`` is set (or Ctrl-C, which propagates)."""
        while stop is None or not stop.is_set():
            t0 = time.perf_counter()
            self.tick(t0)
            time.sleep(max(0.0, TICK_S - (time.perf_counter() - t0)))

    def close(self) -> None:
        with contextlib.redirect_stdout(io.StringIO()):
            self.server.stop()
        close = getattr(self.loop.camera, "close", None)
        if close is not None:
            close()


def _resolve_scenario(name: str) -> Path:
    """A path, or the name of a bundled scenario (``fig2_lower``)."""
    path = Path(name)
    if path.exists():
        return path
    from ..resources import examples_dir

    try:
        bundled = examples_dir() / (name if name.endswith(".yaml") else f"{name}.yaml")
    except FileNotFoundError:
        return path
    return bundled if bundled.is_file() else path


def tune_cli(
    scenario: str,
    *,
    port: int = 8080,
    host: str = "127.0.0.1",
    camera: str | None = None,
    speed: float = 1.0,
) -> int:
    """``pcnmpc tune``: serve the page until Ctrl-C (one line, exit 0); a port in use: exit 2."""
    try:
        import viser  # noqa: F401
    except ImportError:
        print("error: pcnmpc tune needs the ui extra: pip install 'pcnmpc[ui]'", file=sys.stderr)
        return EXIT_USER_ERROR
    if not 0 < port < 65536:
        print(f"error: --port must be in 1..65535, got {port}", file=sys.stderr)
        return EXIT_USER_ERROR
    sc = load_scenario(_resolve_scenario(scenario))
    try:
        app = TuneApp(sc, camera_mode=camera, speed=speed, host=host, port=port)
    except PortInUseError as exc:
        print(f"error: {exc}", file=sys.stderr)
        return EXIT_USER_ERROR
    shown = "localhost" if host in ("127.0.0.1", "localhost", "::1", "0.0.0.0", "::") else host
    print(f"http://{shown}:{app.port}", flush=True)
    try:
        app.serve()
    except KeyboardInterrupt:
        print("stopped", file=sys.stderr, flush=True)
    finally:
        app.close()
    return 0
