"""Rotations, the one place for them: Hamilton quaternions ``[w, x, y, z]`` (MuJoCo's order), rotation
matrices, rotation vectors and the files' roll-pitch-yaw angles (design.md, formats.md).

``q`` rotates body vectors into the world, ``v_W = R(q) v_B``; orientation errors are rotation vectors
of the local (right) perturbation ``q_ref^-1 (x) q``. Everything above this module imports it; it
imports nothing of the package.
"""

from __future__ import annotations

import math
from collections.abc import Sequence

import numpy as np

__all__ = [
    "matrix_to_quat",
    "matrix_to_rpy_deg",
    "quat_angle_deg",
    "quat_multiply",
    "quat_to_matrix",
    "quats_to_matrices",
    "rotation_error_deg",
    "rotvec_to_matrix",
    "rpy_deg_to_matrix",
    "yaw_quaternion",
    "yaw_to_quaternion",
]


def quat_to_matrix(q: np.ndarray) -> np.ndarray:
    """Rotation matrix of a quaternion [w, x, y, z] (normalised first)."""
    w, x, y, z = np.asarray(q, dtype=float) / np.linalg.norm(q)
    return np.array(
        [
            [1 - 2 * (y * y + z * z), 2 * (x * y - w * z), 2 * (x * z + w * y)],
            [2 * (x * y + w * z), 1 - 2 * (x * x + z * z), 2 * (y * z - w * x)],
            [2 * (x * z - w * y), 2 * (y * z + w * x), 1 - 2 * (x * x + y * y)],
        ]
    )


def quats_to_matrices(q: np.ndarray) -> np.ndarray:
    """Rotation matrices (n, 3, 3) of quaternions (n, 4) [w, x, y, z]: :func:`quat_to_matrix` vectorised."""
    q = np.asarray(q, dtype=float)
    q = q / np.linalg.norm(q, axis=1, keepdims=True)
    w, x, y, z = q.T
    R = np.empty((len(q), 3, 3))  # filled in place: np.stack costs more than the arithmetic
    R[:, 0, 0], R[:, 0, 1], R[:, 0, 2] = (
        1 - 2 * (y * y + z * z),
        2 * (x * y - w * z),
        2 * (x * z + w * y),
    )
    R[:, 1, 0], R[:, 1, 1], R[:, 1, 2] = (
        2 * (x * y + w * z),
        1 - 2 * (x * x + z * z),
        2 * (y * z - w * x),
    )
    R[:, 2, 0], R[:, 2, 1], R[:, 2, 2] = (
        2 * (x * z - w * y),
        2 * (y * z + w * x),
        1 - 2 * (x * x + y * y),
    )
    return R


def quat_multiply(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """Hamilton product a (x) b of quaternions [w, x, y, z]."""
    aw, ax, ay, az = (float(v) for v in a)
    bw, bx, by, bz = (float(v) for v in b)
    return np.array(
        [
            aw * bw - ax * bx - ay * by - az * bz,
            aw * bx + ax * bw + ay * bz - az * by,
            aw * by - ax * bz + ay * bw + az * bx,
            aw * bz + ax * by - ay * bx + az * bw,
        ]
    )


def quat_angle_deg(q1: np.ndarray, q2: np.ndarray) -> np.ndarray:
    """Angle of the rotation between two (arrays of) unit quaternions, degrees."""
    d = np.abs(np.sum(np.atleast_2d(q1) * np.atleast_2d(q2), axis=-1))
    return np.degrees(2.0 * np.arccos(np.clip(d, 0.0, 1.0)))


def rotation_error_deg(q_a: np.ndarray, q_b: np.ndarray) -> float:
    """Angle of the rotation between two quaternions (normalised first), degrees."""
    qa = np.asarray(q_a, dtype=float) / np.linalg.norm(q_a)
    qb = np.asarray(q_b, dtype=float) / np.linalg.norm(q_b)
    return math.degrees(2.0 * math.acos(min(1.0, abs(float(qa @ qb)))))


def matrix_to_quat(R: np.ndarray) -> np.ndarray:
    """Hamilton quaternion ``[w, x, y, z]`` (w >= 0) of a rotation matrix (Shepperd's method)."""
    R = np.asarray(R, dtype=float)
    t = np.trace(R)
    if t > 0.0:
        s = 2.0 * math.sqrt(1.0 + t)
        q = np.array(
            [0.25 * s, (R[2, 1] - R[1, 2]) / s, (R[0, 2] - R[2, 0]) / s, (R[1, 0] - R[0, 1]) / s]
        )
    else:
        i = int(np.argmax(np.diag(R)))
        j, k = (i + 1) % 3, (i + 2) % 3
        s = 2.0 * math.sqrt(max(1.0 + R[i, i] - R[j, j] - R[k, k], 1e-300))
        q = np.empty(4)
        q[0] = (R[k, j] - R[j, k]) / s
        q[1 + i] = 0.25 * s
        q[1 + j] = (R[j, i] + R[i, j]) / s
        q[1 + k] = (R[k, i] + R[i, k]) / s
    q /= np.linalg.norm(q)
    return -q if q[0] < 0.0 else q


def rotvec_to_matrix(v: Sequence[float] | np.ndarray) -> np.ndarray:
    """``Exp``: the rotation matrix of a rotation vector (axis times angle), by Rodrigues' formula."""
    v = np.asarray(v, dtype=float)
    a = float(np.linalg.norm(v))
    if a < 1e-12:
        return np.eye(3)
    k = v / a
    kx = np.array([[0.0, -k[2], k[1]], [k[2], 0.0, -k[0]], [-k[1], k[0], 0.0]])
    return np.eye(3) + math.sin(a) * kx + (1.0 - math.cos(a)) * (kx @ kx)


def rpy_deg_to_matrix(rpy_deg: Sequence[float] | np.ndarray) -> np.ndarray:
    """``R = Rz(y) Ry(p) Rx(r)`` of the child frame in its parent (formats.md), angles in degrees."""
    r, p, y = (math.radians(float(a)) for a in rpy_deg)
    cr, sr, cp, sp, cy, sy = (
        math.cos(r),
        math.sin(r),
        math.cos(p),
        math.sin(p),
        math.cos(y),
        math.sin(y),
    )
    rz = np.array([[cy, -sy, 0.0], [sy, cy, 0.0], [0.0, 0.0, 1.0]])
    ry = np.array([[cp, 0.0, sp], [0.0, 1.0, 0.0], [-sp, 0.0, cp]])
    rx = np.array([[1.0, 0.0, 0.0], [0.0, cr, -sr], [0.0, sr, cr]])
    return rz @ ry @ rx


def matrix_to_rpy_deg(R: np.ndarray) -> np.ndarray:
    """``[r, p, y]`` in degrees with ``R = Rz(y) Ry(p) Rx(r)``: the inverse of rpy_deg_to_matrix
    (pitch in [-90, 90]; at the gimbal lock the whole rotation about z goes into the yaw)."""
    R = np.asarray(R, dtype=float)
    p = -math.asin(max(-1.0, min(1.0, float(R[2, 0]))))
    if abs(float(R[2, 0])) < 1.0 - 1e-9:
        r = math.atan2(float(R[2, 1]), float(R[2, 2]))
        y = math.atan2(float(R[1, 0]), float(R[0, 0]))
    else:
        r = 0.0
        y = math.atan2(-float(R[0, 1]), float(R[1, 1]))
    return np.degrees([r, p, y])


def yaw_quaternion(yaw_deg: float) -> np.ndarray:
    """Quaternion [w, x, y, z] of a rotation by ``yaw_deg`` degrees about the world z axis."""
    h = 0.5 * math.radians(float(yaw_deg))
    return np.array([math.cos(h), 0.0, 0.0, math.sin(h)])


def yaw_to_quaternion(yaw: np.ndarray | float) -> np.ndarray:
    """Quaternions [w, x, y, z] of pure yaw rotations (radians), shape (n, 4)."""
    y = np.atleast_1d(np.asarray(yaw, dtype=float))
    q = np.zeros((y.size, 4))
    q[:, 0] = np.cos(0.5 * y)
    q[:, 3] = np.sin(0.5 * y)
    return q
