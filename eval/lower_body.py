"""Lower-body naturalness metrics of recorded rollouts (issue 52, paper Sec. V-D).

Success and tracking errors do not show abnormal leg motion (foot eversion, knee valgus,
sliding feet, joints at their stops) that sparse head-and-hand tracking leaves free. Per
rollout, over its valid steps (``valid [N, T]`` as in ``eval.metrics``):

* **Stance.** A foot is in stance at a step when its sole site is within
  ``CONTACT_HEIGHT_M`` (2 cm, ``eval.gait``'s) of its lowest height over the rollout's
  valid steps (the ground under a flat floor).
* **Foot roll** ``foot_roll_deg`` (deg): the angle between the foot's lateral axis (the
  ``y`` axis of ``*_ankle_roll_link``) and the ground plane, ``asin(|y_w . z_w|)``, mean
  over the stance steps of both feet. 0 for a foot flat on the ground; eversion and
  inversion both count.
* **Knee valgus proxy** ``knee_valgus_cm`` (cm): in the frontal plane of the pelvis
  heading (lateral axis = the pelvis ``y`` axis made horizontal, and the world vertical),
  the horizontal offset of the knee (``*_knee_link`` origin) from the line from the hip
  (``*_hip_roll_link`` origin) to the ankle (``*_ankle_roll_link`` origin), taken at the
  knee's height, positive when the knee lies medial (toward the body midline) of it;
  mean over the stance steps of both legs. It is a proxy: the G1's leg links are
  offset, so the default standing pose has its own (small) value; compare policies, not
  against 0.
* **Foot slip** ``foot_slip_mps`` (m/s): the horizontal speed of a sole site between two
  consecutive steps at which that foot is in stance, mean over such step pairs of both
  feet (times the control period gives cm per step).
* **Minimum joint-limit margin** ``joint_margin_min_rad`` (rad): ``min_t min_j
  min(q_tj - l_j, u_j - q_tj)`` over the valid steps; negative when a joint passed a limit.

NaN where a rollout has no stance step (or no stance pair). Body poses come from
``motion.kinematics.forward_kinematics`` of the recorded root pose and joint positions
(the same kinematics as the simulator's; ``lower_body_frames``); the metric functions
below are NumPy only.
"""

from __future__ import annotations

from typing import Any

import numpy as np

from mjx_async.eval.gait import CONTACT_HEIGHT_M
from mjx_async.eval.metrics import LOWER_BODY_FIELDS

#: Per-rollout keys this module adds to an evaluation's aggregate and per-clip rows.
LOWER_BODY_KEYS: tuple[str, ...] = LOWER_BODY_FIELDS
#: Frames per FK call of ``lower_body_frames``.
FK_CHUNK_FRAMES = 4096
#: ``(hip, knee, ankle)`` bodies of the left and right leg.
LEG_BODIES: tuple[tuple[str, str, str], ...] = (
    ("left_hip_roll_link", "left_knee_link", "left_ankle_roll_link"),
    ("right_hip_roll_link", "right_knee_link", "right_ankle_roll_link"),
)


def _masked_mean(x: np.ndarray, mask: np.ndarray) -> np.ndarray:
    """``[N, T, ...]`` values, same-shape mask -> ``[N]`` mean over the masked entries."""
    x = np.asarray(x, np.float64)
    m = np.asarray(mask, bool) & np.isfinite(x)
    n = m.reshape(m.shape[0], -1).sum(axis=1)
    s = np.where(m, x, 0.0).reshape(x.shape[0], -1).sum(axis=1)
    with np.errstate(invalid="ignore", divide="ignore"):
        return np.where(n > 0, s / np.maximum(n, 1), np.nan)


def stance_mask(
    foot_z_m: np.ndarray, valid: np.ndarray, contact_m: float = CONTACT_HEIGHT_M
) -> np.ndarray:
    """``[N, T, F]`` sole heights -> ``[N, T, F]`` stance (within ``contact_m`` of the
    foot's lowest valid height), False on invalid steps."""
    z = np.asarray(foot_z_m, np.float64)
    v = np.asarray(valid, bool)[..., None]
    low = np.min(np.where(v, z, np.inf), axis=1, keepdims=True)
    return v & (z <= low + contact_m)


def foot_roll_deg(foot_lateral_w: np.ndarray, stance: np.ndarray) -> np.ndarray:
    """``[N, T, F, 3]`` unit lateral axes of the feet, ``[N, T, F]`` stance -> ``[N]`` mean
    roll against the ground (deg). Example: a lateral axis ``(0, cos 10deg, sin 10deg)``
    gives 10."""
    y = np.asarray(foot_lateral_w, np.float64)
    roll = np.degrees(np.arcsin(np.clip(np.abs(y[..., 2]), 0.0, 1.0)))
    return _masked_mean(roll, stance)


def knee_valgus_cm(
    hip_w: np.ndarray,
    knee_w: np.ndarray,
    ankle_w: np.ndarray,
    lateral_w: np.ndarray,
    medial_sign: np.ndarray,
    stance: np.ndarray,
) -> np.ndarray:
    """Knee valgus proxy (module docstring), ``[N]`` cm.

    Args:
      hip_w / knee_w / ankle_w: ``[N, T, F, 3]`` joint origins per leg (m, world).
      lateral_w: ``[N, T, 3]`` the pelvis heading's lateral axis (horizontal unit, world,
        pointing left).
      medial_sign: ``[F]`` +1 for a leg whose medial side is ``-lateral`` (left), -1 for
        the other (right).
      stance: ``[N, T, F]``.

    Example: hip (0, 0.1, 1), ankle (0, 0.1, 0), knee (0, 0.08, 0.5) on the left leg with
    lateral (0, 1, 0): the knee is 2 cm toward the midline -> +2.
    """
    lat = np.asarray(lateral_w, np.float64)[..., None, :]

    def lateral(p: np.ndarray) -> np.ndarray:
        return np.sum(np.asarray(p, np.float64) * lat, axis=-1)  # [N, T, F]

    def height(p: np.ndarray) -> np.ndarray:
        return np.asarray(p, np.float64)[..., 2]

    with np.errstate(invalid="ignore", divide="ignore"):
        t = (height(knee_w) - height(hip_w)) / (height(ankle_w) - height(hip_w))
    line = lateral(hip_w) + t * (lateral(ankle_w) - lateral(hip_w))
    offset = lateral(knee_w) - line  # > 0: the knee lies to the left of the hip-ankle line
    medial = -np.asarray(medial_sign, np.float64) * offset
    return 100.0 * _masked_mean(medial, stance)


def foot_slip_mps(foot_pos_w: np.ndarray, stance: np.ndarray, dt_s: float) -> np.ndarray:
    """``[N, T, F, 3]`` sole positions, ``[N, T, F]`` stance -> ``[N]`` mean horizontal
    speed (m/s) over consecutive stance steps. Example: a stance foot moving 1 mm per
    0.02 s step slips 0.05 m/s."""
    p = np.asarray(foot_pos_w, np.float64)[..., :2]
    s = np.asarray(stance, bool)
    speed = np.linalg.norm(np.diff(p, axis=1), axis=-1) / dt_s  # [N, T-1, F]
    return _masked_mean(speed, s[:, 1:] & s[:, :-1])


def min_joint_margin_rad(
    joint_pos_rad: np.ndarray, joint_range_rad: np.ndarray, valid: np.ndarray
) -> np.ndarray:
    """``[N, T, J]`` positions, ``[J, 2]`` limits -> ``[N]`` smallest margin (rad) over the
    valid steps and joints. Example: limits [-1, 1], q = 0.9 then 1.1 -> -0.1."""
    q = np.asarray(joint_pos_rad, np.float64)
    rng = np.asarray(joint_range_rad, np.float64)
    m = np.min(np.minimum(q - rng[:, 0], rng[:, 1] - q), axis=-1)  # [N, T]
    v = np.asarray(valid, bool) & np.isfinite(m)
    out = np.min(np.where(v, m, np.inf), axis=1)
    return np.where(np.isfinite(out), out, np.nan)


# --------------------------------------------------------------------------- from records


def lower_body_frames(
    root_pose_w: np.ndarray, joint_pos_rad: np.ndarray, joint_names: tuple[str, ...]
) -> dict[str, np.ndarray]:
    """Body poses the metrics need, by FK of recorded ``[N, T, 7]`` root poses (pos, quat
    wxyz) and ``[N, T, J]`` joint positions (``joint_names`` order).

    Returns ``{"hip", "knee", "ankle": [N, T, 2, 3], "foot_lateral": [N, T, 2, 3],
    "pelvis_lateral": [N, T, 3]}`` (legs left, right; lateral axes horizontal unit /
    unit).
    """
    import jax
    import jax.numpy as jnp

    from mjx_async import geometry as geo
    from mjx_async.motion.kinematics import forward_kinematics, g1_kinematic_tree

    tree = g1_kinematic_tree()
    root = np.asarray(root_pose_w, np.float32)
    q = np.asarray(joint_pos_rad, np.float32)
    lead = root.shape[:2]
    qpos = np.zeros((*lead, tree.nq), np.float32)
    qpos[..., :7] = np.nan_to_num(root)
    qpos[..., 3] = np.where(np.all(root[..., 3:7] == 0, axis=-1), 1.0, qpos[..., 3])
    for i, name in enumerate(joint_names):
        qpos[..., tree.joint_qpos_adr[tree.joint_names.index(name)]] = np.nan_to_num(q[..., i])
    idx = {n: tree.body_names.index(n) for leg in LEG_BODIES for n in leg}
    pelvis = tree.root_body_idx

    @jax.jit
    def frames(x: Any) -> Any:
        pos, quat = forward_kinematics(tree, x)
        y = jnp.array([0.0, 1.0, 0.0], x.dtype)

        def at(k: int) -> Any:
            return pos[..., k, :]

        feet = jnp.stack([quat[..., idx[leg[2]], :] for leg in LEG_BODIES], axis=-2)
        foot_lat = geo.quat_rotate(feet, jnp.broadcast_to(y, (*feet.shape[:-1], 3)))
        pel = geo.quat_rotate(quat[..., pelvis, :], jnp.broadcast_to(y, (*x.shape[:-1], 3)))
        pel = pel.at[..., 2].set(0.0)
        pel = pel / jnp.maximum(jnp.linalg.norm(pel, axis=-1, keepdims=True), 1e-9)
        return {
            "hip": jnp.stack([at(idx[leg[0]]) for leg in LEG_BODIES], axis=-2),
            "knee": jnp.stack([at(idx[leg[1]]) for leg in LEG_BODIES], axis=-2),
            "ankle": jnp.stack([at(idx[leg[2]]) for leg in LEG_BODIES], axis=-2),
            "foot_lateral": foot_lat,
            "pelvis_lateral": pel,
        }

    # fixed-size chunks: one compile per process whatever the record's shape
    flat = qpos.reshape(-1, tree.nq)
    n = flat.shape[0]
    pad = (-n) % FK_CHUNK_FRAMES
    flat = np.concatenate([flat, np.repeat(qpos_identity(tree)[None], pad, axis=0)])
    parts = [
        jax.device_get(frames(jnp.asarray(flat[i : i + FK_CHUNK_FRAMES])))
        for i in range(0, flat.shape[0], FK_CHUNK_FRAMES)
    ]
    return {
        k: np.concatenate([p[k] for p in parts])[:n].reshape(*lead, *parts[0][k].shape[1:])
        for k in parts[0]
    }


def qpos_identity(tree: Any) -> np.ndarray:
    """``[nq]`` zeros with the identity base quaternion."""
    q = np.zeros(tree.nq, np.float32)
    q[3] = 1.0
    return q


def lower_body_metrics(record: Any) -> dict[str, np.ndarray]:
    """``LOWER_BODY_KEYS`` -> ``[N]`` per rollout of an ``eval.rollout.EvalRecord``.

    A record of another robot (joint names the G1 model does not have) gets NaN for the
    FK-based roll and valgus."""
    from mjx_async.motion.kinematics import g1_kinematic_tree

    f = record.fields
    valid = record.valid
    feet = np.asarray(f["robot.foot_pos_w"], np.float64)
    stance = stance_mask(feet[..., 2], valid)
    slip = foot_slip_mps(feet, stance, record.control_dt_s)
    margin = min_joint_margin_rad(f["robot.joint_pos"], record.joint_range_rad, valid)
    names = tuple(record.joint_names)
    if not set(names) <= set(g1_kinematic_tree().joint_names):
        nan = np.full(valid.shape[0], np.nan)
        return {
            "foot_roll_deg": nan,
            "knee_valgus_cm": nan.copy(),
            "foot_slip_mps": slip,
            "joint_margin_min_rad": margin,
        }
    fr = lower_body_frames(f["robot.root_pose_w"], f["robot.joint_pos"], names)
    return {
        "foot_roll_deg": foot_roll_deg(fr["foot_lateral"], stance),
        "knee_valgus_cm": knee_valgus_cm(
            fr["hip"], fr["knee"], fr["ankle"], fr["pelvis_lateral"], np.array([1.0, -1.0]), stance
        ),
        "foot_slip_mps": slip,
        "joint_margin_min_rad": margin,
    }
