"""CPU-time profile of one fig2_upper run (geometric camera), split by component.

Usage: PYTHONPATH=python python tools/profile_loop.py OUT.prof [duration_s]
The profiler's timer is time.process_time (the machine is shared: wall time is not the run's).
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
    sc = load_scenario("examples/fig2_upper.yaml").with_changes(
        duration=dur, camera_mode="geometric"
    )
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

    def own(name: str) -> float:  # built-ins (C++ and C calls): their own time
        return sum(v[2] for k, v in st.items() if k[0] == "~" and name in k[2])

    total = cum("loop/closed_loop.py", "_advance") or cum("loop/closed_loop.py", "run")
    rows = [
        (
            "controller (Controller.step, set_markers)",
            cum("control/controller.py", "step") + cum("control/controller.py", "set_markers"),
            f"C++ prepare+feedback {own('_core.prepare') + own('_core.feedback'):.3f}",
        ),
        (
            "filter (IMU feed, marker updates, predictions)",
            cum("loop/closed_loop.py", "_feed_imu")
            + cum("estimation/eskf.py", "markers")
            + cum("loop/closed_loop.py", "_predicted_markers"),
            f"C++ {own('process_imu') + own('update_marker'):.3f}",
        ),
        (
            "camera/pose path (GeometricCamera.observe)",
            cum("vision/geometric.py", "observe"),
            f"OpenCV IPPE {own('solvePnPGeneric'):.3f}, C++ IPPE {own('ippe_square'):.3f}",
        ),
        ("physics (World.step)", cum("sim/world.py", "step"), f"mj_step {own('mj_step'):.3f}"),
    ]
    rows.append(("Python glue (the rest)", total - sum(r[1] for r in rows), ""))
    print(f"run CPU {cpu:.3f} s (profiled), _advance {total:.3f} s")
    for name, v, inner in rows:
        print(f"{name:48s} {v:7.3f} s {100 * v / total:5.1f} %   {inner}")


if __name__ == "__main__":
    main()
