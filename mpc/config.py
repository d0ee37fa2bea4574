"""``MpcConfig``: the weights, limits and step counts of the mink completion, and
``MpcError``, raised on malformed plans.

Costs are mink task costs: a task contributes ``|cost * (J dq + e)|^2`` to the QP, so a
cost is the square root of a diagonal weight of the paper's quadratic form (Appendix A):
``Q_e = diag(cost^2)`` per keypoint, ``Q_q``, ``q_h`` and ``R`` likewise. The velocity
costs (``R``) act on the displacement of one QP step, ``dq = nu * dt_step``.
"""

from __future__ import annotations

import dataclasses
import json
import math
from typing import Any

from mjx_async.errors import ConfigError, FileFormatError, MjxAsyncError

#: Posture targets of the regularization ``|q_up - q_up_nom|^2_{Q_q}``.
POSTURE_REFERENCES: tuple[str, ...] = ("initial", "home")


class MpcError(MjxAsyncError, ValueError):
    """A malformed plan or initial state given to the MPC (names the field and value)."""


class GuidanceReadError(MpcError, FileFormatError):
    """A guidance file that cannot be read at all (missing, truncated, corrupt): one that
    ``mpc complete`` may compute again. A readable npz that is not a guidance file raises
    plain ``MpcError`` instead."""


@dataclasses.dataclass(frozen=True)
class MpcConfig:
    """Weights and limits of the receding-horizon mink completion.

    Attributes:
      keypoint_position_cost: (head, left hand, right hand) position costs (per m).
      keypoint_orientation_cost: (head, left hand, right hand) orientation costs (per rad).
      posture_cost_waist: posture cost of the 3 waist joints (per rad).
      posture_cost_arms: posture cost of the 14 arm joints (per rad).
      posture_reference: ``"initial"``: the nominal upper body is ``q_up(t_k)``;
        ``"home"``: the model's home keyframe.
      base_height_cost: cost of the base height task (per m), see ``tasks.BaseHeightTask``.
      base_linear_damping: R on the base translation per step (per m).
      base_angular_damping: R on the base rotation per step (per rad).
      joint_damping: R on the upper-body joint displacement per step (per rad).
      lm_damping: mink's uniform Levenberg-Marquardt damping (all DoFs, keeps H > 0).
      substeps: QP steps per waypoint interval (each on the plan interpolated at its end
        time, integrated over ``tau / substeps``).
      joint_limit_gain: mink ``ConfigurationLimit`` gain in (0, 1].
      max_waist_speed_rad_s: joint velocity limit of the waist joints.
      max_arm_speed_rad_s: joint velocity limit of the arm joints.
      max_base_linear_speed_m_s: base linear speed limit (each body-frame axis).
      max_base_angular_speed_rad_s: base angular speed limit (each body-frame axis).
      self_collision: enforce the self-collision limit (``model.collision_pairs``).
      collision_min_distance_m: minimum distance kept between the named geom pairs.
      collision_detection_distance_m: pairs closer than this are constrained.
      collision_gap_fraction: at most this fraction of the remaining gap
        ``d - d_min`` may be closed in one QP step, in (0, 1].
      collision_bound_relaxation: mink's ``bound_relaxation`` (m per step, >= 0): lets a
        pair already inside ``d_min`` approach by this much per step (the paper's relaxed
        barrier); 0 keeps the bound hard.
      tracked_position_tol_m: a keypoint is "tracked" within this position residual.
      tracked_rotation_tol_rad: ... and this rotation residual.
      warm_start: pass the previous plan's (else the previous step's) solution to the QP
        solver as its primal start. Off by default: the answers are identical (every QP is
        strictly convex) and daqp, whose primal start only seeds its active set, came out
        about 15% slower with it (docs/log/benchmarks_2026-12.md).
      solver: the qpsolvers backend (``"daqp"``).
    """

    keypoint_position_cost: tuple[float, float, float] = (10.0, 10.0, 10.0)
    keypoint_orientation_cost: tuple[float, float, float] = (3.0, 3.0, 3.0)
    posture_cost_waist: float = 0.3
    posture_cost_arms: float = 0.1
    posture_reference: str = "initial"
    base_height_cost: float = 1.0
    base_linear_damping: float = 0.1
    base_angular_damping: float = 0.1
    joint_damping: float = 0.1
    lm_damping: float = 1e-6
    substeps: int = 3
    joint_limit_gain: float = 0.95
    max_waist_speed_rad_s: float = 6.0
    max_arm_speed_rad_s: float = 12.0
    max_base_linear_speed_m_s: float = 3.0
    max_base_angular_speed_rad_s: float = 6.0
    self_collision: bool = True
    collision_min_distance_m: float = 0.01
    collision_detection_distance_m: float = 0.1
    collision_gap_fraction: float = 0.5
    collision_bound_relaxation: float = 0.0
    tracked_position_tol_m: float = 0.01
    tracked_rotation_tol_rad: float = math.radians(2.0)
    warm_start: bool = False
    solver: str = "daqp"

    def __post_init__(self) -> None:
        for field in ("keypoint_position_cost", "keypoint_orientation_cost"):
            value = getattr(self, field)
            try:
                values = tuple(float(v) for v in value)
            except TypeError as exc:
                raise ConfigError(f"MpcConfig.{field}: expected 3 numbers, got {value!r}") from exc
            if len(values) != 3 or not all(math.isfinite(v) and v >= 0.0 for v in values):
                raise ConfigError(
                    f"MpcConfig.{field}: expected 3 finite costs >= 0 (head, left hand, "
                    f"right hand), got {value!r}"
                )
            object.__setattr__(self, field, values)
        nonneg = (
            "posture_cost_waist",
            "posture_cost_arms",
            "base_height_cost",
            "base_linear_damping",
            "base_angular_damping",
            "joint_damping",
            "collision_bound_relaxation",
        )
        positive = (
            "lm_damping",
            "max_waist_speed_rad_s",
            "max_arm_speed_rad_s",
            "max_base_linear_speed_m_s",
            "max_base_angular_speed_rad_s",
            "collision_detection_distance_m",
            "tracked_position_tol_m",
            "tracked_rotation_tol_rad",
        )
        for field in (*nonneg, *positive):
            value = getattr(self, field)
            if isinstance(value, bool) or not isinstance(value, int | float):
                raise ConfigError(f"MpcConfig.{field}: expected a number, got {value!r}")
            if not math.isfinite(value) or value < 0.0 or (field in positive and value == 0.0):
                rule = "> 0" if field in positive else ">= 0"
                raise ConfigError(f"MpcConfig.{field}: must be finite and {rule}, got {value!r}")
        for field in ("joint_limit_gain", "collision_gap_fraction"):
            value = getattr(self, field)
            if not isinstance(value, int | float) or not 0.0 < value <= 1.0:
                raise ConfigError(f"MpcConfig.{field}: must be in (0, 1], got {value!r}")
        if not math.isfinite(self.collision_min_distance_m):
            raise ConfigError(
                f"MpcConfig.collision_min_distance_m: must be finite, got "
                f"{self.collision_min_distance_m!r}"
            )
        if self.collision_min_distance_m >= self.collision_detection_distance_m:
            raise ConfigError(
                "MpcConfig.collision_min_distance_m: must be below "
                f"collision_detection_distance_m ({self.collision_detection_distance_m}), got "
                f"{self.collision_min_distance_m}"
            )
        if isinstance(self.substeps, bool) or not isinstance(self.substeps, int):
            raise ConfigError(f"MpcConfig.substeps: expected an integer, got {self.substeps!r}")
        if not 1 <= self.substeps <= 20:
            raise ConfigError(f"MpcConfig.substeps: must be in [1, 20], got {self.substeps}")
        if self.posture_reference not in POSTURE_REFERENCES:
            raise ConfigError(
                f"MpcConfig.posture_reference: expected one of {list(POSTURE_REFERENCES)}, "
                f"got {self.posture_reference!r}"
            )
        for field in ("self_collision", "warm_start"):
            if not isinstance(getattr(self, field), bool):
                raise ConfigError(
                    f"MpcConfig.{field}: expected True or False, got {getattr(self, field)!r}"
                )
        if not isinstance(self.solver, str) or not self.solver:
            raise ConfigError(f"MpcConfig.solver: expected a solver name, got {self.solver!r}")

    def to_json(self) -> str:
        """The resolved config as a JSON object (stored in every guidance file)."""
        return json.dumps(dataclasses.asdict(self), sort_keys=True)

    @classmethod
    def from_json(cls, text: str) -> MpcConfig:
        """Inverse of ``to_json`` (unknown keys are an error)."""
        data: dict[str, Any] = json.loads(text)
        names = {f.name for f in dataclasses.fields(cls)}
        unknown = sorted(set(data) - names)
        if unknown:
            raise ConfigError(f"MpcConfig: unknown fields {unknown}")
        for field in ("keypoint_position_cost", "keypoint_orientation_cost"):
            if field in data:
                data[field] = tuple(data[field])
        return cls(**data)


def default_mpc_config() -> MpcConfig:
    """A fresh default ``MpcConfig``."""
    return MpcConfig()
