"""The closed-loop benchmark entries (`pcnmpc bench --only closed_loop`): each mode's runs, both
clocks, the headline entry the best run."""

import math

from pcnmpc.bench.loop import bench_loop


def test_closed_loop_bench_reports_every_run_and_the_best():
    out = bench_loop(quick=True)
    runs = out["closed_loop_runs"]
    assert runs["run"] == [1]
    for mode in ("geometric", "rendered"):
        wall, cpu = runs[f"rtf_{mode}"], runs[f"cpu_rtf_{mode}"]
        assert len(wall) == len(cpu) == 1
        assert all(math.isfinite(v) and v > 0 for v in wall + cpu)
        assert out[f"closed_loop_rtf_{mode}"] == max(wall)
