"""CPU-time real-time factor of fig2_upper (geometric camera), min/median of N runs.

Usage: PYTHONPATH=python python tools/cpu_rtf.py N [duration_s]
"""

import statistics
import sys
import time

from pcnmpc.config import load_scenario
from pcnmpc.loop.closed_loop import ClosedLoop


def main() -> None:
    n = int(sys.argv[1])
    dur = float(sys.argv[2]) if len(sys.argv) > 2 else 9.0
    sc = load_scenario("examples/fig2_upper.yaml").with_changes(
        duration=dur, camera_mode="geometric"
    )
    cpu, wall = [], []
    for _ in range(n):
        loop = ClosedLoop(sc)
        c0, w0 = time.process_time(), time.perf_counter()
        loop.run()
        cpu.append(time.process_time() - c0)
        wall.append(time.perf_counter() - w0)
    lo, med = min(cpu), statistics.median(cpu)
    print(
        f"CPU s: min {lo:.3f} median {med:.3f} -> CPU RTF {dur / lo:.2f} (median {dur / med:.2f})"
    )
    print(f"wall s: min {min(wall):.3f} median {statistics.median(wall):.3f}")


if __name__ == "__main__":
    main()
