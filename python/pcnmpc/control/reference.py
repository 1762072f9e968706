"""Waypoint reference trajectories for the N-MPC (the paper's B-spline planner, Sec. IV-C).

Between two waypoints the position follows a quintic Hermite segment whose end velocities are chosen
per axis (zero at the first and last waypoint and where the motion reverses, a weighted harmonic
mean of the neighbouring slopes elsewhere, so no axis overshoots) and whose end accelerations are
zero. Position, velocity and acceleration are therefore continuous everywhere (C2), including the
hold before the first and after the last waypoint. Yaw (degrees in the waypoints, radians out) is
interpolated the same way, unwrapped.
"""

from __future__ import annotations

from collections.abc import Iterable, Mapping, Sequence
from dataclasses import dataclass
from typing import Any

import numpy as np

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


# Quintic Hermite basis with zero end accelerations, as coefficients of 1, s, ..., s^5 (rows):
# h00, h10, h11 (the value: y = y1 + h00 (y0 - y1) + h10 v0 + h11 v1), their first (d..) and
# second (a..) derivatives in s.
_POWERS = np.arange(6)
_HERMITE = np.array(
    [
        # h00  h10  h11   d00   d10   d11   a00   a10   a11
        [1.0, 0.0, 0.0, 0.0, 1.0, 0.0, 0.0, 0.0, 0.0],
        [0.0, 1.0, 0.0, 0.0, 0.0, 0.0, -60.0, -36.0, -24.0],
        [0.0, 0.0, 0.0, -30.0, -18.0, -12.0, 180.0, 96.0, 84.0],
        [-10.0, -6.0, -4.0, 60.0, 32.0, 28.0, -120.0, -60.0, -60.0],
        [15.0, 8.0, 7.0, -30.0, -15.0, -15.0, 0.0, 0.0, 0.0],
        [-6.0, -3.0, -3.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0],
    ]
)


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
        tt = np.atleast_1d(np.asarray(t, dtype=float))
        T, Yk = self.times, self._y
        if T.size == 1:  # one waypoint: a hold
            Y = np.repeat(Yk, tt.size, axis=0)
            V = np.zeros_like(Y)
            A = np.zeros_like(Y)
        else:
            # Outside the waypoints s clips to 0 (first segment) or 1 (last), where the basis
            # gives the end point itself; V and A are zeroed there (the hold).
            i = np.minimum(np.maximum(np.searchsorted(T, tt, side="right") - 1, 0), T.size - 2)
            h = (T[i + 1] - T[i])[:, None]
            s = np.minimum(np.maximum((tt - T[i])[:, None] / h, 0.0), 1.0)
            B = (s**_POWERS) @ _HERMITE  # (n, 9): the columns of _HERMITE
            y0, y1 = Yk[i], Yk[i + 1]
            dy = y0 - y1
            v0, v1 = self._v[i] * h, self._v[i + 1] * h  # in segment units
            Y = y1 + B[:, 0:1] * dy + B[:, 1:2] * v0 + B[:, 2:3] * v1
            V = (B[:, 3:4] * dy + B[:, 4:5] * v0 + B[:, 5:6] * v1) / h
            A = (B[:, 6:7] * dy + B[:, 7:8] * v0 + B[:, 8:9] * v1) / (h * h)
            hold = (tt <= T[0]) | (tt >= T[-1])
            V[hold] = 0.0
            A[hold] = 0.0
        return ReferenceSample(
            position=Y[:, :3],
            velocity=V[:, :3],
            acceleration=A[:, :3],
            yaw=Y[:, 3],
            yaw_rate=V[:, 3],
        )

    def __call__(
        self, t: float | Sequence[float] | np.ndarray
    ) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        s = self.sample(t)
        return s.position, s.velocity, s.yaw
