"""Robot interfaces: what the runner reads and commands, pluggable.

``RobotInterface``: ``read_state()`` -> ``RobotState``, ``send(JointCommand)``,
``advance_to(t_s)`` (a simulated robot steps its physics up to the runner's clock; a real
robot ignores it), ``close()``.

``SimRobot`` is the in-process C MuJoCo robot: the G1 scene of a physics preset
(``faithful``: the Menagerie scene as shipped, all 49 contact pairs, 250 Hz physics;
``fast``: the training preset, 200 Hz), its position actuators set to the export's
``kp`` / ``kd`` (MuJoCo applies ``kp (q_target - q) - kd qd``, clipped to the actuator
force range, at every physics step). Unitree SDK2 over DDS is ``unitree_dds``.
"""

from __future__ import annotations

import dataclasses
from typing import Any

import mujoco
import numpy as np

from mjx_async.deploy.kinematics import KeypointKinematics
from mjx_async.deploy.messages import JointCommand, RobotState
from mjx_async.errors import DeployError
from mjx_async.robot import G1


class RobotInterface:
    """What the runner needs of a robot (see the module docstring)."""

    joint_names: tuple[str, ...] = ()

    def read_state(self) -> RobotState:
        raise NotImplementedError

    def send(self, cmd: JointCommand) -> None:
        raise NotImplementedError

    def advance_to(self, t_s: float) -> None:
        """Simulated robots step their physics to ``t_s``; real ones ignore it."""

    def bind_clock(self, clock: Any) -> None:
        """The runner's clock (a robot that stamps its readings itself uses it)."""

    def close(self) -> None:
        """Release the robot (a real one is left damping or in its own safe mode)."""


def load_sim_robot_model(preset: str = "faithful") -> G1:
    """The ``G1`` constants on the C MuJoCo model of a physics preset."""
    from mjx_async.envs.physics import load_robot, physics_preset

    return load_robot(physics_preset(preset))


class SimRobot(RobotInterface):
    """The in-process C MuJoCo G1 (see the module docstring).

    Args:
      robot: the ``G1`` constants of the physics model (``load_sim_robot_model``).
      kp / kd: [J] PD gains of the policy export (the actuators are set to them).
      qpos / qvel: initial state (default: the model's ``home`` keyframe at rest).
      record_qpos: keep the full ``qpos`` at every ``read_state`` in ``qpos_log`` (one per
        control step: for rendering a run).
    """

    def __init__(
        self,
        robot: G1,
        kp: np.ndarray,
        kd: np.ndarray,
        qpos: np.ndarray | None = None,
        qvel: np.ndarray | None = None,
        record_qpos: bool = False,
    ) -> None:
        self.robot = robot
        self.qpos_log: list[np.ndarray] | None = [] if record_qpos else None
        self.model = robot.model  # a private copy: gains are edited below
        self.model = _copy_model(robot.model)
        self.joint_names = robot.joint_names
        a = robot.actuator_ids
        kp = np.asarray(kp, np.float64)
        kd = np.asarray(kd, np.float64)
        if kp.shape != (robot.num_joints,) or kd.shape != (robot.num_joints,):
            raise DeployError(
                f"SimRobot: kp {kp.shape} / kd {kd.shape} must be [{robot.num_joints}]"
            )
        self.model.actuator_gainprm[a, 0] = kp
        self.model.actuator_biasprm[a, 1] = -kp
        self.model.actuator_biasprm[a, 2] = -kd
        self.data = mujoco.MjData(self.model)
        self.data.qpos[:] = robot.default_qpos if qpos is None else qpos
        if qvel is not None:
            self.data.qvel[:] = qvel
        self.data.ctrl[a] = self.data.qpos[robot.joint_qpos_adr]
        mujoco.mj_forward(self.model, self.data)
        self.time_s = 0.0
        self.physics_dt_s = float(self.model.opt.timestep)
        self.kin = KeypointKinematics(robot)
        self.last_cmd: JointCommand | None = None
        self.steps = 0

    def read_state(self) -> RobotState:
        d, r = self.data, self.robot
        if self.qpos_log is not None:
            self.qpos_log.append(d.qpos.copy())
        return RobotState(
            time_s=self.time_s,
            joint_pos_rad=d.qpos[r.joint_qpos_adr].copy(),
            joint_vel_radps=d.qvel[r.joint_dof_adr].copy(),
            base_quat_w=d.qpos[3:7].copy(),
            base_angvel_b_radps=d.qvel[3:6].copy(),
            joint_torque_nm=d.actuator_force[r.actuator_ids].copy(),
            base_pos_w=d.qpos[:3].copy(),
            base_linvel_w=d.qvel[:3].copy(),
        )

    def keypoints_w(self) -> np.ndarray:
        """[3, 7] robot keypoints in the world (simulation only: metrics)."""
        return self.kin.from_data(self.data)

    def send(self, cmd: JointCommand) -> None:
        q = np.asarray(cmd.q_target_rad, np.float64)
        if not np.all(np.isfinite(q)):
            raise DeployError("SimRobot.send: a non-finite joint target reached the robot")
        self.data.ctrl[self.robot.actuator_ids] = q
        self.last_cmd = cmd

    def advance_to(self, t_s: float) -> None:
        n = round((t_s - self.time_s) / self.physics_dt_s)
        for _ in range(max(n, 0)):
            mujoco.mj_step(self.model, self.data)
        self.steps += max(n, 0)
        self.time_s = self.steps * self.physics_dt_s
        if n > 0:
            mujoco.mj_kinematics(self.model, self.data)

    def set_state(self, qpos: np.ndarray, qvel: np.ndarray) -> None:
        self.data.qpos[:] = qpos
        self.data.qvel[:] = qvel
        mujoco.mj_forward(self.model, self.data)


def _copy_model(model: mujoco.MjModel) -> mujoco.MjModel:
    import copy

    return copy.copy(model)


@dataclasses.dataclass(frozen=True)
class StateFault:
    """A fault a test can inject into a robot's readings (stale or NaN state)."""

    freeze_after_s: float | None = None
    nan_after_s: float | None = None


class FaultyRobot(RobotInterface):
    """Wraps a robot and corrupts its readings after a time (tests of the watchdog)."""

    def __init__(self, inner: RobotInterface, fault: StateFault) -> None:
        self.inner = inner
        self.fault = fault
        self.joint_names = inner.joint_names
        self._frozen: RobotState | None = None

    def read_state(self) -> RobotState:
        s = self.inner.read_state()
        f = self.fault
        if f.freeze_after_s is not None and s.time_s >= f.freeze_after_s:
            if self._frozen is None:
                self._frozen = s
            return self._frozen
        if f.nan_after_s is not None and s.time_s >= f.nan_after_s:
            return dataclasses.replace(s, joint_vel_radps=np.full_like(s.joint_vel_radps, np.nan))
        return s

    def send(self, cmd: JointCommand) -> None:
        self.inner.send(cmd)

    def advance_to(self, t_s: float) -> None:
        self.inner.advance_to(t_s)

    def close(self) -> None:
        self.inner.close()

    def __getattr__(self, name: str):
        return getattr(self.inner, name)
