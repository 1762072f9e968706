"""CPU-time real-time factor of fig2_upper, min/median of N runs (and the wall-clock one).

Usage: PYTHONPATH=python python tools/cpu_rtf.py N [duration_s] [geometric|rendered]
Rendered: also the CPU time per frame of the AprilTag detection (``RenderedCamera.detect``, the
corner refinement included), the mean over the runs' frames.
"""

import statistics
import sys
import time

from pcnmpc.config import load_scenario
from pcnmpc.loop.closed_loop import ClosedLoop


def main() -> None:
    n = int(sys.argv[1])
    dur = float(sys.argv[2]) if len(sys.argv) > 2 else 9.0
    mode = sys.argv[3] if len(sys.argv) > 3 else "geometric"
    sc = load_scenario("examples/fig2_upper.yaml").with_changes(duration=dur, camera_mode=mode)
    cpu, wall, det = [], [], []
    for _ in range(n):
        loop = ClosedLoop(sc)
        if mode == "rendered":
            cam, inner = loop.camera, loop.camera.detect

            def detect(*args, inner=inner, **kw):
                c = time.process_time()
                out = inner(*args, **kw)
                det.append(time.process_time() - c)
                return out

            cam.detect = detect
        c0, w0 = time.process_time(), time.perf_counter()
        loop.run()
        cpu.append(time.process_time() - c0)
        wall.append(time.perf_counter() - w0)
    lo, med = min(cpu), statistics.median(cpu)
    print(
        f"CPU s: min {lo:.3f} median {med:.3f} -> CPU RTF {dur / lo:.2f} (median {dur / med:.2f})"
    )
    w_lo, w_med = min(wall), statistics.median(wall)
    print(
        f"wall s: min {w_lo:.3f} median {w_med:.3f} -> RTF {dur / w_lo:.2f} "
        f"(median {dur / w_med:.2f})"
    )
    if det:
        print(f"detection CPU per frame: {1e3 * statistics.mean(det):.2f} ms ({len(det)} frames)")


if __name__ == "__main__":
    main()
