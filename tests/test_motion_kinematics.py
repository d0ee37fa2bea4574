"""Pure-JAX FK against MuJoCo's mj_kinematics, and finite-difference clip velocities."""

from __future__ import annotations

import jax
import jax.numpy as jnp
import mujoco
import numpy as np
import pytest

from mjx_async import geometry as geo
from mjx_async.errors import MotionError, RobotModelError
from mjx_async.motion.clip import MotionClip
from mjx_async.motion.kinematics import (
    ClipKinematics,
    KinematicTree,
    clip_kinematics,
    finite_difference_indices,
    foot_pos_w,
    forward_kinematics,
    g1_kinematic_tree,
    keypoint_poses_w,
    site_poses_w,
)
from mjx_async.robot import FOOT_SITE_NAMES, KEYPOINT_SITE_NAMES


def _random_qpos(g1, rng: np.random.Generator, n: int) -> np.ndarray:
    """Random root poses (quaternion not normalized) and joints up to 0.1 rad past limits."""
    q = np.zeros((n, g1.model.nq))
    q[:, :3] = rng.normal(size=(n, 3))
    quat = rng.normal(size=(n, 4))
    q[:, 3:7] = quat / np.linalg.norm(quat, axis=1, keepdims=True) * rng.uniform(0.8, 1.2, (n, 1))
    lo, hi = g1.joint_range_rad.T
    q[:, g1.joint_qpos_adr] = rng.uniform(lo - 0.1, hi + 0.1, size=(n, len(lo)))
    return q


def _mujoco_reference(model: mujoco.MjModel, qpos: np.ndarray) -> dict[str, np.ndarray]:
    data = mujoco.MjData(model)
    out: dict[str, list[np.ndarray]] = {"xpos": [], "xquat": [], "site_xpos": [], "site_xmat": []}
    for q in qpos:
        data.qpos[:] = q
        mujoco.mj_kinematics(model, data)
        out["xpos"].append(data.xpos[1:].copy())
        out["xquat"].append(data.xquat[1:].copy())
        out["site_xpos"].append(data.site_xpos.copy())
        out["site_xmat"].append(data.site_xmat.reshape(-1, 3, 3).copy())
    return {k: np.stack(v) for k, v in out.items()}


def _check_against_mujoco(model, qpos, pos, quat, sites, atol):
    ref = _mujoco_reference(model, qpos)
    np.testing.assert_allclose(np.asarray(pos), ref["xpos"], atol=atol, rtol=0)
    np.testing.assert_allclose(np.asarray(quat), ref["xquat"], atol=atol, rtol=0)
    np.testing.assert_allclose(np.asarray(sites[..., :3]), ref["site_xpos"], atol=atol, rtol=0)
    mats = np.asarray(geo.quat_to_matrix(sites[..., 3:]))
    np.testing.assert_allclose(mats, ref["site_xmat"], atol=atol, rtol=0)


_fk = jax.jit(forward_kinematics)
_keypoints = jax.jit(keypoint_poses_w)
_feet = jax.jit(foot_pos_w)


@pytest.fixture(scope="module")
def tree() -> KinematicTree:
    return g1_kinematic_tree()


@pytest.fixture(scope="module")
def qpos_batch(g1) -> np.ndarray:
    return _random_qpos(g1, np.random.default_rng(0), 24)


def test_tree_is_read_by_name(g1, tree):
    assert tree.body_names == g1.body_names
    assert tree.nq == g1.model.nq
    assert tree.body_names[tree.root_body_idx] == "pelvis"
    assert tuple(tree.site_names[i] for i in tree.keypoint_site_idx) == KEYPOINT_SITE_NAMES
    assert tuple(tree.site_names[i] for i in tree.foot_site_idx) == FOOT_SITE_NAMES
    assert tree.free_qpos_adr[tree.root_body_idx] == 0
    assert sum(a >= 0 for a in tree.free_qpos_adr) == 1
    assert tree.joint_names == g1.joint_names


def test_fk_matches_mujoco_float64(g1, tree, qpos_batch):
    with jax.enable_x64(True):
        qpos = jnp.asarray(qpos_batch, jnp.float64)
        pos, quat = jax.jit(forward_kinematics)(tree, qpos)
        sites = site_poses_w(tree, pos, quat)
        assert pos.dtype == jnp.float64
        _check_against_mujoco(g1.model, qpos_batch, pos, quat, sites, atol=1e-9)


def test_fk_matches_mujoco_float32(g1, tree, qpos_batch):
    pos, quat = jax.jit(forward_kinematics)(tree, qpos_batch.astype(np.float32))
    assert pos.dtype == jnp.float32
    sites = site_poses_w(tree, pos, quat)
    _check_against_mujoco(g1.model, qpos_batch, pos, quat, sites, atol=1e-5)


def test_fk_broadcasts_and_vmaps(tree, qpos_batch):
    q = qpos_batch.reshape(4, 6, -1).astype(np.float32)
    pos, quat = _fk(tree, q)
    assert pos.shape == (4, 6, tree.num_bodies, 3) and quat.shape == (4, 6, tree.num_bodies, 4)
    vpos, vquat = jax.jit(jax.vmap(forward_kinematics, in_axes=(None, 0)))(tree, q)
    np.testing.assert_allclose(vpos, pos, atol=1e-6)
    np.testing.assert_allclose(vquat, quat, atol=1e-6)
    single, _ = _fk(tree, q[1, 2])
    assert single.shape == (tree.num_bodies, 3)
    np.testing.assert_allclose(single, pos[1, 2], atol=1e-6)


def test_keypoint_and_foot_sites(g1, tree, qpos_batch):
    q = qpos_batch[:5].astype(np.float32)
    kp = _keypoints(tree, q)
    feet = _feet(tree, q)
    assert kp.shape == (5, 3, 7) and feet.shape == (5, 2, 3)
    ref = _mujoco_reference(g1.model, qpos_batch[:5])
    np.testing.assert_allclose(kp[..., :3], ref["site_xpos"][:, g1.keypoint_site_ids], atol=1e-5)
    np.testing.assert_allclose(feet, ref["site_xpos"][:, g1.foot_site_ids], atol=1e-5)
    np.testing.assert_allclose(np.linalg.norm(kp[..., 3:], axis=-1), 1.0, atol=1e-6)


def test_fk_rejects_wrong_qpos_width(tree):
    with pytest.raises(MotionError, match=r"\[\.\.\., 36\]"):
        forward_kinematics(tree, np.zeros((3, 35)))


_GENERAL_MJCF = """
<mujoco>
  <worldbody>
    <site name="world_site" pos="0.1 0.2 0.3" quat="0.7071068 0 0.7071068 0"/>
    <body name="base" pos="1 2 3" quat="0.9238795 0 0 0.3826834">
      <freejoint/>
      <geom size="0.05"/>
      <body name="arm" pos="0.1 0 0.2" quat="0.9659258 0.2588190 0 0">
        <joint name="h1" type="hinge" axis="0 1 1" pos="0.05 0.02 -0.1" ref="0.3"/>
        <geom size="0.05"/>
        <body name="rail" pos="0 0.3 0">
          <joint name="s1" type="slide" axis="1 0 0" ref="-0.2"/>
          <joint name="h2" type="hinge" axis="0 0 1" pos="0 0.1 0"/>
          <geom size="0.05"/>
          <site name="tip" pos="0.2 0 0" quat="0.9238795 0.3826834 0 0"/>
          <body name="fixed" pos="0 0 0.4" euler="0.3 0.2 0.1">
            <geom size="0.05"/>
            <site name="fixed_site" pos="0 0.1 0"/>
          </body>
        </body>
      </body>
    </body>
  </worldbody>
</mujoco>
"""


def test_fk_general_tree_matches_mujoco():
    """Free root, off-centre hinges with ``ref``, a slide, two joints on a body, world site."""
    model = mujoco.MjModel.from_xml_string(_GENERAL_MJCF)
    tree = KinematicTree.from_model(
        model, root_body="base", keypoint_sites=("tip",), foot_sites=("fixed_site",)
    )
    rng = np.random.default_rng(1)
    qpos = np.tile(model.qpos0, (8, 1))
    qpos[:, :3] = rng.normal(size=(8, 3))
    qpos[:, 3:7] = rng.normal(size=(8, 4))
    qpos[:, 7:] = rng.uniform(-2.0, 2.0, size=(8, 3))
    with jax.enable_x64(True):
        pos, quat = forward_kinematics(tree, jnp.asarray(qpos, jnp.float64))
        sites = site_poses_w(tree, pos, quat)
        _check_against_mujoco(model, qpos, pos, quat, sites, atol=1e-9)


def test_tree_rejects_ball_joints():
    model = mujoco.MjModel.from_xml_string(
        '<mujoco><worldbody><body name="pelvis"><joint type="ball"/><geom size="0.1"/>'
        "</body></worldbody></mujoco>"
    )
    with pytest.raises(RobotModelError, match="mjJNT_BALL"):
        KinematicTree.from_model(model, keypoint_sites=(), foot_sites=())


def test_finite_difference_stencil_by_hand():
    prv, nxt, span = finite_difference_indices(5, 8)
    assert nxt.tolist() == [1, 2, 3, 4, 4, 4, 4, 4]
    assert prv.tolist() == [0, 0, 1, 2, 3, 4, 4, 4]
    assert span.tolist() == [1, 2, 2, 2, 1, 1, 1, 1]


# --------------------------------------------------------------------------- clips

FPS = 50.0
T = 40


def _clip(g1, root_pos, root_quat, joint_pos, name="analytic") -> MotionClip:
    return MotionClip(
        name=name, fps=FPS, root_pos_w=root_pos, root_quat_w=root_quat, joint_pos=joint_pos
    )


def test_constant_velocity_motion_is_exact(g1):
    t = np.arange(T) / FPS
    v = np.array([0.4, -0.3, 0.1])
    root_pos = np.array([0.2, 0.1, 0.75]) + t[:, None] * v
    yaw = 0.7
    root_quat = np.tile([np.cos(yaw / 2), 0.0, 0.0, np.sin(yaw / 2)], (T, 1))
    rate = np.linspace(-0.5, 0.5, 29)
    joints = g1.default_joint_pos_rad + 0.01 * t[:, None] * rate
    kin = clip_kinematics(_clip(g1, root_pos, root_quat, joints))
    assert isinstance(kin, ClipKinematics) and kin.num_frames == T
    np.testing.assert_allclose(kin.root_linvel_w, np.tile(v, (T, 1)), atol=2e-5)
    np.testing.assert_allclose(kin.root_angvel_w, 0.0, atol=2e-5)
    np.testing.assert_allclose(kin.joint_vel, np.tile(0.01 * rate, (T, 1)), atol=2e-5)
    root = g1_kinematic_tree().root_body_idx
    np.testing.assert_allclose(kin.body_linvel_w[:, root], kin.root_linvel_w, atol=1e-7)


def test_constant_yaw_rate_turn_is_exact(g1):
    t = np.arange(T) / FPS
    omega = 1.3  # rad/s about world z
    v = np.array([0.3, 0.2, 0.0])
    root_pos = np.array([0.0, 0.0, 0.78]) + t[:, None] * v
    yaw = 0.2 + omega * t
    zeros = np.zeros(T)
    root_quat = np.stack([np.cos(yaw / 2), zeros, zeros, np.sin(yaw / 2)], axis=1)
    joints = np.tile(g1.default_joint_pos_rad, (T, 1))
    kin = clip_kinematics(_clip(g1, root_pos, root_quat, joints))
    want_w = np.broadcast_to([0.0, 0.0, omega], kin.body_angvel_w.shape)
    np.testing.assert_allclose(kin.body_angvel_w, want_w, atol=5e-5)
    np.testing.assert_allclose(kin.root_angvel_w, want_w[:, 0], atol=5e-5)
    np.testing.assert_allclose(kin.root_linvel_w, np.tile(v, (T, 1)), atol=2e-5)
    np.testing.assert_allclose(kin.joint_vel, 0.0, atol=1e-7)
    # Other bodies move on circles: v + w x r (central differences shrink it by
    # sin(w dt) / (w dt) ~ 1 - 1e-4).
    r = kin.body_pos_w - kin.body_pos_w[:, :1]
    want_lin = v + np.cross([0.0, 0.0, omega], r)
    np.testing.assert_allclose(kin.body_linvel_w[1:-1], want_lin[1:-1], atol=1e-3)


def test_ends_are_one_sided_and_inside_central(g1):
    t = np.arange(T) / FPS
    a = 0.5
    joints = np.tile(g1.default_joint_pos_rad, (T, 1))
    joints[:, 3] = g1.default_joint_pos_rad[3] + a * t**2  # left knee
    root_pos = np.tile([0.0, 0.0, 0.78], (T, 1))
    root_quat = np.tile([1.0, 0.0, 0.0, 0.0], (T, 1))
    kin = clip_kinematics(_clip(g1, root_pos, root_quat, joints))
    dt = 1.0 / FPS
    vel = kin.joint_vel[:, 3]
    np.testing.assert_allclose(vel[1:-1], 2 * a * t[1:-1], atol=1e-4)  # central: exact
    assert vel[0] == pytest.approx(a * dt, abs=1e-4)  # forward difference at the start
    assert vel[-1] == pytest.approx(a * (t[-1] ** 2 - t[-2] ** 2) / dt, abs=1e-4)


def test_clip_kinematics_shapes_and_sites(g1):
    t = np.arange(T) / FPS
    joints = g1.default_joint_pos_rad + 0.1 * np.sin(3 * t)[:, None]
    root_pos = np.stack([t, 0 * t, 0.78 + 0 * t], axis=1)
    root_quat = np.tile([1.0, 0.0, 0.0, 0.0], (T, 1))
    clip = _clip(g1, root_pos, root_quat, joints)
    kin = clip_kinematics(clip)
    nb = len(g1.body_names)
    for field, shape in {
        "body_pos_w": (T, nb, 3),
        "body_quat_w": (T, nb, 4),
        "keypoint_pose_w": (T, 3, 7),
        "foot_pos_w": (T, 2, 3),
        "joint_vel": (T, 29),
        "root_linvel_w": (T, 3),
        "root_angvel_w": (T, 3),
        "body_linvel_w": (T, nb, 3),
        "body_angvel_w": (T, nb, 3),
    }.items():
        assert getattr(kin, field).shape == shape, field
    tree = g1_kinematic_tree()
    np.testing.assert_allclose(kin.keypoint_pose_w, _keypoints(tree, clip.qpos), atol=1e-6)
    np.testing.assert_allclose(kin.foot_pos_w, _feet(tree, clip.qpos), atol=1e-6)
