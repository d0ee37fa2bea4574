"""Footstep plans and the feet / centre-of-mass trajectories of the procedural walks.

A walk is a list of ``Footstep`` s produced by ``plan_footsteps`` from a body-frame velocity
command (forward, sideways, yaw rate) that ramps up over the first steps and down over the
last ones. The path centre advances by ``command * period`` per step and every foot lands
at ``centre +/- width / 2``, so the feet end parallel and the step sequence alternates.

``gait_trajectories`` turns the plan into per-frame targets:

* feet: planted feet stay exactly at their footholds; a swinging foot rises to ``lift`` over
  the first ``SWING_RISE_FRACTION`` of the swing and sets down over the last one (min-jerk),
  and moves horizontally (min-jerk) only in between ``SWING_HORIZONTAL_START`` and its mirror,
  when it is already at least half the lift above the floor (no scuffing, no sliding);
* ZMP reference: between the feet while standing, on the stance foot (pulled a little
  towards the centre) in single support, moving linearly across during double support;
* centre of mass: the linear-inverted-pendulum solution for that ZMP
  (``smooth_exponential`` with ``Tc = sqrt(z / g)``): a smooth pelvis path between footholds;
* heading: the circular mean of the two foot headings, smoothed the same way.
"""

from __future__ import annotations

import dataclasses

import numpy as np

from mjx_async.errors import MotionError
from mjx_async.motion.procedural_ik import min_jerk, smooth_exponential, yaw_rotate_xy

GRAVITY_M_S2 = 9.81
#: Smallest allowed lateral distance between the foot sole sites (m), in the stance foot's
#: frame; keeps the feet and shins apart in side steps and turns.
MIN_FOOT_SEPARATION_M = 0.15
#: Largest allowed heading difference between the feet (rad).
MAX_FOOT_YAW_DIFF_RAD = 0.6
LEFT, RIGHT = 0, 1


@dataclasses.dataclass(frozen=True)
class Footstep:
    """One step: foot ``side`` (0 left, 1 right) swings from ``start`` to ``end``.

    Positions are the foot sole site on the floor (m, world xy); yaws in rad.
    """

    side: int
    start_xy: tuple[float, float]
    start_yaw_rad: float
    end_xy: tuple[float, float]
    end_yaw_rad: float
    t_lift_s: float
    t_land_s: float


@dataclasses.dataclass(frozen=True)
class GaitPlan:
    """A walk: initial feet, the steps in time order, and the parameters that made them.

    Attributes:
      initial_feet_xy: [2, 2] left / right foot positions before the first step.
      initial_yaw_rad: heading of both feet before the first step.
      steps: the footsteps, alternating feet.
      width_m: nominal distance between the feet.
      single_support_s / double_support_s: phase durations.
      lift_m: swing apex height.
      command: the cruise command (vx m/s, vy m/s, yaw rate rad/s) in the body frame.
    """

    initial_feet_xy: np.ndarray
    initial_yaw_rad: float
    steps: tuple[Footstep, ...]
    width_m: float
    single_support_s: float
    double_support_s: float
    lift_m: float
    command: tuple[float, float, float]

    def final_feet(self) -> tuple[np.ndarray, np.ndarray]:
        """[2, 2] final foot positions and [2] final foot yaws."""
        xy = np.array(self.initial_feet_xy, dtype=float)
        yaw = np.full(2, self.initial_yaw_rad)
        for s in self.steps:
            xy[s.side] = s.end_xy
            yaw[s.side] = s.end_yaw_rad
        return xy, yaw

    def summary(self) -> dict[str, object]:
        """JSON-friendly description (stored in the clip metadata)."""
        final_xy, final_yaw = self.final_feet()
        return {
            "width_m": round(self.width_m, 4),
            "single_support_s": round(self.single_support_s, 4),
            "double_support_s": round(self.double_support_s, 4),
            "lift_m": round(self.lift_m, 4),
            "command": [round(c, 4) for c in self.command],
            "num_steps": len(self.steps),
            "final_mid_feet_xy": [round(float(v), 4) for v in final_xy.mean(axis=0)],
            "final_yaw_rad": round(float(np.mean(final_yaw)), 4),
            "footsteps": [
                [
                    s.side,
                    round(s.end_xy[0], 4),
                    round(s.end_xy[1], 4),
                    round(s.end_yaw_rad, 4),
                    round(s.t_lift_s, 3),
                    round(s.t_land_s, 3),
                ]
                for s in self.steps
            ],
        }


def _clamp_landing(
    side: int, land_xy: np.ndarray, land_yaw: float, stance_xy: np.ndarray, stance_yaw: float
) -> tuple[np.ndarray, float]:
    """Keep a landing foot on its own side of the stance foot and within the yaw spread."""
    yaw_diff = np.clip(land_yaw - stance_yaw, -MAX_FOOT_YAW_DIFF_RAD, MAX_FOOT_YAW_DIFF_RAD)
    land_yaw = stance_yaw + float(yaw_diff)
    rel = yaw_rotate_xy(-stance_yaw, land_xy - stance_xy)
    sign = 1.0 if side == LEFT else -1.0
    if sign * rel[1] < MIN_FOOT_SEPARATION_M:
        rel = np.array([rel[0], sign * MIN_FOOT_SEPARATION_M])
    return stance_xy + yaw_rotate_xy(stance_yaw, rel), land_yaw


def plan_footsteps(
    command: tuple[float, float, float],
    *,
    duration_s: float,
    width_m: float = 0.24,
    single_support_s: float = 0.45,
    double_support_s: float = 0.15,
    lift_m: float = 0.08,
    start_stand_s: float = 0.8,
    end_stand_s: float = 0.8,
    ramp_steps: int = 2,
    first_side: int | None = None,
    yaw_rate_schedule: np.ndarray | None = None,
) -> GaitPlan:
    """Footsteps for a body-frame velocity ``command`` = (vx m/s, vy m/s, yaw rate rad/s).

    The command ramps linearly up over ``ramp_steps`` steps and down over the last
    ``ramp_steps`` (plus one closing step that brings the feet parallel). As many steps as
    fit between the standing phases are taken. ``yaw_rate_schedule`` [num_steps] (optional)
    overrides the yaw rate per step (curved paths that change direction).

    Raises:
      MotionError: if the duration leaves room for fewer than 2 steps.
    """
    period_s = single_support_s + double_support_s
    walk_s = duration_s - start_stand_s - end_stand_s
    num_steps = int(np.floor((walk_s + double_support_s) / period_s))
    if num_steps < 2:
        raise MotionError(
            f"plan_footsteps: duration {duration_s:.2f} s leaves room for {num_steps} steps "
            f"(need 2; period {period_s:.2f} s, standing {start_stand_s + end_stand_s:.2f} s)"
        )
    vx, vy, wz = command
    if first_side is None:
        if abs(vy) > 1e-6:
            first_side = LEFT if vy > 0 else RIGHT
        elif abs(wz) > 1e-6:
            first_side = LEFT if wz > 0 else RIGHT
        else:
            first_side = LEFT
    center_xy = np.zeros(2)
    center_yaw = 0.0
    feet_xy = np.array([[0.0, width_m / 2], [0.0, -width_m / 2]])
    feet_yaw = np.zeros(2)
    initial = feet_xy.copy()
    steps = []
    moving = num_steps - 1  # the last step closes the stance
    for k in range(num_steps):
        side = first_side if k % 2 == 0 else 1 - first_side
        if k < moving:
            ramp = min(1.0, (k + 1) / (ramp_steps + 1), (moving - k) / (ramp_steps + 1))
            rate = wz if yaw_rate_schedule is None else float(yaw_rate_schedule[k])
            d_body = np.array([vx, vy]) * period_s * ramp
            center_xy = center_xy + yaw_rotate_xy(center_yaw, d_body)
            center_yaw = center_yaw + rate * period_s * ramp
        sign = 1.0 if side == LEFT else -1.0
        land_xy = center_xy + yaw_rotate_xy(center_yaw, np.array([0.0, sign * width_m / 2]))
        other = 1 - side
        land_xy, land_yaw = _clamp_landing(
            side, land_xy, center_yaw, feet_xy[other], float(feet_yaw[other])
        )
        t_lift = start_stand_s + k * period_s
        steps.append(
            Footstep(
                side=side,
                start_xy=(float(feet_xy[side, 0]), float(feet_xy[side, 1])),
                start_yaw_rad=float(feet_yaw[side]),
                end_xy=(float(land_xy[0]), float(land_xy[1])),
                end_yaw_rad=float(land_yaw),
                t_lift_s=float(t_lift),
                t_land_s=float(t_lift + single_support_s),
            )
        )
        feet_xy[side] = land_xy
        feet_yaw[side] = land_yaw
    return GaitPlan(
        initial_feet_xy=initial,
        initial_yaw_rad=0.0,
        steps=tuple(steps),
        width_m=width_m,
        single_support_s=single_support_s,
        double_support_s=double_support_s,
        lift_m=lift_m,
        command=(float(vx), float(vy), float(wz)),
    )


@dataclasses.dataclass(frozen=True)
class GaitTrajectories:
    """Per-frame targets of a walk.

    Attributes:
      foot_pos_w: [T, 2, 3] foot sole site positions (m).
      foot_yaw_rad: [T, 2] foot headings.
      foot_stance: [T, 2] planted feet.
      com_xy_w: [T, 2] centre of mass over the ground (LIP solution of the ZMP plan).
      heading_rad: [T] smoothed mean foot heading.
    """

    foot_pos_w: np.ndarray
    foot_yaw_rad: np.ndarray
    foot_stance: np.ndarray
    com_xy_w: np.ndarray
    heading_rad: np.ndarray


#: Fraction of the swing spent rising to the lift height (and, mirrored, setting down).
SWING_RISE_FRACTION = 0.35
#: Swing phase at which the horizontal motion starts (it ends at ``1 -`` this); the foot is
#: then at half the lift height.
SWING_HORIZONTAL_START = 0.175
#: ZMP in single support: this fraction of the way from the stance foot to the feet centre.
ZMP_INWARD_FRACTION = 0.3


def gait_trajectories(
    plan: GaitPlan, t_s: np.ndarray, *, com_height_m: float, floor_z_m: float = 0.0
) -> GaitTrajectories:
    """Sample the feet, ZMP-based centre of mass and heading of ``plan`` at times ``t_s``."""
    n = t_s.shape[0]
    foot_xy = np.broadcast_to(plan.initial_feet_xy, (n, 2, 2)).copy()
    foot_yaw = np.full((n, 2), plan.initial_yaw_rad)
    foot_z = np.full((n, 2), floor_z_m)
    stance = np.ones((n, 2), dtype=bool)
    for s in plan.steps:
        start = np.asarray(s.start_xy)
        end = np.asarray(s.end_xy)
        after = t_s >= s.t_land_s
        during = (t_s >= s.t_lift_s) & ~after
        phase = (t_s[during] - s.t_lift_s) / (s.t_land_s - s.t_lift_s)
        a = SWING_HORIZONTAL_START
        blend = min_jerk((phase - a) / (1.0 - 2.0 * a))
        rise = SWING_RISE_FRACTION
        height = min_jerk(np.minimum(phase, 1.0 - phase) / rise)
        foot_xy[during, s.side] = start + blend[:, None] * (end - start)
        foot_yaw[during, s.side] = s.start_yaw_rad + blend * (s.end_yaw_rad - s.start_yaw_rad)
        foot_z[during, s.side] = floor_z_m + plan.lift_m * height
        stance[during, s.side] = False
        foot_xy[after, s.side] = end
        foot_yaw[after, s.side] = s.end_yaw_rad
    foot_pos = np.concatenate([foot_xy, foot_z[..., None]], axis=-1)

    # ZMP reference, piecewise linear through (time, point) knots.
    knots_t = [0.0]
    knots_p = [plan.initial_feet_xy.mean(axis=0)]
    feet = np.array(plan.initial_feet_xy, dtype=float)
    shift_s = max(plan.double_support_s, 0.3)
    for i, s in enumerate(plan.steps):
        stance_xy = feet[1 - s.side]
        mid = 0.5 * (stance_xy + np.asarray(s.end_xy))
        zmp = stance_xy + ZMP_INWARD_FRACTION * (mid - stance_xy)
        lead_s = shift_s if i == 0 else plan.double_support_s
        knots_t += [s.t_lift_s - lead_s, s.t_lift_s, s.t_land_s]
        knots_p += [knots_p[-1], zmp, zmp]
        feet[s.side] = s.end_xy
    last_land = plan.steps[-1].t_land_s if plan.steps else 0.0
    knots_t.append(last_land + shift_s)
    knots_p.append(feet.mean(axis=0))
    knots_t_arr = np.asarray(knots_t)
    knots_p_arr = np.stack(knots_p)
    zmp_xy = np.stack([np.interp(t_s, knots_t_arr, knots_p_arr[:, j]) for j in range(2)], axis=1)
    dt_s = float(t_s[1] - t_s[0])
    tc_s = float(np.sqrt(com_height_m / GRAVITY_M_S2))
    com_xy = smooth_exponential(zmp_xy, dt_s, tc_s)
    mean_yaw = np.arctan2(np.sin(foot_yaw).sum(1), np.cos(foot_yaw).sum(1))
    heading = smooth_exponential(np.unwrap(mean_yaw), dt_s, 0.12)
    return GaitTrajectories(
        foot_pos_w=foot_pos,
        foot_yaw_rad=foot_yaw,
        foot_stance=stance,
        com_xy_w=com_xy,
        heading_rad=heading,
    )
