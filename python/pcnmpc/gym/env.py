"""``MarkerTrackingEnv``: the closed loop of pcnmpc as a Gymnasium environment.

The world, the camera (geometric or rendered), the IMU and the ESKF are those of
:class:`pcnmpc.loop.ClosedLoop`; the policy takes the place of the N-MPC. One ``step`` is one control
cycle of the scenario (``1 / controller.rate``, 10 ms by default).

Action (``Box(-1, 1, (np,))``), scaled from the platform's bounds:

- ``action_mode="thrust_rate"`` (default, the N-MPC's input): ``u = mid + a * half`` of
  ``[rate_min, rate_max]`` and the command ``gamma + u * dt`` clipped to the thrust bounds, ``gamma``
  the previous command;
- ``action_mode="thrust"``: the command ``mid + a * half`` of ``[min, max]``.

An action outside ``[-1, 1]`` is clipped to it (and counted in ``info["action_clipped"]``); a
non-finite action raises ``ValueError``.

Observation (a ``Dict``; ``flatten=True`` gives one ``Box`` in the order of :attr:`OBS_KEYS`), all
from the filter, never the truth:

- ``state`` (13 + np): estimated position, quaternion ``[w, x, y, z]``, velocity, body rates, and
  the last thrust command;
- ``reference`` (N+1, 7): at the N-MPC's node times ahead, the reference position relative to the
  estimated one, the reference velocity and yaw;
- ``markers`` (M, 5): the mapped markers in the body frame, their weight ``exp(-mu tr P_i)`` and a
  1/0 flag (rows beyond the map are zero), M the filter's capacity;
- ``visible`` (1,): markers the camera delivered at its last frame; ``time`` (1,): seconds;

values are clipped to the bounds of the space (positions 1 km, speeds 100 m/s, rates 100 rad/s);
- ``image`` (H, W) uint8, with ``image=True`` (rendered camera only).

Reward per step (``RewardWeights``): ``- tracking |p - p_ref|^2 - visibility max(0, n_min - n)
- effort |a|^2 / np``, with ``p`` and ``n`` (markers truly in view) from the ground truth, and
``- crash`` once on a crash. ``terminated`` on a crash (ground, envelope, flip, diverged estimate),
``truncated`` at the scenario's duration. Ground truth is in ``info`` only.
"""

from __future__ import annotations

from collections.abc import Mapping
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import gymnasium as gym
import numpy as np
from gymnasium import spaces

from ..config import ScenarioConfig, load_scenario
from ..loop.closed_loop import ClosedLoop
from ..loop.metrics import true_visible
from ..rotations import quat_to_matrix

__all__ = ["OBS_KEYS", "MarkerTrackingEnv", "RewardWeights"]

OBS_KEYS = ("state", "reference", "markers", "visible", "time")


@dataclass(frozen=True)
class RewardWeights:
    """Weights of the reward's terms (see the module docstring)."""

    tracking: float = 1.0
    visibility: float = 1.0
    effort: float = 0.01
    crash: float = 100.0


class MarkerTrackingEnv(gym.Env):
    """A multirotor that must follow its reference while keeping fiducial markers in view.

    Args:
        scenario: a scenario file (path or bundled name), mapping or :class:`ScenarioConfig`;
            default the bundled ``fig2_upper``.
        camera: override of the scenario's ``camera_mode`` (``geometric`` or ``rendered``).
        action_mode: ``thrust_rate`` or ``thrust``.
        flatten: one ``Box`` observation instead of the ``Dict``.
        image: add the onboard image to the observation (rendered camera).
        reward: the reward's weights.
        render_mode: ``rgb_array``: ``render()`` returns the onboard image (see :meth:`render`).
    """

    metadata = {"render_modes": ["rgb_array"], "render_fps": 30}

    def __init__(
        self,
        scenario: str | Path | Mapping[str, Any] | ScenarioConfig | None = None,
        *,
        camera: str | None = None,
        action_mode: str = "thrust_rate",
        flatten: bool = False,
        image: bool = False,
        reward: RewardWeights | None = None,
        render_mode: str | None = None,
    ) -> None:
        if action_mode not in ("thrust_rate", "thrust"):
            raise ValueError(f"action_mode must be thrust_rate or thrust, got {action_mode!r}")
        if render_mode not in (None, "rgb_array"):
            raise ValueError(f"render_mode must be None or rgb_array, got {render_mode!r}")
        if scenario is None:
            from ..resources import examples_dir

            scenario = examples_dir() / "fig2_upper.yaml"
        sc = scenario if isinstance(scenario, ScenarioConfig) else load_scenario(scenario)
        if camera is not None:
            sc = sc.with_changes(camera_mode=camera)
        if image and sc.camera_mode != "rendered":
            raise ValueError("image observations need camera='rendered'")
        self.scenario = sc
        self.action_mode = action_mode
        self.flatten = bool(flatten)
        self.image = bool(image)
        self.reward_weights = reward or RewardWeights()
        self.render_mode = render_mode
        plat = sc.platform
        self.np = len(plat.propellers)
        th = plat.thrust
        self._t_lo, self._t_hi = float(th.min), float(th.max)
        self._r_lo, self._r_hi = float(th.rate_min), float(th.rate_max)
        self.n_nodes = int(sc.controller.nodes) + 1
        self.node_dt = float(sc.controller.horizon) / int(sc.controller.nodes)
        self.max_markers = int(sc.estimator_settings.max_markers)
        self.n_min = int(sc.controller.min_visible)
        self.mu = float(sc.controller.quality_decay)
        self.action_space = spaces.Box(-1.0, 1.0, shape=(self.np,), dtype=np.float64)
        # Bounds far beyond a flying vehicle (the crash envelope is 100 m); values are clipped to them.
        P, V, W = 1e3, 1e2, 1e2
        x_hi = np.r_[[P] * 3, [1.0] * 4, [V] * 3, [W] * 3, [self._t_hi] * self.np]
        x_lo = np.r_[-x_hi[:13], [self._t_lo] * self.np]
        r_hi = np.tile([P, P, P, V, V, V, P], (self.n_nodes, 1))
        m_hi = np.tile([P, P, P, 1.0, 1.0], (self.max_markers, 1))
        m_lo = np.tile([-P, -P, -P, 0.0, 0.0], (self.max_markers, 1))
        d = {
            "state": spaces.Box(x_lo, x_hi, dtype=np.float64),
            "reference": spaces.Box(-r_hi, r_hi, dtype=np.float64),
            "markers": spaces.Box(m_lo, m_hi, dtype=np.float64),
            "visible": spaces.Box(0.0, float(len(sc.markers.items)), shape=(1,), dtype=np.float64),
            "time": spaces.Box(0.0, float(sc.duration) + 1.0, shape=(1,), dtype=np.float64),
        }
        w, h = plat.camera.resolution
        if self.image:
            d["image"] = spaces.Box(0, 255, shape=(h, w), dtype=np.uint8)
        self._dict_space = spaces.Dict(d)
        self.observation_space = (
            spaces.flatten_space(self._dict_space) if self.flatten else self._dict_space
        )
        self.loop: ClosedLoop | None = None
        self._cmd = np.zeros(self.np)

    # ------------------------------------------------------------------ gymnasium API
    def reset(
        self, *, seed: int | None = None, options: dict[str, Any] | None = None
    ) -> tuple[Any, dict[str, Any]]:
        """A new episode. ``seed`` reseeds everything (world, noise, camera): the same seed gives
        the same episode. Without it, the scenario's seed the first time, then the next one."""
        super().reset(seed=seed)
        if seed is not None:
            episode_seed = int(seed)
        elif self.loop is None:
            episode_seed = int(self.scenario.seed)
        else:
            episode_seed = int(self.loop.scenario.seed) + 1
        if self.loop is not None:
            self.close()
        self.loop = ClosedLoop(self.scenario.with_changes(seed=episode_seed), policy=self._apply)
        self._cmd = np.array(self.loop.world.command(), dtype=float)
        self._pending = self._cmd.copy()
        self._crash_paid = False
        return self._observation(), self._info(clipped=False)

    def step(self, action: Any) -> tuple[Any, float, bool, bool, dict[str, Any]]:
        if self.loop is None:
            raise RuntimeError("call reset() before step()")
        a = np.asarray(action, dtype=float).reshape(-1)
        if a.shape != (self.np,):
            raise ValueError(f"action must have shape ({self.np},), got {np.shape(action)}")
        if not np.all(np.isfinite(a)):
            raise ValueError("action must be finite")
        clipped = bool(np.any(np.abs(a) > 1.0))
        a = np.clip(a, -1.0, 1.0)
        loop = self.loop
        if self.action_mode == "thrust":
            cmd = 0.5 * (self._t_lo + self._t_hi) + a * 0.5 * (self._t_hi - self._t_lo)
        else:
            u = 0.5 * (self._r_lo + self._r_hi) + a * 0.5 * (self._r_hi - self._r_lo)
            cmd = self._cmd + u * loop.control_period
        self._pending = np.clip(cmd, self._t_lo, self._t_hi)
        loop.step()
        obs = self._observation()
        info = self._info(clipped=clipped)
        terminated = bool(loop.crashed)
        truncated = bool(loop.done and not loop.crashed)
        r = self._reward(a, info)
        if terminated and not self._crash_paid:
            r -= self.reward_weights.crash
            self._crash_paid = True
        return obs, float(r), terminated, truncated, info

    def render(self) -> np.ndarray | None:
        """``rgb_array``: the onboard image (rendered camera) or, with the geometric camera, the
        accepted tags of the last frame drawn from their corners."""
        if self.render_mode != "rgb_array" or self.loop is None:
            return None
        loop = self.loop
        image = getattr(loop.camera, "last_image", None)
        if image is None:
            import cv2

            w, h = loop.platform.camera.resolution
            image = np.full((h, w), 40, dtype=np.uint8)
            for o in getattr(loop, "last_observations", ()):
                c = np.round(np.asarray(o.corners, dtype=float)).astype(np.int32)
                cv2.fillPoly(image, [c], 220)
                cv2.polylines(image, [c], True, 255, 1)
        return np.repeat(np.asarray(image)[:, :, None], 3, axis=2)

    def close(self) -> None:
        if self.loop is not None:
            close = getattr(self.loop.camera, "close", None)
            if close is not None:
                close()
        self.loop = None

    # ------------------------------------------------------------------ internals
    def _apply(self, loop: ClosedLoop, t: float, x_est: np.ndarray) -> np.ndarray:
        """ClosedLoop's policy hook: the command the last action asked for."""
        self._cmd = self._pending.copy()
        return self._cmd

    def _estimate(self) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
        loop = self.loop
        assert loop is not None
        est = loop.estimator
        if est is None:  # estimator: ground_truth
            x = loop.world.state()[:13]
            ids = np.array(sorted(loop._last_seen), dtype=int)
            idx = [int(np.flatnonzero(loop.marker_ids_true == i)[0]) for i in ids]
            return x, ids, loop.marker_positions_true[idx].reshape(-1, 3), np.ones(len(ids))
        snap = est.snapshot()  # one call for the filter's values
        return (
            snap.state,
            snap.marker_ids,
            snap.marker_positions,
            np.exp(-self.mu * snap.marker_traces),
        )

    def _observation(self) -> Any:
        loop = self.loop
        assert loop is not None
        x, _, pos, weights = self._estimate()
        t = loop.time
        t_nodes = t + self.node_dt * np.arange(self.n_nodes)
        p_ref, v_ref, yaw_ref = loop.reference(t_nodes)
        reference = np.column_stack([p_ref - x[0:3], v_ref, yaw_ref])
        markers = np.zeros((self.max_markers, 5))
        m = min(len(pos), self.max_markers)
        if m:
            R = quat_to_matrix(x[3:7])
            markers[:m, 0:3] = (pos[:m] - x[0:3]) @ R  # R^T (p_i - p), row-wise
            markers[:m, 3] = weights[:m]
            markers[:m, 4] = 1.0
        obs: dict[str, Any] = {
            "state": np.concatenate([x, self._cmd]),
            "reference": reference,
            "markers": markers,
            "visible": np.array([float(len(getattr(loop, "last_observations", ())))]),
            "time": np.array([t]),
        }
        for k, v in obs.items():
            box = self._dict_space[k]
            obs[k] = np.clip(v, box.low, box.high)
        if self.image:
            obs["image"] = np.array(loop.camera.last_image, dtype=np.uint8, copy=True)
        if self.flatten:
            return spaces.flatten(self._dict_space, obs)
        return obs

    def _info(self, *, clipped: bool) -> dict[str, Any]:
        loop = self.loop
        assert loop is not None
        s = loop.world.state()
        cam = loop.platform.camera
        mask = true_visible(
            s[0:3],
            s[3:7],
            cam.position,
            cam.R_BC,
            cam.tan_half_h,
            cam.tan_half_v,
            loop.marker_positions_true,
        )
        p_ref = loop.reference(np.array([loop.time]))[0][0]
        return {
            "time": loop.time,
            "true_position": s[0:3].copy(),
            "true_quaternion": s[3:7].copy(),
            "true_velocity": s[7:10].copy(),
            "true_thrusts": s[13:].copy(),
            "reference_position": np.asarray(p_ref, dtype=float),
            "visible_true": int(mask.sum()),
            "n_min": self.n_min,
            "crashed": bool(loop.crashed),
            "crash_reason": loop.crash_reason or None,
            "action_clipped": clipped,
        }

    def _reward(self, a: np.ndarray, info: Mapping[str, Any]) -> float:
        w = self.reward_weights
        err = np.asarray(info["true_position"]) - np.asarray(info["reference_position"])
        missing = max(0, self.n_min - int(info["visible_true"]))
        return -(
            w.tracking * float(err @ err)
            + w.visibility * missing
            + w.effort * float(a @ a) / self.np
        )
