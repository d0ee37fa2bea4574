"""A tiny planner for ``mjx-async deploy robot --source zmq``: holds the hands and head
where they are, as a 3-keypoint plan a second, over ZeroMQ.

It subscribes to the runner's robot state (``tcp://ROBOT:5602``, topic ``state``, JSON of
``mjx_async.deploy.messages.state_to_json``), takes the keypoints of the robot's current
joints in its base frame (forward kinematics), and publishes a plan whose
``planner_timing.HORIZON`` waypoints are those keypoints (``tcp://ROBOT:5601``, JSON of
``messages.plan_to_json``), stamped with the state's time: ``t_k_s`` is on the robot's
clock. Replace ``plan_bk`` with your own waypoints (head / left hand / right hand in the
pelvis frame at ``t_k``, ``planner_timing.TAU_S`` apart; the policy's horizon and spacing).

    python examples/deploy_zmq_publisher.py --robot 127.0.0.1
"""

from __future__ import annotations

import argparse
import json
import time

import numpy as np
import zmq

from mjx_async.deploy.kinematics import KeypointKinematics
from mjx_async.deploy.messages import Plan, plan_to_json
from mjx_async.planner_timing import HORIZON, UPDATE_RATE_HZ
from mjx_async.robot import load_g1


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--robot", default="127.0.0.1", help="host of the runner")
    p.add_argument(
        "--update-rate",
        "--rate",
        dest="update_rate_hz",
        type=float,
        default=UPDATE_RATE_HZ,
        help="plans per second (--rate: its old name)",
    )
    p.add_argument("--count", type=int, default=0, help="stop after this many (0: never)")
    args = p.parse_args()
    kin = KeypointKinematics(load_g1())
    ctx = zmq.Context.instance()
    state_sub = ctx.socket(zmq.SUB)
    state_sub.setsockopt(zmq.SUBSCRIBE, b"state")
    state_sub.connect(f"tcp://{args.robot}:5602")
    plan_pub = ctx.socket(zmq.PUB)
    plan_pub.connect(f"tcp://{args.robot}:5601")
    seq = 0
    while args.count == 0 or seq < args.count:
        _, data = state_sub.recv_multipart()
        while state_sub.poll(0):  # keep only the newest state
            _, data = state_sub.recv_multipart()
        state = json.loads(data)
        kp_b = kin.keypoints_b(np.asarray(state["joint_pos_rad"]))  # [3, 7] in the pelvis frame
        plan = Plan(
            t_k_s=state["time_s"],
            plan_bk=np.repeat(kp_b[None], HORIZON, axis=0),  # [H, 3, 7]: stand still
            plan_error=np.zeros((3, 6)),
            seq=seq,
            source="example",
        )
        plan_pub.send(json.dumps(plan_to_json(plan)).encode())
        print(f"plan {seq} at robot time {state['time_s']:.2f} s")
        seq += 1
        time.sleep(1.0 / args.update_rate_hz)


if __name__ == "__main__":
    main()
