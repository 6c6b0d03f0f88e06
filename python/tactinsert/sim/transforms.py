"""Rigid-transform helpers: quaternions [w, x, y, z], rotation matrices, 4x4 transforms, poses.

A pose is ``[x, y, z, qw, qx, qy, qz]`` (metres, unit quaternion).
"""

from __future__ import annotations

import math

import numpy as np


def quat_mul(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """Hamilton product of quaternions [w, x, y, z]."""
    w1, x1, y1, z1 = a
    w2, x2, y2, z2 = b
    return np.array(
        [
            w1 * w2 - x1 * x2 - y1 * y2 - z1 * z2,
            w1 * x2 + x1 * w2 + y1 * z2 - z1 * y2,
            w1 * y2 - x1 * z2 + y1 * w2 + z1 * x2,
            w1 * z2 + x1 * y2 - y1 * x2 + z1 * w2,
        ]
    )


def quat_from_euler(roll: float, pitch: float, yaw: float) -> np.ndarray:
    """Quaternion [w, x, y, z] of R = Rz(yaw) Ry(pitch) Rx(roll) (radians)."""
    qx = np.array([np.cos(roll / 2), np.sin(roll / 2), 0.0, 0.0])
    qy = np.array([np.cos(pitch / 2), 0.0, np.sin(pitch / 2), 0.0])
    qz = np.array([np.cos(yaw / 2), 0.0, 0.0, np.sin(yaw / 2)])
    return quat_mul(qz, quat_mul(qy, qx))


def quat_to_matrix(q: np.ndarray) -> np.ndarray:
    """Rotation matrix of the quaternion [w, x, y, z] (normalised first)."""
    w, x, y, z = np.asarray(q, np.float64) / np.linalg.norm(q)
    return np.array(
        [
            [1 - 2 * (y * y + z * z), 2 * (x * y - w * z), 2 * (x * z + w * y)],
            [2 * (x * y + w * z), 1 - 2 * (x * x + z * z), 2 * (y * z - w * x)],
            [2 * (x * z - w * y), 2 * (y * z + w * x), 1 - 2 * (x * x + y * y)],
        ]
    )


def pose_from_euler(
    x: float, y: float, z: float, roll: float, pitch: float, yaw: float
) -> np.ndarray:
    """A pose [x, y, z, qw, qx, qy, qz] from metres and radians (R = Rz Ry Rx)."""
    return np.concatenate([[x, y, z], quat_from_euler(roll, pitch, yaw)])


def mat_to_quat(r: np.ndarray) -> np.ndarray:
    """Unit quaternion (w, x, y, z) with w >= 0 of a rotation matrix."""
    import mujoco  # lazily: importing MuJoCo costs start-up time the callers may not need

    q = np.empty(4)
    mujoco.mju_mat2Quat(q, np.ascontiguousarray(r, dtype=np.float64).reshape(9))
    return q if q[0] >= 0 else -q


def transform(r: np.ndarray, p: np.ndarray) -> np.ndarray:
    """The 4x4 rigid transform of rotation ``r`` (3x3) and translation ``p`` (3,)."""
    t = np.eye(4)
    t[:3, :3] = r
    t[:3, 3] = p
    return t


def pose7(t: np.ndarray) -> np.ndarray:
    """``[x, y, z, qw, qx, qy, qz]`` of a 4x4 transform."""
    return np.concatenate([t[:3, 3], mat_to_quat(t[:3, :3])])


def rot_z(yaw: float) -> np.ndarray:
    """Rotation about z by ``yaw`` (rad), 3x3."""
    c, s = math.cos(yaw), math.sin(yaw)
    return np.array([[c, -s, 0.0], [s, c, 0.0], [0.0, 0.0, 1.0]])


def rot_y(a: float) -> np.ndarray:
    """Rotation about y by ``a`` (rad), 3x3."""
    c, s = math.cos(a), math.sin(a)
    return np.array([[c, 0.0, s], [0.0, 1.0, 0.0], [-s, 0.0, c]])


def rot2(a: float) -> np.ndarray:
    """Rotation in the plane by ``a`` (rad), 2x2."""
    c, s = math.cos(a), math.sin(a)
    return np.array([[c, -s], [s, c]])
