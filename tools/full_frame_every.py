"""The rendered camera's whole-image searches: CPU real-time factor, detections, final error and
each tag's first detection against ``full_frame_every = 1`` (every frame searched whole), on 6 s
of fig2_upper, best of 2 runs per setting.

Usage: PYTHONPATH=python MUJOCO_GL=egl python tools/full_frame_every.py [N ...]   (default 1 6 12)
"""

import sys
import time

import numpy as np

from pcnmpc.config import load_scenario
from pcnmpc.loop.closed_loop import ClosedLoop
from pcnmpc.vision import DetectorSettings


def main() -> None:
    settings = [int(a) for a in sys.argv[1:]] or [1, 6, 12]
    sc = load_scenario("examples/fig2_upper.yaml").with_changes(
        duration=6.0, camera_mode="rendered"
    )
    first_seen = {}
    for n in settings:
        best = None
        for _ in range(2):
            loop = ClosedLoop(sc, detector=DetectorSettings(full_frame_every=n))
            c0 = time.process_time()
            r = loop.run()
            cpu = time.process_time() - c0
            loop.camera.close()
            if best is None or cpu < best[0]:
                best = (cpu, r, loop.detections.arrays())
        cpu, r, det = best
        first: dict[int, float] = {}
        for t, i in zip(det["det_t"], det["det_id"], strict=True):
            first.setdefault(int(i), float(t))
        first_seen[n] = first
        print(
            f"full_frame_every {n}: CPU RTF {sc.duration / cpu:.2f}, detections {len(det['det_t'])},"
            f" final error {r.summary['final_position_error_m']:.3f} m, tags seen {len(first)}"
        )
    ref = first_seen[min(first_seen)]
    for n, first in first_seen.items():
        late = [first[i] - ref[i] for i in ref if i in first]
        missing = sum(i not in first for i in ref)
        print(
            f"full_frame_every {n}: first detection vs {min(first_seen)}: mean {np.mean(late):+.3f}"
            f" s, latest {np.max(late):+.3f} s, tags never seen {missing}"
        )


if __name__ == "__main__":
    main()
