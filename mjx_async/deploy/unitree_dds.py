"""Unitree SDK2 over DDS: the G1's ``rt/lowcmd`` / ``rt/lowstate``, and a MuJoCo bridge
that plays the robot on the other end, so sim-to-sim runs the hardware code path.

Needs ``cyclonedds`` (``pip install 'mjx-async[deploy]'``: cyclonedds 11.0.1 has Python
3.11 wheels). Unitree's own Python SDK (``unitree-sdk2`` 1.0.1 on PyPI) pins
``cyclonedds==0.10.2`` (no 3.11 wheel, no build without the CycloneDDS C library) and its
``unitree_sdk2py/__init__.py`` imports a ``b2`` package the wheel does not ship, so it
does not import at all; this module therefore declares the ``unitree_hg`` message types
itself, field for field and with the same type names as Unitree's IDL (``LowCmd_`` with
35 ``MotorCmd_``, ``LowState_`` with ``IMUState_`` and 35 ``MotorState_``), and computes
the message CRC (CRC-32, polynomial 0x04C11DB7, over the little-endian packed message as
32-bit words, the ``crc`` word excluded) as Unitree's firmware expects it.

Joint ``i`` of ``robot.JOINT_NAMES`` is motor ``i`` (the G1 29-DoF order); motors 29-34
are left unused (mode 0). Commands use ``mode_pr = 0`` (pitch / roll ankle mode) and the
``mode_machine`` the robot reports.

Not tried on a real G1 here (no robot): the types and CRC follow Unitree's published
definitions, and the DDS round trip is tested between this module and the bridge.
"""

from __future__ import annotations

import struct
import threading
import time
from typing import Any

import numpy as np

from mjx_async.deploy.clock import Clock
from mjx_async.deploy.messages import JointCommand, RobotState
from mjx_async.deploy.robots import RobotInterface, SimRobot
from mjx_async.errors import DeployError

TOPIC_LOWCMD = "rt/lowcmd"
TOPIC_LOWSTATE = "rt/lowstate"
NUM_MOTORS = 35
_LOWCMD_FMT = "<2B2x" + "B3x5fI" * NUM_MOTORS + "5I"  # 1004 bytes, the crc last


def crc32_words(words: np.ndarray) -> int:
    """Unitree's CRC-32 of ``uint32`` words (MSB first, polynomial 0x04C11DB7, init ~0)."""
    crc = 0xFFFFFFFF
    poly = 0x04C11DB7
    for w in np.asarray(words, np.uint32).tolist():
        for bit in range(31, -1, -1):
            top = crc & 0x80000000
            crc = (crc << 1) & 0xFFFFFFFF
            if top:
                crc ^= poly
            if (w >> bit) & 1:
                crc ^= poly
    return crc


def lowcmd_crc(mode_pr: int, mode_machine: int, motors: list[tuple], reserve: list[int]) -> int:
    """CRC of a ``LowCmd_`` given ``motors = [(mode, q, dq, tau, kp, kd, reserve), ...]``."""
    flat: list[Any] = [mode_pr, mode_machine]
    for m in motors:
        flat.extend(m)
    flat.extend(reserve)
    flat.append(0)
    raw = struct.pack(_LOWCMD_FMT, *flat)
    words = np.frombuffer(raw, "<u4")[:-1]
    return crc32_words(words)


def _types() -> Any:
    """The ``unitree_hg`` IDL module (``mjx_async.deploy.unitree_hg``; needs cyclonedds)."""
    try:
        from mjx_async.deploy import unitree_hg
    except ImportError as e:
        raise DeployError(
            "the Unitree DDS interface needs cyclonedds: pip install 'mjx-async[deploy]'"
        ) from e
    return unitree_hg


def make_lowcmd(cmd: JointCommand, mode_machine: int, num_joints: int) -> Any:
    """A ``LowCmd_`` of a ``JointCommand`` (motors past ``num_joints`` off), with its CRC."""
    T = _types()
    motors = []
    for i in range(NUM_MOTORS):
        if i < num_joints:
            q, kp, kd = float(cmd.q_target_rad[i]), float(cmd.kp[i]), float(cmd.kd[i])
            motors.append((1, q, 0.0, 0.0, kp, kd, 0))
        else:
            motors.append((0, 0.0, 0.0, 0.0, 0.0, 0.0, 0))
    f32 = [tuple(struct.unpack("<B5fI", struct.pack("<B5fI", *m))) for m in motors]
    crc = lowcmd_crc(0, mode_machine, f32, [0, 0, 0, 0])
    return T.LowCmd_(
        mode_pr=0,
        mode_machine=mode_machine,
        motor_cmd=[T.MotorCmd_(*m) for m in f32],
        reserve=[0, 0, 0, 0],
        crc=crc,
    )


def _participant(domain_id: int, network_interface: str | None) -> Any:
    from cyclonedds.domain import Domain, DomainParticipant

    if network_interface:
        xml = (
            "<CycloneDDS><Domain><General><Interfaces>"
            f'<NetworkInterface name="{network_interface}" priority="default" multicast="default"/>'
            "</Interfaces></General></Domain></CycloneDDS>"
        )
        Domain(domain_id, xml)
    return DomainParticipant(domain_id)


class UnitreeDdsRobot(RobotInterface):
    """The G1 over Unitree SDK2 DDS (``rt/lowstate`` in, ``rt/lowcmd`` out).

    State times are the runner's clock at reception (``bind_clock``); a reading whose
    ``tick`` has not changed keeps its time, so the runner's stale-state watchdog sees it.

    Args:
      joint_names: the 29 joints (motor order).
      domain_id: DDS domain (0 on the robot's network).
      network_interface: e.g. ``eth0`` (the robot's network), or ``None`` for the default.
      wait_s: how long the constructor waits for the first ``rt/lowstate``.
    """

    def __init__(
        self,
        joint_names: tuple[str, ...],
        domain_id: int = 0,
        network_interface: str | None = None,
        wait_s: float = 5.0,
    ) -> None:
        T = _types()
        from cyclonedds.pub import DataWriter
        from cyclonedds.sub import DataReader
        from cyclonedds.topic import Topic

        self.joint_names = tuple(joint_names)
        self.J = len(joint_names)
        self._dp = _participant(domain_id, network_interface)
        self._reader = DataReader(self._dp, Topic(self._dp, TOPIC_LOWSTATE, T.LowState_))
        self._writer = DataWriter(self._dp, Topic(self._dp, TOPIC_LOWCMD, T.LowCmd_))
        self._clock: Clock | None = None
        self._t0 = time.monotonic()
        self._last: Any = None
        self._last_tick: int | None = None
        self._last_time = 0.0
        deadline = time.monotonic() + wait_s
        while self._poll() is None:
            if time.monotonic() > deadline:
                raise DeployError(
                    f"no {TOPIC_LOWSTATE} on DDS domain {domain_id} (interface "
                    f"{network_interface or 'default'}) within {wait_s} s: is the robot on and "
                    "in low-level mode, and the interface right?"
                )
            time.sleep(0.01)

    def bind_clock(self, clock: Clock) -> None:
        self._clock = clock

    def _now(self) -> float:
        return self._clock.now() if self._clock is not None else time.monotonic() - self._t0

    def _poll(self) -> Any:
        for s in self._reader.take(N=16):
            self._last = s
        return self._last

    def read_state(self) -> RobotState:
        s = self._poll()
        if s.tick != self._last_tick:
            self._last_tick = s.tick
            self._last_time = self._now()
        m = s.motor_state[: self.J]
        return RobotState(
            time_s=self._last_time,
            joint_pos_rad=np.array([x.q for x in m], np.float64),
            joint_vel_radps=np.array([x.dq for x in m], np.float64),
            base_quat_w=np.array(s.imu_state.quaternion, np.float64),
            base_angvel_b_radps=np.array(s.imu_state.gyroscope, np.float64),
            joint_torque_nm=np.array([x.tau_est for x in m], np.float64),
        )

    def send(self, cmd: JointCommand) -> None:
        if not np.all(np.isfinite(cmd.q_target_rad)):
            raise DeployError("UnitreeDdsRobot.send: a non-finite joint target")
        mm = int(self._last.mode_machine) if self._last is not None else 0
        self._writer.write(make_lowcmd(cmd, mm, self.J))


class DdsMujocoBridge:
    """Plays the G1 on the other end of DDS: a C MuJoCo ``SimRobot`` stepped in real time
    in its own thread, publishing ``rt/lowstate`` every ``publish_every`` physics steps and
    applying each ``rt/lowcmd`` (targets and gains of motors in mode 1; CRC checked)."""

    def __init__(
        self, sim: SimRobot, domain_id: int = 0, network_interface: str | None = None
    ) -> None:
        T = _types()
        from cyclonedds.pub import DataWriter
        from cyclonedds.sub import DataReader
        from cyclonedds.topic import Topic

        self.sim = sim
        self._dp = _participant(domain_id, network_interface)
        self._reader = DataReader(self._dp, Topic(self._dp, TOPIC_LOWCMD, T.LowCmd_))
        self._writer = DataWriter(self._dp, Topic(self._dp, TOPIC_LOWSTATE, T.LowState_))
        self._stop = threading.Event()
        self._thread = threading.Thread(target=self._main, name="dds-bridge", daemon=True)
        self.commands = 0
        self.bad_crc = 0
        self.tick = 0

    def start(self) -> None:
        self._thread.start()

    def stop(self) -> None:
        self._stop.set()
        self._thread.join(timeout=2.0)

    def _apply(self, c: Any) -> None:
        motors = [(m.mode, m.q, m.dq, m.tau, m.kp, m.kd, m.reserve) for m in c.motor_cmd]
        if lowcmd_crc(c.mode_pr, c.mode_machine, motors, list(c.reserve)) != c.crc:
            self.bad_crc += 1
            return
        J = self.sim.robot.num_joints
        q = np.array([m.q for m in c.motor_cmd[:J]], np.float64)
        kp = np.array([m.kp for m in c.motor_cmd[:J]], np.float64)
        kd = np.array([m.kd for m in c.motor_cmd[:J]], np.float64)
        a = self.sim.robot.actuator_ids
        self.sim.model.actuator_gainprm[a, 0] = kp
        self.sim.model.actuator_biasprm[a, 1] = -kp
        self.sim.model.actuator_biasprm[a, 2] = -kd
        self.sim.send(JointCommand(0.0, q, kp, kd, "dds"))
        self.commands += 1

    def _state_msg(self) -> Any:
        T = _types()
        s = self.sim.read_state()
        J = len(s.joint_pos_rad)
        motors = []
        for i in range(NUM_MOTORS):
            q = float(s.joint_pos_rad[i]) if i < J else 0.0
            dq = float(s.joint_vel_radps[i]) if i < J else 0.0
            tau = float(s.joint_torque_nm[i]) if i < J else 0.0
            motors.append(T.MotorState_(1, q, dq, 0.0, tau, [0, 0], 0.0, [0, 0], 0, [0] * 4))
        imu = T.IMUState_(
            [float(x) for x in s.base_quat_w],
            [float(x) for x in s.base_angvel_b_radps],
            [0.0, 0.0, 9.81],
            [0.0, 0.0, 0.0],
            0,
        )
        return T.LowState_([0, 0], 0, 0, self.tick, imu, motors, [0] * 40, [0] * 4, 0)

    def _main(self) -> None:
        dt = self.sim.physics_dt_s
        t0 = time.monotonic()
        n = 0
        while not self._stop.is_set():
            for c in self._reader.take(N=16):
                self._apply(c)
            n += 1
            self.sim.advance_to(n * dt)
            self.tick += 1
            self._writer.write(self._state_msg())
            wait = t0 + n * dt - time.monotonic()
            if wait > 0:
                time.sleep(wait)
