"""Physical plausibility of a motion clip, computed with MuJoCo C kinematics and distances.

``plausibility_stats(clip)`` replays the clip on the G1 physics model (``mj_kinematics`` per
frame) and measures:

* joint limits: the largest excursion of a joint angle beyond its range;
* joint speed: the largest finite-difference joint speed;
* pelvis height: the range of the root height above the floor;
* floor penetration: the deepest ``mj_geomDistance`` between the floor and any robot geom,
  and the lowest foot sole site;
* self-collision: the deepest ``mj_geomDistance`` over the named geom pairs: the model's own
  contact pairs that do not involve the floor, plus the generator's avoidance groups (arms vs
  torso / pelvis / head / hips / thighs / shins, arm vs arm, leg vs leg), minus pairs on one
  body or on a parent and child body;
* foot slip: the horizontal travel of a foot sole site while it is in stance, stance being
  "below ``stance_height_m`` above the floor and moving slower than ``stance_speed_m_s``";
  travel is the largest horizontal distance from where the stance began.

``check_clip_plausibility(clip)`` turns the numbers into human-readable violations.
"""

from __future__ import annotations

import dataclasses
import functools

import mujoco
import numpy as np

from mjx_async.motion.clip import MotionClip
from mjx_async.motion.procedural_ik import self_collision_groups
from mjx_async.robot import FLOOR_GEOM, FOOT_SITE_NAMES, G1, JOINT_NAMES, load_g1


@dataclasses.dataclass(frozen=True)
class PlausibilityLimits:
    """Thresholds of ``check_clip_plausibility`` (metres, radians, seconds)."""

    max_slip_m: float = 0.01
    max_floor_penetration_m: float = 0.005
    max_self_penetration_m: float = 0.001
    pelvis_height_range_m: tuple[float, float] = (0.45, 0.85)
    max_joint_speed_rad_s: float = 12.0
    joint_limit_tol_rad: float = 1e-3
    stance_height_m: float = 0.02
    stance_speed_m_s: float = 0.5


@dataclasses.dataclass(frozen=True)
class PlausibilityStats:
    """What ``plausibility_stats`` measured; the worst frame and the culprit for each figure.

    Penetrations are positive depths (0 when nothing touches).
    """

    max_joint_excess_rad: float
    joint_excess_at: tuple[str, int]
    max_joint_speed_rad_s: float
    joint_speed_at: tuple[str, int]
    pelvis_height_range_m: tuple[float, float]
    max_floor_penetration_m: float
    floor_penetration_at: tuple[str, int]
    min_foot_height_m: float
    max_self_penetration_m: float
    self_penetration_at: tuple[str, str, int]
    max_slip_m: float
    slip_at: tuple[str, int, int]


@dataclasses.dataclass(frozen=True)
class _CheckModel:
    g1: G1
    floor_id: int
    robot_geoms: np.ndarray
    pairs: np.ndarray  # [P, 2] geom ids
    pair_rsum: np.ndarray  # [P]


def _parent_child_or_same(model: mujoco.MjModel, g1: int, g2: int) -> bool:
    b1, b2 = model.body_weldid[model.geom_bodyid[g1]], model.body_weldid[model.geom_bodyid[g2]]
    if b1 == b2:
        return True
    p1 = model.body_weldid[model.body_parentid[b1]]
    p2 = model.body_weldid[model.body_parentid[b2]]
    return bool(p1 == b2 or p2 == b1)


def named_self_collision_pairs(model: mujoco.MjModel) -> list[tuple[str, str]]:
    """The checked self-collision geom pairs, by name (see the module docstring)."""
    floor = mujoco.mj_name2id(model, mujoco.mjtObj.mjOBJ_GEOM, FLOOR_GEOM)
    pairs: set[tuple[int, int]] = set()
    for p in range(model.npair):
        a, b = int(model.pair_geom1[p]), int(model.pair_geom2[p])
        if floor not in (a, b):
            pairs.add((min(a, b), max(a, b)))
    for group_a, group_b in self_collision_groups():
        for name_a in group_a:
            for name_b in group_b:
                a = mujoco.mj_name2id(model, mujoco.mjtObj.mjOBJ_GEOM, name_a)
                b = mujoco.mj_name2id(model, mujoco.mjtObj.mjOBJ_GEOM, name_b)
                if a < 0 or b < 0 or a == b:
                    continue
                pairs.add((min(a, b), max(a, b)))
    keep = sorted(p for p in pairs if not _parent_child_or_same(model, *p))
    return [(model.geom(a).name, model.geom(b).name) for a, b in keep]


@functools.lru_cache(maxsize=1)
def _check_model() -> _CheckModel:
    g1 = load_g1()
    m = g1.model
    floor = mujoco.mj_name2id(m, mujoco.mjtObj.mjOBJ_GEOM, FLOOR_GEOM)
    names = named_self_collision_pairs(m)
    pairs = np.array([[m.geom(a).id, m.geom(b).id] for a, b in names], dtype=np.int64)
    robot = np.array([g for g in range(m.ngeom) if g != floor], dtype=np.int64)
    return _CheckModel(
        g1=g1,
        floor_id=floor,
        robot_geoms=robot,
        pairs=pairs,
        pair_rsum=m.geom_rbound[pairs[:, 0]] + m.geom_rbound[pairs[:, 1]],
    )


def _stance_slip(
    foot_pos_w: np.ndarray, fps: float, limits: PlausibilityLimits
) -> tuple[float, int, int]:
    """Largest horizontal travel of one foot [T, 3] within a stance run, and the run."""
    speed = np.zeros(foot_pos_w.shape[0])
    speed[1:] = np.linalg.norm(np.diff(foot_pos_w[:, :2], axis=0), axis=1) * fps
    stance = (foot_pos_w[:, 2] < limits.stance_height_m) & (speed < limits.stance_speed_m_s)
    best = (0.0, 0, 0)
    start = None
    for k in range(stance.size + 1):
        inside = k < stance.size and stance[k]
        if inside and start is None:
            start = k
        elif not inside and start is not None:
            run = foot_pos_w[start:k, :2]
            travel = float(np.max(np.linalg.norm(run - run[0], axis=1)))
            if travel > best[0]:
                best = (travel, start, k - 1)
            start = None
    return best


def plausibility_stats(
    clip: MotionClip, limits: PlausibilityLimits = PlausibilityLimits()
) -> PlausibilityStats:
    """Measure ``clip`` on the G1 physics model (see the module docstring)."""
    cm = _check_model()
    g1 = cm.g1
    m = g1.model
    d = mujoco.MjData(m)
    qpos = clip.qpos
    n = qpos.shape[0]
    rng = g1.joint_range_rad
    q = clip.joint_pos
    excess = np.maximum(rng[:, 0] - q, q - rng[:, 1])
    ex_frame, ex_joint = np.unravel_index(np.argmax(excess), excess.shape)
    speed = np.abs(np.diff(q, axis=0)) * clip.fps if n > 1 else np.zeros((1, q.shape[1]))
    sp_frame, sp_joint = np.unravel_index(np.argmax(speed), speed.shape)
    foot_ids = [m.site(s).id for s in FOOT_SITE_NAMES]
    feet = np.empty((n, 2, 3))
    floor_pen, floor_at = 0.0, ("", 0)
    self_pen, self_at = 0.0, ("", "", 0)
    fromto = np.empty(6)
    margin = 0.01
    floor_z = 0.0
    for k in range(n):
        d.qpos[:] = qpos[k]
        mujoco.mj_kinematics(m, d)
        feet[k] = d.site_xpos[foot_ids]
        xpos = d.geom_xpos
        near_floor = cm.robot_geoms[
            xpos[cm.robot_geoms, 2] - m.geom_rbound[cm.robot_geoms] < floor_z + margin
        ]
        for g in near_floor:
            dist = mujoco.mj_geomDistance(m, d, cm.floor_id, int(g), margin, fromto)
            if -dist > floor_pen:
                floor_pen, floor_at = -dist, (m.geom(int(g)).name, k)
        gap = np.linalg.norm(xpos[cm.pairs[:, 0]] - xpos[cm.pairs[:, 1]], axis=1) - cm.pair_rsum
        for p in np.nonzero(gap < margin)[0]:
            a, b = (int(i) for i in cm.pairs[p])
            dist = mujoco.mj_geomDistance(m, d, a, b, margin, fromto)
            if -dist > self_pen:
                self_pen, self_at = -dist, (m.geom(a).name, m.geom(b).name, k)
    slip, slip_at = 0.0, ("", 0, 0)
    for i, name in enumerate(FOOT_SITE_NAMES):
        travel, start, end = _stance_slip(feet[:, i] - [0.0, 0.0, floor_z], clip.fps, limits)
        if travel > slip:
            slip, slip_at = travel, (name, start, end)
    root_z = clip.root_pos_w[:, 2] - floor_z
    return PlausibilityStats(
        max_joint_excess_rad=float(max(0.0, excess[ex_frame, ex_joint])),
        joint_excess_at=(JOINT_NAMES[ex_joint], int(ex_frame)),
        max_joint_speed_rad_s=float(speed[sp_frame, sp_joint]),
        joint_speed_at=(JOINT_NAMES[sp_joint], int(sp_frame)),
        pelvis_height_range_m=(float(root_z.min()), float(root_z.max())),
        max_floor_penetration_m=float(floor_pen),
        floor_penetration_at=floor_at,
        min_foot_height_m=float(feet[:, :, 2].min() - floor_z),
        max_self_penetration_m=float(self_pen),
        self_penetration_at=self_at,
        max_slip_m=float(slip),
        slip_at=slip_at,
    )


def violations_from_stats(
    stats: PlausibilityStats, limits: PlausibilityLimits = PlausibilityLimits()
) -> list[str]:
    """Human-readable violations of ``limits`` in ``stats`` (empty when plausible)."""
    out = []
    if stats.max_joint_excess_rad > limits.joint_limit_tol_rad:
        joint, frame = stats.joint_excess_at
        out.append(
            f"joint limits: {joint} is {stats.max_joint_excess_rad:.4f} rad outside its range "
            f"at frame {frame}"
        )
    if stats.max_joint_speed_rad_s > limits.max_joint_speed_rad_s:
        joint, frame = stats.joint_speed_at
        out.append(
            f"joint speed: {joint} moves at {stats.max_joint_speed_rad_s:.2f} rad/s at frame "
            f"{frame} (limit {limits.max_joint_speed_rad_s:.1f})"
        )
    lo, hi = limits.pelvis_height_range_m
    z_min, z_max = stats.pelvis_height_range_m
    if z_min < lo or z_max > hi:
        out.append(
            f"pelvis height: {z_min:.3f}-{z_max:.3f} m leaves the plausible range "
            f"{lo:.2f}-{hi:.2f} m"
        )
    floor_pen = max(stats.max_floor_penetration_m, -stats.min_foot_height_m)
    if floor_pen > limits.max_floor_penetration_m:
        geom, frame = stats.floor_penetration_at
        out.append(
            f"floor penetration: {floor_pen * 1e3:.1f} mm (deepest geom {geom or '-'} at frame "
            f"{frame}; lowest foot sole {stats.min_foot_height_m * 1e3:.1f} mm; limit "
            f"{limits.max_floor_penetration_m * 1e3:.1f} mm)"
        )
    if stats.max_self_penetration_m > limits.max_self_penetration_m:
        a, b, frame = stats.self_penetration_at
        out.append(
            f"self-collision: {a} and {b} interpenetrate by "
            f"{stats.max_self_penetration_m * 1e3:.1f} mm at frame {frame}"
        )
    if stats.max_slip_m > limits.max_slip_m:
        foot, start, end = stats.slip_at
        out.append(
            f"foot slip: {foot} slides {stats.max_slip_m * 1e2:.1f} cm while in stance "
            f"(frames {start}-{end}; limit {limits.max_slip_m * 1e2:.1f} cm)"
        )
    return out


def check_clip_plausibility(
    clip: MotionClip, limits: PlausibilityLimits = PlausibilityLimits()
) -> list[str]:
    """Human-readable violations of physical plausibility in ``clip`` (empty list: fine).

    Checks joint limits, joint speed, pelvis height, floor penetration, self-collision of the
    named geom pairs and stance-foot slip; see ``plausibility_stats`` for the definitions.
    """
    return violations_from_stats(plausibility_stats(clip, limits), limits)
