"""Camera front-end figures: frame time and pose accuracy against AprilTag decimation.

Run:  MUJOCO_GL=egl python examples/camera_figures.py [--out runs/camera_figures] [--frames 150]

Writes ``camera_figures.json`` and ``camera_decimation.png``: for decimation 1, 1.5 and 2, the
rendered frame time (render + detect + poses, 640x480, 8 tags of 0.2 m in view, formats.md's
camera) and, over a grid of distances 0.5..3 m and view angles 0..60 deg with a 0.2 m tag, the
detection rate and the median / 95th-percentile position and orientation errors. The geometric
frame time is measured on the same 8-tag scene.
"""

from __future__ import annotations

import argparse
import json
import math
import os
from pathlib import Path

os.environ.setdefault("MUJOCO_GL", "egl")

import mujoco  # noqa: E402
import numpy as np  # noqa: E402

from pcnmpc import vision  # noqa: E402
from pcnmpc.bench.camera import benchmark_frames
from pcnmpc.sim.markers import MarkerSpec  # noqa: E402


def accuracy(decimation: float, size: float = 0.2, refine: bool = True) -> dict[str, float]:
    params = vision.default_camera_params()
    marker = MarkerSpec(7, (0.3, -0.2, 0.0), (0.0, 0.0, 20.0))
    model = mujoco.MjModel.from_xml_string(vision.mocap_scene_xml(params, [marker], size))
    data = mujoco.MjData(model)
    cam = vision.RenderedCamera(
        model,
        data,
        params,
        size,
        detector=vision.DetectorSettings(decimation=decimation, refine_corners=refine),
    )
    pos, rot, n, hit = [], [], 0, 0
    for dist in (0.5, 1.0, 1.5, 2.0, 2.5, 3.0):
        for ang in (0.0, 15.0, 30.0, 45.0, 60.0):
            for az in (0.0, 72.0, 144.0, 216.0, 288.0):
                a, b = math.radians(ang), math.radians(az)
                d = np.array([math.sin(a) * math.cos(b), math.sin(a) * math.sin(b), math.cos(a)])
                p_WB, q_WB = vision.look_at(params, marker.p_WM, marker.p_WM + dist * d)
                data.mocap_pos[0], data.mocap_quat[0] = p_WB, q_WB
                mujoco.mj_forward(model, data)
                obs = cam.observe(0.0)
                n += 1
                if not obs:
                    continue
                hit += 1
                e = vision.pose_error(obs[0], *vision.marker_in_body(marker, p_WB, q_WB))
                pos.append(100.0 * np.linalg.norm(e[:3]) / dist)
                rot.append(math.degrees(np.linalg.norm(e[3:])))
    cam.close()
    return {
        "detection_rate": hit / n,
        "position_error_pct_median": float(np.median(pos)),
        "position_error_pct_p95": float(np.percentile(pos, 95)),
        "orientation_error_deg_median": float(np.median(rot)),
        "orientation_error_deg_p95": float(np.percentile(rot, 95)),
    }


def run(
    out: str | Path = "runs/camera_figures",
    *,
    frames: int = 150,
    decimations: tuple[tuple[float, bool], ...] = (
        (1.0, True),
        (1.5, True),
        (2.0, True),
        (1.5, False),
    ),
    plot: bool = False,
) -> dict:
    """Measure frame times and accuracy per decimation; write the JSON (and the figure)."""
    out = Path(out)
    out.mkdir(parents=True, exist_ok=True)
    rows = []
    for dec, refine in decimations:
        det = vision.DetectorSettings(decimation=dec, refine_corners=refine)
        t = benchmark_frames("rendered", frames=frames, detector=det)
        row = {"decimation": dec, "refine_corners": refine, "frame": t}
        row["accuracy"] = accuracy(dec, refine=refine)
        rows.append(row)
        print(
            f"decimation {dec} refine_corners {refine}: frame median {t['median'] / 1e3:.2f} ms (render "
            f"{t['render_us'] / 1e3:.2f}, detect {t['detect_us'] / 1e3:.2f}, poses "
            f"{t['pose_us'] / 1e3:.2f}), {rows[-1]['accuracy']}"
        )
    geo = benchmark_frames("geometric", frames=5 * frames)
    print(f"geometric frame median {geo['median'] / 1e3:.3f} ms")
    result = {"rendered": rows, "geometric": geo, "cpus": os.cpu_count(), "load": os.getloadavg()}
    (out / "camera_figures.json").write_text(json.dumps(result, indent=2))
    if plot and len(rows) > 1:
        _plot(rows, out)
    return result


def _plot(rows: list[dict], out: Path) -> None:

    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    no_refine = rows[-1]
    rows = rows[:-1]
    decs = [r["decimation"] for r in rows]
    fig, ax = plt.subplots(1, 3, figsize=(12, 3.6))
    stages = ("render_us", "detect_us", "pose_us")
    bottom = np.zeros(len(rows))
    for st in stages:
        vals = np.array([r["frame"][st] / 1e3 for r in rows])
        ax[0].bar([str(d) for d in decs], vals, bottom=bottom, label=st[:-3])
        bottom += vals
    ax[0].axhline(15.0, color="k", ls="--", lw=0.8)
    ax[0].set(xlabel="decimation", ylabel="ms (medians)", title="rendered frame, 640x480, 8 tags")
    ax[0].legend()
    ax[1].plot(decs, [r["accuracy"]["orientation_error_deg_p95"] for r in rows], "o-", label="p95")
    ax[1].plot(
        decs, [r["accuracy"]["orientation_error_deg_median"] for r in rows], "s-", label="median"
    )
    ax[1].plot(
        [1.5], [no_refine["accuracy"]["orientation_error_deg_p95"]], "rx", label="p95, no refine"
    )
    ax[1].set(xlabel="decimation", ylabel="deg", title="orientation error, 0.2 m tag, 0.5-3 m")
    ax[1].legend()
    ax[2].plot(decs, [r["accuracy"]["detection_rate"] for r in rows], "o-")
    ax[2].set(xlabel="decimation", ylabel="fraction", title="detection rate (0-60 deg views)")
    fig.tight_layout()
    fig.savefig(out / "camera_decimation.png", dpi=110)
    print(f"wrote {out / 'camera_figures.json'} and {out / 'camera_decimation.png'}")


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--out", default="runs/camera_figures")
    ap.add_argument("--frames", type=int, default=150)
    args = ap.parse_args()
    run(args.out, frames=args.frames, plot=True)


if __name__ == "__main__":
    main()
