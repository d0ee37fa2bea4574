"""The student observation, built on the robot exactly as ``envs.observations`` builds it.

``ObservationBuilder`` keeps the 25-step history and the cached plan:

* ``reset(prop)``: the env's reset: the proprioception history is ``prop`` repeated, the
  action history zeros;
* ``observe(prop, cache, steps_since_update, index_rate)``: the flat float32 observation
  in the policy's segment order: ``proprio``, ``history`` (proprioception block, then
  action block, oldest first), ``time_index`` (``i_hat / H``, the index progressing at
  ``index_rate``, the pace), ``task_plan`` (``[H, 3, 9]``),
  ``task_error`` (``[3, 6]``), and for ASYNC-CA ``guidance_base`` / ``guidance_joints``;
* ``push(prop, action)``: after the step's action: ``prop`` (the one just observed) and
  the clipped action enter the history, as ``TrackingEnv._advance`` does.

``proprioception(state)`` is ``[q, qdot, omega_b, g_b]`` of a ``RobotState``.
"""

from __future__ import annotations

import dataclasses
import math

import numpy as np

from mjx_async.deploy import geometry as dg
from mjx_async.deploy.messages import Plan, RobotState
from mjx_async.deploy.policy import PolicySpec


def proprioception(state: RobotState) -> np.ndarray:
    """``o_prop = [q, qdot, omega_b, g_b]`` ``[2 J + 6]`` float32."""
    q = np.asarray(state.base_quat_w, np.float64)
    q = q / np.linalg.norm(q)
    return np.concatenate(
        [
            np.asarray(state.joint_pos_rad, np.float32),
            np.asarray(state.joint_vel_radps, np.float32),
            np.asarray(state.base_angvel_b_radps, np.float32),
            dg.projected_gravity(q.astype(np.float32)),
        ]
    ).astype(np.float32)


def time_index(
    steps_since_update: int,
    control_dt_s: float,
    tau_s: float,
    horizon: int,
    index_rate: float = 1.0,
) -> int:
    """``i_hat = floor(index_rate n dt / tau)`` saturated at ``H - 1``.

    The env's arithmetic in float32: ``plan_steps`` (``n`` times the cache's
    ``index_rate``, the pace) into ``mjx_async.planner.time_index`` (with its guard for
    exact multiples). ``index_rate = 1`` is the unpaced index, bit for bit (``n * 1`` is
    exact in float32).

    Args:
      steps_since_update: ``n``, control steps since the plan's ``t_k``.
      control_dt_s / tau_s: control step and waypoint spacing (s).
      horizon: ``H`` waypoints.
      index_rate: plan seconds per robot second (``Plan.index_rate``).
    """
    plan_steps = np.float32(steps_since_update) * np.float32(index_rate)
    raw = math.floor(plan_steps * np.float32(control_dt_s / tau_s) + np.float32(1e-6))
    return int(min(max(raw, 0), horizon - 1))


@dataclasses.dataclass
class PlanFeatures:
    """The observed parts of a cached plan, computed once when it is accepted."""

    plan: Plan
    task_plan: np.ndarray
    task_error: np.ndarray
    guidance_base: np.ndarray | None
    guidance_joints: np.ndarray | None

    @classmethod
    def of(cls, plan: Plan) -> PlanFeatures:
        gb = gq = None
        if plan.guidance_base_bk is not None:
            gb = dg.pose_features(np.asarray(plan.guidance_base_bk, np.float32)).reshape(-1)
        if plan.guidance_q_up_rad is not None:
            gq = np.asarray(plan.guidance_q_up_rad, np.float32).reshape(-1)
        return cls(
            plan=plan,
            task_plan=dg.pose_features(np.asarray(plan.plan_bk, np.float32)).reshape(-1),
            task_error=np.asarray(plan.plan_error, np.float32).reshape(-1),
            guidance_base=gb,
            guidance_joints=gq,
        )


class ObservationBuilder:
    """History, time index and plan features of one policy (see the module docstring)."""

    def __init__(self, spec: PolicySpec, num_joints: int) -> None:
        self.spec = spec
        self.num_joints = num_joints
        self.prop_size = 2 * num_joints + 6
        L = spec.history_len
        self._prop_hist = np.zeros((L, self.prop_size), np.float32)
        self._act_hist = np.zeros((L, num_joints), np.float32)
        self.ready = False

    def reset(self, prop: np.ndarray) -> None:
        self._prop_hist[:] = np.asarray(prop, np.float32)[None]
        self._act_hist[:] = 0.0
        self.ready = True

    def push(self, prop: np.ndarray, action: np.ndarray) -> None:
        self._prop_hist[:-1] = self._prop_hist[1:]
        self._prop_hist[-1] = prop
        self._act_hist[:-1] = self._act_hist[1:]
        self._act_hist[-1] = action

    @property
    def prop_history(self) -> np.ndarray:
        return self._prop_hist.copy()

    @property
    def action_history(self) -> np.ndarray:
        return self._act_hist.copy()

    def observe(
        self,
        prop: np.ndarray,
        feats: PlanFeatures,
        steps_since_update: int,
        index_rate: float = 1.0,
    ) -> np.ndarray:
        """The flat observation ``[O]`` float32 (segments in the policy's order).

        Args:
          prop: ``[2 J + 6]`` proprioception now (``proprioception``).
          feats: the cached plan's features.
          steps_since_update: ``n``, control steps since the plan's ``t_k``.
          index_rate: the time index's rate (the pace; ``time_index``).
        """
        s = self.spec
        parts: list[np.ndarray] = []
        for name in s.segments:
            if name == "proprio":
                parts.append(np.asarray(prop, np.float32))
            elif name == "history":
                parts.append(self._prop_hist.reshape(-1))
                parts.append(self._act_hist.reshape(-1))
            elif name == "time_index":
                i_hat = time_index(
                    steps_since_update, s.control_dt_s, s.tau_s, s.horizon, index_rate
                )
                parts.append(np.array([np.float32(i_hat) / np.float32(s.horizon)], np.float32))
            elif name == "task_plan":
                parts.append(feats.task_plan)
            elif name == "task_error":
                parts.append(feats.task_error)
            elif name == "guidance_base":
                assert feats.guidance_base is not None
                parts.append(feats.guidance_base)
            elif name == "guidance_joints":
                assert feats.guidance_joints is not None
                parts.append(feats.guidance_joints)
        return np.concatenate(parts).astype(np.float32, copy=False)
