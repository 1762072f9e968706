"""pcnmpc.gym: the Gymnasium API on the closed loop; the N-MPC as a policy; seeding; vector envs."""

import numpy as np
import pytest

gym = pytest.importorskip("gymnasium")

from gymnasium.utils.env_checker import check_env  # noqa: E402

import pcnmpc.gym as pg  # noqa: E402
from pcnmpc.loop import ClosedLoop  # noqa: E402

from conftest import EXAMPLES  # noqa: E402


def rollout(env, policy, steps, seed):
    obs, _ = env.reset(seed=seed)
    policy.reset()
    out = []
    for _ in range(steps):
        obs, r, term, trunc, info = env.step(policy(obs))
        out.append((obs, r, info))
        if term or trunc:
            break
    return out


def test_check_env_passes():
    check_env(gym.make("pcnmpc/MarkerTracking-v0").unwrapped)


def test_same_seed_same_episode_other_seed_another():
    env = pg.MarkerTrackingEnv()
    a = rollout(env, pg.RandomPolicy(env, seed=5), 20, seed=7)
    b = rollout(env, pg.RandomPolicy(env, seed=5), 20, seed=7)
    c = rollout(env, pg.RandomPolicy(env, seed=5), 20, seed=8)
    assert len(a) == len(b) > 5
    for (oa, ra, _), (ob, rb, _) in zip(a, b, strict=True):
        for k in oa:
            np.testing.assert_array_equal(oa[k], ob[k])
        assert ra == rb
    assert any(not np.array_equal(x[0]["state"], y[0]["state"]) for x, y in zip(a, c, strict=False))


def test_mpc_policy_through_the_env_flies_what_the_closed_loop_flies():
    """The policy sees only the observation, yet flies the very trajectory of ClosedLoop."""
    env = pg.MarkerTrackingEnv()
    steps = rollout(env, pg.MpcPolicy(env), 100, seed=3)
    flown = np.array([info["true_position"] for _, _, info in steps])
    res = ClosedLoop(env.scenario.with_changes(seed=3, duration=1.0)).run()
    # The log holds the state at the start of each cycle, the env's info the state after it.
    np.testing.assert_allclose(flown[:-1], res.log["p_true"][1:], atol=1e-8)


def test_actions_outside_the_space_are_clipped_and_bad_ones_refused():
    env = pg.MarkerTrackingEnv(action_mode="thrust")
    obs, _ = env.reset(seed=0)
    th = env.scenario.platform.thrust
    obs, _, _, _, info = env.step(np.full(env.np, 3.0))
    assert info["action_clipped"]
    np.testing.assert_allclose(obs["state"][13:], th.max)  # clipped to +1: the upper bound
    obs, _, _, _, info = env.step(np.zeros(env.np))
    assert not info["action_clipped"]
    np.testing.assert_allclose(obs["state"][13:], 0.5 * (th.min + th.max))
    with pytest.raises(ValueError, match="finite"):
        env.step(np.full(env.np, np.nan))
    with pytest.raises(ValueError, match="shape"):
        env.step(np.zeros(env.np + 1))


def test_thrust_rate_action_integrates_the_command():
    env = pg.MarkerTrackingEnv()
    obs, _ = env.reset(seed=0)
    th = env.scenario.platform.thrust
    g0 = obs["state"][13:].copy()
    obs, *_ = env.step(np.full(env.np, 0.5))
    u = 0.5 * (th.rate_min + th.rate_max) + 0.5 * 0.5 * (th.rate_max - th.rate_min)
    np.testing.assert_allclose(obs["state"][13:], np.clip(g0 + u * 0.01, th.min, th.max))


def test_flattened_observation_and_policy():
    env = pg.MarkerTrackingEnv(flatten=True)
    obs, _ = env.reset(seed=0)
    assert isinstance(obs, np.ndarray) and obs in env.observation_space
    steps = rollout(env, pg.MpcPolicy(env), 10, seed=0)
    assert all(o in env.observation_space for o, _, _ in steps)


def test_ground_truth_only_in_info():
    env = pg.MarkerTrackingEnv()
    obs, info = env.reset(seed=0)
    assert set(obs) == set(pg.OBS_KEYS)
    for key in ("true_position", "true_quaternion", "visible_true"):
        assert key in info
    # The state is the filter's: after a few cycles it differs from the truth (noise), slightly.
    for _ in range(30):
        obs, _, _, _, info = env.step(np.zeros(env.np))
    d = np.linalg.norm(obs["state"][0:3] - info["true_position"])
    assert 0.0 < d < 0.05


@pytest.mark.slow
def test_mpc_policy_keeps_n_min_in_view_a_random_policy_does_not():
    env = gym.make("pcnmpc/MarkerTracking-v0", scenario=EXAMPLES / "fig2_upper.yaml")
    steps = rollout(env, pg.MpcPolicy(env), 10_000, seed=0)
    n_min = env.unwrapped.n_min
    assert len(steps) == 900 and not steps[-1][2]["crashed"]
    assert min(info["visible_true"] for _, _, info in steps) >= n_min
    rnd = rollout(env, pg.RandomPolicy(env, seed=0), 10_000, seed=0)
    worst = min(info["visible_true"] for _, _, info in rnd)
    assert rnd[-1][2]["crashed"] or worst < n_min
    assert sum(r for _, r, _ in steps) > sum(r for _, r, _ in rnd)


@pytest.mark.slow
def test_async_vector_env_with_two_workers_reproduces_single_envs():
    venv = gym.vector.AsyncVectorEnv(
        [lambda: gym.make("pcnmpc/MarkerTracking-v0") for _ in range(2)]
    )
    try:
        obs, _ = venv.reset(seed=[11, 12])
        actions = np.zeros((2, 4))
        for _ in range(5):
            obs, rew, term, trunc, _ = venv.step(actions)
    finally:
        venv.close()
    for i, seed in enumerate((11, 12)):
        env = pg.MarkerTrackingEnv()
        o, _ = env.reset(seed=seed)
        for _ in range(5):
            o, r, *_ = env.step(np.zeros(4))
        np.testing.assert_array_equal(obs["state"][i], o["state"])
        assert rew[i] == r


@pytest.mark.slow
def test_rendered_variant_with_image_observation():
    env = gym.make("pcnmpc/MarkerTrackingRendered-v0", image=True, render_mode="rgb_array")
    obs, _ = env.reset(seed=0)
    for _ in range(5):
        obs, *_ = env.step(np.zeros(4))
    w, h = env.unwrapped.scenario.platform.camera.resolution
    assert obs["image"].shape == (h, w) and obs["image"].std() > 5.0
    assert obs in env.observation_space
    frame = env.render()
    assert frame.shape == (h, w, 3)
    env.close()
