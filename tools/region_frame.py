"""Wall time of the Python-driven stages of the rendered camera's region frames, best of N.

Usage: PYTHONPATH=python MUJOCO_GL=egl python tools/region_frame.py [duration_s] [reps]
Runs fig2_upper rendered for ``duration_s`` (default 2), keeps each region frame's prediction,
angular velocity, regions, windows and followed tags, then replays them: the regions
(``RenderedCamera.regions``), the sensor model in the regions (``apply_sensor_rects``, on the last
clean image) and the windows' rendering (``_render_gl``). Per region frame, the minimum over
``reps`` replays (the machine is shared: the minimum is the least disturbed).
"""

import sys
import time

import numpy as np

from pcnmpc.config import load_scenario
from pcnmpc.loop.closed_loop import ClosedLoop
from pcnmpc.vision import sensor


def main() -> None:
    dur = float(sys.argv[1]) if len(sys.argv) > 1 else 2.0
    reps = int(sys.argv[2]) if len(sys.argv) > 2 else 15
    sc = load_scenario("examples/fig2_upper.yaml").with_changes(
        duration=dur, camera_mode="rendered"
    )
    loop = ClosedLoop(sc)
    cam = loop.camera
    frames = []
    inner = cam.observe

    def observe(t, p_WB=None, q_WB=None, predicted=None):
        w = cam.angular_velocity()
        out = inner(t, p_WB, q_WB, predicted)
        if cam.last_rects is not None:
            windows = list(cam.last_windows or [])
            frames.append((predicted, w, list(cam.last_rects), windows, dict(cam._tracked)))
        return out

    cam.observe = observe
    loop.run()
    img, out = cam._clean.copy(), np.zeros_like(cam._clean)
    rng = np.random.default_rng(0)

    def best(f, n):
        ts = []
        for _ in range(n):
            c = time.perf_counter()
            for fr in frames:
                f(fr)
            ts.append(time.perf_counter() - c)
        return 1e3 * min(ts) / max(len(frames), 1)

    def regions(fr):
        cam._tracked = fr[4]
        cam.regions(fr[0], fr[1])

    def sensor_rects(fr):
        sensor.apply_sensor_rects(cam.sensor, img, cam._K, fr[1], rng, fr[2], out)

    def windows(fr):
        cam._render_gl(fr[3])

    print(
        f"region frames {len(frames)}: regions {best(regions, reps):.3f} ms, "
        f"sensor in the regions {best(sensor_rects, reps):.3f} ms, "
        f"windows rendered {best(windows, max(reps // 3, 1)):.3f} ms"
    )


if __name__ == "__main__":
    main()
