"""Gymnasium environments on pcnmpc's world, camera and filter (extra ``pcnmpc[gym]``).

``import pcnmpc.gym`` registers:

- ``pcnmpc/MarkerTracking-v0``: geometric camera (fast: learning and evaluation);
- ``pcnmpc/MarkerTrackingRendered-v0``: rendered images and AprilTag detection.

>>> import gymnasium as gym, pcnmpc.gym
>>> env = gym.make("pcnmpc/MarkerTracking-v0", scenario="fig2_upper")
>>> obs, info = env.reset(seed=0)

``MpcPolicy`` flies pcnmpc's N-MPC on the same observations (an expert and a baseline). See
:mod:`pcnmpc.gym.env` for the action, observation and reward.
"""

from __future__ import annotations

import gymnasium as _gym

from .env import OBS_KEYS, MarkerTrackingEnv, RewardWeights
from .policy import MpcPolicy, RandomPolicy

__all__ = ["OBS_KEYS", "MarkerTrackingEnv", "MpcPolicy", "RandomPolicy", "RewardWeights"]

for _id, _kw in (
    ("pcnmpc/MarkerTracking-v0", {"camera": "geometric"}),
    ("pcnmpc/MarkerTrackingRendered-v0", {"camera": "rendered"}),
):
    if _id not in _gym.registry:
        _gym.register(id=_id, entry_point="pcnmpc.gym.env:MarkerTrackingEnv", kwargs=_kw)
