"""Waypoint reference trajectories for the N-MPC (the paper's B-spline planner, Sec. IV-C).

Between two waypoints the position follows a quintic Hermite segment whose end velocities are chosen
per axis (zero at the first and last waypoint and where the motion reverses, a weighted harmonic
mean of the neighbouring slopes elsewhere, so no axis overshoots) and whose end accelerations are
zero. Position, velocity and acceleration are therefore continuous everywhere (C2), including the
hold before the first and after the last waypoint. Yaw (degrees in the waypoints, radians out) is
interpolated the same way, unwrapped. The segments are evaluated in C++ (``_core.hermite_sample``),
all node times of a control step in one call.
"""

from __future__ import annotations

from collections.abc import Iterable, Mapping, Sequence
from dataclasses import dataclass
from typing import Any

import numpy as np

from .. import _core

__all__ = ["ReferenceSample", "WaypointTrajectory"]


@dataclass(frozen=True)
class ReferenceSample:
    """Reference at the requested times: arrays with a leading time axis."""

    position: np.ndarray  # (n, 3) m
    velocity: np.ndarray  # (n, 3) m/s
    acceleration: np.ndarray  # (n, 3) m/s^2
    yaw: np.ndarray  # (n,) rad
    yaw_rate: np.ndarray  # (n,) rad/s


def _slopes(t: np.ndarray, y: np.ndarray) -> np.ndarray:
    """Knot velocities (monotone, Fritsch-Carlson-like): y has shape (n, d)."""
    n = len(t)
    v = np.zeros_like(y)
    if n < 3:
        return v
    h = np.diff(t)
    d = np.diff(y, axis=0) / h[:, None]
    for i in range(1, n - 1):
        a, b = d[i - 1], d[i]
        w1, w2 = 2 * h[i] + h[i - 1], h[i] + 2 * h[i - 1]
        same = a * b > 0
        with np.errstate(divide="ignore", invalid="ignore"):
            hm = (w1 + w2) / (w1 / np.where(same, a, 1.0) + w2 / np.where(same, b, 1.0))
        v[i] = np.where(same, hm, 0.0)
    return v


class WaypointTrajectory:
    """Smooth trajectory through timed waypoints; holds the first/last waypoint outside.

    Call it with a time array: ``p, v, yaw = traj(t)`` (shapes (n, 3), (n, 3), (n,)); ``sample(t)``
    gives also accelerations and the yaw rate.
    """

    def __init__(
        self,
        times: Sequence[float] | np.ndarray,
        positions: Sequence[Sequence[float]] | np.ndarray,
        yaw_deg: Sequence[float | None] | np.ndarray | None = None,
    ) -> None:
        t = np.asarray(times, dtype=float).reshape(-1)
        p = np.asarray(positions, dtype=float)
        if p.ndim != 2 or p.shape[1] != 3 or p.shape[0] != t.size or t.size < 1:
            raise ValueError("waypoints: need times (n,) and positions (n, 3), n >= 1")
        if not (np.all(np.isfinite(t)) and np.all(np.isfinite(p))):
            raise ValueError("waypoints: times and positions must be finite")
        if np.any(np.diff(t) <= 0):
            raise ValueError("waypoints: times must be strictly increasing")
        if yaw_deg is None:
            yaw = np.zeros(t.size)
        else:
            raw = [np.nan if y is None else float(y) for y in yaw_deg]
            if len(raw) != t.size:
                raise ValueError("waypoints: yaw_deg must have one entry per waypoint")
            yaw = np.radians(np.asarray(raw))
            # A waypoint without yaw keeps the previous one (the first defaults to 0).
            for i in range(t.size):
                if np.isnan(yaw[i]):
                    yaw[i] = yaw[i - 1] if i else 0.0
            yaw = np.unwrap(yaw)
        self.times = t
        self.positions = p
        self.yaw = yaw
        y = np.column_stack([p, yaw])
        self._y = y
        self._v = _slopes(t, y)

    @classmethod
    def from_waypoints(cls, waypoints: Iterable[Any]) -> WaypointTrajectory:
        """From scenario waypoints (objects or mappings with t, position, optional yaw_deg)."""
        ts, ps, ys = [], [], []
        for w in waypoints:
            get = w.get if isinstance(w, Mapping) else lambda k, _w=w: getattr(_w, k, None)
            ts.append(get("t"))
            ps.append(get("position"))
            ys.append(get("yaw_deg"))
        return cls(ts, ps, None if all(y is None for y in ys) else ys)

    @property
    def duration(self) -> float:
        return float(self.times[-1])

    def sample(self, t: float | Sequence[float] | np.ndarray) -> ReferenceSample:
        tt = np.atleast_1d(np.asarray(t, dtype=float)).reshape(-1)
        Y, V, A = _core.hermite_sample(self.times, self._y, self._v, tt)
        return ReferenceSample(
            position=Y[:, :3],
            velocity=V[:, :3],
            acceleration=A[:, :3],
            yaw=Y[:, 3],
            yaw_rate=V[:, 3],
        )

    def controller_reference(self, t: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """Positions (3, n), velocities (3, n) and yaw (n,) at the finite times ``t`` (n,), laid out
        as the controller takes them: what ``__call__`` gives, without its checks and copies (the
        waypoints were checked when the trajectory was built; the controller's fast path)."""
        Y, V, _ = _core.hermite_sample(self.times, self._y, self._v, t)
        return Y[:, :3].T, V[:, :3].T, Y[:, 3]

    def __call__(
        self, t: float | Sequence[float] | np.ndarray
    ) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        s = self.sample(t)
        return s.position, s.velocity, s.yaw
