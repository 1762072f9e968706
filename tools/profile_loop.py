"""CPU-time profile of one fig2_upper run, split by component.

Usage: PYTHONPATH=python python tools/profile_loop.py OUT.prof [duration_s] [geometric|rendered]
The profiler's timer is time.process_time (the machine is shared: wall time is not the run's).
In rendered mode the camera's row is split into rendering, the sensor model (of which the motion
blur), AprilTag detection, corner refinement and the pose path.
"""

import cProfile
import pstats
import sys
import time

from pcnmpc.config import load_scenario
from pcnmpc.loop.closed_loop import ClosedLoop


def main() -> None:
    out = sys.argv[1]
    dur = float(sys.argv[2]) if len(sys.argv) > 2 else 9.0
    mode = sys.argv[3] if len(sys.argv) > 3 else "geometric"
    sc = load_scenario("examples/fig2_upper.yaml").with_changes(duration=dur, camera_mode=mode)
    loop = ClosedLoop(sc)
    pr = cProfile.Profile(time.process_time)
    c0 = time.process_time()
    pr.enable()
    loop.run()
    pr.disable()
    cpu = time.process_time() - c0
    pr.dump_stats(out)
    st = pstats.Stats(out).stats  # (file, line, name) -> (cc, nc, tottime, cumtime, callers)

    def cum(path: str, name: str) -> float:
        return sum(v[3] for k, v in st.items() if k[0].endswith(path) and k[2] == name)

    def calls(path: str, name: str) -> int:
        return sum(v[1] for k, v in st.items() if k[0].endswith(path) and k[2] == name)

    def cum_from(path: str, name: str, caller: str) -> float:  # the calls made by ``caller``
        return sum(
            ct
            for k, v in st.items()
            if k[0].endswith(path) and k[2] == name
            for c, (_, _, _, ct) in v[4].items()
            if c[2] == caller
        )

    def own(name: str) -> float:  # built-ins (C++ and C calls): their own time
        return sum(v[2] for k, v in st.items() if k[0] == "~" and name in k[2])

    total = cum("loop/closed_loop.py", "_advance") or cum("loop/closed_loop.py", "run")
    camera = (
        cum("vision/rendered.py", "observe")
        if mode == "rendered"
        else cum("vision/geometric.py", "observe") + cum("vision/geometric.py", "fuse")
    )
    rows = [
        (
            "controller (Controller.step or ControlCycle)",
            cum("control/controller.py", "step")
            + cum("control/controller.py", "set_markers")
            + cum("loop/closed_loop.py", "_control_cycle"),
            f"C++ prepare+feedback {own('_core.prepare') + own('_core.feedback'):.3f} "
            "(ControlCycle.run is not seen by cProfile)",
        ),
        (
            "filter (IMU feed, marker updates, predictions)",
            cum("loop/closed_loop.py", "_feed_imu")
            + cum("estimation/eskf.py", "markers")
            + cum("loop/closed_loop.py", "_predicted_markers"),
            f"C++ {own('process_imu') + own('update_marker'):.3f} (in C++ calls below when the "
            "world steps in C++ and the frames are fused)",
        ),
        (
            f"camera/pose path ({'Rendered' if mode == 'rendered' else 'Geometric'}Camera."
            f"{'observe' if mode == 'rendered' else 'observe, fuse: with the marker updates'})",
            camera,
            f"OpenCV IPPE {own('solvePnPGeneric'):.3f}, C++ IPPE {own('ippe_square'):.3f}, "
            f"FrameFusion.run {own('_core.run'):.3f}",
        ),
        (
            "physics (World.step; step_into: with the IMU into the filter)",
            cum("sim/world.py", "step") + cum("sim/world.py", "step_into"),
            f"mj_step {own('mj_step'):.3f}, MujocoStepper.step {own('_core.step'):.3f}",
        ),
    ]
    rows.append(("Python glue (the rest)", total - sum(r[1] for r in rows), ""))
    print(f"run CPU {cpu:.3f} s (profiled), _advance {total:.3f} s")
    for name, v, inner in rows:
        print(f"{name:48s} {v:7.3f} s {100 * v / total:5.1f} %   {inner}")
    if mode == "rendered":
        frames = calls("vision/rendered.py", "observe")
        # pupil-apriltags' binding, or the C++ TagDetector.detect (the refinement inside it)
        detect = cum("vision/detector.py", "detect") + own("pcnmpc._core.detect>")
        parts = [
            (
                "  rendering (update_scene, render, to gray)",
                cum("vision/rendered.py", "_render_gl")
                or cum("renderer.py", "render") + cum("renderer.py", "update_scene"),
            ),
            (
                "  sensor model (whole image, regions)",
                cum("vision/sensor.py", "apply_sensor")
                + cum("vision/sensor.py", "apply_sensor_rects"),
            ),
            (
                "    of which motion blur",
                cum("vision/sensor.py", "blur")
                + cum_from("vision/sensor.py", "_blur_warps", "apply_sensor_rects")
                + cum_from("vision/sensor.py", "_warp_mean", "apply_sensor_rects")
                + cum_from("vision/sensor.py", "_warps", "apply_sensor_rects"),
            ),
            ("  AprilTag detection (pupil_apriltags; C++: with the refinement)", detect),
            ("  corner refinement (Python path)", cum("vision/detector.py", "refine_corners")),
            ("  pose path (estimate_all)", cum("vision/pose.py", "estimate_all")),
        ]
        cs = loop.camera.stats
        full = getattr(cs, "full_frames", frames)  # a camera without regions: all whole
        print(
            f"camera frames {frames}, whole-image searches {full}, "
            f"region pixels per region frame "
            f"{getattr(cs, 'roi_pixels', 0) / max(frames - full, 1):.0f}"
        )
        for name, v in parts:
            print(f"{name:48s} {v:7.3f} s {1e3 * v / max(frames, 1):6.2f} ms/frame")


if __name__ == "__main__":
    main()
