"""NumPy versions of the pose features and SE(3) log that the env's observation and planner
use (``mjx_async.geometry``, JAX), for the runner and the planner simulator.

Same conventions: quaternions ``[..., 4]`` w, x, y, z; poses ``[..., 7]`` (position m,
quaternion). Composition, inverse and interpolation come from ``mjx_async.geometry_np``.
Tests check every function here against its JAX counterpart.
"""

from __future__ import annotations

import numpy as np

from mjx_async import geometry_np as gnp

_SMALL_ANGLE = 1e-4


def quat_to_matrix(q: np.ndarray) -> np.ndarray:
    """Rotation matrices ``[..., 3, 3]`` of unit quaternions ``[..., 4]`` (dtype kept)."""
    q = np.asarray(q)
    w, x, y, z = q[..., 0], q[..., 1], q[..., 2], q[..., 3]
    one = np.ones_like(w)
    return np.stack(
        [
            np.stack([one - 2 * (y * y + z * z), 2 * (x * y - w * z), 2 * (x * z + w * y)], -1),
            np.stack([2 * (x * y + w * z), one - 2 * (x * x + z * z), 2 * (y * z - w * x)], -1),
            np.stack([2 * (x * z - w * y), 2 * (y * z + w * x), one - 2 * (x * x + y * y)], -1),
        ],
        axis=-2,
    )


def rot6d_from_quat(q: np.ndarray) -> np.ndarray:
    """First two columns of ``R(q)``: ``(R00, R10, R20, R01, R11, R21)``, ``[..., 6]``."""
    m = quat_to_matrix(q)
    return np.concatenate([m[..., :, 0], m[..., :, 1]], axis=-1)


def pose_features(pose: np.ndarray) -> np.ndarray:
    """Position + 6-D rotation of poses ``[..., 7]`` -> ``[..., 9]`` (dtype kept)."""
    pose = np.asarray(pose)
    return np.concatenate([pose[..., :3], rot6d_from_quat(pose[..., 3:7])], axis=-1)


def projected_gravity(quat_w: np.ndarray) -> np.ndarray:
    """World ``-z`` in the body frame, ``R(q)^T [0, 0, -1]``, ``[..., 3]`` (dtype kept)."""
    q = np.asarray(quat_w)
    g = np.broadcast_to(np.array([0.0, 0.0, -1.0], q.dtype), (*q.shape[:-1], 3))
    u = -q[..., 1:]  # conjugate
    t = 2.0 * np.cross(u, g)
    return g + q[..., :1] * t + np.cross(u, t)


def so3_log(q: np.ndarray) -> np.ndarray:
    """Rotation vector ``[..., 3]`` (angle in [0, pi]) of unit quaternions."""
    return gnp.quat_log(q)


def _hat(w: np.ndarray) -> np.ndarray:
    x, y, z = w[..., 0], w[..., 1], w[..., 2]
    zero = np.zeros_like(x)
    return np.stack(
        [np.stack([zero, -z, y], -1), np.stack([z, zero, -x], -1), np.stack([-y, x, zero], -1)],
        axis=-2,
    )


def se3_log(T: np.ndarray) -> np.ndarray:
    """Group logarithm ``(v, w) [..., 6]`` of poses ``[..., 7]`` (float64)."""
    T = np.asarray(T, np.float64)
    w = so3_log(T[..., 3:7])
    theta2 = np.sum(w * w, axis=-1)[..., None, None]
    small = theta2 < _SMALL_ANGLE**2
    theta = np.sqrt(np.where(small, 1.0, theta2))
    half = 0.5 * theta
    c = np.where(
        small,
        1.0 / 12.0 + theta2 / 720.0,
        (1.0 - half * np.cos(half) / np.sin(half)) / (theta * theta),
    )
    wx = _hat(w)
    jinv = np.eye(3) - 0.5 * wx + c * (wx @ wx)
    v = (jinv @ T[..., :3, None])[..., 0]
    return np.concatenate([v, w], axis=-1)


def se3_error(T_ref: np.ndarray, T: np.ndarray) -> np.ndarray:
    """``Log(T_ref^{-1} T)`` (paper eq. 11), ``[..., 6]``."""
    return se3_log(gnp.se3_relative(T_ref, T))


def quat_angle_between(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """Geodesic angle (rad, [0, pi]) between rotations ``[..., 4]``."""
    return gnp.quat_angle(gnp.quat_mul(gnp.quat_conj(a), b))
