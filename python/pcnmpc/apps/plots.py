"""Figures of a run (as the paper's) and of a run against its baseline.

``plot_run`` writes ``trajectory.png`` (x, y with z as a colour gradient, the reference dashed, start
and end marked, markers as squares), ``thrusts.png`` (every propeller with its bounds),
``attitude.png`` (roll and pitch), ``visibility.png`` (true number of markers in view with ``n_min``),
``estimation.png`` (estimation errors) and ``solver.png`` (solver time per cycle).
"""

from __future__ import annotations

import os
from pathlib import Path
from typing import Any

import numpy as np

os.environ.setdefault("MPLBACKEND", "Agg")

__all__ = ["plot_comparison", "plot_run", "roll_pitch_deg"]


def _plt() -> Any:
    import matplotlib

    matplotlib.use("Agg", force=True)
    import matplotlib.pyplot as plt

    return plt


def roll_pitch_deg(q: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Roll and pitch (ZYX Euler angles) of quaternions [w, x, y, z], degrees."""
    q = np.atleast_2d(q)
    w, x, y, z = q.T
    roll = np.arctan2(2 * (w * x + y * z), 1 - 2 * (x * x + y * y))
    pitch = np.arcsin(np.clip(2 * (w * y - z * x), -1.0, 1.0))
    return np.degrees(roll), np.degrees(pitch)


def _save(fig: Any, path: Path) -> None:
    from ..io import atomic_write

    def write(fh: Any) -> None:
        fig.savefig(fh, format="png", dpi=130, bbox_inches="tight")

    atomic_write(path, write)
    _plt().close(fig)


def _trajectory_axes(ax: Any, log: dict[str, np.ndarray], label: str, cmap: str = "viridis") -> Any:
    from matplotlib.collections import LineCollection

    p = log["p_true"]
    pts = p[:, :2].reshape(-1, 1, 2)
    segs = np.concatenate([pts[:-1], pts[1:]], axis=1)
    lc = LineCollection(segs, cmap=cmap, linewidths=2.5, label=label)
    lc.set_array(p[:-1, 2])
    ax.add_collection(lc)
    return lc


def _markers_and_ref(ax: Any, log: dict[str, np.ndarray]) -> None:
    ref = log["p_ref"]
    ax.plot(ref[:, 0], ref[:, 1], "--", color="tab:orange", lw=1.5, label="reference")
    m = log.get("marker_positions")
    if m is not None and len(m):
        ax.scatter(m[:, 0], m[:, 1], marker="s", s=60, color="black", label="markers")
        for mid, pos in zip(log.get("marker_ids", []), m, strict=False):
            ax.annotate(
                str(int(mid)), pos[:2], textcoords="offset points", xytext=(4, 4), fontsize=7
            )


def _finish_xy(ax: Any, log: dict[str, np.ndarray], extra: list[np.ndarray] | None = None) -> None:
    pts = [log["p_true"][:, :2], log["p_ref"][:, :2]]
    if log.get("marker_positions") is not None and len(log["marker_positions"]):
        pts.append(log["marker_positions"][:, :2])
    pts += extra or []
    allp = np.concatenate(pts)
    lo, hi = allp.min(axis=0), allp.max(axis=0)
    pad = 0.1 * max(1.0, float((hi - lo).max()))
    ax.set_xlim(lo[0] - pad, hi[0] + pad)
    ax.set_ylim(lo[1] - pad, hi[1] + pad)
    ax.set_aspect("equal")
    ax.set_xlabel("x [m]")
    ax.set_ylabel("y [m]")
    ax.grid(alpha=0.3)


def plot_run(log: dict[str, np.ndarray], summary: dict[str, Any], out_dir: Path) -> list[Path]:
    """Write the figures of one run into ``out_dir``; returns their paths."""
    plt = _plt()
    out_dir = Path(out_dir)
    t = log["t"]
    paths: list[Path] = []
    title = f"{summary['scenario']} ({summary['platform']}, perception {'on' if summary['perception'] else 'off'})"

    fig, ax = plt.subplots(figsize=(7, 5))
    lc = _trajectory_axes(ax, log, "vehicle")
    _markers_and_ref(ax, log)
    p = log["p_true"]
    ax.plot(*p[0, :2], "o", ms=10, mfc="none", mec="tab:red", mew=2, label="start")
    ax.plot(*p[-1, :2], "*", ms=14, color="tab:red", label="end")
    fig.colorbar(lc, ax=ax, label="z [m]")
    _finish_xy(ax, log)
    ax.set_title(title)
    ax.legend(loc="best", fontsize=8)
    paths.append(out_dir / "trajectory.png")
    _save(fig, paths[-1])

    fig, ax = plt.subplots(figsize=(8, 4))
    thr = log["thrust_true"]
    for i in range(thr.shape[1]):
        ax.plot(t, thr[:, i], lw=1.2, label=f"gamma_{i + 1}")
    lo, hi = summary.get("thrust_bounds", (None, None))
    for b in (lo, hi):
        if b is not None:
            ax.axhline(b, color="k", ls=":", lw=1)
    ax.set_xlabel("t [s]")
    ax.set_ylabel("thrust [N]")
    ax.set_title("propeller thrusts and their bounds")
    ax.legend(ncol=min(6, thr.shape[1]), fontsize=8)
    ax.grid(alpha=0.3)
    paths.append(out_dir / "thrusts.png")
    _save(fig, paths[-1])

    fig, ax = plt.subplots(figsize=(8, 3.5))
    roll, pitch = roll_pitch_deg(log["q_true"])
    ax.plot(t, roll, label="roll")
    ax.plot(t, pitch, label="pitch")
    ax.set_xlabel("t [s]")
    ax.set_ylabel("angle [deg]")
    ax.legend()
    ax.grid(alpha=0.3)
    paths.append(out_dir / "attitude.png")
    _save(fig, paths[-1])

    fig, ax = plt.subplots(figsize=(8, 3.5))
    ax.step(t, log["visible_count"], where="post", label="markers in view (truth)")
    ax.step(t, log["n_min"], where="post", color="tab:red", ls="--", label="n_min")
    ax.set_xlabel("t [s]")
    ax.set_ylabel("count")
    ax.set_ylim(bottom=0)
    ax.legend()
    ax.grid(alpha=0.3)
    paths.append(out_dir / "visibility.png")
    _save(fig, paths[-1])

    fig, axs = plt.subplots(2, 1, figsize=(8, 5), sharex=True)
    err = log["p_est"] - log["p_true"]
    for i, c in enumerate("xyz"):
        axs[0].plot(t, 100 * err[:, i], label=f"{c}")
    axs[0].set_ylabel("position error [cm]")
    axs[0].legend(ncol=3)
    axs[0].grid(alpha=0.3)
    from ..rotations import quat_angle_deg

    axs[1].plot(t, quat_angle_deg(log["q_est"], log["q_true"]))
    axs[1].set_ylabel("attitude error [deg]")
    axs[1].set_xlabel("t [s]")
    axs[1].grid(alpha=0.3)
    paths.append(out_dir / "estimation.png")
    _save(fig, paths[-1])

    fig, ax = plt.subplots(figsize=(8, 3.5))
    ax.plot(t, log["solve_us"] / 1000.0, lw=0.8, label="prepare + feedback")
    ok = log["qp_ok"].astype(bool)
    if (~ok).any():
        ax.plot(t[~ok], log["solve_us"][~ok] / 1000.0, "rx", label="QP not solved")
    ax.set_xlabel("t [s]")
    ax.set_ylabel("solver time [ms]")
    ax.legend()
    ax.grid(alpha=0.3)
    paths.append(out_dir / "solver.png")
    _save(fig, paths[-1])
    return paths


def plot_comparison(
    run: dict[str, np.ndarray],
    baseline: dict[str, np.ndarray],
    out_path: Path,
    *,
    title: str = "",
    n_min: int | None = None,
) -> Path:
    """A run against its baseline: trajectories (z as colour) and markers in view over time."""
    plt = _plt()
    fig, axs = plt.subplots(1, 2, figsize=(13, 4.8), gridspec_kw={"width_ratios": [1.3, 1]})
    ax = axs[0]
    lc = _trajectory_axes(ax, run, "perception on", cmap="viridis")
    ax.plot(
        baseline["p_true"][:, 0],
        baseline["p_true"][:, 1],
        color="tab:gray",
        lw=1.5,
        label="baseline (off)",
    )
    _markers_and_ref(ax, run)
    ax.plot(*run["p_true"][0, :2], "o", ms=10, mfc="none", mec="tab:red", mew=2, label="start")
    ax.plot(*run["p_true"][-1, :2], "*", ms=14, color="tab:red", label="end")
    fig.colorbar(lc, ax=ax, label="z [m] (perception on)")
    _finish_xy(ax, run, [baseline["p_true"][:, :2]])
    ax.legend(loc="best", fontsize=8)
    ax.set_title(title)
    ax = axs[1]
    ax.step(run["t"], run["visible_count"], where="post", label="perception on")
    ax.step(
        baseline["t"], baseline["visible_count"], where="post", color="tab:gray", label="baseline"
    )
    if n_min is not None:
        ax.axhline(n_min, color="tab:red", ls="--", label="n_min")
    ax.set_xlabel("t [s]")
    ax.set_ylabel("markers in view (truth)")
    ax.set_ylim(bottom=0)
    ax.legend()
    ax.grid(alpha=0.3)
    out_path = Path(out_path)
    out_path.parent.mkdir(parents=True, exist_ok=True)
    _save(fig, out_path)
    return out_path
