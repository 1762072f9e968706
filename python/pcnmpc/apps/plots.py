"""Figures of a run (as the paper's) and of a run against its baseline.

``plot_run`` writes, into the run's folder:

- ``trajectory.png``: (x, y) with z as a colour gradient, the dashed reference, start and end, the
  markers (the paper's presentation);
- ``position.png``: x, y and z against time with their reference (z on its own panel);
- ``attitude.png``: roll, pitch and yaw with their references (the OCP's orientation reference is
  level at the reference yaw);
- ``thrusts.png``: every propeller's thrust with its bounds, and how long each sat on a bound;
- ``visibility.png``: per marker id, when it was truly in view and when it was detected; the number
  truly in view against the ``n_min`` (and ``n_max``) in force at each step;
- ``estimation.png``: position and attitude errors per axis with the filter's +-3 sigma;
- ``solver.png``: prepare and feedback times against the control period (overruns flagged), QP
  iterations, QP failures and fallbacks;
- ``overview.png``: the paper's Fig. 3 layout: (x, y), roll/pitch and all thrusts with bounds.

``plot_comparison`` draws a run against its baseline (the same controller without the perception
terms): (x, y), markers in view against ``n_min``, x/y/z against time, and with ``attitude=True``
roll/pitch and the run's thrusts (Fig. 3). The ``*_series`` / ``*_bands`` / ``visibility_raster``
functions prepare the data behind the panels (tested on their own).

Times are seconds, positions metres, angles degrees, thrusts newtons, solver times milliseconds.
"""

from __future__ import annotations

import os
from pathlib import Path
from typing import Any

import numpy as np

os.environ.setdefault("MPLBACKEND", "Agg")

__all__ = [
    "attitude_series",
    "bound_time",
    "estimation_bands",
    "plot_comparison",
    "plot_run",
    "roll_pitch_deg",
    "roll_pitch_yaw_deg",
    "solver_series",
    "visibility_raster",
]

# One style per role, the same in every figure.
REF = {"color": "tab:orange", "ls": "--", "lw": 1.6, "zorder": 2}
RUN = {"color": "tab:blue", "ls": "-", "lw": 1.6, "zorder": 3}
# The baseline follows its reference closely: a dark dash-dot drawn ABOVE the reference line.
BASE = {"color": "0.1", "ls": "-.", "lw": 1.3, "zorder": 4}
NMIN = {"color": "tab:red", "ls": "--", "lw": 1.4, "zorder": 5}
DPI = 130
BOUND_TOL_N = 0.02  # a thrust this close to a bound counts as on it (the QP stays interior)
THRUST_LEGEND = f"propeller (time within\n{BOUND_TOL_N:g} N of a bound)"


def _plt() -> Any:
    import matplotlib

    matplotlib.use("Agg", force=True)
    import matplotlib.pyplot as plt

    return plt


# ----------------------------------------------------------------------------- data behind panels
def roll_pitch_yaw_deg(q: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Roll, pitch and yaw (ZYX Euler angles, ``R = Rz(yaw) Ry(pitch) Rx(roll)``) of quaternions
    [w, x, y, z] from body to world, degrees; yaw unwrapped over time."""
    q = np.atleast_2d(np.asarray(q, dtype=float))
    w, x, y, z = q.T
    roll = np.arctan2(2 * (w * x + y * z), 1 - 2 * (x * x + y * y))
    pitch = np.arcsin(np.clip(2 * (w * y - z * x), -1.0, 1.0))
    yaw = np.unwrap(np.arctan2(2 * (w * z + x * y), 1 - 2 * (y * y + z * z)))
    return np.degrees(roll), np.degrees(pitch), np.degrees(yaw)


def roll_pitch_deg(q: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Roll and pitch (ZYX Euler angles) of quaternions [w, x, y, z], degrees."""
    roll, pitch, _ = roll_pitch_yaw_deg(q)
    return roll, pitch


def attitude_series(log: dict[str, np.ndarray]) -> dict[str, np.ndarray]:
    """Roll, pitch, yaw of the vehicle and their references (deg). The OCP's orientation reference
    is the yaw of the reference with zero roll and pitch (``control/reference.py``)."""
    roll, pitch, yaw = roll_pitch_yaw_deg(log["q_true"])
    n = len(roll)
    yaw_ref = np.degrees(np.unwrap(np.asarray(log.get("yaw_ref", np.zeros(n)), dtype=float)))
    # Same branch for the vehicle's yaw as for its reference (both unwrapped).
    if n:
        yaw = yaw - 360.0 * np.round((yaw[0] - yaw_ref[0]) / 360.0)
    return {
        "roll": roll,
        "pitch": pitch,
        "yaw": yaw,
        "roll_ref": np.zeros(n),
        "pitch_ref": np.zeros(n),
        "yaw_ref": yaw_ref,
    }


def _log_rotvec(q: np.ndarray) -> np.ndarray:
    """Rotation vectors (n, 3) of unit quaternions [w, x, y, z] (shortest rotation)."""
    q = np.atleast_2d(np.asarray(q, dtype=float))
    q = q * np.where(q[:, :1] < 0, -1.0, 1.0)
    v = q[:, 1:]
    s = np.linalg.norm(v, axis=1)
    ang = 2.0 * np.arctan2(s, q[:, 0])
    scale = np.where(s > 1e-12, ang / np.maximum(s, 1e-300), 2.0)
    return v * scale[:, None]


def estimation_bands(log: dict[str, np.ndarray]) -> dict[str, np.ndarray]:
    """Estimation errors per axis and the filter's 3 sigma.

    ``p_err`` (m, world axes) = p_est - p_true with ``p_3sigma`` = 3 * ``p_est_std_xyz``;
    ``theta_err`` (deg, body axes) = Log(q_est^-1 q_true) (the filter's local perturbation) with
    ``theta_3sigma`` = 3 * ``theta_est_std_deg``. Logs that hold only the RMS ``p_est_std`` use it on
    every axis; no attitude std gives NaN bands.
    """
    from ..rotations import quat_multiply

    p_err = np.asarray(log["p_est"], float) - np.asarray(log["p_true"], float)
    n = len(p_err)
    if "p_est_std_xyz" in log:
        p_std = np.asarray(log["p_est_std_xyz"], float).reshape(n, 3)
    else:
        p_std = np.repeat(
            np.asarray(log.get("p_est_std", np.full(n, np.nan)), float)[:, None], 3, 1
        )
    qe = np.asarray(log["q_est"], float)
    qe_inv = qe * np.array([1.0, -1.0, -1.0, -1.0])
    dq = np.array(
        [quat_multiply(a, b) for a, b in zip(qe_inv, np.asarray(log["q_true"]), strict=True)]
    )
    theta_err = np.degrees(_log_rotvec(dq)) if n else np.zeros((0, 3))
    th_std = np.asarray(log.get("theta_est_std_deg", np.full((n, 3), np.nan)), float).reshape(n, 3)
    return {
        "p_err": p_err,
        "p_3sigma": 3.0 * p_std,
        "theta_err": theta_err,
        "theta_3sigma": 3.0 * th_std,
    }


def visibility_raster(log: dict[str, np.ndarray]) -> dict[str, np.ndarray]:
    """Per marker (rows, in the scenario's order): ``in_view`` (truly in the FoV and in front, the
    ground truth of the metrics) and ``detected`` (in the latest camera frame), each (m, n_times)."""
    ids = np.asarray(log.get("marker_ids", np.zeros(0, int)), dtype=int)
    n = len(log["t"])
    in_view = np.asarray(log.get("visible_mask", np.zeros((n, len(ids)), bool)), bool).T
    detected = np.asarray(log.get("detected_mask", np.zeros((n, len(ids)), bool)), bool).T
    return {"ids": ids, "in_view": in_view, "detected": detected}


def _period_s(log: dict[str, np.ndarray]) -> float:
    t = np.asarray(log["t"], float)
    return float(np.median(np.diff(t))) if len(t) > 1 else float("nan")


def solver_series(log: dict[str, np.ndarray]) -> dict[str, Any]:
    """Solver times (ms), the control period (ms), QP iterations and the flagged cycles.

    ``overrun``: prepare + feedback longer than the control period; ``failed``: the QP did not
    solve; ``fallback``: the command came from the previous plan (or hover), not this QP.
    """
    n = len(log["t"])
    total = np.asarray(log["solve_us"], float) / 1000.0
    prepare = np.asarray(log.get("prepare_us", np.full(n, np.nan)), float) / 1000.0
    feedback = np.asarray(log.get("feedback_us", np.full(n, np.nan)), float) / 1000.0
    period = 1000.0 * _period_s(log)
    ok = np.asarray(log.get("qp_ok", np.ones(n, bool)), bool)
    return {
        "prepare_ms": prepare,
        "feedback_ms": feedback,
        "total_ms": total,
        "period_ms": period,
        "iterations": np.asarray(log.get("qp_iterations", np.zeros(n)), float),
        "overrun": total > period,
        "failed": ~ok,
        "fallback": np.asarray(log.get("fallback", np.zeros(n, bool)), bool),
    }


def bound_time(thrust: np.ndarray, bound: float, dt: float, tol: float = 0.02) -> np.ndarray:
    """Seconds each propeller spent within ``tol`` N of ``bound``."""
    thrust = np.asarray(thrust, float)
    return np.sum(np.abs(thrust - bound) <= tol, axis=0) * dt


def _n_min_series(log: dict[str, np.ndarray], default: float | None) -> np.ndarray | None:
    n = len(log["t"])
    if "n_min" in log and np.shape(log["n_min"]) == (n,):
        return np.asarray(log["n_min"], float)
    return None if default is None else np.full(n, float(default))


def _runs(mask: np.ndarray, t: np.ndarray, dt: float) -> list[tuple[float, float]]:
    """(start, width) of the runs of True in ``mask`` (each sample holds for ``dt``)."""
    m = np.concatenate([[False], np.asarray(mask, bool), [False]])
    d = np.diff(m.astype(int))
    starts, ends = np.flatnonzero(d == 1), np.flatnonzero(d == -1)
    return [(float(t[a]), float(t[b - 1] - t[a] + dt)) for a, b in zip(starts, ends, strict=True)]


# ----------------------------------------------------------------------------- drawing helpers
def _save(fig: Any, path: Path) -> None:
    from ..io import atomic_write

    def write(fh: Any) -> None:
        fig.savefig(fh, format="png", dpi=DPI)

    atomic_write(path, write)
    _plt().close(fig)


def _figure(w: float, h: float, **kw: Any) -> Any:
    return _plt().figure(figsize=(w, h), layout="constrained", **kw)


def _title(summary: dict[str, Any]) -> str:
    on = "on" if summary.get("perception", True) else "off: the baseline"
    return f"{summary.get('scenario', '')} ({summary.get('platform', '')}, perception {on})"


def _xy_panel(
    ax: Any,
    run: dict[str, np.ndarray],
    baseline: dict[str, np.ndarray] | None = None,
    *,
    cbar_fig: Any = None,
    cbar_label: str = "z [m]",
) -> None:
    """The paper's presentation: (x, y) with z as colour, dashed reference, start circle, end star,
    markers as black squares with their ids."""
    from matplotlib.collections import LineCollection

    ref = run["p_ref"]
    ax.plot(ref[:, 0], ref[:, 1], label="reference", **REF)
    p = run["p_true"]
    pts = p[:, :2].reshape(-1, 1, 2)
    lc = LineCollection(
        np.concatenate([pts[:-1], pts[1:]], axis=1), cmap="viridis", linewidths=2.6, zorder=3
    )
    lc.set_array(p[:-1, 2])
    ax.add_collection(lc)
    # A proxy for the legend (a LineCollection shows as a grey bar).
    ax.plot(
        [],
        [],
        color=_plt().get_cmap("viridis")(0.6),
        lw=2.6,
        label="perception on (z: colour)" if baseline is not None else "vehicle (z: colour)",
    )
    extra = []
    if baseline is not None:
        b = baseline["p_true"]
        ax.plot(b[:, 0], b[:, 1], label="baseline (perception off)", **BASE)
        ax.plot(*b[-1, :2], "X", ms=8, color="0.1", zorder=6, label="baseline end")
        extra.append(b[:, :2])
    ax.plot(*p[0, :2], "o", ms=10, mfc="none", mec="tab:red", mew=2, zorder=6, label="start")
    ax.plot(*p[-1, :2], "*", ms=15, color="tab:red", mec="k", mew=0.5, zorder=6, label="end")
    m = run.get("marker_positions")
    if m is not None and len(m):
        ax.scatter(
            m[:, 0], m[:, 1], marker="s", s=45, color="black", zorder=5, label="markers (z = 0)"
        )
        for mid, pos in zip(run.get("marker_ids", []), m, strict=False):
            ax.annotate(
                str(int(mid)),
                pos[:2],
                textcoords="offset points",
                xytext=(5, 4),
                fontsize=8,
                color="0.2",
            )
        extra.append(m[:, :2])
    allp = np.concatenate([p[:, :2], ref[:, :2], *extra])
    lo, hi = allp.min(axis=0), allp.max(axis=0)
    pad = 0.08 * max(1.0, float((hi - lo).max()))
    ax.set_xlim(lo[0] - pad, hi[0] + pad)
    ax.set_ylim(lo[1] - pad, hi[1] + pad)
    ax.set_aspect("equal", adjustable="box")
    ax.set_xlabel("x [m]")
    ax.set_ylabel("y [m]")
    ax.grid(alpha=0.3)
    if cbar_fig is not None:
        cbar_fig.colorbar(lc, ax=ax, label=cbar_label, shrink=0.9, pad=0.01)


def _xy_aspect(log: dict[str, np.ndarray]) -> float:
    """y span / x span of the (x, y) panel's data (path, reference, markers)."""
    m = np.asarray(log.get("marker_positions", np.zeros((0, 3))), float).reshape(-1, 3)
    p = np.concatenate([log["p_true"][:, :2], log["p_ref"][:, :2], m[:, :2]])
    span = np.maximum(p.max(axis=0) - p.min(axis=0), 0.5)
    return float(span[1] / span[0])


def _xy_height(log: dict[str, np.ndarray], width: float) -> float:
    """Figure height (inches) for an equal-aspect (x, y) panel ``width`` inches wide, plus room for
    the title and the legend below."""
    return float(np.clip(width * _xy_aspect(log) + 1.8, 3.8, 9.0))


def _mark_changes(ax: Any, summary: dict[str, Any] | None, *, text: bool = True) -> None:
    """Vertical lines where a setting was changed during the run (on_control, a tuning page), with
    the new values written above the axes."""
    if not summary:
        return
    changes = summary.get("settings_changes") or {}
    at: dict[float, list[str]] = {}
    for k, lst in changes.items():
        for t, v in lst:
            name = k.removeprefix("weight_")
            if isinstance(v, str):
                val = v
            elif isinstance(v, (int, float)):
                val = f"{v:g}"
            else:
                val = "[" + ", ".join(f"{x:g}" for x in v) + "]"
            at.setdefault(float(t), []).append(f"{name} = {val}")
    for t, labels in sorted(at.items()):
        ax.axvline(t, color="tab:purple", lw=1.0, ls=":", zorder=1)
        if text:
            ax.annotate(
                ", ".join(labels),
                (t, 1.0),
                xycoords=("data", "axes fraction"),
                xytext=(0, 2),
                textcoords="offset points",
                va="bottom",
                ha="center",
                fontsize=7,
                color="tab:purple",
            )


def _legend_right(ax: Any, **kw: Any) -> None:
    ax.legend(
        loc="upper left",
        bbox_to_anchor=(1.01, 1.0),
        borderaxespad=0.0,
        fontsize=8,
        title_fontsize=8,
        **kw,
    )


def _position_axes(
    axs: Any,
    run: dict[str, np.ndarray],
    baseline: dict[str, np.ndarray] | None = None,
) -> None:
    t = run["t"]
    for i, c in enumerate("xyz"):
        ax = axs[i]
        ax.plot(t, run["p_ref"][:, i], label="reference", **REF)
        ax.plot(t, run["p_true"][:, i], label="perception on" if baseline is not None else c, **RUN)
        if baseline is not None:
            ax.plot(baseline["t"], baseline["p_true"][:, i], label="baseline", **BASE)
        ax.set_ylabel(f"{c} [m]")
        ax.grid(alpha=0.3)
    axs[-1].set_xlabel("t [s]")


def _roll_pitch_axes(
    ax: Any, run: dict[str, np.ndarray], baseline: dict[str, np.ndarray] | None
) -> None:
    a = attitude_series(run)
    t = run["t"]
    ax.axhline(0.0, label="reference (level)", **REF)
    ax.plot(t, a["roll"], color="tab:blue", lw=1.4, label="roll", zorder=3)
    ax.plot(t, a["pitch"], color="tab:green", lw=1.4, label="pitch", zorder=3)
    if baseline is not None:
        b = attitude_series(baseline)
        ax.plot(
            baseline["t"],
            b["roll"],
            color="tab:blue",
            ls=":",
            lw=1.1,
            label="roll, baseline",
            zorder=4,
        )
        ax.plot(
            baseline["t"],
            b["pitch"],
            color="tab:green",
            ls=":",
            lw=1.1,
            label="pitch, baseline",
            zorder=4,
        )
    ax.set_ylabel("angle [deg]")
    ax.set_xlabel("t [s]")
    ax.grid(alpha=0.3)


def _thrust_axes(ax: Any, log: dict[str, np.ndarray], bounds: tuple[float, float] | None) -> None:
    t = log["t"]
    thr = np.asarray(log["thrust_true"], float)
    dt = _period_s(log)
    cmap = _plt().get_cmap("tab10")
    lo_t = bound_time(thr, bounds[0], dt, BOUND_TOL_N) if bounds else np.zeros(thr.shape[1])
    hi_t = bound_time(thr, bounds[1], dt, BOUND_TOL_N) if bounds else np.zeros(thr.shape[1])
    for i in range(thr.shape[1]):
        note = []
        if lo_t[i] > 0:
            note.append(f"{lo_t[i]:.2f} s at min")  # of the true (lagging) thrust
        if hi_t[i] > 0:
            note.append(f"{hi_t[i]:.2f} s at max")
        label = f"$\\gamma_{i + 1}$" + (f" ({', '.join(note)})" if note else "")
        # Opposite propellers often carry the same thrust: dashes keep the second one visible.
        ls = "-" if i < (thr.shape[1] + 1) // 2 else (0, (4, 2))
        ax.plot(t, thr[:, i], lw=1.3, color=cmap(i), ls=ls, label=label)
    if bounds:
        for b, name in zip(bounds, ("min", "max"), strict=True):
            ax.axhline(b, color="k", ls=":", lw=1.2, zorder=1)
            ax.annotate(
                f"{name} {b:g} N",
                (1.0, b),
                xycoords=("axes fraction", "data"),
                xytext=(-3, 3 if name == "min" else -3),
                textcoords="offset points",
                ha="right",
                va="bottom" if name == "min" else "top",
                fontsize=7,
            )
        span = bounds[1] - bounds[0]
        ax.set_ylim(bounds[0] - 0.06 * span, bounds[1] + 0.06 * span)
    ax.set_xlabel("t [s]")
    ax.set_ylabel("thrust [N]")
    ax.grid(alpha=0.3)


def _count_axes(
    ax: Any,
    run: dict[str, np.ndarray],
    baseline: dict[str, np.ndarray] | None,
    n_min: np.ndarray | None,
    n_max: np.ndarray | None = None,
    *,
    detected: bool = False,
) -> None:
    t = run["t"]
    vis = np.asarray(run["visible_count"])
    lab = "perception on" if baseline is not None else "truly in view"
    ax.step(t, vis, where="post", label=lab, **RUN)
    if detected and "detected_mask" in run:
        ax.step(
            t,
            run["detected_mask"].sum(axis=1),
            where="post",
            color="tab:cyan",
            lw=0.9,
            label="detected",
            zorder=3,
        )
    if baseline is not None:
        ax.step(baseline["t"], baseline["visible_count"], where="post", label="baseline", **BASE)
    if n_min is not None:
        off = "perception_on" in run and not np.asarray(run["perception_on"], bool).any()
        label = "$n_{min}$ (not enforced: perception off)" if off else "$n_{min}$ in force"
        ax.step(t, n_min, where="post", label=label, **NMIN)
        # The zone the constraint forbids, so a count sitting on n_min still reads as "at the limit".
        ax.fill_between(t, -1.0, n_min, step="post", color="tab:red", alpha=0.07, lw=0, zorder=1)
        below = vis < n_min
        if below.any() and baseline is None:
            ax.fill_between(
                t,
                0,
                1,
                where=below,
                step="post",
                color="tab:red",
                alpha=0.12,
                transform=ax.get_xaxis_transform(),
                label="below $n_{min}$",
            )
    if n_max is not None and np.isfinite(n_max).any():
        ax.step(
            t,
            np.where(np.isfinite(n_max), n_max, np.nan),
            where="post",
            color="tab:red",
            ls=":",
            lw=1.2,
            label="$n_{max}$",
        )
    top = max(
        int(np.max(vis)) if len(vis) else 0,
        int(np.nanmax(n_min)) if n_min is not None and len(n_min) else 0,
    )
    if baseline is not None and len(baseline["visible_count"]):
        top = max(top, int(np.max(baseline["visible_count"])))
    ax.set_ylim(-0.2, top + 0.8)
    ax.yaxis.set_major_locator(_plt().MaxNLocator(integer=True))
    ax.set_ylabel("markers in view")
    ax.set_xlabel("t [s]")
    ax.grid(alpha=0.3)


# ----------------------------------------------------------------------------- one run
def plot_run(log: dict[str, np.ndarray], summary: dict[str, Any], out_dir: Path) -> list[Path]:
    """Write the figures of one run into ``out_dir``; returns their paths."""
    out_dir = Path(out_dir)
    out_dir.mkdir(parents=True, exist_ok=True)
    if len(log.get("t", ())) < 2:
        return []
    title = _title(summary)
    bounds = summary.get("thrust_bounds")
    bounds = (float(bounds[0]), float(bounds[1])) if bounds else None
    paths: list[Path] = []

    def save(fig: Any, name: str) -> None:
        paths.append(out_dir / name)
        _save(fig, paths[-1])

    fig = _figure(8.5, _xy_height(log, 6.8))
    ax = fig.add_subplot()
    _xy_panel(ax, log, cbar_fig=fig)
    ax.set_title(title, fontsize=10)
    fig.legend(
        loc="outside lower center", ncols=3, fontsize=8, handles=ax.get_legend_handles_labels()[0]
    )
    save(fig, "trajectory.png")

    fig = _figure(8, 6.4)
    axs = fig.subplots(3, 1, sharex=True)
    _position_axes(axs, log)
    for ax in axs:
        _mark_changes(ax, summary, text=ax is axs[0])
    h, lab = axs[0].get_legend_handles_labels()
    fig.legend(
        h[:2], ["reference", "vehicle (truth)"], loc="outside lower center", ncols=2, fontsize=8
    )
    fig.suptitle(f"position, {title}", fontsize=10, x=0.02, ha="left")
    save(fig, "position.png")

    fig = _figure(8, 6.4)
    axs = fig.subplots(3, 1, sharex=True)
    a = attitude_series(log)
    t = log["t"]
    for ax, k in zip(axs, ("roll", "pitch", "yaw"), strict=True):
        ax.plot(t, a[f"{k}_ref"], **REF)
        ax.plot(t, a[k], **RUN)
        ax.set_ylabel(f"{k} [deg]")
        ax.grid(alpha=0.3)
    axs[-1].set_xlabel("t [s]")
    fig.legend(
        axs[0].get_lines()[:2],
        ["reference (level at the reference yaw)", "vehicle (truth)"],
        loc="outside lower center",
        ncols=2,
        fontsize=8,
    )
    fig.suptitle(f"attitude (ZYX), {title}", fontsize=10, x=0.02, ha="left")
    save(fig, "attitude.png")

    fig = _figure(9, 4)
    ax = fig.add_subplot()
    _thrust_axes(ax, log, bounds)
    _legend_right(ax, title=THRUST_LEGEND)
    ax.set_title(f"propeller thrusts and their bounds, {title}", fontsize=10)
    save(fig, "thrusts.png")

    save(_visibility_figure(log, summary, title), "visibility.png")
    save(_estimation_figure(log, title), "estimation.png")
    save(_solver_figure(log, title), "solver.png")
    save(_overview_figure(log, None, bounds, title), "overview.png")
    return paths


def _visibility_figure(log: dict[str, np.ndarray], summary: dict[str, Any], title: str) -> Any:
    r = visibility_raster(log)
    t = log["t"]
    dt = _period_s(log)
    m = len(r["ids"])
    fig = _figure(9, 2.4 + 0.32 * max(m, 3))
    axs = fig.subplots(2, 1, sharex=True, height_ratios=[max(m, 2) * 0.32, 2.2])
    ax = axs[0]
    for row in range(m):
        y = m - 1 - row  # first marker on top
        ax.broken_barh(
            _runs(r["in_view"][row], t, dt), (y - 0.4, 0.8), color="tab:green", alpha=0.35, lw=0
        )
        ax.broken_barh(_runs(r["detected"][row], t, dt), (y - 0.15, 0.3), color="k", lw=0)
    ax.set_yticks(range(m), [f"id {int(i)}" for i in r["ids"][::-1]])
    ax.set_ylim(-0.6, m - 0.4)
    ax.set_xlim(t[0], t[-1] + dt)
    ax.grid(alpha=0.3, axis="x")
    from matplotlib.patches import Patch

    ax.legend(
        handles=[
            Patch(color="tab:green", alpha=0.35, label="truly in view"),
            Patch(color="k", label="detected (latest frame)"),
        ],
        loc="upper left",
        bbox_to_anchor=(1.01, 1.0),
        borderaxespad=0.0,
        fontsize=8,
    )
    fig.suptitle(f"markers in view, {title}", fontsize=10, x=0.02, ha="left")
    n_min = _n_min_series(log, summary.get("n_min"))
    n_max = np.asarray(log["n_max"], float) if "n_max" in log else None
    _count_axes(axs[1], log, None, n_min, n_max, detected=True)
    _mark_changes(axs[0], summary)
    _mark_changes(axs[1], summary, text=False)
    _legend_right(axs[1])
    return fig


def _estimation_figure(log: dict[str, np.ndarray], title: str) -> Any:
    b = estimation_bands(log)
    t = log["t"]
    fig = _figure(11, 5.2)
    axs = fig.subplots(2, 3, sharex=True)
    for i, c in enumerate("xyz"):
        ax = axs[0, i]
        s = 100 * b["p_3sigma"][:, i]
        ax.fill_between(
            t, -s, s, color="tab:blue", alpha=0.18, lw=0, label="$\\pm 3\\sigma$ (filter)"
        )
        ax.plot(t, 100 * b["p_err"][:, i], color="tab:blue", lw=1.0, label="error")
        ax.set_title(f"position {c}", fontsize=9)
        ax.set_ylabel("est. - true [cm]")
        ax.grid(alpha=0.3)
        ax = axs[1, i]
        s = b["theta_3sigma"][:, i]
        ax.fill_between(
            t, -s, s, color="tab:green", alpha=0.18, lw=0, label="$\\pm 3\\sigma$ (filter)"
        )
        ax.plot(t, b["theta_err"][:, i], color="tab:green", lw=1.0, label="error")
        ax.set_title(f"attitude about body {c}", fontsize=9)
        ax.set_ylabel("Log($q_{est}^{-1} q$) [deg]")
        ax.set_xlabel("t [s]")
        ax.grid(alpha=0.3)
    h0, l0 = axs[0, 0].get_legend_handles_labels()
    h1, l1 = axs[1, 0].get_legend_handles_labels()
    fig.legend(
        h0 + h1,
        [
            "position: $\\pm 3\\sigma$ of the filter",
            "position error",
            "attitude: $\\pm 3\\sigma$",
            "attitude error",
        ],
        loc="outside lower center",
        ncols=4,
        fontsize=8,
    )
    frac = _inside_fraction(b)
    fig.suptitle(
        f"estimation errors with the filter's $\\pm 3\\sigma$, {title}; inside the band: position "
        f"{frac[0]:.1%}, attitude {frac[1]:.1%}",
        fontsize=10,
        x=0.02,
        ha="left",
    )
    return fig


def _inside_fraction(b: dict[str, np.ndarray]) -> tuple[float, float]:
    out = []
    for e, s in (("p_err", "p_3sigma"), ("theta_err", "theta_3sigma")):
        ok = np.isfinite(b[s])
        out.append(float(np.mean(np.abs(b[e][ok]) <= b[s][ok])) if ok.any() else float("nan"))
    return out[0], out[1]


def _solver_figure(log: dict[str, np.ndarray], title: str) -> Any:
    s = solver_series(log)
    t = log["t"]
    fig = _figure(9, 5.4)
    axs = fig.subplots(2, 1, sharex=True, height_ratios=[2.2, 1])
    ax = axs[0]
    ax.plot(t, s["prepare_ms"], color="tab:blue", lw=0.8, label="prepare (before the state)")
    ax.plot(t, s["feedback_ms"], color="tab:green", lw=0.8, label="feedback (state to command)")
    ax.plot(t, s["total_ms"], color="0.3", lw=0.6, alpha=0.7, label="prepare + feedback")
    ax.axhline(
        s["period_ms"],
        color="tab:red",
        ls="--",
        lw=1.2,
        label=f"control period {s['period_ms']:.3g} ms",
    )
    ax.set_yscale("log")
    ov = s["overrun"]
    if ov.any():
        ax.plot(
            t[ov],
            s["total_ms"][ov],
            "v",
            color="tab:red",
            ms=7,
            label=f"over the period ({int(ov.sum())})",
        )
    k = int(np.argmax(s["total_ms"]))
    ax.annotate(
        f"max {s['total_ms'][k]:.2f} ms at {t[k]:.2f} s",
        (t[k], s["total_ms"][k]),
        xytext=(6, 4) if t[k] < 0.5 * (t[0] + t[-1]) else (-6, 4),
        textcoords="offset points",
        ha="left" if t[k] < 0.5 * (t[0] + t[-1]) else "right",
        fontsize=8,
        color="tab:red" if ov[k] else "0.2",
    )
    lo = np.nanmin(np.concatenate([s["prepare_ms"], s["feedback_ms"], s["total_ms"]]))
    hi = max(float(np.nanmax(s["total_ms"])), s["period_ms"])
    ax.set_ylim(max(lo / 2.0, 1e-3), hi * 3.0)
    ax.set_ylabel("wall time [ms] (log)")
    ax.grid(alpha=0.3, which="both")
    ax.set_title(
        f"solver, {title}: median prepare {np.nanmedian(s['prepare_ms']):.2f} ms, feedback "
        f"{np.nanmedian(s['feedback_ms']):.2f} ms",
        fontsize=10,
    )
    _legend_right(ax)
    ax = axs[1]
    ax.step(t, s["iterations"], where="post", color="0.2", lw=0.8, label="QP iterations")
    top = max(float(np.max(s["iterations"])), 1.0)
    for mask, mk, col, lab in (
        (s["failed"], "x", "tab:red", "QP not solved"),
        (s["fallback"], "|", "tab:purple", "fallback command"),
    ):
        ax.plot(
            t[mask],
            np.full(int(mask.sum()), top * 1.15),
            mk,
            color=col,
            ms=8,
            label=f"{lab} ({int(mask.sum())})",
        )
    ax.set_ylim(0, top * 1.3)
    ax.set_ylabel("iterations")
    ax.set_xlabel("t [s]")
    ax.grid(alpha=0.3)
    _legend_right(ax)
    return fig


def _overview_figure(
    run: dict[str, np.ndarray],
    baseline: dict[str, np.ndarray] | None,
    bounds: tuple[float, float] | None,
    title: str,
) -> Any:
    """The paper's Fig. 3: (x, y) above, roll/pitch and the thrusts with their bounds below."""
    fig = _figure(10, 8.2)
    gs = fig.add_gridspec(3, 1, height_ratios=[1.5, 1, 1])
    ax = fig.add_subplot(gs[0])
    _xy_panel(ax, run, baseline, cbar_fig=fig)
    _legend_right(ax)
    ax.set_title(title, fontsize=10)
    ax1 = fig.add_subplot(gs[1])
    _roll_pitch_axes(ax1, run, baseline)
    _legend_right(ax1)
    ax2 = fig.add_subplot(gs[2], sharex=ax1)
    _thrust_axes(ax2, run, bounds)
    _legend_right(ax2, title=THRUST_LEGEND)
    return fig


# ----------------------------------------------------------------------------- run vs baseline
def plot_comparison(
    run: dict[str, np.ndarray],
    baseline: dict[str, np.ndarray],
    out_path: Path,
    *,
    title: str = "",
    n_min: int | None = None,
    attitude: bool = False,
    thrust_bounds: tuple[float, float] | None = None,
) -> Path:
    """A run against its baseline: (x, y) with z as colour, markers in view against the ``n_min``
    in force (the run's per-step log, else ``n_min``), x/y/z against time with the reference; with
    ``attitude`` also roll/pitch of both and the run's thrusts with ``thrust_bounds`` (Fig. 3)."""
    square = _xy_aspect(run) > 0.6 and not attitude
    if square:
        # A path that fills the plane (Fig. 4): the (x, y) panel tall on the left, every time
        # series in one column on the right, sharing the time axis.
        fig = _figure(14, 7.8)
        gs = fig.add_gridspec(4, 2, width_ratios=[1.25, 1])
        ax = fig.add_subplot(gs[:, 0])
        axc = fig.add_subplot(gs[0, 1])
        axs = [fig.add_subplot(gs[i, 1], sharex=axc) for i in (1, 2, 3)]
    else:
        rows = 3 if attitude else 2
        fig = _figure(13, 8.6 if attitude else 6.6)
        gs = fig.add_gridspec(rows, 3, height_ratios=[1.6, 1, 1.1][:rows])
        ax = fig.add_subplot(gs[0, :2])
        axc = fig.add_subplot(gs[0, 2])
        axs = [fig.add_subplot(gs[1, i]) for i in range(3)]
        for a in axs[1:]:
            a.sharex(axs[0])
    _xy_panel(ax, run, baseline, cbar_fig=fig, cbar_label="z [m] (perception on)")
    fig.suptitle(title, fontsize=11, x=0.01, ha="left")
    handles, labels = ax.get_legend_handles_labels()
    _count_axes(axc, run, baseline, _n_min_series(run, n_min))
    axc.set_title("markers truly in view", fontsize=9)
    for h, lab in zip(*axc.get_legend_handles_labels(), strict=True):
        if lab not in ("perception on", "baseline"):
            handles.append(h)
            labels.append(lab)
    _position_axes(axs, run, baseline)
    if square:
        for a in [axc, *axs[:-1]]:
            a.tick_params(labelbottom=False)
            a.set_xlabel("")
    else:
        for a in axs:
            a.set_xlabel("t [s]")
    if attitude:
        ax1 = fig.add_subplot(gs[2, 0])
        _roll_pitch_axes(ax1, run, baseline)
        ax1.set_title("roll and pitch (reference: level)", fontsize=9)
        lines = ax1.get_lines()
        handles += lines[1:]
        labels += ["roll", "pitch", "roll, baseline", "pitch, baseline"][: len(lines) - 1]
        ax2 = fig.add_subplot(gs[2, 1:], sharex=ax1)
        _thrust_axes(ax2, run, thrust_bounds)
        ax2.set_title("propeller thrusts, perception on", fontsize=9)
        _legend_right(ax2, ncols=1, title=THRUST_LEGEND)
    fig.legend(handles, labels, loc="outside lower center", ncols=min(len(labels), 6), fontsize=8)
    out_path = Path(out_path)
    out_path.parent.mkdir(parents=True, exist_ok=True)
    _save(fig, out_path)
    return out_path
