"""Policies for :class:`MarkerTrackingEnv`: the N-MPC on the environment's observations, and a random
baseline."""

from __future__ import annotations

from typing import Any

import numpy as np
from gymnasium import spaces

from ..control.controller import Controller
from ..rotations import quat_to_matrix
from .env import MarkerTrackingEnv

__all__ = ["MpcPolicy", "RandomPolicy"]


class MpcPolicy:
    """pcnmpc's perception-aware N-MPC as a policy: an expert to imitate and a baseline to beat.

    It sees what the environment's observation holds and nothing else: the filter's state, the
    reference at the node times, the mapped markers (body frame, with their weights), and the time.
    The markers are put back into the world frame with the estimated pose, so that the controller
    gets exactly what it gets in :class:`pcnmpc.loop.ClosedLoop`.

    Args:
        env: the environment (its scenario gives the platform and the controller settings).
        perception: override of ``controller.perception`` (False: the baseline without the
            visibility terms).
    """

    def __init__(self, env: MarkerTrackingEnv, *, perception: bool | None = None) -> None:
        base = env.unwrapped if hasattr(env, "unwrapped") else env
        if not isinstance(base, MarkerTrackingEnv):
            raise TypeError("MpcPolicy needs a MarkerTrackingEnv (or a wrapper of one)")
        sc = base.scenario
        if perception is not None:
            sc = sc.with_controller(perception=perception)
        self.env = base
        self.scenario = sc
        self.controller = Controller(
            sc.platform,
            sc.controller,
            max_markers=sc.estimator_settings.max_markers,
            marker_size=sc.markers.size,
        )
        self.controller.count_model = sc.controller.count_model
        th = sc.platform.thrust
        self._lo, self._hi = float(th.rate_min), float(th.rate_max)
        self._t_lo, self._t_hi = float(th.min), float(th.max)

    def reset(self) -> None:
        """Forget the plan (call at each episode's start)."""
        self.controller.reset()

    def __call__(self, obs: Any) -> np.ndarray:
        env = self.env
        if not isinstance(obs, dict):
            obs = spaces.unflatten(env._dict_space, obs)
        x = np.asarray(obs["state"], dtype=float)[:13]
        t = float(obs["time"][0])
        ref = np.asarray(obs["reference"], dtype=float)
        ctl = self.controller
        ctl.set_reference(ref[:, 0:3] + x[0:3], ref[:, 3:6], ref[:, 6])
        mk = np.asarray(obs["markers"], dtype=float)
        valid = mk[:, 4] > 0.5
        R = quat_to_matrix(x[3:7])
        pos_W = x[0:3] + mk[valid, 0:3] @ R.T
        ctl.set_markers(pos_W, lambdas=np.clip(mk[valid, 3], 0.0, None))
        cmd = ctl.step(t, x)
        if env.action_mode == "thrust":
            mid, half = 0.5 * (self._t_lo + self._t_hi), 0.5 * (self._t_hi - self._t_lo)
            return np.clip((cmd - mid) / half, -1.0, 1.0)
        mid, half = 0.5 * (self._lo + self._hi), 0.5 * (self._hi - self._lo)
        return np.clip((ctl.input - mid) / half, -1.0, 1.0)


class RandomPolicy:
    """Uniform actions from the environment's action space (seeded)."""

    def __init__(self, env: Any, seed: int = 0) -> None:
        self.space = env.action_space
        self.space.seed(seed)

    def reset(self) -> None:
        pass

    def __call__(self, obs: Any) -> np.ndarray:
        return np.asarray(self.space.sample(), dtype=float)
