"""C MuJoCo forward kinematics of the G1 keypoints (NumPy out, float64).

The keypoint pose is the env's: position ``site_xpos`` of the ``kp_*`` site, orientation
``xquat[parent body] * site_quat`` (``TrackingEnv.robot_state``). Each instance owns its
``MjData``: give every thread its own.
"""

from __future__ import annotations

import mujoco
import numpy as np

from mjx_async import geometry_np as gnp
from mjx_async.robot import G1


class KeypointKinematics:
    """``keypoints_w(base_pose_w, q)`` -> ``[3, 7]`` on the model of ``robot``."""

    def __init__(self, robot: G1) -> None:
        self.robot = robot
        self.model = robot.model
        self.data = mujoco.MjData(self.model)
        self._site_quat = self.model.site_quat[robot.keypoint_site_ids].copy()

    def keypoints_w(self, base_pose_w: np.ndarray, joint_pos_rad: np.ndarray) -> np.ndarray:
        d = self.data
        d.qpos[:7] = base_pose_w
        d.qpos[self.robot.joint_qpos_adr] = joint_pos_rad
        mujoco.mj_kinematics(self.model, d)
        return self.from_data(d)

    def from_data(self, d: mujoco.MjData) -> np.ndarray:
        """Keypoints of an ``MjData`` whose kinematics are current."""
        r = self.robot
        pos = d.site_xpos[r.keypoint_site_ids]
        quat = gnp.quat_mul(d.xquat[r.keypoint_body_ids], self._site_quat)
        return np.concatenate([pos, quat], axis=-1)

    def keypoints_b(self, joint_pos_rad: np.ndarray) -> np.ndarray:
        """Keypoints in the pelvis frame (the base at the identity)."""
        return self.keypoints_w(np.array([0.0, 0, 0, 1, 0, 0, 0]), joint_pos_rad)
