"""NumPy quaternion / SE(3) helpers for CPU-side hot loops (MPC, procedural IK; no JAX).

Same conventions as ``mjx_async.geometry`` (which is JAX and would cost a dispatch per
call inside the MPC's per-step loop): quaternions are ``[..., 4]`` (w, x, y, z), poses are
``[..., 7]`` (position m, quaternion), ``se3_compose(T_ab, T_bc) = T_ac``. Every function
broadcasts over leading dimensions and works in float64.
"""

from __future__ import annotations

import numpy as np

_SMALL = 1e-12


def quat_mul(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """Hamilton product ``a * b`` of ``[..., 4]`` quaternions."""
    a = np.asarray(a, dtype=np.float64)
    b = np.asarray(b, dtype=np.float64)
    aw, ax, ay, az = a[..., 0], a[..., 1], a[..., 2], a[..., 3]
    bw, bx, by, bz = b[..., 0], b[..., 1], b[..., 2], b[..., 3]
    return np.stack(
        [
            aw * bw - ax * bx - ay * by - az * bz,
            aw * bx + ax * bw + ay * bz - az * by,
            aw * by - ax * bz + ay * bw + az * bx,
            aw * bz + ax * by - ay * bx + az * bw,
        ],
        axis=-1,
    )


def quat_from_yaw(yaw_rad: np.ndarray) -> np.ndarray:
    """``[..., 4]`` rotation about the world z axis by ``yaw_rad [...]``."""
    half = 0.5 * np.asarray(yaw_rad, dtype=np.float64)
    zero = np.zeros_like(half)
    return np.stack([np.cos(half), zero, zero, np.sin(half)], axis=-1)


def quat_conj(q: np.ndarray) -> np.ndarray:
    """Conjugate (inverse of a unit quaternion), ``[..., 4]``."""
    return np.asarray(q, dtype=np.float64) * np.array([1.0, -1.0, -1.0, -1.0])


def quat_rotate(q: np.ndarray, v: np.ndarray) -> np.ndarray:
    """``R(q) v`` for ``[..., 4]`` unit quaternions and ``[..., 3]`` vectors."""
    q = np.asarray(q, dtype=np.float64)
    v = np.asarray(v, dtype=np.float64)
    u = q[..., 1:]
    t = 2.0 * np.cross(u, v)
    return v + q[..., :1] * t + np.cross(u, t)


def quat_angle(q: np.ndarray) -> np.ndarray:
    """Rotation angle in [0, pi] of ``[..., 4]`` unit quaternions."""
    q = np.asarray(q, dtype=np.float64)
    return 2.0 * np.arctan2(np.linalg.norm(q[..., 1:], axis=-1), np.abs(q[..., 0]))


def quat_normalize(q: np.ndarray) -> np.ndarray:
    """``q / |q|`` (``[..., 4]``)."""
    q = np.asarray(q, dtype=np.float64)
    return q / np.linalg.norm(q, axis=-1, keepdims=True)


def quat_from_axis_angle(axis: np.ndarray, angle_rad: np.ndarray) -> np.ndarray:
    """Rotation by ``angle_rad [...]`` about unit ``axis [..., 3]``."""
    half = 0.5 * np.asarray(angle_rad, dtype=np.float64)[..., None]
    return np.concatenate([np.cos(half), np.sin(half) * np.asarray(axis, dtype=np.float64)], -1)


def quat_exp(rotvec: np.ndarray) -> np.ndarray:
    """Unit quaternion of a rotation vector ``[..., 3]``."""
    w = np.asarray(rotvec, dtype=np.float64)
    theta = np.linalg.norm(w, axis=-1, keepdims=True)
    safe = np.where(theta > _SMALL, theta, 1.0)
    k = np.where(theta > _SMALL, np.sin(0.5 * theta) / safe, 0.5)
    return np.concatenate([np.cos(0.5 * theta), k * w], axis=-1)


def quat_log(q: np.ndarray) -> np.ndarray:
    """Rotation vector ``[..., 3]`` (angle in [0, pi]) of ``[..., 4]`` unit quaternions."""
    q = np.asarray(q, dtype=np.float64)
    q = np.where(q[..., :1] < 0.0, -q, q)
    s = np.linalg.norm(q[..., 1:], axis=-1, keepdims=True)
    angle = 2.0 * np.arctan2(s, q[..., :1])
    k = np.where(s > _SMALL, angle / np.where(s > _SMALL, s, 1.0), 2.0)
    return k * q[..., 1:]


def yaw_from_quat(q: np.ndarray) -> np.ndarray:
    """Heading (rad) of the body x axis projected on the parent's x-y plane, ``[...]``."""
    q = np.asarray(q, dtype=np.float64)
    w, x, y, z = q[..., 0], q[..., 1], q[..., 2], q[..., 3]
    return np.arctan2(2.0 * (w * z + x * y), 1.0 - 2.0 * (y * y + z * z))


def slerp(q0: np.ndarray, q1: np.ndarray, t: np.ndarray) -> np.ndarray:
    """Spherical linear interpolation on the shorter arc; ``t [...]`` in [0, 1]."""
    q0 = np.asarray(q0, dtype=np.float64)
    q1 = np.asarray(q1, dtype=np.float64)
    t = np.asarray(t, dtype=np.float64)[..., None]
    dot = np.sum(q0 * q1, axis=-1, keepdims=True)
    q1 = np.where(dot < 0.0, -q1, q1)
    dot = np.abs(dot)
    perp = q1 - dot * q0
    sin_theta = np.linalg.norm(perp, axis=-1, keepdims=True)
    theta = np.arctan2(sin_theta, dot)
    small = sin_theta < 1e-9
    safe = np.where(small, 1.0, np.sin(theta))
    w0 = np.where(small, 1.0 - t, np.sin((1.0 - t) * theta) / safe)
    w1 = np.where(small, t, np.sin(t * theta) / safe)
    return quat_normalize(w0 * q0 + w1 * q1)


def se3_compose(T_ab: np.ndarray, T_bc: np.ndarray) -> np.ndarray:
    """``T_ac = T_ab T_bc`` for ``[..., 7]`` poses."""
    T_ab = np.asarray(T_ab, dtype=np.float64)
    T_bc = np.asarray(T_bc, dtype=np.float64)
    pos = T_ab[..., :3] + quat_rotate(T_ab[..., 3:], T_bc[..., :3])
    return np.concatenate([pos, quat_mul(T_ab[..., 3:], T_bc[..., 3:])], axis=-1)


def se3_inverse(T_ab: np.ndarray) -> np.ndarray:
    """``T_ba = T_ab^{-1}``."""
    T_ab = np.asarray(T_ab, dtype=np.float64)
    q_inv = quat_conj(T_ab[..., 3:])
    return np.concatenate([-quat_rotate(q_inv, T_ab[..., :3]), q_inv], axis=-1)


def se3_relative(T_wa: np.ndarray, T_wb: np.ndarray) -> np.ndarray:
    """Pose of ``b`` in frame ``a``: ``T_ab = T_wa^{-1} T_wb``."""
    return se3_compose(se3_inverse(T_wa), T_wb)


def se3_interpolate(T0: np.ndarray, T1: np.ndarray, t: np.ndarray) -> np.ndarray:
    """Linear in position, slerp in rotation; ``t [...]`` in [0, 1]."""
    t = np.asarray(t, dtype=np.float64)
    T0 = np.asarray(T0, dtype=np.float64)
    T1 = np.asarray(T1, dtype=np.float64)
    pos = T0[..., :3] + t[..., None] * (T1[..., :3] - T0[..., :3])
    return np.concatenate([pos, slerp(T0[..., 3:], T1[..., 3:], t)], axis=-1)


def interpolate_waypoints(plan: np.ndarray, u: float) -> np.ndarray:
    """A plan ``[H, K, 7]`` at the continuous waypoint index ``u`` (clipped to [0, H-1]).

    Same rule as ``mjx_async.planner.interpolate_plan`` (paper Appendix B): lerp + slerp
    between waypoints ``floor(u)`` and ``min(floor(u) + 1, H - 1)``. Returns ``[K, 7]``.
    """
    horizon = plan.shape[0]
    u = min(max(float(u), 0.0), horizon - 1.0)
    lo = int(np.floor(u))
    hi = min(lo + 1, horizon - 1)
    alpha = u - lo
    if alpha < 1e-12:
        return np.array(plan[lo], dtype=np.float64)
    return se3_interpolate(plan[lo], plan[hi], np.full(plan.shape[1], alpha))


def pose_residuals(T_ref: np.ndarray, T: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Position distance (m) and geodesic rotation angle (rad) between ``[..., 7]`` poses."""
    T_ref = np.asarray(T_ref, dtype=np.float64)
    T = np.asarray(T, dtype=np.float64)
    pos = np.linalg.norm(T[..., :3] - T_ref[..., :3], axis=-1)
    rot = quat_angle(quat_mul(quat_conj(T_ref[..., 3:]), T[..., 3:]))
    return pos, rot


def matrix_to_quat(mat: np.ndarray) -> np.ndarray:
    """Unit quaternion (``w >= 0``) of one rotation matrix ``[3, 3]`` (via MuJoCo)."""
    import mujoco

    q = np.empty(4)
    mujoco.mju_mat2Quat(q, np.ascontiguousarray(mat, dtype=np.float64).ravel())
    return q if q[0] >= 0.0 else -q
