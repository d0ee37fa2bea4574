"""Clip quality figures on hand-built motions with known answers."""

from __future__ import annotations

import json

import jax
import numpy as np
import pytest

from mjx_async.motion.clip import MotionClip
from mjx_async.motion.kinematics import foot_pos_w, g1_kinematic_tree, keypoint_poses_w
from mjx_async.motion.quality import (
    STANCE_HSPEED_MPS,
    ClipQuality,
    clip_quality,
    format_quality,
)

FPS = 50.0
T = 51  # 1 s


@pytest.fixture(scope="module")
def sole_height_m(g1) -> float:
    """Height of the lower foot site above the pelvis origin in the home pose (< 0)."""
    q = np.concatenate([[0.0, 0.0, 0.0, 1.0, 0.0, 0.0, 0.0], g1.default_joint_pos_rad])
    return float(np.asarray(jax.jit(foot_pos_w)(g1_kinematic_tree(), q))[:, 2].min())


def _standing(g1, sole_height_m, *, foot_z=0.0, v_xy=(0.0, 0.0), yaw=0.0, offset=(0, 0)):
    """The home pose, lower foot at ``foot_z``, translating at ``v_xy`` (m/s), facing ``yaw``."""
    t = np.arange(T) / FPS
    root = np.zeros((T, 3))
    root[:, 0] = offset[0] + v_xy[0] * t
    root[:, 1] = offset[1] + v_xy[1] * t
    root[:, 2] = foot_z - sole_height_m
    quat = np.tile([np.cos(yaw / 2), 0.0, 0.0, np.sin(yaw / 2)], (T, 1))
    return MotionClip(
        name="standing",
        fps=FPS,
        root_pos_w=root,
        root_quat_w=quat,
        joint_pos=np.tile(g1.default_joint_pos_rad, (T, 1)),
        source="test:standing",
    )


def test_standing_clip(g1, sole_height_m):
    q = clip_quality(_standing(g1, sole_height_m))
    assert isinstance(q, ClipQuality)
    assert q.num_frames == T and q.fps == FPS and q.duration_s == pytest.approx(1.0)
    assert q.lowest_foot_height_min_m == pytest.approx(0.0, abs=1e-6)
    assert q.lowest_foot_height_max_m == pytest.approx(0.0, abs=1e-6)
    assert q.foot_penetration_m == pytest.approx(0.0, abs=1e-6)
    assert q.foot_slip_m == pytest.approx(0.0, abs=1e-6)
    assert q.stance_fraction == 1.0
    assert q.pelvis_height_min_m == pytest.approx(-sole_height_m)
    assert q.joint_limit_violations == 0 and q.joint_limit_worst_joint == ""
    assert q.joint_limit_max_excess_rad == 0.0


def test_sunken_feet_give_penetration(g1, sole_height_m):
    q = clip_quality(_standing(g1, sole_height_m, foot_z=-0.012))
    assert q.foot_penetration_m == pytest.approx(0.012, abs=1e-5)
    assert q.lowest_foot_height_min_m == pytest.approx(-0.012, abs=1e-5)
    assert q.stance_fraction == 1.0  # stance is relative to the clip's floor level


def test_slow_drift_is_slip_and_fast_sweep_is_not_stance(g1, sole_height_m):
    slow = clip_quality(_standing(g1, sole_height_m, v_xy=(0.06, 0.08)))  # 0.1 m/s
    assert slow.stance_fraction == 1.0
    assert slow.foot_slip_m == pytest.approx(0.1, abs=1e-4)  # 1 s at 0.1 m/s
    assert slow.root_speed_max_mps == pytest.approx(0.1, abs=1e-4)
    fast = clip_quality(_standing(g1, sole_height_m, v_xy=(2 * STANCE_HSPEED_MPS, 0.0)))
    assert fast.stance_fraction == 0.0 and fast.foot_slip_m == 0.0


def test_lifted_frames_raise_the_max_foot_height(g1, sole_height_m):
    clip = _standing(g1, sole_height_m)
    root = clip.root_pos_w.copy()
    root[20:30, 2] += 0.3
    q = clip_quality(clip.replace(root_pos_w=root))
    assert q.lowest_foot_height_max_m == pytest.approx(0.3, abs=1e-5)
    assert q.lowest_foot_height_min_m == pytest.approx(0.0, abs=1e-5)
    assert q.pelvis_height_max_m == pytest.approx(0.3 - sole_height_m)


def test_joint_limit_violations(g1, sole_height_m):
    clip = _standing(g1, sole_height_m)
    joints = clip.joint_pos.copy()
    elbow = g1.joint_names.index("right_elbow_joint")
    joints[[3, 4, 9], elbow] = g1.joint_range_rad[elbow, 1] + np.array([0.02, 0.05, 0.01])
    q = clip_quality(clip.replace(joint_pos=joints))
    assert q.joint_limit_violations == 3
    assert q.joint_limit_max_excess_rad == pytest.approx(0.05)
    assert q.joint_limit_worst_joint == "right_elbow_joint"


def test_keypoint_ranges_in_world_and_heading_frames(g1, sole_height_m):
    base = _standing(g1, sole_height_m, v_xy=(0.05, 0.0))
    turned = _standing(g1, sole_height_m, v_xy=(0.0, 0.05), yaw=np.pi / 2, offset=(3.0, -1.0))
    qa, qb = clip_quality(base), clip_quality(turned)
    # The heading frame removes the root's yaw and horizontal position.
    np.testing.assert_allclose(qb.keypoint_pos_min_heading, qa.keypoint_pos_min_heading, atol=1e-5)
    np.testing.assert_allclose(qb.keypoint_pos_max_heading, qa.keypoint_pos_max_heading, atol=1e-5)
    kp = np.asarray(jax.jit(keypoint_poses_w)(g1_kinematic_tree(), turned.qpos))[..., :3]
    np.testing.assert_allclose(qb.keypoint_pos_min_w, kp.min(axis=0), atol=1e-6)
    np.testing.assert_allclose(qb.keypoint_pos_max_w, kp.max(axis=0), atol=1e-6)
    assert qb.keypoint_pos_min_w.shape == (3, 3)
    head, left, right = qa.keypoint_pos_max_heading
    assert head[2] > 1.0  # the head is above 1 m
    assert left[1] > 0.0 > right[1]  # left hand on the left (+y) in the heading frame
    with pytest.raises(ValueError):
        qa.keypoint_pos_max_w[0, 0] = 1.0  # read-only


def test_format_and_to_dict(g1, sole_height_m):
    q = clip_quality(_standing(g1, sole_height_m, foot_z=-0.01))
    text = format_quality(q)
    assert "standing: 51 frames at 50 Hz" in text
    assert "penetration 1.0 cm" in text and "joint limits: ok" in text
    assert "left_hand" in text
    d = json.loads(json.dumps(q.to_dict()))
    assert d["num_frames"] == T and len(d["keypoint_pos_min_w"]) == 3


def test_joint_speed_spike_and_joints_held_at_a_limit(g1, sole_height_m):
    """A first-frame jump (the glitch of two TWIST2 walks: 0.75 rad in one 30 fps frame)
    shows as the max joint speed at frame 0, flagged; knees clamped at their lower limit
    show as the at-limit fraction. The home pose has neither."""
    clip = _standing(g1, sole_height_m)
    home = clip_quality(clip)
    assert home.joint_speed_max_radps == 0.0 and home.joint_at_limit_fraction == 0.0
    assert home.joint_at_limit_worst_joint == "" and "GLITCH" not in format_quality(home)
    joints = clip.joint_pos.copy()
    hip = g1.joint_names.index("left_hip_pitch_joint")
    joints[0, hip] += 0.4  # frame 0 -> 1 moves 0.4 rad: 20 rad/s at 50 fps
    knee = g1.joint_names.index("right_knee_joint")
    joints[10:30, knee] = g1.joint_range_rad[knee, 0] + 0.005  # 20 of 51 frames
    q = clip_quality(clip.replace(joint_pos=joints))
    assert q.joint_speed_max_radps == pytest.approx(0.4 * FPS, rel=1e-6)
    assert q.joint_speed_worst_joint == "left_hip_pitch_joint" and q.joint_speed_worst_frame == 0
    assert q.joint_at_limit_fraction == pytest.approx(20 / T)
    assert q.joint_at_limit_worst_joint == "right_knee_joint"
    assert q.joint_limit_violations == 0
    text = format_quality(q)
    assert "max joint speed 20.0 rad/s (left_hip_pitch_joint, frame 0)  (GLITCH?)" in text
    assert "of frames, most often right_knee_joint" in text
