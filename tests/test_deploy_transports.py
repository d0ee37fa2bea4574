"""The network plan source (ZeroMQ) and the Unitree SDK2 DDS path (LowCmd / LowState with
a MuJoCo bridge on the other end). Each runs only where its optional package is
installed (``pip install 'mjx-async[deploy]'``) and is skipped, saying why, elsewhere."""

from __future__ import annotations

import json
import time

import numpy as np
import pytest
from deploy_helpers import STUDENT, identity_plan

from mjx_async.deploy.clock import RealClock
from mjx_async.deploy.messages import JointCommand, plan_from_json, plan_to_json
from mjx_async.deploy.policy import load_checked_policy
from mjx_async.deploy.robots import SimRobot, load_sim_robot_model
from mjx_async.deploy.unitree_dds import crc32_words, lowcmd_crc


def test_plan_json_roundtrip() -> None:
    p = identity_plan(20, 1.25, seq=4)
    q = plan_from_json(json.loads(json.dumps(plan_to_json(p))))
    assert not isinstance(q, str)
    np.testing.assert_array_equal(q.plan_bk, p.plan_bk)
    assert q.t_k_s == 1.25 and q.seq == 4
    assert "lacks" in plan_from_json({"plan_bk": []})


def test_unitree_crc() -> None:
    # CRC-32/MPEG-2 check value: the bytes "1234" as one big-endian word
    assert crc32_words(np.array([0x31323334], np.uint32)) == 0xA695C4AA
    motors = [(1, 0.1, 0.0, 0.0, 75.0, 2.0, 0)] * 29 + [(0, 0.0, 0.0, 0.0, 0.0, 0.0, 0)] * 6
    a = lowcmd_crc(0, 5, motors, [0, 0, 0, 0])
    motors[3] = (1, 0.2, 0.0, 0.0, 75.0, 2.0, 0)
    assert lowcmd_crc(0, 5, motors, [0, 0, 0, 0]) != a


def test_zmq_plan_source_receives_and_publishes_state() -> None:
    zmq = pytest.importorskip("zmq", reason="pyzmq not installed (pip install 'mjx-async[deploy]')")
    from mjx_async.deploy.messages import RobotState
    from mjx_async.deploy.sources import ZmqPlanSource

    src = ZmqPlanSource("tcp://127.0.0.1:56011", "tcp://127.0.0.1:56012")
    clock = RealClock()
    src.start(clock)
    ctx = zmq.Context.instance()
    pub = ctx.socket(zmq.PUB)
    pub.connect("tcp://127.0.0.1:56011")
    sub = ctx.socket(zmq.SUB)
    sub.setsockopt(zmq.SUBSCRIBE, b"state")
    sub.setsockopt(zmq.RCVTIMEO, 2000)
    sub.connect("tcp://127.0.0.1:56012")
    try:
        time.sleep(0.3)  # slow joiner
        state = RobotState(0.5, np.zeros(29), np.zeros(29), np.array([1.0, 0, 0, 0]),
                           np.zeros(3), np.zeros(29))  # fmt: skip
        got = None
        for _ in range(20):
            src.on_state(state)
            try:
                got = sub.recv_multipart(zmq.NOBLOCK)
                break
            except zmq.Again:
                time.sleep(0.05)
        assert got is not None and json.loads(got[1])["time_s"] == 0.5
        pub.send(json.dumps(plan_to_json(identity_plan(20, 0.4, seq=9))).encode())
        pub.send(b"not json")
        items = []
        for _ in range(40):
            items += src.poll()
            if len(items) >= 2:
                break
            time.sleep(0.05)
        plans = [p for p, _ in items if not isinstance(p, str)]
        errors = [p for p, _ in items if isinstance(p, str)]
        assert plans and plans[0].seq == 9 and errors and "unreadable" in errors[0]
    finally:
        clock.stop()
        src.stop()
        pub.close(0)
        sub.close(0)


def test_dds_runner_drives_the_mujoco_bridge() -> None:
    pytest.importorskip(
        "cyclonedds", reason="cyclonedds not installed (pip install 'mjx-async[deploy]')"
    )
    from deploy_helpers import ManualSource

    from mjx_async.deploy.runner import Runner, RunnerConfig
    from mjx_async.deploy.safety import SafetyConfig
    from mjx_async.deploy.unitree_dds import DdsMujocoBridge, UnitreeDdsRobot

    g1 = load_sim_robot_model("faithful")
    policy, spec = load_checked_policy(STUDENT, g1.joint_names)
    q0 = g1.default_qpos.copy()
    q0[7 + 15 :] += 0.3  # arms away from the default pose: only DDS commands bring them back
    bridge = DdsMujocoBridge(SimRobot(g1, policy.kp, policy.kd, qpos=q0), domain_id=57)
    bridge.start()
    try:
        robot = UnitreeDdsRobot(g1.joint_names, domain_id=57)
        src = ManualSource()
        cfg = RunnerConfig(realtime=True, duration_s=1.0, safety=SafetyConfig(ramp_s=0.4))
        runner = Runner(policy, spec, robot, src, cfg, g1.joint_range_rad, g1.torque_limit_nm)
        res = runner.run()
        assert res.steps == 51
        assert bridge.commands >= 20 and bridge.bad_crc == 0  # real time on a loaded CI box
        # the ramp brought the bridge's arms to the default pose, through DDS only
        q = bridge.sim.read_state().joint_pos_rad
        arms = slice(15, 29)
        assert np.max(np.abs(q[arms] - policy.default_pose[arms])) < 0.2
        assert res.records.mode[-1] == "wait"
        robot.send(JointCommand(0.0, policy.default_pose, policy.kp, policy.kd, "hold"))
    finally:
        bridge.stop()
