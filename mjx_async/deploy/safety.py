"""Safety of the commanded joint targets: clamps, the start-up ramp, the hold pose.

* ``clamp_targets``: joint targets inside the joint limits (less a margin), then inside
  the torque limits: ``|kp (q_target - q) - kd qd| <= tau_max`` at the current state, so
  the PD law cannot ask a motor for more than its limit. A non-finite target is replaced
  by the current ``hold`` target (the robot never receives NaN).
* ``ramp``: the start-up ramp from the pose at start to the default pose (smooth step).
"""

from __future__ import annotations

import dataclasses

import numpy as np

from mjx_async.errors import DeployError


@dataclasses.dataclass(frozen=True)
class SafetyConfig:
    """Safety settings of the runner.

    Attributes:
      ramp_s: start-up ramp from the current pose to the default pose (0: none, e.g. a
        simulated robot that starts on the reference).
      plan_timeout_s: no accepted plan for this long -> hold.
      state_timeout_s: no new (finite) robot state for this long -> hold.
      hold_ramp_s: the hold pose is reached from the last target over this time.
      joint_limit_margin_rad: targets stay this far inside the joint limits.
      torque_scale: fraction of the motor torque limit the PD law may ask for.
      resume_after_hold: a new valid plan after a plan timeout restarts the policy (with
        a fresh history, as an env reset).
    """

    ramp_s: float = 2.0
    plan_timeout_s: float = 3.0
    state_timeout_s: float = 0.1
    hold_ramp_s: float = 1.0
    joint_limit_margin_rad: float = 0.02
    torque_scale: float = 1.0
    resume_after_hold: bool = True

    def __post_init__(self) -> None:
        for f in dataclasses.fields(self):
            v = getattr(self, f.name)
            if isinstance(v, float) and (not np.isfinite(v) or v < 0):
                raise DeployError(f"SafetyConfig.{f.name} must be a finite number >= 0, got {v}")
        if not 0 < self.torque_scale <= 1.0:
            raise DeployError(
                f"SafetyConfig.torque_scale must be in (0, 1], got {self.torque_scale}"
            )
        if self.plan_timeout_s <= 0 or self.state_timeout_s <= 0:
            raise DeployError("SafetyConfig.plan_timeout_s and state_timeout_s must be > 0")


def clamp_targets(
    target: np.ndarray,
    q: np.ndarray,
    qd: np.ndarray,
    kp: np.ndarray,
    kd: np.ndarray,
    joint_range_rad: np.ndarray,
    torque_limit_nm: np.ndarray,
    fallback: np.ndarray,
    cfg: SafetyConfig,
) -> tuple[np.ndarray, int]:
    """``(clamped target [J], number of joints changed)`` (see the module docstring)."""
    t = np.asarray(target, np.float64).copy()
    bad = ~np.isfinite(t)
    t[bad] = fallback[bad]
    lo = joint_range_rad[:, 0] + cfg.joint_limit_margin_rad
    hi = joint_range_rad[:, 1] - cfg.joint_limit_margin_rad
    t = np.clip(t, lo, hi)
    q = np.asarray(q, np.float64)
    qd = np.where(np.isfinite(qd), qd, 0.0)
    if np.all(np.isfinite(q)):
        tau = cfg.torque_scale * torque_limit_nm
        t_lo = q + (kd * qd - tau) / kp
        t_hi = q + (kd * qd + tau) / kp
        t = np.clip(t, t_lo, t_hi)
    changed = int(np.sum(bad | (np.abs(t - np.asarray(target, np.float64)) > 1e-12)))
    return t, changed


def smoothstep(x: float) -> float:
    x = min(max(x, 0.0), 1.0)
    return x * x * (3.0 - 2.0 * x)


def ramp(start: np.ndarray, end: np.ndarray, elapsed_s: float, duration_s: float) -> np.ndarray:
    """``start -> end`` with a smooth step over ``duration_s`` (``end`` when it is 0)."""
    if duration_s <= 0:
        return np.asarray(end, np.float64).copy()
    a = smoothstep(elapsed_s / duration_s)
    return (1.0 - a) * np.asarray(start, np.float64) + a * np.asarray(end, np.float64)
