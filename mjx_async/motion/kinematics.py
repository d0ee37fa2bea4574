"""Forward kinematics of the G1 kinematic tree in pure JAX, and FK-derived clip quantities.

``KinematicTree`` is read from a compiled ``mujoco.MjModel``: every body's parent, its
offset in the parent frame, its joints (axis, anchor, ``qpos0``) and every site. Nothing is
hard-coded: the root, keypoint and foot sites are looked up by name (``robot.ROOT_BODY``,
``robot.KEYPOINT_SITE_NAMES``, ``robot.FOOT_SITE_NAMES``).

``forward_kinematics`` follows MuJoCo's ``mj_kinematics`` exactly, body by body in model
order (a parent always precedes its children):

* a body with a free joint takes its pose from ``qpos`` (position, normalized quaternion);
* any other body starts at ``T_w_parent * (body_pos, body_quat)`` and then applies its
  joints in order: a hinge rotates by ``qpos - qpos0`` about its axis through its anchor
  (``jnt_pos``), a slide translates by ``qpos - qpos0`` along its axis.

Ball joints and free joints below the top level are not supported (the G1 has neither);
building a tree from such a model raises ``RobotModelError``.

The tree's numeric leaves are numpy float64 arrays; inside ``forward_kinematics`` they are
cast to the dtype of ``qpos``, so the same tree gives float32 FK by default and float64
FK under ``jax.enable_x64``. Functions broadcast over leading dimensions of ``qpos``, are
jittable and vmappable (pass the tree unbatched: ``in_axes=(None, 0)``).

``clip_kinematics`` runs FK over a whole ``MotionClip`` and adds finite-difference
velocities: central differences inside, one-sided at the two ends. Angular velocities are
world-frame rotation vectors of the relative rotation ``q[i+1] q[i-1]^-1`` (``so3_log``)
divided by the time span, so a constant-rate rotation gives its rate exactly.
"""

from __future__ import annotations

import functools

import jax
import jax.numpy as jnp
import mujoco
import numpy as np
from jax import Array
from jax.typing import ArrayLike

from mjx_async import geometry as geo
from mjx_async.errors import MotionError, RobotModelError
from mjx_async.pytree import pytree_dataclass, static_field

#: Joint kinds handled by ``forward_kinematics`` (besides the top-level free joint).
HINGE = "hinge"
SLIDE = "slide"

#: Clips are padded to one of a few lengths before the jitted FK runs (fewer compiles).
_MIN_BUCKET = 64


@pytree_dataclass
class KinematicTree:
    """The kinematic tree of a MuJoCo model (bodies without the world, model order).

    Array leaves (numpy float64; cast to the dtype of ``qpos`` in ``forward_kinematics``):
      body_pos_p: [B, 3] body origin in its parent's frame (m).
      body_quat_p: [B, 4] body orientation in its parent's frame (w, x, y, z).
      joint_axis_b: [J, 3] unit axis of each hinge / slide joint, in its body frame.
      joint_pos_b: [J, 3] anchor of each hinge / slide joint, in its body frame (m).
      joint_qpos0: [J] reference position ``qpos0`` of each hinge / slide joint.
      site_pos_b: [S, 3] every site's position in its body frame (m), model order.
      site_quat_b: [S, 4] every site's orientation in its body frame.

    Static fields (part of the tree structure, hashable):
      nq: length of ``qpos``.
      body_names: [B] names of the bodies (model order, world excluded).
      parent_idx: [B] index of each body's parent in ``body_names`` (-1: the world).
      free_qpos_adr: [B] qpos address of the body's free joint, -1 if it has none.
      body_joints: [B] indices (into the joint arrays) of each body's hinge/slide joints.
      joint_names: [J] names of the hinge / slide joints.
      joint_kind: [J] ``HINGE`` or ``SLIDE``.
      joint_qpos_adr: [J] qpos address of each hinge / slide joint.
      site_names: [S] names of all sites, model order.
      site_body_id: [S] MuJoCo body id of each site's body (0 = the world).
      root_body_idx: index of ``robot.ROOT_BODY`` (the pelvis) in ``body_names``.
      keypoint_site_idx: [3] site indices of the head / left hand / right hand keypoints.
      foot_site_idx: [2] site indices of the left / right foot sole sites.
    """

    body_pos_p: np.ndarray
    body_quat_p: np.ndarray
    joint_axis_b: np.ndarray
    joint_pos_b: np.ndarray
    joint_qpos0: np.ndarray
    site_pos_b: np.ndarray
    site_quat_b: np.ndarray
    nq: int = static_field()
    body_names: tuple[str, ...] = static_field()
    parent_idx: tuple[int, ...] = static_field()
    free_qpos_adr: tuple[int, ...] = static_field()
    body_joints: tuple[tuple[int, ...], ...] = static_field()
    joint_names: tuple[str, ...] = static_field()
    joint_kind: tuple[str, ...] = static_field()
    joint_qpos_adr: tuple[int, ...] = static_field()
    site_names: tuple[str, ...] = static_field()
    site_body_id: tuple[int, ...] = static_field()
    root_body_idx: int = static_field()
    keypoint_site_idx: tuple[int, ...] = static_field()
    foot_site_idx: tuple[int, ...] = static_field()

    @property
    def num_bodies(self) -> int:
        """Bodies without the world."""
        return len(self.body_names)

    @classmethod
    def from_model(
        cls,
        model: mujoco.MjModel,
        *,
        root_body: str | None = None,
        keypoint_sites: tuple[str, ...] | None = None,
        foot_sites: tuple[str, ...] | None = None,
    ) -> KinematicTree:
        """Read the tree from a compiled model; root / keypoint / foot sites by name.

        Args:
          model: a compiled model (the G1 physics model by default elsewhere).
          root_body: name of the root body (default ``robot.ROOT_BODY``).
          keypoint_sites: names of the keypoint sites (default ``robot.KEYPOINT_SITE_NAMES``).
          foot_sites: names of the foot sites (default ``robot.FOOT_SITE_NAMES``).
        """
        from mjx_async import robot

        root_body = robot.ROOT_BODY if root_body is None else root_body
        keypoint_sites = robot.KEYPOINT_SITE_NAMES if keypoint_sites is None else keypoint_sites
        foot_sites = robot.FOOT_SITE_NAMES if foot_sites is None else foot_sites

        nbody = int(model.nbody)
        body_names = tuple(model.body(i).name for i in range(1, nbody))
        parent_idx = tuple(int(model.body_parentid[i]) - 1 for i in range(1, nbody))
        if any(p >= b for b, p in enumerate(parent_idx)):
            raise RobotModelError("model bodies are not in topological order")
        free_adr: list[int] = []
        body_joints: list[tuple[int, ...]] = []
        joint_names: list[str] = []
        joint_kind: list[str] = []
        joint_adr: list[int] = []
        axes: list[np.ndarray] = []
        anchors: list[np.ndarray] = []
        qpos0: list[float] = []
        for i in range(1, nbody):
            first = int(model.body_jntadr[i])
            count = int(model.body_jntnum[i])
            free = -1
            joints: list[int] = []
            for j in range(first, first + count):
                jtype = int(model.jnt_type[j])
                name = model.joint(j).name or f"joint{j}"
                adr = int(model.jnt_qposadr[j])
                if jtype == int(mujoco.mjtJoint.mjJNT_FREE):
                    if count != 1 or model.body_parentid[i] != 0:
                        raise RobotModelError(
                            f"free joint '{name}' must be the only joint of a top-level body"
                        )
                    free = adr
                elif jtype in (int(mujoco.mjtJoint.mjJNT_HINGE), int(mujoco.mjtJoint.mjJNT_SLIDE)):
                    joints.append(len(joint_names))
                    joint_names.append(name)
                    joint_kind.append(HINGE if jtype == int(mujoco.mjtJoint.mjJNT_HINGE) else SLIDE)
                    joint_adr.append(adr)
                    axes.append(np.array(model.jnt_axis[j], dtype=np.float64))
                    anchors.append(np.array(model.jnt_pos[j], dtype=np.float64))
                    qpos0.append(float(model.qpos0[adr]))
                else:
                    raise RobotModelError(
                        f"joint '{name}' of body '{model.body(i).name}' has unsupported type "
                        f"{mujoco.mjtJoint(jtype).name}"
                    )
            free_adr.append(free)
            body_joints.append(tuple(joints))

        def _index(names: tuple[str, ...], name: str, what: str) -> int:
            if name not in names:
                raise RobotModelError(f"the model has no {what} named '{name}'")
            return names.index(name)

        site_names = tuple(model.site(s).name for s in range(model.nsite))
        nj = len(joint_names)
        return cls(
            body_pos_p=np.array(model.body_pos[1:], dtype=np.float64),
            body_quat_p=np.array(model.body_quat[1:], dtype=np.float64),
            joint_axis_b=np.array(axes, dtype=np.float64).reshape(nj, 3),
            joint_pos_b=np.array(anchors, dtype=np.float64).reshape(nj, 3),
            joint_qpos0=np.array(qpos0, dtype=np.float64).reshape(nj),
            site_pos_b=np.array(model.site_pos, dtype=np.float64).reshape(-1, 3),
            site_quat_b=np.array(model.site_quat, dtype=np.float64).reshape(-1, 4),
            nq=int(model.nq),
            body_names=body_names,
            parent_idx=parent_idx,
            free_qpos_adr=tuple(free_adr),
            body_joints=tuple(body_joints),
            joint_names=tuple(joint_names),
            joint_kind=tuple(joint_kind),
            joint_qpos_adr=tuple(joint_adr),
            site_names=site_names,
            site_body_id=tuple(int(b) for b in model.site_bodyid),
            root_body_idx=_index(body_names, root_body, "body"),
            keypoint_site_idx=tuple(_index(site_names, s, "site") for s in keypoint_sites),
            foot_site_idx=tuple(_index(site_names, s, "site") for s in foot_sites),
        )


@functools.lru_cache(maxsize=1)
def g1_kinematic_tree() -> KinematicTree:
    """The tree of the G1 physics model (``robot.load_g1().model``), cached."""
    from mjx_async.robot import load_g1

    return KinematicTree.from_model(load_g1().model)


def _float_dtype(x: Array):
    return x.dtype if jnp.issubdtype(x.dtype, jnp.floating) else jnp.zeros(()).dtype


def _joint_slots(tree: KinematicTree) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Static per-body joint slots ``[B, K]`` (K = most joints on one body).

    Returns:
      joint: ``[B, K]`` index into the joint arrays (0 for padding slots).
      hinge: ``[B, K]`` bool, the slot holds a hinge.
      slide: ``[B, K]`` bool, the slot holds a slide joint.
    """
    num_slots = max([1, *(len(j) for j in tree.body_joints)])
    joint = np.zeros((tree.num_bodies, num_slots), dtype=np.int32)
    hinge = np.zeros((tree.num_bodies, num_slots), dtype=bool)
    slide = np.zeros((tree.num_bodies, num_slots), dtype=bool)
    for b, joints in enumerate(tree.body_joints):
        for k, j in enumerate(joints):
            joint[b, k] = j
            hinge[b, k] = tree.joint_kind[j] == HINGE
            slide[b, k] = tree.joint_kind[j] == SLIDE
    return joint, hinge, slide


def forward_kinematics(tree: KinematicTree, qpos: ArrayLike) -> tuple[Array, Array]:
    """World poses of all bodies (world excluded, model order) for joint positions ``qpos``.

    Bodies are visited in model order by a ``lax.scan`` (one compiled body step, whatever
    the number of bodies), parents before children, as in MuJoCo's ``mj_kinematics``.

    Args:
      tree: the kinematic tree (``g1_kinematic_tree()``).
      qpos: ``[..., nq]`` MuJoCo generalized positions (free root: xyz, quat wxyz).
    Returns:
      body_pos_w: ``[..., B, 3]`` body origins in the world frame (m).
      body_quat_w: ``[..., B, 4]`` body orientations in the world frame (w, x, y, z), with
        the same sign as MuJoCo's ``xquat``.
    """
    qpos = jnp.asarray(qpos)
    if qpos.ndim < 1 or qpos.shape[-1] != tree.nq:
        raise MotionError(f"qpos must have shape [..., {tree.nq}], got {list(qpos.shape)}")
    dtype = _float_dtype(qpos)
    batch = qpos.shape[:-1]
    flat = qpos.astype(dtype).reshape(-1, tree.nq)
    n, nb = flat.shape[0], tree.num_bodies
    joint, hinge, slide = _joint_slots(tree)
    if tree.joint_names:
        qpos_adr = np.asarray(tree.joint_qpos_adr, dtype=np.int32)[joint]
        qpos0 = jnp.asarray(tree.joint_qpos0, dtype)[joint]
        axis_b = jnp.asarray(tree.joint_axis_b, dtype)[joint]
        anchor_b = jnp.asarray(tree.joint_pos_b, dtype)[joint]
    else:  # no hinge / slide joint at all: one no-op slot per body
        qpos_adr = np.zeros(joint.shape, dtype=np.int32)
        qpos0 = jnp.zeros(joint.shape, dtype)
        axis_b = anchor_b = jnp.zeros((*joint.shape, 3), dtype)
    # Joint displacements of every slot, [N, B, K] (zero for padding slots).
    amount = (flat[:, qpos_adr] - qpos0) * (hinge | slide)
    # Free-joint poses of every body (used only where the body has one), [B, N, 7].
    free = np.asarray(tree.free_qpos_adr)
    free_adr = np.where(free >= 0, free, 0)[:, None] + np.arange(7)
    free_pose = flat[:, free_adr]
    xs = (
        np.asarray(tree.parent_idx, dtype=np.int32) + 1,  # index into [world, bodies...]
        np.arange(1, nb + 1, dtype=np.int32),
        jnp.asarray(tree.body_pos_p, dtype),
        jnp.asarray(tree.body_quat_p, dtype),
        free >= 0,
        jnp.moveaxis(free_pose, 1, 0),
        jnp.moveaxis(amount, 1, 0),
        axis_b,
        anchor_b,
        hinge,
        slide,
    )

    def step(carry, x):
        pos, quat = carry
        parent, me, pos_p, quat_p, is_free, free_pose, amount, axis, anchor, hinge, slide = x
        pp = pos[:, parent]
        pq = quat[:, parent]
        p = pp + geo.quat_rotate(pq, pos_p)
        q = geo.quat_mul(pq, quat_p)
        for k in range(axis.shape[0]):
            anchor_w = p + geo.quat_rotate(q, anchor[k])
            q_new = geo.quat_mul(q, geo.quat_from_axis_angle(axis[k], amount[:, k] * hinge[k]))
            shift = geo.quat_rotate(q, axis[k]) * (amount[:, k] * slide[k])[:, None]
            p = anchor_w - geo.quat_rotate(q_new, anchor[k]) + shift
            q = q_new
        q = geo.quat_normalize(q)
        p = jnp.where(is_free, free_pose[:, :3], p)
        q = jnp.where(is_free, geo.quat_normalize(free_pose[:, 3:]), q)
        pos = jax.lax.dynamic_update_index_in_dim(pos, p, me, axis=1)
        quat = jax.lax.dynamic_update_index_in_dim(quat, q, me, axis=1)
        return (pos, quat), None

    init = (jnp.zeros((n, nb + 1, 3), dtype), geo.quat_identity((n, nb + 1), dtype))
    (pos, quat), _ = jax.lax.scan(step, init, xs)
    return pos[:, 1:].reshape(*batch, nb, 3), quat[:, 1:].reshape(*batch, nb, 4)


def site_poses_w(tree: KinematicTree, body_pos_w: ArrayLike, body_quat_w: ArrayLike) -> Array:
    """World poses of every site of the model (model order) from the body poses.

    Args:
      tree: the kinematic tree.
      body_pos_w: ``[..., B, 3]`` from ``forward_kinematics``.
      body_quat_w: ``[..., B, 4]`` from ``forward_kinematics``.
    Returns:
      ``[..., S, 7]`` site poses (position m, quaternion w, x, y, z) in the world frame.
    """
    body_pos_w = jnp.asarray(body_pos_w)
    body_quat_w = jnp.asarray(body_quat_w)
    dtype = body_pos_w.dtype
    batch = body_pos_w.shape[:-2]
    # Prepend the world so that MuJoCo body ids index the arrays directly.
    pos = jnp.concatenate([jnp.zeros((*batch, 1, 3), dtype), body_pos_w], axis=-2)
    quat = jnp.concatenate([geo.quat_identity((*batch, 1), dtype), body_quat_w], axis=-2)
    ids = np.asarray(tree.site_body_id, dtype=np.int32)
    parent_pos = pos[..., ids, :]
    parent_quat = quat[..., ids, :]
    site_pos = parent_pos + geo.quat_rotate(parent_quat, jnp.asarray(tree.site_pos_b, dtype))
    site_quat = geo.quat_mul(parent_quat, jnp.asarray(tree.site_quat_b, dtype))
    return geo.se3(site_pos, site_quat)


def keypoint_poses_w(tree: KinematicTree, qpos: ArrayLike) -> Array:
    """``[..., 3, 7]`` world poses of the head / left hand / right hand keypoint sites."""
    sites = site_poses_w(tree, *forward_kinematics(tree, qpos))
    return sites[..., np.asarray(tree.keypoint_site_idx), :]


def foot_pos_w(tree: KinematicTree, qpos: ArrayLike) -> Array:
    """``[..., 2, 3]`` world positions of the left / right foot sole sites (m)."""
    sites = site_poses_w(tree, *forward_kinematics(tree, qpos))
    return sites[..., np.asarray(tree.foot_site_idx), :3]


# --------------------------------------------------------------------------- clips


@pytree_dataclass
class ClipKinematics:
    """FK poses and finite-difference velocities of one clip (host numpy arrays).

    Bodies are the model's bodies without the world (``KinematicTree.body_names``).

    Attributes:
      fps: the clip's frame rate (Hz).
      body_pos_w: [T, B, 3] body positions in the world frame (m).
      body_quat_w: [T, B, 4] body orientations in the world frame (w, x, y, z).
      keypoint_pose_w: [T, 3, 7] head / left hand / right hand site poses in the world.
      foot_pos_w: [T, 2, 3] left / right foot sole site positions in the world (m).
      joint_vel: [T, 29] joint velocities (rad/s), ``robot.JOINT_NAMES`` order.
      root_linvel_w: [T, 3] pelvis linear velocity in the world frame (m/s).
      root_angvel_w: [T, 3] pelvis angular velocity in the world frame (rad/s).
      body_linvel_w: [T, B, 3] body linear velocities in the world frame (m/s).
      body_angvel_w: [T, B, 3] body angular velocities in the world frame (rad/s).
    """

    fps: float = static_field()
    body_pos_w: np.ndarray
    body_quat_w: np.ndarray
    keypoint_pose_w: np.ndarray
    foot_pos_w: np.ndarray
    joint_vel: np.ndarray
    root_linvel_w: np.ndarray
    root_angvel_w: np.ndarray
    body_linvel_w: np.ndarray
    body_angvel_w: np.ndarray

    @property
    def num_frames(self) -> int:
        return int(self.body_pos_w.shape[0])


def finite_difference_indices(num_frames: int | Array, padded_frames: int) -> tuple:
    """Neighbour indices and spans (in frames) of the velocity stencil.

    Frame ``i`` uses ``(x[next] - x[prev]) / (span * dt)`` with ``next = min(i + 1, T - 1)``,
    ``prev = max(i - 1, 0)``: central inside, one-sided at both ends.

    Returns:
      prev: ``[P]`` int32, next: ``[P]`` int32, span: ``[P]`` frames (>= 1).
    """
    i = jnp.arange(padded_frames, dtype=jnp.int32)
    last = jnp.asarray(num_frames, jnp.int32) - 1
    nxt = jnp.minimum(i + 1, last)
    prv = jnp.clip(i - 1, 0, last)
    span = jnp.maximum(nxt - prv, 1)
    return prv, nxt, span


@jax.jit
def _clip_kinematics_padded(
    tree: KinematicTree, qpos: Array, joint_pos: Array, num_frames: Array, dt_s: Array
) -> dict[str, Array]:
    """FK + velocities on a clip padded to a bucket length ``P`` (frames >= T are junk)."""
    body_pos, body_quat = forward_kinematics(tree, qpos)
    sites = site_poses_w(tree, body_pos, body_quat)
    prv, nxt, span = finite_difference_indices(num_frames, qpos.shape[0])
    span_s = span.astype(body_pos.dtype) * dt_s
    joint_vel = (joint_pos[nxt] - joint_pos[prv]) / span_s[:, None]
    body_linvel = (body_pos[nxt] - body_pos[prv]) / span_s[:, None, None]
    q_rel = geo.quat_mul(body_quat[nxt], geo.quat_conj(body_quat[prv]))
    body_angvel = geo.so3_log(q_rel) / span_s[:, None, None]
    root = tree.root_body_idx
    return {
        "body_pos_w": body_pos,
        "body_quat_w": body_quat,
        "keypoint_pose_w": sites[:, np.asarray(tree.keypoint_site_idx)],
        "foot_pos_w": sites[:, np.asarray(tree.foot_site_idx), :3],
        "joint_vel": joint_vel,
        "root_linvel_w": body_linvel[:, root],
        "root_angvel_w": body_angvel[:, root],
        "body_linvel_w": body_linvel,
        "body_angvel_w": body_angvel,
    }


def _bucket(num_frames: int) -> int:
    return max(_MIN_BUCKET, 1 << (num_frames - 1).bit_length())


def _pad_last(a: np.ndarray, length: int) -> np.ndarray:
    extra = length - a.shape[0]
    return np.concatenate([a, np.repeat(a[-1:], extra, axis=0)], axis=0) if extra else a


def clip_kinematics(clip, tree: KinematicTree | None = None) -> ClipKinematics:
    """Body / keypoint / foot poses and velocities of every frame of a ``MotionClip``.

    The clip is padded to a power-of-two length (at least 64 frames) so that one compiled
    function serves many clip lengths; results are cut back to the clip's ``T`` frames.

    Args:
      clip: a ``MotionClip`` (``T`` frames at ``clip.fps``).
      tree: the kinematic tree (default: the G1's).
    Returns:
      ``ClipKinematics`` with ``[T, ...]`` numpy arrays (float32 unless x64 is enabled).
    """
    tree = g1_kinematic_tree() if tree is None else tree
    n = clip.num_frames
    padded = _bucket(n)
    out = _clip_kinematics_padded(
        tree,
        _pad_last(clip.qpos, padded),
        _pad_last(clip.joint_pos, padded),
        np.int32(n),
        np.asarray(1.0 / clip.fps),
    )
    arrays = {k: np.asarray(v)[:n] for k, v in out.items()}
    return ClipKinematics(fps=float(clip.fps), **arrays)
