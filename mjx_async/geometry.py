"""Rotations and rigid transforms in JAX: quaternions (w, x, y, z), SO(3), SE(3).

Conventions used everywhere in the project:

* A quaternion is ``[..., 4]`` = (w, x, y, z), unit norm, Hamilton product. ``q`` and
  ``-q`` are the same rotation; functions that return a quaternion do not canonicalize
  the sign unless they say so.
* ``quat_rotate(q, v)`` rotates a vector expressed in the local frame into the parent
  frame: ``v_parent = R(q) v_local``.
* A pose (an element of SE(3)) is ``[..., 7]`` = (px, py, pz, qw, qx, qy, qz): the pose of a
  child frame in a parent frame, ``T_parent_child``. ``se3_compose(T_ab, T_bc) = T_ac``.
* A tangent vector of SO(3) is a rotation vector ``[..., 3]`` (axis * angle, rad). A
  tangent vector of SE(3) is ``[..., 6]`` = (v, w): translational part first, rotational
  part second; ``se3_exp`` / ``se3_log`` are the exact group exponential and logarithm
  (with the SO(3) left Jacobian ``V``), so ``se3_log(se3_exp(xi)) == xi`` for
  ``|w| < pi``.

All functions broadcast over leading dimensions, are jittable and differentiable; the
small-angle branches use the "double where" pattern so gradients stay finite at zero.
Inputs may be numpy arrays; outputs are JAX arrays.
"""

from __future__ import annotations

import jax.numpy as jnp
from jax import Array
from jax.typing import ArrayLike, DTypeLike

_EPS = 1e-8
#: Below this angle (rad) the Taylor expansions are used.
_SMALL_ANGLE = 1e-3


# --------------------------------------------------------------------------- quaternions


def quat_identity(shape: tuple[int, ...] = (), dtype: DTypeLike = jnp.float32) -> Array:
    """Identity quaternions of the given batch shape: ``[*shape, 4]``."""
    return jnp.broadcast_to(jnp.array([1.0, 0.0, 0.0, 0.0], dtype=dtype), (*shape, 4))


def quat_normalize(q: ArrayLike) -> Array:
    """``q / |q|`` for ``[..., 4]`` quaternions (a zero quaternion maps to identity)."""
    q = jnp.asarray(q)
    # |q| from a guarded sum of squares: the gradient of jnp.linalg.norm is NaN at zero.
    norm2 = jnp.sum(q * q, axis=-1, keepdims=True)
    ok = norm2 > _EPS * _EPS
    safe = jnp.sqrt(jnp.where(ok, norm2, 1.0))
    return jnp.where(ok, q / safe, quat_identity(q.shape[:-1], q.dtype))


def quat_canonical(q: ArrayLike) -> Array:
    """The representative with ``w >= 0`` of each ``[..., 4]`` quaternion."""
    q = jnp.asarray(q)
    return jnp.where(q[..., :1] < 0.0, -q, q)


def quat_conj(q: ArrayLike) -> Array:
    """Conjugate (the inverse of a unit quaternion): ``[w, -x, -y, -z]``."""
    q = jnp.asarray(q)
    return q * jnp.array([1.0, -1.0, -1.0, -1.0], dtype=q.dtype)


def quat_inv(q: ArrayLike) -> Array:
    """Inverse of a (not necessarily unit) quaternion: ``conj(q) / |q|^2``."""
    q = jnp.asarray(q)
    return quat_conj(q) / jnp.sum(q * q, axis=-1, keepdims=True)


def quat_mul(a: ArrayLike, b: ArrayLike) -> Array:
    """Hamilton product ``a * b`` (apply ``b`` first, then ``a``), ``[..., 4]``."""
    a = jnp.asarray(a)
    b = jnp.asarray(b)
    aw, ax, ay, az = a[..., 0], a[..., 1], a[..., 2], a[..., 3]
    bw, bx, by, bz = b[..., 0], b[..., 1], b[..., 2], b[..., 3]
    return jnp.stack(
        [
            aw * bw - ax * bx - ay * by - az * bz,
            aw * bx + ax * bw + ay * bz - az * by,
            aw * by - ax * bz + ay * bw + az * bx,
            aw * bz + ax * by - ay * bx + az * bw,
        ],
        axis=-1,
    )


def quat_rotate(q: ArrayLike, v: ArrayLike) -> Array:
    """Rotate vectors ``v [..., 3]`` by unit quaternions ``q [..., 4]``: ``R(q) v``."""
    q = jnp.asarray(q)
    v = jnp.asarray(v)
    w = q[..., :1]
    u = q[..., 1:]
    t = 2.0 * jnp.cross(u, v)
    return v + w * t + jnp.cross(u, t)


def quat_rotate_inv(q: ArrayLike, v: ArrayLike) -> Array:
    """Rotate vectors by the inverse rotation: ``R(q)^T v``."""
    return quat_rotate(quat_conj(q), v)


def quat_from_axis_angle(axis: ArrayLike, angle_rad: ArrayLike) -> Array:
    """Quaternion rotating by ``angle_rad [...]`` about the unit ``axis [..., 3]``."""
    axis = jnp.asarray(axis)
    half = 0.5 * jnp.asarray(angle_rad)[..., None]
    return jnp.concatenate([jnp.cos(half), jnp.sin(half) * axis], axis=-1)


def _quat_about_basis_axis(angle_rad: ArrayLike, axis: int) -> Array:
    """Rotation by ``angle_rad [...]`` about basis axis ``axis`` (0, 1, 2), in its dtype."""
    half = 0.5 * jnp.asarray(angle_rad)
    zero = jnp.zeros_like(half)
    parts = [jnp.cos(half), zero, zero, zero]
    parts[1 + axis] = jnp.sin(half)
    return jnp.stack(parts, axis=-1)


def quat_from_yaw(yaw_rad: ArrayLike) -> Array:
    """Rotation about the world z axis by ``yaw_rad [...]``: ``[..., 4]``."""
    return _quat_about_basis_axis(yaw_rad, 2)


def quat_from_euler_xyz(roll_rad: ArrayLike, pitch_rad: ArrayLike, yaw_rad: ArrayLike) -> Array:
    """Quaternion of intrinsic z-y'-x'' (yaw, then pitch, then roll) Euler angles.

    Equivalently extrinsic x-y-z: roll about the fixed x axis first, then pitch about
    the fixed y axis, then yaw about the fixed z axis; ``R = Rz(yaw) Ry(pitch) Rx(roll)``.
    """
    qx = _quat_about_basis_axis(roll_rad, 0)
    qy = _quat_about_basis_axis(pitch_rad, 1)
    qz = _quat_about_basis_axis(yaw_rad, 2)
    return quat_mul(qz, quat_mul(qy, qx))


def quat_to_matrix(q: ArrayLike) -> Array:
    """Rotation matrices ``[..., 3, 3]`` of unit quaternions ``[..., 4]``."""
    q = jnp.asarray(q)
    w, x, y, z = q[..., 0], q[..., 1], q[..., 2], q[..., 3]
    return jnp.stack(
        [
            jnp.stack([1 - 2 * (y * y + z * z), 2 * (x * y - w * z), 2 * (x * z + w * y)], -1),
            jnp.stack([2 * (x * y + w * z), 1 - 2 * (x * x + z * z), 2 * (y * z - w * x)], -1),
            jnp.stack([2 * (x * z - w * y), 2 * (y * z + w * x), 1 - 2 * (x * x + y * y)], -1),
        ],
        axis=-2,
    )


def matrix_to_quat(mat: ArrayLike) -> Array:
    """Unit quaternions (``w >= 0``) of rotation matrices ``[..., 3, 3]``.

    Uses the numerically stable branch (largest of w, x, y, z) per element.
    """
    m = jnp.asarray(mat)
    m00, m01, m02 = m[..., 0, 0], m[..., 0, 1], m[..., 0, 2]
    m10, m11, m12 = m[..., 1, 0], m[..., 1, 1], m[..., 1, 2]
    m20, m21, m22 = m[..., 2, 0], m[..., 2, 1], m[..., 2, 2]
    trace = m00 + m11 + m22
    # Four candidate (unnormalized) quaternions, each accurate when its pivot is large.
    cands = jnp.stack(
        [
            jnp.stack([1.0 + trace, m21 - m12, m02 - m20, m10 - m01], -1),
            jnp.stack([m21 - m12, 1.0 + m00 - m11 - m22, m01 + m10, m02 + m20], -1),
            jnp.stack([m02 - m20, m01 + m10, 1.0 - m00 + m11 - m22, m12 + m21], -1),
            jnp.stack([m10 - m01, m02 + m20, m12 + m21, 1.0 - m00 - m11 + m22], -1),
        ],
        axis=-2,
    )
    pivots = jnp.stack([trace, m00, m11, m22], -1)
    best = jnp.argmax(pivots, axis=-1)
    q = jnp.take_along_axis(cands, best[..., None, None], axis=-2)[..., 0, :]
    return quat_canonical(quat_normalize(q))


def quat_angle(q: ArrayLike) -> Array:
    """Rotation angle in [0, pi] of unit quaternions ``[..., 4]``."""
    q = jnp.asarray(q)
    # Guarded |v| so the gradient is finite (zero) at the identity, where
    # jnp.linalg.norm would give NaN.
    s2 = jnp.sum(q[..., 1:] * q[..., 1:], axis=-1)
    nonzero = s2 > 0.0
    vec_norm = jnp.where(nonzero, jnp.sqrt(jnp.where(nonzero, s2, 1.0)), 0.0)
    return 2.0 * jnp.arctan2(vec_norm, jnp.abs(q[..., 0]))


def quat_angle_between(a: ArrayLike, b: ArrayLike) -> Array:
    """Geodesic angle (rad, in [0, pi]) between two rotations."""
    return quat_angle(quat_mul(quat_conj(a), b))


def slerp(q0: ArrayLike, q1: ArrayLike, t: ArrayLike) -> Array:
    """Spherical linear interpolation along the shorter arc.

    Args:
      q0, q1: ``[..., 4]`` unit quaternions.
      t: ``[...]`` interpolation parameter; 0 gives ``q0``, 1 gives ``q1`` (up to sign).
    Returns:
      ``[..., 4]`` unit quaternions.
    """
    q0 = jnp.asarray(q0)
    q1 = jnp.asarray(q1)
    t = jnp.asarray(t)[..., None]
    dot = jnp.sum(q0 * q1, axis=-1, keepdims=True)
    q1 = jnp.where(dot < 0.0, -q1, q1)
    dot = jnp.abs(dot)
    # theta (half the rotation angle between the endpoints, in [0, pi/2]) from atan2 of the
    # part of q1 orthogonal to q0: arccos(dot) loses half the digits near theta = 0 and its
    # derivative is infinite there, which made the gradient NaN even through the where.
    perp = q1 - dot * q0
    sin2 = jnp.sum(perp * perp, axis=-1, keepdims=True)
    small = sin2 < _SMALL_ANGLE**2
    theta = jnp.arctan2(jnp.sqrt(jnp.where(small, 1.0, sin2)), dot)
    sin_theta = jnp.sin(theta)
    # sin(a theta) / sin(theta) = a (1 + (1 - a^2) theta^2 / 6) + O(theta^4); sin2 ~ theta^2
    s = 1.0 - t
    w0 = jnp.where(small, s * (1.0 + (1.0 - s * s) * sin2 / 6.0), jnp.sin(s * theta) / sin_theta)
    w1 = jnp.where(small, t * (1.0 + (1.0 - t * t) * sin2 / 6.0), jnp.sin(t * theta) / sin_theta)
    return quat_normalize(w0 * q0 + w1 * q1)


# --------------------------------------------------------------------------- SO(3)


def so3_hat(w: ArrayLike) -> Array:
    """Skew-symmetric matrices ``[..., 3, 3]`` with ``hat(w) v = w x v``."""
    w = jnp.asarray(w)
    x, y, z = w[..., 0], w[..., 1], w[..., 2]
    zero = jnp.zeros_like(x)
    return jnp.stack(
        [jnp.stack([zero, -z, y], -1), jnp.stack([z, zero, -x], -1), jnp.stack([-y, x, zero], -1)],
        axis=-2,
    )


def so3_exp(rotvec: ArrayLike) -> Array:
    """Unit quaternion of a rotation vector ``[..., 3]`` (axis * angle)."""
    w = jnp.asarray(rotvec)
    theta2 = jnp.sum(w * w, axis=-1, keepdims=True)
    small = theta2 < _SMALL_ANGLE**2
    theta = jnp.sqrt(jnp.where(small, 1.0, theta2))
    half = 0.5 * theta
    # sin(theta/2)/theta and cos(theta/2), Taylor to theta^4 (float64-exact below 1e-3)
    k = jnp.where(small, 0.5 - theta2 / 48.0 + theta2 * theta2 / 3840.0, jnp.sin(half) / theta)
    c = jnp.where(small, 1.0 - theta2 / 8.0 + theta2 * theta2 / 384.0, jnp.cos(half))
    return jnp.concatenate([c, k * w], axis=-1)


def so3_log(q: ArrayLike) -> Array:
    """Rotation vector ``[..., 3]`` (angle in [0, pi]) of unit quaternions ``[..., 4]``."""
    q = quat_canonical(q)
    v = q[..., 1:]
    w = q[..., :1]
    s2 = jnp.sum(v * v, axis=-1, keepdims=True)
    small = s2 < _SMALL_ANGLE**2
    s = jnp.sqrt(jnp.where(small, 1.0, s2))
    angle = 2.0 * jnp.arctan2(s, w)
    # angle / |v| = 2 atan(s / w) / s; Taylor around s = 0:
    # 2/w * (1 - r / 3 + r^2 / 5) with r = s^2 / w^2
    safe_w = jnp.where(small, w, 1.0)
    r = s2 / (safe_w * safe_w)
    k = jnp.where(small, 2.0 / safe_w * (1.0 - r / 3.0 + r * r / 5.0), angle / s)
    return k * v


def so3_left_jacobian(rotvec: ArrayLike) -> Array:
    """Left Jacobian ``V(w) [..., 3, 3]`` of SO(3) (maps se(3) v to the translation)."""
    w = jnp.asarray(rotvec)
    theta2 = jnp.sum(w * w, axis=-1)[..., None, None]
    small = theta2 < _SMALL_ANGLE**2
    theta = jnp.sqrt(jnp.where(small, 1.0, theta2))
    # (1 - cos theta) / theta^2 written as 2 sin^2(theta/2) / theta^2: no cancellation
    # (1 - cos theta lost ~10% of its value in float32 at theta ~ 1e-3).
    sin_half = jnp.sin(0.5 * theta)
    a = jnp.where(small, 0.5 - theta2 / 24.0, 2.0 * sin_half * sin_half / (theta * theta))
    b = jnp.where(small, 1.0 / 6.0 - theta2 / 120.0, (theta - jnp.sin(theta)) / (theta**3))
    wx = so3_hat(w)
    eye = jnp.broadcast_to(jnp.eye(3, dtype=wx.dtype), wx.shape)
    return eye + a * wx + b * (wx @ wx)


def so3_left_jacobian_inv(rotvec: ArrayLike) -> Array:
    """Inverse of ``so3_left_jacobian`` (valid for angles below 2 pi)."""
    w = jnp.asarray(rotvec)
    theta2 = jnp.sum(w * w, axis=-1)[..., None, None]
    small = theta2 < _SMALL_ANGLE**2
    theta = jnp.sqrt(jnp.where(small, 1.0, theta2))
    half = 0.5 * theta
    # (1 - theta/2 cot(theta/2)) / theta^2, Taylor: 1/12 + theta^2/720
    c = jnp.where(
        small,
        1.0 / 12.0 + theta2 / 720.0,
        (1.0 - half * jnp.cos(half) / jnp.sin(half)) / (theta * theta),
    )
    wx = so3_hat(w)
    eye = jnp.broadcast_to(jnp.eye(3, dtype=wx.dtype), wx.shape)
    return eye - 0.5 * wx + c * (wx @ wx)


# --------------------------------------------------------------------------- headings


def yaw_from_quat(q: ArrayLike) -> Array:
    """Heading angle (rad, in (-pi, pi]) of the body x axis projected on the ground plane."""
    q = jnp.asarray(q)
    w, x, y, z = q[..., 0], q[..., 1], q[..., 2], q[..., 3]
    return jnp.arctan2(2.0 * (w * z + x * y), 1.0 - 2.0 * (y * y + z * z))


def heading_quat(q: ArrayLike) -> Array:
    """The yaw-only part of ``q``: a rotation about world z by ``yaw_from_quat(q)``."""
    return quat_from_yaw(yaw_from_quat(q))


def heading_frame(pos_w: ArrayLike, quat_w: ArrayLike, *, keep_height: bool = False) -> Array:
    """Yaw-only frame ``[..., 7]`` at a body: position on the ground (or kept), heading yaw.

    Args:
      pos_w: ``[..., 3]`` body position in the world frame.
      quat_w: ``[..., 4]`` body orientation in the world frame.
      keep_height: keep the body's z; by default the frame sits on z = 0.
    """
    pos = jnp.asarray(pos_w)
    if not keep_height:
        pos = pos * jnp.array([1.0, 1.0, 0.0], dtype=pos.dtype)
    return se3(pos, heading_quat(quat_w).astype(pos.dtype))


def projected_gravity(quat_w: ArrayLike) -> Array:
    """The unit gravity direction (world -z) expressed in the body frame, ``[..., 3]``."""
    q = jnp.asarray(quat_w)
    g = jnp.broadcast_to(jnp.array([0.0, 0.0, -1.0], dtype=q.dtype), (*q.shape[:-1], 3))
    return quat_rotate_inv(q, g)


def rot6d_from_quat(q: ArrayLike) -> Array:
    """Continuous 6-D rotation feature: the first two columns of ``R(q)``, ``[..., 6]``.

    Layout: (R00, R10, R20, R01, R11, R21).
    """
    m = quat_to_matrix(q)
    return jnp.concatenate([m[..., :, 0], m[..., :, 1]], axis=-1)


def quat_from_rot6d(r6: ArrayLike) -> Array:
    """Inverse of ``rot6d_from_quat`` by Gram-Schmidt (any two independent columns)."""
    r6 = jnp.asarray(r6)
    a, b = r6[..., :3], r6[..., 3:]
    x = a / jnp.linalg.norm(a, axis=-1, keepdims=True)
    b = b - jnp.sum(x * b, axis=-1, keepdims=True) * x
    y = b / jnp.linalg.norm(b, axis=-1, keepdims=True)
    z = jnp.cross(x, y)
    return matrix_to_quat(jnp.stack([x, y, z], axis=-1))


# --------------------------------------------------------------------------- SE(3)


def se3(pos: ArrayLike, quat: ArrayLike) -> Array:
    """Pack a position ``[..., 3]`` and a quaternion ``[..., 4]`` into a pose ``[..., 7]``."""
    pos = jnp.asarray(pos)
    quat = jnp.asarray(quat)
    shape = jnp.broadcast_shapes(pos.shape[:-1], quat.shape[:-1])
    return jnp.concatenate(
        [jnp.broadcast_to(pos, (*shape, 3)), jnp.broadcast_to(quat, (*shape, 4))], axis=-1
    )


def se3_pos(T: ArrayLike) -> Array:
    """Translation part ``[..., 3]`` of poses ``[..., 7]``."""
    return jnp.asarray(T)[..., :3]


def se3_quat(T: ArrayLike) -> Array:
    """Rotation part ``[..., 4]`` of poses ``[..., 7]``."""
    return jnp.asarray(T)[..., 3:]


def se3_identity(shape: tuple[int, ...] = (), dtype: DTypeLike = jnp.float32) -> Array:
    """Identity poses ``[*shape, 7]``."""
    return jnp.broadcast_to(jnp.array([0, 0, 0, 1, 0, 0, 0], dtype=dtype), (*shape, 7))


def se3_compose(T_ab: ArrayLike, T_bc: ArrayLike) -> Array:
    """``T_ac = T_ab T_bc``."""
    p_ab, q_ab = se3_pos(T_ab), se3_quat(T_ab)
    p_bc, q_bc = se3_pos(T_bc), se3_quat(T_bc)
    return se3(p_ab + quat_rotate(q_ab, p_bc), quat_mul(q_ab, q_bc))


def se3_inverse(T_ab: ArrayLike) -> Array:
    """``T_ba = T_ab^{-1}``."""
    p, q = se3_pos(T_ab), se3_quat(T_ab)
    q_inv = quat_conj(q)
    return se3(-quat_rotate(q_inv, p), q_inv)


def se3_relative(T_wa: ArrayLike, T_wb: ArrayLike) -> Array:
    """Pose of ``b`` in frame ``a``: ``T_ab = T_wa^{-1} T_wb``."""
    return se3_compose(se3_inverse(T_wa), T_wb)


def se3_apply(T_ab: ArrayLike, p_b: ArrayLike) -> Array:
    """Express points ``p_b [..., 3]`` (in frame b) in frame a."""
    return se3_pos(T_ab) + quat_rotate(se3_quat(T_ab), p_b)


def se3_exp(xi: ArrayLike) -> Array:
    """Group exponential of ``xi = (v, w) [..., 6]``: a pose ``[..., 7]``."""
    xi = jnp.asarray(xi)
    v, w = xi[..., :3], xi[..., 3:]
    pos = (so3_left_jacobian(w) @ v[..., None])[..., 0]
    return se3(pos, so3_exp(w))


def se3_log(T: ArrayLike) -> Array:
    """Group logarithm of poses ``[..., 7]``: ``(v, w) [..., 6]`` with ``|w| <= pi``."""
    w = so3_log(se3_quat(T))
    v = (so3_left_jacobian_inv(w) @ se3_pos(T)[..., None])[..., 0]
    return jnp.concatenate([v, w], axis=-1)


def se3_error(T_ref: ArrayLike, T: ArrayLike) -> Array:
    """The 6-D tracking error ``Log(T_ref^{-1} T)`` (paper eq. 11), ``[..., 6]``."""
    return se3_log(se3_relative(T_ref, T))


def se3_interpolate(T0: ArrayLike, T1: ArrayLike, t: ArrayLike) -> Array:
    """Interpolate poses: linear in position, slerp in rotation; ``t [...]`` in [0, 1]."""
    t = jnp.asarray(t)
    p = se3_pos(T0) + t[..., None] * (se3_pos(T1) - se3_pos(T0))
    return se3(p, slerp(se3_quat(T0), se3_quat(T1), t))
