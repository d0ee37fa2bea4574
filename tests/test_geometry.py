"""Tests of mjx_async.geometry: quaternions, SO(3), SE(3), slerp, headings, 6-D features.

Three kinds of checks (DESIGN.md, test tier 1):

* hand-derived values (90 degree rotations, a quarter-turn screw motion, known products);
* hypothesis property tests of the group axioms and of exp/log round trips, plus
  cross-checks against ``scipy.spatial.transform.Rotation`` (x, y, z, w order!) and
  ``scipy.linalg.expm``;
* finite-difference checks of the SO(3) left Jacobian and of the JAX derivatives of
  ``so3_exp``, ``so3_log``, ``se3_log`` and ``slerp`` at and near zero angle.

Precision tests run in float64 inside ``TestFloat64`` (x64 is switched on for that class
only and restored afterwards); the float32 tests check shapes, broadcasting, dtypes, jit
and a float32 accuracy budget. Inputs are numpy arrays of fixed shapes, so JAX compiles
each primitive once and hypothesis examples do not re-jit.
"""

from __future__ import annotations

import functools
from collections.abc import Callable, Iterator
from typing import ClassVar

import jax
import jax.numpy as jnp
import numpy as np
import pytest
from hypothesis import assume, given
from hypothesis import strategies as st
from jax import Array
from scipy.linalg import expm
from scipy.spatial.transform import Rotation, Slerp

from mjx_async import geometry as g

#: The x64 setting this module found; TestFloat64 must leave it as it was.
X64_AT_IMPORT = bool(jax.config.jax_enable_x64)
PI = np.pi
S = np.sqrt(0.5)  # cos(45 deg) = sin(45 deg)
EX, EY, EZ = np.eye(3)
Q_ID = np.array([1.0, 0.0, 0.0, 0.0])
QX90 = np.array([S, S, 0.0, 0.0])
QY90 = np.array([S, 0.0, S, 0.0])
QZ90 = np.array([S, 0.0, 0.0, S])


# --------------------------------------------------------------------------- helpers


def _np(x: object) -> np.ndarray:
    return np.asarray(x)


def to_xyzw(q: np.ndarray) -> np.ndarray:
    """w, x, y, z (project) -> x, y, z, w (scipy)."""
    return np.asarray(q)[..., [1, 2, 3, 0]]


def from_xyzw(q: np.ndarray) -> np.ndarray:
    """x, y, z, w (scipy) -> w, x, y, z (project)."""
    return np.asarray(q)[..., [3, 0, 1, 2]]


def scipy_rot(q: np.ndarray) -> Rotation:
    return Rotation.from_quat(to_xyzw(q))


def assert_quat_close(a: object, b: object, atol: float) -> None:
    """Equal as rotations: ``a == b`` or ``a == -b`` (per quaternion)."""
    a, b = _np(a), _np(b)
    err = np.minimum(np.abs(a - b).max(axis=-1), np.abs(a + b).max(axis=-1))
    assert np.all(err <= atol), f"max quaternion error {err.max():.3e} > {atol:.1e}:\n{a}\n{b}"


def assert_pose_close(a: object, b: object, atol: float) -> None:
    a, b = _np(a), _np(b)
    np.testing.assert_allclose(a[..., :3], b[..., :3], atol=atol, rtol=0)
    assert_quat_close(a[..., 3:], b[..., 3:], atol)


def hat_np(w: np.ndarray) -> np.ndarray:
    x, y, z = w
    return np.array([[0.0, -z, y], [z, 0.0, -x], [-y, x, 0.0]])


def pose_matrix(T: np.ndarray) -> np.ndarray:
    """4x4 homogeneous matrix of a pose [7] (via scipy)."""
    M = np.eye(4)
    M[:3, :3] = scipy_rot(T[3:]).as_matrix()
    M[:3, 3] = T[:3]
    return M


def twist_matrix(xi: np.ndarray) -> np.ndarray:
    """The se(3) matrix [[hat(w), v], [0, 0]] of xi = (v, w)."""
    M = np.zeros((4, 4))
    M[:3, :3] = hat_np(xi[3:])
    M[:3, 3] = xi[:3]
    return M


def central_fd(f: Callable[[np.ndarray], object], x: np.ndarray, eps: float = 1e-6) -> np.ndarray:
    """Central finite-difference Jacobian ``[*out, in]`` of ``f`` at the vector ``x``."""
    x = np.asarray(x, dtype=np.float64)
    cols = []
    for i in range(x.size):
        d = np.zeros_like(x)
        d[i] = eps
        cols.append((_np(f(x + d)) - _np(f(x - d))) / (2.0 * eps))
    return np.stack(cols, axis=-1)


def left_jacobian_series(w: np.ndarray, terms: int = 40) -> np.ndarray:
    """J_l(w) = sum_k hat(w)^k / (k + 1)!, summed in float64."""
    W = hat_np(w)
    term, series = np.eye(3), np.eye(3)
    for k in range(1, terms):
        term = term @ W / (k + 1)
        series = series + term
    return series


def wrap_angle(a: np.ndarray) -> np.ndarray:
    return (np.asarray(a) + PI) % (2.0 * PI) - PI


class _Jitted:
    """geometry's functions, each wrapped in ``jax.jit`` once.

    Hypothesis examples have fixed shapes, so each function compiles once per shape and
    dtype instead of dispatching dozens of primitives eagerly per example.
    """

    _STATIC: ClassVar[dict[str, tuple[str, ...]]] = {"heading_frame": ("keep_height",)}
    _NOT_JITTED = frozenset({"quat_identity", "se3_identity"})

    def __getattr__(self, name: str) -> Callable:
        fn = getattr(g, name)
        if name not in self._NOT_JITTED:
            fn = jax.jit(fn, static_argnames=self._STATIC.get(name, ()))
        setattr(self, name, fn)
        return fn


G = _Jitted()


@functools.cache
def jitted_jacobians(f: Callable) -> tuple[Callable, Callable, Callable]:
    """``jit(f)``, ``jit(jacfwd(f))`` and ``jit(jacrev(f))`` with respect to the first argument."""
    return jax.jit(f), jax.jit(jax.jacfwd(f)), jax.jit(jax.jacrev(f))


def check_jacobians(f: Callable, x: np.ndarray, *params: object, atol: float = 1e-7) -> None:
    """jacfwd and jacrev of ``f(x, *params)`` are finite and match central differences."""
    f_jit, jac_fwd, jac_rev = jitted_jacobians(f)
    x = np.asarray(x, dtype=np.float64)
    jf = _np(jac_fwd(x, *params))
    jr = _np(jac_rev(x, *params))
    assert np.all(np.isfinite(jf)), f"jacfwd not finite at {x}: {jf}"
    assert np.all(np.isfinite(jr)), f"jacrev not finite at {x}: {jr}"
    fd = central_fd(lambda y: f_jit(y, *params), x)
    np.testing.assert_allclose(jf, fd, atol=atol, err_msg=f"jacfwd vs FD at {x}")
    np.testing.assert_allclose(jr, fd, atol=atol, err_msg=f"jacrev vs FD at {x}")


def _unit_q(q: Array) -> Array:
    """Normalise a perturbed quaternion: derivatives along the unit sphere."""
    return q / jnp.linalg.norm(q)


def _slerp_wrt_t(t: Array, q0: Array, q1: Array) -> Array:
    return g.slerp(q0, q1, t[0])


def _slerp_wrt_q0(q: Array, q1: Array, t: Array) -> Array:
    return g.slerp(_unit_q(q), q1, t)


def _slerp_wrt_q1(q: Array, q0: Array, t: Array) -> Array:
    return g.slerp(q0, _unit_q(q), t)


def _sq_log_angle(q: Array) -> Array:
    return jnp.sum(g.so3_log(q) ** 2)


def _sq_angle_between(q: Array, q0: Array) -> Array:
    return g.quat_angle_between(q0, q) ** 2


def _sq_angle(q: Array, q0: Array) -> Array:
    del q0
    return g.quat_angle(q) ** 2


def _sum_normalized(q: Array, q0: Array) -> Array:
    del q0
    return jnp.sum(g.quat_normalize(q))


# --------------------------------------------------------------------------- strategies

_F = {"allow_nan": False, "allow_infinity": False, "allow_subnormal": False}


def _floats(lo: float, hi: float) -> st.SearchStrategy[float]:
    return st.floats(lo, hi, **_F)


def _no_subnormals(v: np.ndarray) -> np.ndarray:
    """Zero the subnormal entries: XLA on CPU flushes them to zero, numpy keeps them (a
    so3_exp near pi gave a quaternion with a 1.6e-308 entry that came back as 0.0)."""
    v = np.asarray(v, dtype=np.float64)
    return np.where(np.abs(v) < np.finfo(np.float64).tiny, 0.0, v)


def _unit(n: int) -> st.SearchStrategy[np.ndarray]:
    return (
        st.lists(_floats(-1.0, 1.0), min_size=n, max_size=n)
        .map(np.array)
        .filter(lambda v: np.linalg.norm(v) > 0.2)
        .map(lambda v: _no_subnormals(v / np.linalg.norm(v)))
    )


unit_vec3 = _unit(3)
vec3 = st.lists(_floats(-3.0, 3.0), min_size=3, max_size=3).map(np.array)
#: Angles in [0, pi): exactly zero, tiny (log-uniform), around the Taylor threshold,
#: generic, and close to pi.
angles = st.one_of(
    st.just(0.0),
    _floats(-14.0, -1.0).map(lambda e: 10.0**e),
    _floats(0.9e-3, 1.1e-3),
    _floats(0.0, PI - 1e-6),
    _floats(-9.0, -3.0).map(lambda e: PI - 10.0**e),
)
rotvecs = st.builds(lambda axis, angle: axis * angle, unit_vec3, angles)
special_quats = st.sampled_from(
    [
        *(Q_ID, -Q_ID, QX90, QY90, QZ90),
        *(np.array([0.0, 1, 0, 0]), np.array([0.0, 0, 1, 0]), np.array([0.0, 0, 0, 1])),
        *(np.array([0.0, S, S, 0]), np.array([0.5, 0.5, -0.5, 0.5])),
    ]
)
unit_quats = st.one_of(
    _unit(4),
    special_quats,
    # rotations close to pi (w ~ 0) and close to identity, either sign
    st.builds(
        lambda w, s: _no_subnormals(s * np.asarray(G.so3_exp(w), dtype=np.float64)),
        rotvecs,
        st.sampled_from([1.0, -1.0]),
    ),
)
poses = st.builds(lambda p, q: np.concatenate([p, q]), vec3, unit_quats)
twists = st.builds(lambda v, w: np.concatenate([v, w]), vec3, rotvecs)
unit_t = _floats(0.0, 1.0)


# Points at and near zero angle, around the Taylor threshold (1e-3) but not straddling
# it, generic, and close to pi.
ROTVEC_POINTS = (
    np.zeros(3),
    np.array([1e-12, 0.0, 0.0]),
    np.array([3e-8, -2e-8, 1e-8]),
    np.array([2e-4, 5e-4, -6e-4]),
    np.array([0.0, 0.0, 1.2e-3]),
    np.array([0.3, -0.2, 0.5]),
    np.array([-1.0, 2.0, 0.5]),
    (PI - 1e-3) * np.array([0.6, 0.0, 0.8]),
)


# Relative rotations between the slerp endpoints: zero, tiny, small (either side of
# the threshold), generic and close to the long way round (flipped sign).
SLERP_POINTS = (
    np.zeros(3),
    np.array([1e-9, 0.0, 0.0]),
    np.array([0.0, 3e-6, -1e-6]),
    np.array([1e-4, 0.0, 1e-4]),
    np.array([0.0, 0.0, 2e-2]),
    np.array([0.4, 0.5, -0.3]),
    (PI - 1e-2) * np.array([0.0, 0.6, 0.8]),
)


# =========================================================================== float64


@pytest.fixture(scope="class")
def x64() -> Iterator[None]:
    """float64 for one test class; the previous setting is restored afterwards."""
    with jax.enable_x64(True):
        yield


@pytest.mark.usefixtures("x64")
class TestFloat64:
    """Precision tests; x64 is on for this class only."""

    def test_x64_is_active(self) -> None:
        assert G.quat_mul(Q_ID, QX90).dtype == jnp.float64
        assert G.so3_exp(np.zeros(3)).dtype == jnp.float64

    # ----------------------------------------------------------------- hand-derived

    def test_quat_mul_known_products(self) -> None:
        i, j, k = np.eye(4)[1], np.eye(4)[2], np.eye(4)[3]
        np.testing.assert_allclose(G.quat_mul(i, j), k)
        np.testing.assert_allclose(G.quat_mul(j, k), i)
        np.testing.assert_allclose(G.quat_mul(k, i), j)
        np.testing.assert_allclose(G.quat_mul(j, i), -k)
        np.testing.assert_allclose(G.quat_mul(i, i), -Q_ID)
        np.testing.assert_allclose(G.quat_mul(G.quat_mul(i, j), k), -Q_ID)
        # (1 + i)(1 + j) = 1 + i + j + k
        np.testing.assert_allclose(G.quat_mul(Q_ID + i, Q_ID + j), [1.0, 1.0, 1.0, 1.0])
        # two 90 deg turns about z make a 180 deg turn about z
        np.testing.assert_allclose(G.quat_mul(QZ90, QZ90), [0.0, 0.0, 0.0, 1.0], atol=1e-15)
        # apply b first: x90 then z90 maps e_y -> e_z -> e_z, and e_z -> -e_y -> e_x
        q = G.quat_mul(QZ90, QX90)
        np.testing.assert_allclose(G.quat_rotate(q, EY), EZ, atol=1e-15)
        np.testing.assert_allclose(G.quat_rotate(q, EZ), EX, atol=1e-15)
        np.testing.assert_allclose(q, [0.5, 0.5, 0.5, 0.5], atol=1e-15)

    @pytest.mark.parametrize(
        ("q", "images"),
        [
            (QX90, [EX, EZ, -EY]),
            (QY90, [-EZ, EY, EX]),
            (QZ90, [EY, -EX, EZ]),
        ],
        ids=["x", "y", "z"],
    )
    def test_90_degree_rotations(self, q: np.ndarray, images: list[np.ndarray]) -> None:
        """Columns of R are the images of the basis vectors (right-handed, active)."""
        expected = np.stack(images, axis=-1)
        np.testing.assert_allclose(G.quat_to_matrix(q), expected, atol=1e-15)
        for e, img in zip(np.eye(3), images, strict=True):
            np.testing.assert_allclose(G.quat_rotate(q, e), img, atol=1e-15)
            np.testing.assert_allclose(G.quat_rotate_inv(q, img), e, atol=1e-15)
        axis = np.eye(3)[int(np.argmax(np.abs(q[1:])))]
        np.testing.assert_allclose(G.quat_from_axis_angle(axis, PI / 2), q, atol=1e-15)
        np.testing.assert_allclose(G.so3_exp(axis * PI / 2), q, atol=1e-15)
        np.testing.assert_allclose(G.so3_log(q), axis * PI / 2, atol=1e-15)
        np.testing.assert_allclose(G.matrix_to_quat(expected), q, atol=1e-15)
        np.testing.assert_allclose(G.quat_angle(q), PI / 2, atol=1e-15)

    def test_half_turns_and_log_at_pi(self) -> None:
        for axis in np.eye(3):
            q = np.concatenate([[0.0], axis])
            np.testing.assert_allclose(G.so3_log(q), PI * axis, atol=1e-15)
            np.testing.assert_allclose(G.quat_angle(q), PI)
            np.testing.assert_allclose(G.quat_to_matrix(q), 2 * np.outer(axis, axis) - np.eye(3))
            assert_quat_close(G.matrix_to_quat(2 * np.outer(axis, axis) - np.eye(3)), q, 1e-15)

    def test_quat_from_euler_xyz_hand_values(self) -> None:
        np.testing.assert_allclose(G.quat_from_euler_xyz(PI / 2, 0.0, 0.0), QX90, atol=1e-15)
        np.testing.assert_allclose(G.quat_from_euler_xyz(0.0, PI / 2, 0.0), QY90, atol=1e-15)
        np.testing.assert_allclose(G.quat_from_euler_xyz(0.0, 0.0, PI / 2), QZ90, atol=1e-15)
        # roll first, then pitch, then yaw (about the fixed axes): z90 * y90 * x90
        expected = G.quat_mul(QZ90, G.quat_mul(QY90, QX90))
        np.testing.assert_allclose(
            G.quat_from_euler_xyz(PI / 2, PI / 2, PI / 2), expected, atol=1e-15
        )
        # x90, then y90, then z90 maps e_x -> e_x -> -e_z -> -e_z
        q = G.quat_from_euler_xyz(PI / 2, PI / 2, PI / 2)
        np.testing.assert_allclose(G.quat_rotate(q, EX), -EZ, atol=1e-15)

    def test_se3_hand_values(self) -> None:
        T_ab = np.array([1.0, 0.0, 0.0, *QZ90])
        T_bc = np.array([1.0, 0.0, 0.0, *Q_ID])
        np.testing.assert_allclose(G.se3_compose(T_ab, T_bc), [1, 1, 0, *QZ90], atol=1e-15)
        np.testing.assert_allclose(G.se3_inverse(T_ab), [0, 1, 0, S, 0, 0, -S], atol=1e-15)
        np.testing.assert_allclose(G.se3_apply(T_ab, [0.0, 2.0, 3.0]), [-1, 0, 3], atol=1e-15)
        np.testing.assert_allclose(G.se3_relative(T_ab, T_ab), G.se3_identity(), atol=1e-15)
        # a frame at world (1, 1, 0) with a's yaw sits one unit along a's x axis
        T_wb = np.array([1.0, 1.0, 0.0, *QZ90])
        np.testing.assert_allclose(G.se3_relative(T_ab, T_wb), [1, 0, 0, *Q_ID], atol=1e-15)

    def test_se3_error_of_known_poses(self) -> None:
        T_ref = np.array([1.0, 2.0, 3.0, *Q_ID])
        np.testing.assert_allclose(
            G.se3_error(T_ref, [1.0, 2.0, 4.0, *Q_ID]), [0, 0, 1, 0, 0, 0], atol=1e-15
        )
        # the error is expressed in the reference frame: yawed by 90 deg, world +x is -y
        T_ref = np.array([0.0, 0.0, 0.0, *QZ90])
        np.testing.assert_allclose(
            G.se3_error(T_ref, [1.0, 0.0, 0.0, *QZ90]), [0, -1, 0, 0, 0, 0], atol=1e-15
        )
        # a pure rotation of 0.3 rad about z
        T = np.array([0.0, 0.0, 0.0, np.cos(0.15), 0.0, 0.0, np.sin(0.15)])
        np.testing.assert_allclose(
            G.se3_error(G.se3_identity(dtype=jnp.float64), T), [0, 0, 0, 0, 0, 0.3], atol=1e-15
        )
        # Quarter-turn screw: moving at unit speed along body x while yawing by pi/2 traces
        # a quarter circle of radius 2/pi centred at (0, 2/pi): it ends at (2/pi, 2/pi).
        T = np.array([2 / PI, 2 / PI, 0.0, *QZ90])
        xi = np.array([1.0, 0.0, 0.0, 0.0, 0.0, PI / 2])
        np.testing.assert_allclose(
            G.se3_error(G.se3_identity(dtype=jnp.float64), T), xi, atol=1e-14
        )
        np.testing.assert_allclose(G.se3_exp(xi), T, atol=1e-15)
        # and the same relative motion seen from a displaced, rotated reference
        T_ref = np.array([0.5, -1.0, 2.0, *QX90])
        np.testing.assert_allclose(G.se3_error(T_ref, G.se3_compose(T_ref, T)), xi, atol=1e-14)

    def test_left_jacobian_hand_value(self) -> None:
        # w = (0, 0, pi/2): J = I + 4/pi^2 W + (pi/2 - 1)/(pi/2)^3 W^2
        J = np.array(
            [[2 / PI, -2 / PI, 0.0], [2 / PI, 2 / PI, 0.0], [0.0, 0.0, 1.0]],
        )
        np.testing.assert_allclose(G.so3_left_jacobian([0.0, 0.0, PI / 2]), J, atol=1e-15)
        np.testing.assert_allclose(G.so3_left_jacobian(np.zeros(3)), np.eye(3))
        np.testing.assert_allclose(G.so3_left_jacobian_inv(np.zeros(3)), np.eye(3))
        np.testing.assert_allclose(
            G.so3_left_jacobian_inv([0.0, 0.0, PI / 2]), np.linalg.inv(J), atol=1e-15
        )

    def test_projected_gravity_hand_values(self) -> None:
        np.testing.assert_allclose(G.projected_gravity(Q_ID), [0.0, 0.0, -1.0])
        # rolled +90 deg about x: the body y axis points up, so gravity is along -y_body
        np.testing.assert_allclose(G.projected_gravity(QX90), [0.0, -1.0, 0.0], atol=1e-15)
        # pitched +90 deg about y: the body x axis points down
        np.testing.assert_allclose(G.projected_gravity(QY90), [1.0, 0.0, 0.0], atol=1e-15)
        # yaw does not change gravity in the body frame
        np.testing.assert_allclose(G.projected_gravity(QZ90), [0.0, 0.0, -1.0], atol=1e-15)

    def test_rot6d_layout(self) -> None:
        np.testing.assert_allclose(G.rot6d_from_quat(Q_ID), [1, 0, 0, 0, 1, 0])
        # Rz90: R e_x = e_y, R e_y = -e_x
        np.testing.assert_allclose(G.rot6d_from_quat(QZ90), [0, 1, 0, -1, 0, 0], atol=1e-15)

    def test_small_helpers(self) -> None:
        np.testing.assert_allclose(G.quat_normalize([0.0, 0.0, 0.0, 2.0]), [0, 0, 0, 1])
        np.testing.assert_allclose(G.quat_normalize(np.zeros(4)), Q_ID)
        np.testing.assert_allclose(G.quat_canonical(-QX90), QX90)
        np.testing.assert_allclose(G.quat_canonical(QX90), QX90)
        np.testing.assert_allclose(G.quat_conj(QX90), [S, -S, 0, 0])
        np.testing.assert_allclose(G.quat_inv(2 * QX90), [S / 2, -S / 2, 0, 0])
        np.testing.assert_allclose(G.quat_from_yaw(PI / 2), QZ90, atol=1e-15)
        np.testing.assert_allclose(G.quat_angle_between(QX90, QY90), 2 * PI / 3, atol=1e-15)
        np.testing.assert_allclose(G.quat_angle_between(QX90, -QX90), 0.0, atol=1e-15)
        np.testing.assert_allclose(G.so3_hat([1.0, 2.0, 3.0]), hat_np(np.array([1.0, 2, 3])))
        np.testing.assert_allclose(G.se3([1, 2, 3], Q_ID), [1, 2, 3, 1, 0, 0, 0])
        np.testing.assert_allclose(G.se3_identity(), [0, 0, 0, 1, 0, 0, 0])
        np.testing.assert_allclose(G.quat_identity(), Q_ID)
        T = np.array([1, 2, 3, *QY90])
        np.testing.assert_allclose(G.se3_pos(T), [1, 2, 3])
        np.testing.assert_allclose(G.se3_quat(T), QY90)

    def test_heading_hand_values(self) -> None:
        np.testing.assert_allclose(G.yaw_from_quat(QZ90), PI / 2)
        np.testing.assert_allclose(G.yaw_from_quat(QX90), 0.0, atol=1e-15)
        # pitched down by 90 deg the heading is undefined; pitched by 60 deg it is not
        q = G.quat_mul(QZ90, G.quat_from_axis_angle(EY, PI / 3))
        np.testing.assert_allclose(G.yaw_from_quat(q), PI / 2)
        np.testing.assert_allclose(G.heading_quat(q), QZ90, atol=1e-15)
        # a half turn about z: heading pi (the interval is (-pi, pi])
        np.testing.assert_allclose(G.yaw_from_quat([0.0, 0.0, 0.0, 1.0]), PI)
        F = G.heading_frame(np.array([1.0, 2.0, 0.8]), q)
        np.testing.assert_allclose(F, [1.0, 2.0, 0.0, *QZ90], atol=1e-15)
        F = G.heading_frame(np.array([1.0, 2.0, 0.8]), q, keep_height=True)
        np.testing.assert_allclose(F, [1.0, 2.0, 0.8, *QZ90], atol=1e-15)

    def test_slerp_and_interpolate_hand_values(self) -> None:
        # halfway from identity to a 90 deg turn is a 45 deg turn about the same axis
        c, s = np.cos(PI / 8), np.sin(PI / 8)
        np.testing.assert_allclose(G.slerp(Q_ID, QZ90, 0.5), [c, 0, 0, s], atol=1e-15)
        # the shorter arc: -QZ90 is the same rotation, the result must not go the long way
        assert_quat_close(G.slerp(Q_ID, -QZ90, 0.5), [c, 0, 0, s], 1e-15)
        T = G.se3_interpolate(G.se3_identity(dtype=jnp.float64), [2.0, 0, 0, *QZ90], 0.5)
        np.testing.assert_allclose(T, [1.0, 0, 0, c, 0, 0, s], atol=1e-15)

    @pytest.mark.parametrize("theta", [1e-5, 0.999e-3, 1.998e-3])
    def test_taylor_branches_match_closed_forms(self, theta: float) -> None:
        """Below the small-angle thresholds the series agree with the closed forms to a
        few ulps: so3_exp switches at theta = 1e-3, so3_log and slerp at sin(theta/2) = 1e-3.
        """
        axis = np.array([0.48, -0.6, 0.64])
        w = theta * axis
        q = np.concatenate([[np.cos(theta / 2)], np.sin(theta / 2) * axis])
        np.testing.assert_allclose(G.so3_exp(w), q, rtol=1e-15, atol=0)
        s = np.linalg.norm(q[1:])
        np.testing.assert_allclose(G.so3_log(q), 2 * np.arctan2(s, q[0]) / s * q[1:], rtol=1e-14)
        # slerp from the identity: the angle grows linearly in t
        for t in (0.25, 0.5, 0.9):
            qt = G.slerp(Q_ID, q, t)
            np.testing.assert_allclose(G.quat_angle(qt), t * theta, rtol=1e-13)
            np.testing.assert_allclose(qt, G.so3_exp(t * w), atol=1e-16, rtol=1e-13)

    # ----------------------------------------------------------------- quaternion group

    @given(unit_quats, unit_quats, unit_quats)
    def test_quat_mul_associative(self, a: np.ndarray, b: np.ndarray, c: np.ndarray) -> None:
        left = G.quat_mul(G.quat_mul(a, b), c)
        right = G.quat_mul(a, G.quat_mul(b, c))
        np.testing.assert_allclose(left, right, atol=1e-14)

    @given(unit_quats)
    def test_quat_identity_and_inverse(self, q: np.ndarray) -> None:
        e = G.quat_identity(dtype=jnp.float64)
        np.testing.assert_allclose(G.quat_mul(e, q), q, atol=1e-15)
        np.testing.assert_allclose(G.quat_mul(q, e), q, atol=1e-15)
        np.testing.assert_allclose(G.quat_mul(q, G.quat_conj(q)), Q_ID, atol=1e-14)
        np.testing.assert_allclose(G.quat_mul(G.quat_inv(q), q), Q_ID, atol=1e-14)
        np.testing.assert_allclose(G.quat_conj(G.quat_conj(q)), q)

    @given(unit_quats, unit_quats, _floats(0.1, 3.0), _floats(0.1, 3.0))
    def test_quat_norm_is_multiplicative(
        self, a: np.ndarray, b: np.ndarray, ka: float, kb: float
    ) -> None:
        """|ab| = |a||b| also for non-unit quaternions; quat_inv inverts those too."""
        a, b = ka * a, kb * b
        np.testing.assert_allclose(np.linalg.norm(G.quat_mul(a, b)), ka * kb, rtol=1e-14)
        np.testing.assert_allclose(G.quat_mul(a, G.quat_inv(a)), Q_ID, atol=1e-14)
        np.testing.assert_allclose(G.quat_mul(G.quat_inv(b), b), Q_ID, atol=1e-14)
        np.testing.assert_allclose(np.linalg.norm(G.quat_normalize(a)), 1.0, rtol=1e-15)
        assert_quat_close(G.quat_normalize(a), a / ka, 1e-14)

    @given(unit_quats, unit_quats, vec3)
    def test_quat_rotate_matches_matrix_and_composes(
        self, a: np.ndarray, b: np.ndarray, v: np.ndarray
    ) -> None:
        R = _np(G.quat_to_matrix(a))
        np.testing.assert_allclose(R @ R.T, np.eye(3), atol=1e-14)
        np.testing.assert_allclose(np.linalg.det(R), 1.0, atol=1e-14)
        np.testing.assert_allclose(G.quat_rotate(a, v), R @ v, atol=1e-14)
        np.testing.assert_allclose(G.quat_rotate_inv(a, v), R.T @ v, atol=1e-14)
        np.testing.assert_allclose(G.quat_to_matrix(-a), R, atol=1e-15)
        np.testing.assert_allclose(
            np.linalg.norm(G.quat_rotate(a, v)), np.linalg.norm(v), rtol=1e-13, atol=1e-15
        )
        # R(ab) = R(a) R(b): b is applied first
        ab = G.quat_mul(a, b)
        np.testing.assert_allclose(
            G.quat_rotate(ab, v), G.quat_rotate(a, G.quat_rotate(b, v)), atol=1e-13
        )
        np.testing.assert_allclose(G.quat_to_matrix(ab), R @ _np(G.quat_to_matrix(b)), atol=1e-14)

    @given(unit_quats)
    def test_matrix_to_quat_round_trip(self, q: np.ndarray) -> None:
        out = _np(G.matrix_to_quat(G.quat_to_matrix(q)))
        assert out[0] >= 0.0
        np.testing.assert_allclose(np.linalg.norm(out), 1.0, rtol=1e-15)
        assert_quat_close(out, q, 1e-13)
        np.testing.assert_allclose(G.quat_to_matrix(out), G.quat_to_matrix(q), atol=1e-14)

    @given(unit_quats)
    def test_canonical_and_angle(self, q: np.ndarray) -> None:
        c = _np(G.quat_canonical(q))
        assert c[0] >= 0.0
        assert_quat_close(c, q, 0.0)
        angle = float(G.quat_angle(q))
        assert 0.0 <= angle <= PI
        np.testing.assert_allclose(angle, np.linalg.norm(G.so3_log(q)), atol=1e-12)
        np.testing.assert_allclose(angle, scipy_rot(q).magnitude(), atol=1e-12)

    @given(unit_quats, unit_quats)
    def test_angle_between_is_a_bi_invariant_metric(self, a: np.ndarray, b: np.ndarray) -> None:
        d = float(G.quat_angle_between(a, b))
        np.testing.assert_allclose(d, float(G.quat_angle_between(b, a)), atol=1e-12)
        np.testing.assert_allclose(d, float(G.quat_angle_between(-a, b)), atol=1e-12)
        np.testing.assert_allclose(d, (scipy_rot(a).inv() * scipy_rot(b)).magnitude(), atol=1e-12)
        c = QX90
        np.testing.assert_allclose(
            d, float(G.quat_angle_between(G.quat_mul(c, a), G.quat_mul(c, b))), atol=1e-12
        )
        np.testing.assert_allclose(
            d, float(G.quat_angle_between(G.quat_mul(a, c), G.quat_mul(b, c))), atol=1e-12
        )

    # ----------------------------------------------------------------- scipy cross-checks

    @given(unit_quats, unit_quats, vec3)
    def test_against_scipy_rotation(self, a: np.ndarray, b: np.ndarray, v: np.ndarray) -> None:
        ra, rb = scipy_rot(a), scipy_rot(b)
        np.testing.assert_allclose(G.quat_to_matrix(a), ra.as_matrix(), atol=1e-14)
        np.testing.assert_allclose(G.quat_rotate(a, v), ra.apply(v), atol=1e-13)
        np.testing.assert_allclose(G.quat_rotate_inv(a, v), ra.inv().apply(v), atol=1e-13)
        assert_quat_close(G.quat_mul(a, b), from_xyzw((ra * rb).as_quat()), 1e-14)
        assert_quat_close(G.matrix_to_quat(ra.as_matrix()), a, 1e-13)
        np.testing.assert_allclose(
            G.quat_to_matrix(G.matrix_to_quat(ra.as_matrix())), ra.as_matrix(), atol=1e-14
        )
        # rotation vectors: scipy returns an angle in [0, pi] as we do
        np.testing.assert_allclose(
            np.linalg.norm(G.so3_log(a)), np.linalg.norm(ra.as_rotvec()), atol=1e-12
        )
        np.testing.assert_allclose(
            G.quat_to_matrix(G.so3_exp(ra.as_rotvec())), ra.as_matrix(), atol=1e-13
        )

    @given(rotvecs)
    def test_so3_exp_against_scipy_and_expm(self, w: np.ndarray) -> None:
        q = _np(G.so3_exp(w))
        assert_quat_close(q, from_xyzw(Rotation.from_rotvec(w).as_quat()), 1e-14)
        np.testing.assert_allclose(G.quat_to_matrix(q), expm(hat_np(w)), atol=1e-13)
        theta = np.linalg.norm(w)
        if theta > 0:
            np.testing.assert_allclose(
                G.quat_from_axis_angle(w / theta, theta), q, atol=1e-15, rtol=1e-14
            )

    @given(_floats(-PI, PI), _floats(-PI / 2, PI / 2), _floats(-PI, PI))
    def test_quat_from_euler_xyz_against_scipy(self, r: float, p: float, y: float) -> None:
        q = G.quat_from_euler_xyz(r, p, y)
        # scipy 'xyz' (lower case) = extrinsic x, y, z = intrinsic z-y'-x''
        assert_quat_close(q, from_xyzw(Rotation.from_euler("xyz", [r, p, y]).as_quat()), 1e-14)
        assert_quat_close(q, from_xyzw(Rotation.from_euler("ZYX", [y, p, r]).as_quat()), 1e-14)
        np.testing.assert_allclose(np.linalg.norm(q), 1.0, rtol=1e-15)
        if abs(p) < PI / 2 - 1e-3:
            np.testing.assert_allclose(wrap_angle(G.yaw_from_quat(q) - y), 0.0, atol=1e-10)

    @given(unit_quats, unit_quats, unit_t)
    def test_slerp_against_scipy(self, q0: np.ndarray, q1: np.ndarray, t: float) -> None:
        assume(abs(np.dot(q0, q1)) > 1e-6)  # half-turn apart: both arcs are shortest
        ref = Slerp([0.0, 1.0], Rotation.from_quat(np.stack([to_xyzw(q0), to_xyzw(q1)])))([t])
        assert_quat_close(G.slerp(q0, q1, t), from_xyzw(ref.as_quat()[0]), 1e-9)

    # ----------------------------------------------------------------- SE(3)

    @given(poses, poses, poses)
    def test_se3_compose_associative(self, A: np.ndarray, B: np.ndarray, C: np.ndarray) -> None:
        left = G.se3_compose(G.se3_compose(A, B), C)
        right = G.se3_compose(A, G.se3_compose(B, C))
        assert_pose_close(left, right, 1e-13)

    @given(poses, poses)
    def test_se3_compose_matches_matrices(self, A: np.ndarray, B: np.ndarray) -> None:
        AB = _np(G.se3_compose(A, B))
        np.testing.assert_allclose(pose_matrix(AB), pose_matrix(A) @ pose_matrix(B), atol=1e-13)
        np.testing.assert_allclose(
            pose_matrix(_np(G.se3_inverse(A))), np.linalg.inv(pose_matrix(A)), atol=1e-13
        )

    @given(poses)
    def test_se3_identity_and_inverse(self, T: np.ndarray) -> None:
        e = G.se3_identity(dtype=jnp.float64)
        assert_pose_close(G.se3_compose(e, T), T, 1e-15)
        assert_pose_close(G.se3_compose(T, e), T, 1e-15)
        assert_pose_close(G.se3_compose(T, G.se3_inverse(T)), e, 1e-14)
        assert_pose_close(G.se3_compose(G.se3_inverse(T), T), e, 1e-14)
        assert_pose_close(G.se3_inverse(G.se3_inverse(T)), T, 1e-14)

    @given(poses, poses, poses)
    def test_se3_relative_consistency(self, T_wa: np.ndarray, T_wb: np.ndarray, X: np.ndarray):
        T_ab = G.se3_relative(T_wa, T_wb)
        assert_pose_close(G.se3_compose(T_wa, T_ab), T_wb, 1e-13)
        assert_pose_close(T_ab, G.se3_compose(G.se3_inverse(T_wa), T_wb), 1e-14)
        assert_pose_close(G.se3_relative(T_wa, T_wa), G.se3_identity(dtype=jnp.float64), 1e-14)
        assert_pose_close(G.se3_relative(T_wb, T_wa), G.se3_inverse(T_ab), 1e-13)
        # relative poses do not depend on the common world frame: T_ab = (X T_wa)^-1 (X T_wb)
        assert_pose_close(
            G.se3_relative(G.se3_compose(X, T_wa), G.se3_compose(X, T_wb)), T_ab, 1e-12
        )

    @given(poses, poses, vec3)
    def test_se3_apply(self, A: np.ndarray, B: np.ndarray, p: np.ndarray) -> None:
        np.testing.assert_allclose(
            G.se3_apply(A, p), (pose_matrix(A) @ np.append(p, 1.0))[:3], atol=1e-13
        )
        np.testing.assert_allclose(
            G.se3_apply(G.se3_compose(A, B), p), G.se3_apply(A, G.se3_apply(B, p)), atol=1e-12
        )
        np.testing.assert_allclose(G.se3_apply(G.se3_inverse(A), G.se3_apply(A, p)), p, atol=1e-13)
        np.testing.assert_allclose(G.se3_apply(A, np.zeros(3)), A[:3])

    # ----------------------------------------------------------------- exp / log

    @given(rotvecs)
    def test_so3_log_of_exp(self, w: np.ndarray) -> None:
        q = G.so3_exp(w)
        np.testing.assert_allclose(np.linalg.norm(q), 1.0, rtol=1e-15)
        np.testing.assert_allclose(G.so3_log(q), w, rtol=1e-12, atol=1e-15)
        np.testing.assert_allclose(G.so3_log(-q), w, rtol=1e-12, atol=1e-15)

    @given(unit_quats)
    def test_so3_exp_of_log(self, q: np.ndarray) -> None:
        w = _np(G.so3_log(q))
        assert np.linalg.norm(w) <= PI + 1e-12
        assert_quat_close(G.so3_exp(w), q, 1e-14)
        np.testing.assert_allclose(np.linalg.norm(w), scipy_rot(q).magnitude(), atol=1e-12)

    @given(twists)
    def test_se3_log_of_exp(self, xi: np.ndarray) -> None:
        T = _np(G.se3_exp(xi))
        np.testing.assert_allclose(pose_matrix(T), expm(twist_matrix(xi)), atol=1e-12)
        np.testing.assert_allclose(G.se3_log(T), xi, rtol=1e-11, atol=1e-13)
        np.testing.assert_allclose(
            G.se3_error(G.se3_identity(dtype=jnp.float64), T), xi, atol=1e-11
        )

    @given(poses)
    def test_se3_exp_of_log(self, T: np.ndarray) -> None:
        xi = _np(G.se3_log(T))
        assert np.linalg.norm(xi[3:]) <= PI + 1e-12
        assert_pose_close(G.se3_exp(xi), T, 1e-12)

    @given(poses, poses)
    def test_se3_error_is_log_of_relative_pose(self, T_ref: np.ndarray, T: np.ndarray) -> None:
        xi = G.se3_error(T_ref, T)
        # T = T_ref Exp(xi)
        assert_pose_close(G.se3_compose(T_ref, G.se3_exp(xi)), T, 1e-11)
        np.testing.assert_allclose(G.se3_error(T, T), np.zeros(6), atol=1e-14)

    # ----------------------------------------------------------------- left Jacobian

    @given(rotvecs)
    def test_left_jacobian_times_inverse_is_identity(self, w: np.ndarray) -> None:
        J = _np(G.so3_left_jacobian(w))
        Jinv = _np(G.so3_left_jacobian_inv(w))
        np.testing.assert_allclose(J @ Jinv, np.eye(3), atol=1e-12)
        np.testing.assert_allclose(Jinv @ J, np.eye(3), atol=1e-12)
        # J(w) w = w, and J(w) = R(w) J(-w) (left and right Jacobians)
        np.testing.assert_allclose(J @ w, w, atol=1e-13)
        np.testing.assert_allclose(
            J, _np(G.quat_to_matrix(G.so3_exp(w))) @ _np(G.so3_left_jacobian(-w)), atol=1e-13
        )

    @given(st.builds(lambda a, t: a * t, unit_vec3, _floats(PI, 2 * PI - 0.5)))
    def test_left_jacobian_inverse_beyond_pi(self, w: np.ndarray) -> None:
        J = _np(G.so3_left_jacobian(w))
        np.testing.assert_allclose(J @ _np(G.so3_left_jacobian_inv(w)), np.eye(3), atol=1e-11)

    @given(rotvecs)
    def test_left_jacobian_against_series(self, w: np.ndarray) -> None:
        np.testing.assert_allclose(G.so3_left_jacobian(w), left_jacobian_series(w), atol=1e-13)

    @given(rotvecs, unit_vec3)
    def test_left_jacobian_finite_differences(self, w: np.ndarray, d: np.ndarray) -> None:
        """exp(w + eps d) = exp(J_l(w) eps d) exp(w) + O(eps^2), by central differences."""
        eps = 1e-6
        q_inv = G.quat_conj(G.so3_exp(w))
        plus = _np(G.so3_log(G.quat_mul(G.so3_exp(w + eps * d), q_inv)))
        minus = _np(G.so3_log(G.quat_mul(G.so3_exp(w - eps * d), q_inv)))
        fd = (plus - minus) / (2 * eps)
        np.testing.assert_allclose(fd, _np(G.so3_left_jacobian(w)) @ d, atol=1e-8)

    # ----------------------------------------------------------------- slerp

    @given(unit_quats, unit_quats)
    def test_slerp_endpoints(self, q0: np.ndarray, q1: np.ndarray) -> None:
        assert_quat_close(G.slerp(q0, q1, 0.0), q0, 1e-14)
        assert_quat_close(G.slerp(q0, q1, 1.0), q1, 1e-14)

    @given(unit_quats, rotvecs, unit_t)
    def test_slerp_constant_speed_on_shortest_arc(
        self, q0: np.ndarray, w: np.ndarray, t: float
    ) -> None:
        q1 = _np(G.quat_mul(q0, G.so3_exp(w)))
        q = _np(G.slerp(q0, q1, t))
        np.testing.assert_allclose(np.linalg.norm(q), 1.0, rtol=1e-15)
        theta = float(G.quat_angle_between(q0, q1))
        np.testing.assert_allclose(theta, np.linalg.norm(w), atol=1e-12)
        np.testing.assert_allclose(G.quat_angle_between(q0, q), t * theta, atol=1e-12)
        np.testing.assert_allclose(G.quat_angle_between(q, q1), (1 - t) * theta, atol=1e-12)
        # geodesic: slerp(t) = q0 Exp(t Log(q0^-1 q1)), for either sign of q1
        assert_quat_close(q, G.quat_mul(q0, G.so3_exp(t * w)), 1e-12)
        assert_quat_close(G.slerp(q0, -q1, t), q, 1e-12)

    @given(unit_quats, unit_quats, _floats(0.0, 1.0))
    def test_slerp_generic(self, q0: np.ndarray, q1: np.ndarray, t: float) -> None:
        q = _np(G.slerp(q0, q1, t))
        np.testing.assert_allclose(np.linalg.norm(q), 1.0, rtol=1e-15)
        theta = float(G.quat_angle_between(q0, q1))
        assert theta <= PI
        np.testing.assert_allclose(G.quat_angle_between(q0, q), t * theta, atol=1e-10)
        # reversing the endpoints reverses the path
        assert_quat_close(G.slerp(q1, q0, 1.0 - t), q, 1e-10)

    # ----------------------------------------------------------------- headings

    @given(_floats(-PI + 1e-9, PI))
    def test_yaw_of_pure_yaw(self, yaw: float) -> None:
        q = G.quat_from_yaw(yaw)
        np.testing.assert_allclose(G.yaw_from_quat(q), yaw, atol=1e-12)
        assert_quat_close(G.heading_quat(q), q, 1e-14)
        assert_quat_close(q, G.quat_from_axis_angle(EZ, yaw), 1e-15)

    @given(_floats(-PI, PI), _floats(-1.2, 1.2), _floats(-1.2, 1.2))
    def test_heading_invariant_to_pitch_and_roll(self, yaw: float, pitch: float, roll: float):
        q = G.quat_from_euler_xyz(roll, pitch, yaw)
        np.testing.assert_allclose(wrap_angle(G.yaw_from_quat(q) - yaw), 0.0, atol=1e-12)
        assert_quat_close(G.heading_quat(q), G.quat_from_yaw(yaw), 1e-12)
        # the tilt left over after removing the heading has no yaw
        tilt = G.quat_mul(G.quat_conj(G.heading_quat(q)), q)
        np.testing.assert_allclose(G.yaw_from_quat(tilt), 0.0, atol=1e-12)
        np.testing.assert_allclose(G.projected_gravity(q), G.projected_gravity(tilt), atol=1e-13)

    @given(unit_quats, _floats(-PI, PI))
    def test_heading_against_scipy_and_yaw_equivariance(self, q: np.ndarray, a: float) -> None:
        R = scipy_rot(q).as_matrix()
        assume(np.hypot(R[0, 0], R[1, 0]) > 1e-3)  # body x axis (nearly) vertical: no heading
        yaw = float(G.yaw_from_quat(q))
        assert -PI <= yaw <= PI
        np.testing.assert_allclose(wrap_angle(yaw - np.arctan2(R[1, 0], R[0, 0])), 0, atol=1e-9)
        yawed = G.quat_mul(G.quat_from_yaw(a), q)
        np.testing.assert_allclose(wrap_angle(G.yaw_from_quat(yawed) - yaw - a), 0.0, atol=1e-9)
        h = _np(G.heading_quat(q))
        np.testing.assert_allclose(h[1:3], 0.0, atol=1e-15)
        np.testing.assert_allclose(np.linalg.norm(h), 1.0, rtol=1e-15)

    @given(vec3, unit_quats)
    def test_heading_frame(self, p: np.ndarray, q: np.ndarray) -> None:
        F = _np(G.heading_frame(p, q))
        np.testing.assert_allclose(F[:2], p[:2])
        assert F[2] == 0.0
        np.testing.assert_allclose(F[3:], G.heading_quat(q))
        F = _np(G.heading_frame(p, q, keep_height=True))
        np.testing.assert_allclose(F[:3], p)
        # the frame's z axis is the world's
        np.testing.assert_allclose(G.quat_rotate(F[3:], EZ), EZ, atol=1e-14)

    @given(unit_quats)
    def test_projected_gravity(self, q: np.ndarray) -> None:
        gb = _np(G.projected_gravity(q))
        np.testing.assert_allclose(np.linalg.norm(gb), 1.0, rtol=1e-14)
        np.testing.assert_allclose(gb, scipy_rot(q).inv().apply([0.0, 0.0, -1.0]), atol=1e-14)
        np.testing.assert_allclose(G.quat_rotate(q, gb), [0.0, 0.0, -1.0], atol=1e-14)

    # ----------------------------------------------------------------- rot6d

    @given(unit_quats, _floats(0.2, 5.0), _floats(-3.0, 3.0), _floats(0.2, 5.0))
    def test_rot6d_round_trip(self, q: np.ndarray, ka: float, kab: float, kb: float) -> None:
        r6 = _np(G.rot6d_from_quat(q))
        R = _np(G.quat_to_matrix(q))
        np.testing.assert_allclose(r6, np.concatenate([R[:, 0], R[:, 1]]), atol=1e-15)
        out = _np(G.quat_from_rot6d(r6))
        assert out[0] >= 0.0
        assert_quat_close(out, q, 1e-13)
        # Gram-Schmidt: scaling a and adding a multiple of a to b does not change the result
        a, b = r6[:3], r6[3:]
        skewed = np.concatenate([ka * a, kb * b + kab * a])
        assert_quat_close(G.quat_from_rot6d(skewed), q, 1e-12)

    # ----------------------------------------------------------------- derivatives

    @pytest.mark.parametrize("w", ROTVEC_POINTS)
    def test_so3_exp_derivatives(self, w: np.ndarray) -> None:
        check_jacobians(g.so3_exp, w)
        # d/deps exp(w + eps d) = (1/2) [0, J_l(w) d] * exp(w): jacfwd agrees with J_l
        q = G.so3_exp(w)
        J = _np(G.so3_left_jacobian(w))
        expected = np.stack(
            [0.5 * _np(G.quat_mul(np.concatenate([[0.0], J[:, i]]), q)) for i in range(3)], -1
        )
        np.testing.assert_allclose(jitted_jacobians(g.so3_exp)[1](w), expected, atol=1e-12)

    @pytest.mark.parametrize("w", ROTVEC_POINTS)
    def test_so3_log_derivatives(self, w: np.ndarray) -> None:
        q = _np(G.so3_exp(w))
        check_jacobians(g.so3_log, q)
        # grad of a scalar loss, e.g. the squared angle (finite at the identity)
        grad = _np(jitted_jacobians(_sq_log_angle)[2](q))
        assert np.all(np.isfinite(grad))

    @pytest.mark.parametrize("w", ROTVEC_POINTS)
    def test_se3_log_derivatives(self, w: np.ndarray) -> None:
        T = np.concatenate([[0.3, -0.2, 0.1], G.so3_exp(w)])
        check_jacobians(g.se3_log, T)
        check_jacobians(g.se3_exp, np.concatenate([[0.3, -0.2, 0.1], w]))
        T0 = np.concatenate([np.zeros(3), G.so3_exp(w)])
        check_jacobians(g.se3_log, T0)

    @pytest.mark.parametrize("w", ROTVEC_POINTS)
    def test_left_jacobian_derivatives(self, w: np.ndarray) -> None:
        check_jacobians(g.so3_left_jacobian, w)
        check_jacobians(g.so3_left_jacobian_inv, w)

    @pytest.mark.parametrize("w", SLERP_POINTS)
    @pytest.mark.parametrize("t", [0.0, 0.3, 1.0])
    def test_slerp_derivatives(self, w: np.ndarray, t: float) -> None:
        q0 = _np(G.quat_normalize([0.9, 0.1, -0.3, 0.2]))
        q1 = _np(G.quat_mul(q0, G.so3_exp(w)))
        check_jacobians(_slerp_wrt_t, np.array([t]), q0, q1)
        check_jacobians(_slerp_wrt_q0, q0, q1, t, atol=1e-6)
        check_jacobians(_slerp_wrt_q1, q1, q0, t, atol=1e-6)
        check_jacobians(_slerp_wrt_q1, -q1, q0, t, atol=1e-6)

    @pytest.mark.parametrize("w", SLERP_POINTS[:4])
    def test_angle_gradients_finite_near_identity(self, w: np.ndarray) -> None:
        q0 = _np(G.quat_normalize([0.9, 0.1, -0.3, 0.2]))
        q1 = _np(G.quat_mul(q0, G.so3_exp(w)))
        for f in (_sq_angle_between, _sq_angle, _sum_normalized):
            grad = _np(jitted_jacobians(f)[2](q1, q0))
            assert np.all(np.isfinite(grad)), (f, grad)
        # the squared angle is smooth: its gradient vanishes at q0
        np.testing.assert_allclose(jitted_jacobians(_sq_angle_between)[2](q0, q0), 0.0, atol=1e-12)
        grad = _np(jitted_jacobians(_sum_normalized)[2](np.zeros(4), q0))
        np.testing.assert_array_equal(grad, np.zeros(4))

    # ----------------------------------------------------------------- dtypes under x64

    def test_float32_inputs_stay_float32_with_x64(self) -> None:
        q = np.asarray(QX90, np.float32)
        v = np.ones(3, np.float32)
        a = np.float32(0.3)
        T = np.concatenate([v, q])
        for out in (
            g.quat_mul(q, q),
            g.quat_rotate(q, v),
            g.quat_from_axis_angle(v / np.sqrt(3, dtype=np.float32), a),
            g.quat_from_yaw(a),
            g.quat_from_euler_xyz(a, a, a),
            g.matrix_to_quat(g.quat_to_matrix(q)),
            g.slerp(q, q, a),
            g.so3_exp(v),
            g.so3_log(q),
            g.so3_left_jacobian(v),
            g.so3_left_jacobian_inv(v),
            g.heading_frame(v, q),
            g.projected_gravity(q),
            g.quat_from_rot6d(g.rot6d_from_quat(q)),
            g.se3_exp(np.concatenate([v, v])),
            g.se3_log(T),
            g.se3_error(T, T),
            g.se3_interpolate(T, T, a),
        ):
            assert out.dtype == jnp.float32, out


def test_x64_setting_restored_after_float64_class() -> None:
    """Runs after TestFloat64 (file order): other tests and modules see the old setting."""
    assert bool(jax.config.jax_enable_x64) == X64_AT_IMPORT
    if not X64_AT_IMPORT:
        assert jnp.asarray(np.zeros(3)).dtype == jnp.float32
        assert g.so3_exp(np.zeros(3)).dtype == jnp.float32


# =========================================================================== float32

BATCH = (2, 3)


def _batch_inputs(seed: int = 0) -> dict[str, np.ndarray]:
    rng = np.random.default_rng(seed)
    q = rng.normal(size=(*BATCH, 4))
    q /= np.linalg.norm(q, axis=-1, keepdims=True)
    axis = rng.normal(size=(*BATCH, 3))
    axis /= np.linalg.norm(axis, axis=-1, keepdims=True)
    angle = np.array([[0.0, 1e-6, 1e-3], [0.5, 2.0, PI - 1e-3]])
    w = axis * angle[..., None]
    p = rng.normal(size=(*BATCH, 3))
    out = {
        "q": q,
        "q2": np.roll(q, 1, axis=0),
        "v": p,
        "w": w,
        "t": rng.uniform(size=BATCH),
        "a": rng.uniform(-PI, PI, size=BATCH),
        "T": np.concatenate([p, q], -1),
        "T2": np.concatenate([np.roll(p, 1, axis=1), np.roll(q, 1, axis=1)], -1),
        "xi": np.concatenate([p, w], -1),
        "m": np.asarray(Rotation.from_quat(to_xyzw(q.reshape(-1, 4))).as_matrix()).reshape(
            *BATCH, 3, 3
        ),
    }
    return {k: v.astype(np.float32) for k, v in out.items()}


#: (name, function, argument names, trailing output shape)
CASES = [
    ("quat_normalize", g.quat_normalize, ("q",), (4,)),
    ("quat_canonical", g.quat_canonical, ("q",), (4,)),
    ("quat_conj", g.quat_conj, ("q",), (4,)),
    ("quat_inv", g.quat_inv, ("q",), (4,)),
    ("quat_mul", g.quat_mul, ("q", "q2"), (4,)),
    ("quat_rotate", g.quat_rotate, ("q", "v"), (3,)),
    ("quat_rotate_inv", g.quat_rotate_inv, ("q", "v"), (3,)),
    ("quat_from_axis_angle", g.quat_from_axis_angle, ("q_axis", "a"), (4,)),
    ("quat_from_yaw", g.quat_from_yaw, ("a",), (4,)),
    ("quat_from_euler_xyz", g.quat_from_euler_xyz, ("a", "t", "a"), (4,)),
    ("quat_to_matrix", g.quat_to_matrix, ("q",), (3, 3)),
    ("matrix_to_quat", g.matrix_to_quat, ("m",), (4,)),
    ("quat_angle", g.quat_angle, ("q",), ()),
    ("quat_angle_between", g.quat_angle_between, ("q", "q2"), ()),
    ("slerp", g.slerp, ("q", "q2", "t"), (4,)),
    ("so3_hat", g.so3_hat, ("w",), (3, 3)),
    ("so3_exp", g.so3_exp, ("w",), (4,)),
    ("so3_log", g.so3_log, ("q",), (3,)),
    ("so3_left_jacobian", g.so3_left_jacobian, ("w",), (3, 3)),
    ("so3_left_jacobian_inv", g.so3_left_jacobian_inv, ("w",), (3, 3)),
    ("yaw_from_quat", g.yaw_from_quat, ("q",), ()),
    ("heading_quat", g.heading_quat, ("q",), (4,)),
    ("heading_frame", g.heading_frame, ("v", "q"), (7,)),
    ("projected_gravity", g.projected_gravity, ("q",), (3,)),
    ("rot6d_from_quat", g.rot6d_from_quat, ("q",), (6,)),
    ("quat_from_rot6d", lambda r: g.quat_from_rot6d(g.rot6d_from_quat(r)), ("q",), (4,)),
    ("se3", g.se3, ("v", "q"), (7,)),
    ("se3_pos", g.se3_pos, ("T",), (3,)),
    ("se3_quat", g.se3_quat, ("T",), (4,)),
    ("se3_compose", g.se3_compose, ("T", "T2"), (7,)),
    ("se3_inverse", g.se3_inverse, ("T",), (7,)),
    ("se3_relative", g.se3_relative, ("T", "T2"), (7,)),
    ("se3_apply", g.se3_apply, ("T", "v"), (3,)),
    ("se3_exp", g.se3_exp, ("xi",), (7,)),
    ("se3_log", g.se3_log, ("T",), (6,)),
    ("se3_error", g.se3_error, ("T", "T2"), (6,)),
    ("se3_interpolate", g.se3_interpolate, ("T", "T2", "t"), (7,)),
]


def _args(names: tuple[str, ...], inputs: dict[str, np.ndarray]) -> list[np.ndarray]:
    out = []
    for n in names:
        if n == "q_axis":  # a unit axis
            out.append(inputs["v"] / np.linalg.norm(inputs["v"], axis=-1, keepdims=True))
        else:
            out.append(inputs[n])
    return out


@pytest.mark.parametrize(("name", "fn", "names", "tail"), CASES, ids=[c[0] for c in CASES])
def test_float32_batched_jit(name: str, fn: Callable, names: tuple[str, ...], tail: tuple) -> None:
    """Every public function: float32 in, float32 out, leading batch dims, jit == eager."""
    args = _args(names, _batch_inputs())
    eager = fn(*args)
    fn_jit = jax.jit(fn)
    jitted = fn_jit(*args)
    assert eager.shape == (*BATCH, *tail), (name, eager.shape)
    assert eager.dtype == jnp.float32, (name, eager.dtype)
    assert jitted.dtype == jnp.float32
    assert np.all(np.isfinite(eager)), name
    np.testing.assert_allclose(jitted, eager, atol=2e-6, rtol=1e-5, err_msg=name)
    # each batch element equals the unbatched call
    for idx in np.ndindex(*BATCH):
        single = fn_jit(*[a[idx] for a in args])
        np.testing.assert_allclose(single, eager[idx], atol=2e-6, rtol=1e-5, err_msg=name)


def test_identities_shapes_and_dtypes() -> None:
    assert g.quat_identity().shape == (4,)
    assert g.quat_identity((2, 3)).shape == (2, 3, 4)
    assert g.se3_identity((5,)).shape == (5, 7)
    assert g.quat_identity(dtype=jnp.float32).dtype == jnp.float32
    assert g.se3_identity((5,)).dtype == jnp.float32
    np.testing.assert_array_equal(g.se3_identity((2,)), np.tile([0, 0, 0, 1, 0, 0, 0], (2, 1)))
    np.testing.assert_array_equal(g.projected_gravity(g.quat_identity((3,))), [[0, 0, -1]] * 3)


def test_broadcasting() -> None:
    x = _batch_inputs(1)
    q, q2, v, T, T2 = x["q"], x["q2"], x["v"], x["T"], x["T2"]

    def check(fn: Callable, args: list, shape: tuple) -> np.ndarray:
        out = _np(fn(*args))
        assert out.shape == shape, (fn, out.shape)
        return out

    # one quaternion against a batch, and [2, 1] x [1, 3] -> [2, 3]
    out = check(g.quat_mul, [q[0, 0], q2], (*BATCH, 4))
    np.testing.assert_allclose(out, g.quat_mul(np.broadcast_to(q[0, 0], q2.shape), q2), atol=1e-6)
    out = check(g.quat_mul, [q[:, :1], q2[:1, :]], (*BATCH, 4))
    np.testing.assert_allclose(
        out, g.quat_mul(np.repeat(q[:, :1], 3, 1), np.repeat(q2[:1], 2, 0)), atol=1e-6
    )
    check(g.quat_rotate, [q[0, 0], v], (*BATCH, 3))
    check(g.quat_rotate, [q, v[0, 0]], (*BATCH, 3))
    check(g.quat_rotate_inv, [q[:, :1], v[:1]], (*BATCH, 3))
    check(g.quat_from_axis_angle, [EZ.astype(np.float32), x["a"]], (*BATCH, 4))
    check(g.quat_from_euler_xyz, [np.float32(0.1), x["a"][:, :1], x["a"][:1]], (*BATCH, 4))
    check(g.quat_angle_between, [q[0, 0], q2], BATCH)
    check(g.slerp, [q[0, 0], q2[0, 0], x["t"]], (*BATCH, 4))
    check(g.slerp, [q, q2[0, 0], np.float32(0.5)], (*BATCH, 4))
    out = check(g.slerp, [q[:, :1], q2, x["t"][:1]], (*BATCH, 4))
    np.testing.assert_allclose(
        out, g.slerp(np.repeat(q[:, :1], 3, 1), q2, np.repeat(x["t"][:1], 2, 0)), atol=1e-6
    )
    check(g.se3, [v[0, 0], q], (*BATCH, 7))
    check(g.se3, [v, q[0, 0]], (*BATCH, 7))
    check(g.se3_compose, [T[0, 0], T2], (*BATCH, 7))
    check(g.se3_compose, [T[:, :1], T2[:1]], (*BATCH, 7))
    check(g.se3_relative, [T, T2[0, 0]], (*BATCH, 7))
    check(g.se3_apply, [T[0, 0], v], (*BATCH, 3))
    check(g.se3_apply, [T, v[0, 0]], (*BATCH, 3))
    check(g.se3_error, [T[0, 0], T2], (*BATCH, 6))
    check(g.se3_interpolate, [T[0, 0], T2, np.float32(0.25)], (*BATCH, 7))
    check(g.se3_interpolate, [T[0, 0], T2[0, 0], x["t"]], (*BATCH, 7))
    out = check(g.heading_frame, [v[0, 0], q], (*BATCH, 7))
    np.testing.assert_allclose(out[..., 3:], g.heading_quat(q), atol=1e-6)
    check(g.heading_frame, [v, q[0, 0]], (*BATCH, 7))


def test_jit_compiles_once_per_shape() -> None:
    x = _batch_inputs(2)
    traces = []

    @jax.jit
    def f(T_ref, T, t):
        traces.append(None)
        return g.se3_error(T_ref, g.se3_interpolate(T_ref, T, t))

    for seed in range(3):
        y = _batch_inputs(seed)
        assert f(y["T"], y["T2"], y["t"]).shape == (*BATCH, 6)
    assert len(traces) == 1
    assert f(x["T"][0], x["T2"][0], x["t"][0]).shape == (3, 6)
    assert len(traces) == 2


def test_float32_accuracy() -> None:
    """float32 results stay within a few 1e-6 of float64 references, also at small angles."""
    rng = np.random.default_rng(3)
    n = 256
    axis = rng.normal(size=(n, 3))
    axis /= np.linalg.norm(axis, axis=-1, keepdims=True)
    angle = np.concatenate(
        [10.0 ** rng.uniform(-8, -1, n // 2), rng.uniform(0.0, PI - 1e-2, n // 2)]
    )
    w = axis * angle[:, None]
    v = rng.uniform(-2.0, 2.0, size=(n, 3))
    xi = np.concatenate([v, w], -1)
    w32, xi32 = w.astype(np.float32), xi.astype(np.float32)

    q = _np(g.so3_exp(w32))
    assert q.dtype == np.float32
    assert_quat_close(q, from_xyzw(Rotation.from_rotvec(w).as_quat()), 1e-6)
    np.testing.assert_allclose(g.so3_log(q), w, atol=2e-6)
    J_ref = np.stack([left_jacobian_series(x) for x in w])
    np.testing.assert_allclose(g.so3_left_jacobian(w32), J_ref, atol=2e-6)
    np.testing.assert_allclose(g.so3_left_jacobian_inv(w32), np.linalg.inv(J_ref), atol=2e-6)
    T = _np(g.se3_exp(xi32))
    T_ref = np.stack([expm(twist_matrix(x)) for x in xi])
    np.testing.assert_allclose(T[:, :3], T_ref[:, :3, 3], atol=4e-6)
    np.testing.assert_allclose(g.se3_log(T), xi, atol=1e-5)
    # slerp in float32 towards a nearby rotation: constant speed to float32 precision
    q1 = g.quat_mul(q, g.so3_exp(w32 * np.float32(1e-2)))
    mid = g.slerp(q, q1, np.float32(0.5))
    np.testing.assert_allclose(g.quat_angle_between(q, mid), 0.5e-2 * angle, atol=1e-6)
