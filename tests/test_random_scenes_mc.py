"""Issue 12: Monte-Carlo over generated scenes (pcnmpc.scenes), 30 per platform (quadrotor, tilted
hexarotor, forward camera), geometric camera, ESKF, 6 s each, through the sweep with 2 workers.

Criteria per platform: no run reaches 0 markers, at least 95 % never go below n_min (judged at the
controller rate and at every camera frame, ground truth), marker-update rejections at most 3 %
median and 10 % worst; no failed or crashed run. The larger version: examples/sweep_random_scenes.yaml.
"""

import pytest
import yaml

from pcnmpc.experiments.sweep import LocalProcessExecutor, format_table, load_sweep, run_sweep

from conftest import MODELS

PLATFORMS = ("quadrotor", "hexarotor_tilted", "quadrotor_forward")


@pytest.mark.slow
def test_monte_carlo_30_generated_scenes_per_platform(tmp_path):
    p = tmp_path / "mc.yaml"
    p.write_text(
        yaml.safe_dump(
            {
                "name": "scenes_mc",
                "scenes": {
                    "platform": [str(MODELS / f"{name}.yaml") for name in PLATFORMS],
                    "seeds": {"start": 0, "count": 30},
                },
                "grid": {"duration": [6.0]},
                "workers": 2,
            }
        )
    )
    cfg = load_sweep(p)
    agg = run_sweep(cfg, out=tmp_path / "out", executor=LocalProcessExecutor(2))
    print(format_table(agg))
    assert agg["runs"] == 90 and agg["failed"] == 0, agg["failures"]
    groups = agg["monte_carlo"]
    assert sorted(k.split(":")[0] for k in groups) == sorted(PLATFORMS)
    for name, m in groups.items():
        assert m["ok"] == 30 and m["crashed"] == 0, name
        assert m["runs_reaching_0"] == 0, (name, m["seeds_below_n_min"])
        assert m["share_never_below_n_min"] >= 0.95, (name, m["seeds_below_n_min"])
        assert m["rejection_median"] <= 0.03, (name, m["rejection_median"])
        assert m["rejection_worst"] <= 0.10, (name, m["rejection_worst"])
