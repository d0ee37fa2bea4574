"""The G1 model module: names, ids by name, limits, gains, keypoints, asset folders."""

from __future__ import annotations

import shutil

import mujoco
import numpy as np
import pytest

from mjx_async import robot
from mjx_async.errors import RobotModelError, VersionMismatchError


def test_joint_order_is_the_model_actuator_order(g1):
    names = [g1.model.joint(int(g1.model.actuator_trnid[a, 0])).name for a in range(g1.model.nu)]
    assert tuple(names) == robot.JOINT_NAMES
    assert g1.num_joints == 29
    assert list(g1.actuator_ids) == list(range(29))


def test_physics_model_has_no_meshes_and_all_pairs(g1):
    m = g1.model
    assert m.nmesh == 0
    assert not np.any(m.geom_type == mujoco.mjtGeom.mjGEOM_MESH)
    assert m.npair == 49
    assert m.nq == 36 and m.nv == 35 and m.nu == 29


def test_limits_gains_and_home_pose(g1):
    # Hand-copied from Menagerie's g1_mjx.xml classes.
    knee = robot.JOINT_NAMES.index("left_knee_joint")
    np.testing.assert_allclose(g1.joint_range_rad[knee], [-0.087267, 2.8798])
    assert g1.torque_limit_nm[knee] == pytest.approx(139.0)
    ankle = robot.JOINT_NAMES.index("right_ankle_pitch_joint")
    assert g1.kp[ankle] == pytest.approx(20.0) and g1.kd[ankle] == pytest.approx(2.0)
    assert g1.kp[knee] == pytest.approx(75.0)
    assert g1.default_qpos[2] == pytest.approx(0.783675)
    elbow = robot.JOINT_NAMES.index("left_elbow_joint")
    assert g1.default_joint_pos_rad[elbow] == pytest.approx(1.28)
    lo, hi = g1.joint_range_rad.T
    assert np.all(g1.default_joint_pos_rad >= lo) and np.all(g1.default_joint_pos_rad <= hi)


def test_keypoint_sites_sit_where_documented(g1):
    m = g1.model
    assert [m.body(int(b)).name for b in g1.keypoint_body_ids] == [
        "torso_link",
        "left_wrist_yaw_link",
        "right_wrist_yaw_link",
    ]
    np.testing.assert_allclose(g1.keypoint_offsets_b, [[0, 0, 0.43], [0.08, 0, 0], [0.08, 0, 0]])
    d = mujoco.MjData(m)
    d.qpos[:] = g1.default_qpos
    mujoco.mj_kinematics(m, d)
    head, left, right = d.site_xpos[g1.keypoint_site_ids]
    # Standing: the head is above the hands, the hands are left/right of the pelvis.
    assert head[2] > 1.1 and left[1] > 0.1 and right[1] < -0.1
    np.testing.assert_allclose(head, d.geom_xpos[m.geom("head_collision").id], atol=1e-12)
    feet = d.site_xpos[g1.foot_site_ids]
    assert np.all(np.abs(feet[:, 2]) < 0.01)


def test_asset_dir_with_xml_files_only(tmp_path, monkeypatch):
    src = robot.default_asset_dir()
    for name in ("scene_mjx.xml", "g1_mjx.xml"):
        shutil.copy(src / name, tmp_path / name)
    m = robot.load_physics_model(tmp_path)
    assert m.npair == 49
    monkeypatch.setenv(robot.ASSET_DIR_ENV, str(tmp_path))
    assert robot.resolve_asset_dir() == tmp_path


def test_missing_asset_dir_is_a_clear_error(tmp_path):
    with pytest.raises(RobotModelError, match=r"scene_mjx\.xml"):
        robot.load_physics_model(tmp_path)


def test_render_model_keeps_meshes():
    m = robot.load_render_model()
    assert m.nmesh > 0 and m.npair == 49
    assert m.site("kp_head").id >= 0


def test_version_check(monkeypatch):
    from mjx_async import versions

    versions.check_versions()
    monkeypatch.setattr(versions.metadata, "version", lambda name: "0.0.1")
    with pytest.raises(VersionMismatchError, match=r"mujoco-mjx 0\.0\.1"):
        versions.check_versions()
