"""Rotation helpers for retargeting: quaternion interpolation, the smallest rotation between two directions,
bone frames from a direction and a reference axis, angles between directions.

Rotations are (..., 3, 3) float64 matrices acting on column vectors; quaternions are scipy's ``x, y, z, w``.
"""

from __future__ import annotations

import numpy as np
from scipy.spatial.transform import Rotation


def slerp(q0: np.ndarray, q1: np.ndarray, w: np.ndarray) -> np.ndarray:
    """Spherical interpolation of unit quaternions q0, q1 (..., 4) by weights w broadcastable to (...)."""
    w = np.asarray(w, dtype=np.float64)[..., None]
    d = np.sum(q0 * q1, axis=-1, keepdims=True)
    q1 = np.where(d < 0, -q1, q1)  # the short way round
    d = np.abs(d).clip(max=1.0)
    theta = np.arccos(d)
    s = np.sin(theta)
    small = s < 1e-6
    a = np.where(small, 1 - w, np.sin((1 - w) * theta) / np.where(small, 1, s))
    b = np.where(small, w, np.sin(w * theta) / np.where(small, 1, s))
    q = a * q0 + b * q1
    return q / np.linalg.norm(q, axis=-1, keepdims=True)


def mats_to_quats(m: np.ndarray) -> np.ndarray:
    """(..., 3, 3) rotation matrices -> (..., 4) quaternions."""
    return Rotation.from_matrix(m.reshape(-1, 3, 3)).as_quat().reshape(*m.shape[:-2], 4)


def quats_to_mats(q: np.ndarray) -> np.ndarray:
    """(..., 4) quaternions -> (..., 3, 3) rotation matrices."""
    return Rotation.from_quat(q.reshape(-1, 4)).as_matrix().reshape(*q.shape[:-1], 3, 3)


def min_rotation(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """(3, 3) the smallest rotation taking direction a (3,) onto direction b (3,)."""
    a = a / np.linalg.norm(a)
    b = b / np.linalg.norm(b)
    v = np.cross(a, b)
    s, c = np.linalg.norm(v), float(a @ b)
    if s < 1e-9:
        if c > 0:
            return np.eye(3)
        # opposite: half a turn about any axis perpendicular to a
        perp = np.cross(a, [1.0, 0, 0] if abs(a[0]) < 0.9 else [0, 1.0, 0])
        return Rotation.from_rotvec(np.pi * perp / np.linalg.norm(perp)).as_matrix()
    return Rotation.from_rotvec(v / s * np.arctan2(s, c)).as_matrix()


def axis_rotation(axis: np.ndarray, angle: float) -> np.ndarray:
    """(3, 3) rotation by ``angle`` radians about ``axis`` (3,), right-handed."""
    axis = np.asarray(axis, np.float64)
    return Rotation.from_rotvec(axis / np.linalg.norm(axis) * angle).as_matrix()


def unit(v: np.ndarray) -> np.ndarray:
    """``v`` (..., 3) scaled to unit length (zero vectors stay near zero)."""
    return v / (np.linalg.norm(v, axis=-1, keepdims=True) + 1e-12)


def perpendicular(v: np.ndarray, axis: np.ndarray) -> np.ndarray:
    """The unit part of ``v`` (..., 3) perpendicular to the unit ``axis`` (..., 3)."""
    return unit(v - np.sum(v * axis, -1, keepdims=True) * axis)


def angle_deg(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """Angle in degrees between unit vectors a, b (..., 3)."""
    return np.degrees(np.arccos(np.clip(np.sum(a * b, -1), -1.0, 1.0)))


def signed_angle(a: np.ndarray, b: np.ndarray, axis: np.ndarray) -> float:
    """Radians turning ``a`` (3,) onto ``b`` (3,) about the unit ``axis`` (3,), both taken perpendicular to it."""
    a, b = perpendicular(a, axis), perpendicular(b, axis)
    return float(np.arctan2(np.cross(a, b) @ axis, a @ b))


def rotation_angle_deg(r: np.ndarray) -> np.ndarray:
    """(...,) degrees turned by rotations r (..., 3, 3)."""
    tr = np.trace(r, axis1=-2, axis2=-1)
    return np.degrees(np.arccos(np.clip((tr - 1) / 2, -1.0, 1.0)))


def smoothstep(x: np.ndarray) -> np.ndarray:
    """0 -> 1 with zero slope at both ends, for ``x`` in [0, 1] (clipped)."""
    x = np.clip(x, 0.0, 1.0)
    return x * x * (3 - 2 * x)


def yaw(angle: float) -> np.ndarray:
    """(3, 3) rotation by ``angle`` radians about +z (our up)."""
    return Rotation.from_rotvec([0.0, 0.0, angle]).as_matrix()
