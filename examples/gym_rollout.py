"""Evaluate policies on ``pcnmpc/MarkerTracking-v0``: the N-MPC (MpcPolicy), its baseline without
the perception terms, and a random policy, over seeds; and the environment's speed.

Run:  python examples/gym_rollout.py [--scenario fig2_upper.yaml] [--seeds 10] [--out runs/gym]

Prints, per policy, the mean return, the smallest number of markers truly in view, the crashes and
the steps per second; with ``--out`` writes ``gym_rollout.json`` (and ``gym_rollout.png`` with
``--plot``: the visible count against time for each policy and seed).
"""

from __future__ import annotations

import argparse
import time
from pathlib import Path
from typing import Any

import gymnasium as gym
import numpy as np

import pcnmpc.gym as pg

HERE = Path(__file__).resolve().parent


def episode(env: Any, policy: Any, seed: int) -> dict[str, Any]:
    obs, info = env.reset(seed=seed)
    policy.reset()
    ret, visible, t0, steps = 0.0, [], time.perf_counter(), 0
    while True:
        obs, r, terminated, truncated, info = env.step(policy(obs))
        ret += r
        steps += 1
        visible.append(info["visible_true"])
        if terminated or truncated:
            break
    return {
        "seed": seed,
        "return": ret,
        "min_visible": int(min(visible)),
        "crashed": bool(info["crashed"]),
        "steps": steps,
        "steps_per_s": steps / (time.perf_counter() - t0),
        "visible": visible,
    }


def vector_speed(scenario: Path, steps: int = 200) -> float:
    """Steps per second of a 2-worker ``AsyncVectorEnv`` (both environments together)."""
    venv = gym.vector.AsyncVectorEnv(
        [lambda: gym.make("pcnmpc/MarkerTracking-v0", scenario=scenario) for _ in range(2)]
    )
    try:
        venv.reset(seed=[0, 1])
        a = np.zeros(venv.action_space.shape)
        t0 = time.perf_counter()
        for _ in range(steps):
            venv.step(a)
        return 2 * steps / (time.perf_counter() - t0)
    finally:
        venv.close()


def run(
    scenario: str | Path = HERE / "fig2_upper.yaml",
    *,
    seeds: int = 10,
    duration: float | None = None,
    out: str | Path | None = None,
    plot: bool = False,
    vector: bool = True,
) -> dict[str, Any]:
    """Roll out the three policies over ``seeds`` seeds; returns the per-policy results."""
    from pcnmpc.config import load_scenario

    sc = load_scenario(scenario)
    if duration is not None:
        sc = sc.with_changes(duration=duration)
    env = pg.MarkerTrackingEnv(sc)
    policies = {
        "mpc": pg.MpcPolicy(env),
        "mpc_baseline": pg.MpcPolicy(env, perception=False),
        "random": pg.RandomPolicy(env, seed=0),
    }
    results: dict[str, Any] = {"scenario": sc.name, "n_min": env.n_min, "policies": {}}
    for name, policy in policies.items():
        eps = [episode(env, policy, s) for s in range(seeds)]
        results["policies"][name] = {
            "return_mean": float(np.mean([e["return"] for e in eps])),
            "min_visible": int(min(e["min_visible"] for e in eps)),
            "crashes": int(sum(e["crashed"] for e in eps)),
            "steps_per_s": float(np.median([e["steps_per_s"] for e in eps])),
            "episodes": eps,
        }
    if vector:
        results["vector_env_2_workers_steps_per_s"] = vector_speed(Path(scenario))
    env.close()
    if out is not None:
        out = Path(out)
        out.mkdir(parents=True, exist_ok=True)
        from pcnmpc.io import atomic_write_json

        atomic_write_json(out / "gym_rollout.json", results)
        if plot:
            _plot(results, sc.controller.rate, out / "gym_rollout.png")
    return results


def _plot(results: dict[str, Any], rate: float, path: Path) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    from pcnmpc.io import atomic_write

    names = list(results["policies"])
    fig, axs = plt.subplots(len(names), 1, figsize=(8, 2.2 * len(names)), sharex=True)
    for ax, name in zip(np.atleast_1d(axs), names, strict=True):
        for e in results["policies"][name]["episodes"]:
            t = np.arange(1, len(e["visible"]) + 1) / rate
            ax.step(t, e["visible"], where="post", lw=0.8, alpha=0.7)
        ax.axhline(results["n_min"], color="k", ls="--", lw=1, label="n_min")
        ax.set_ylabel("markers in view")
        ax.set_title(name, loc="left", fontsize=10)
        ax.legend(loc="upper left", bbox_to_anchor=(1.0, 1.0), fontsize=8)
    np.atleast_1d(axs)[-1].set_xlabel("time [s]")
    fig.tight_layout()
    atomic_write(path, lambda fh: fig.savefig(fh, format="png", dpi=110))
    plt.close(fig)


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--scenario", default=str(HERE / "fig2_upper.yaml"))
    ap.add_argument("--seeds", type=int, default=10)
    ap.add_argument("--duration", type=float, default=None)
    ap.add_argument("--out", default=None)
    ap.add_argument("--plot", action="store_true")
    args = ap.parse_args()
    res = run(args.scenario, seeds=args.seeds, duration=args.duration, out=args.out, plot=args.plot)
    print(f"{res['scenario']}, n_min = {res['n_min']}, {args.seeds} seeds")
    print(f"{'policy':14s} {'return':>10s} {'min visible':>12s} {'crashes':>8s} {'steps/s':>8s}")
    for name, r in res["policies"].items():
        print(
            f"{name:14s} {r['return_mean']:10.2f} {r['min_visible']:12d} {r['crashes']:8d} "
            f"{r['steps_per_s']:8.0f}"
        )
    if "vector_env_2_workers_steps_per_s" in res:
        print(f"AsyncVectorEnv, 2 workers: {res['vector_env_2_workers_steps_per_s']:.0f} steps/s")


if __name__ == "__main__":
    main()
