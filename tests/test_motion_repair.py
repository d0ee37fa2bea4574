"""``motion.repair``: joint-speed limiting of retargeting jumps, and ``motions import
--max-joint-speed``."""

from __future__ import annotations

import numpy as np
import pytest

from mjx_async.errors import MotionError
from mjx_async.motion.clip import MotionClip, save_clip
from mjx_async.motion.io import import_motions, load_motion_dir
from mjx_async.motion.quality import clip_quality
from mjx_async.motion.repair import limit_joint_speed, repair_clip

FPS = 60.0


def test_a_clip_within_the_limit_is_unchanged() -> None:
    t = np.arange(120) / FPS
    q = np.stack([np.sin(2 * t), 0.5 * np.cos(3 * t)], axis=1)  # at most 2 and 1.5 rad/s
    np.testing.assert_array_equal(limit_joint_speed(q, FPS, 5.0), q)


def test_a_jump_becomes_a_centred_ramp_at_the_limit() -> None:
    q = np.zeros((40, 1))
    q[20:] = 1.2  # 1.2 rad in one frame: 72 rad/s
    out = limit_joint_speed(q, FPS, 12.0)  # 0.2 rad per frame
    speed = np.abs(np.diff(out[:, 0])) * FPS
    assert speed.max() <= 12.0
    # the forward pass ramps over frames 20..25, the backward one over 14..19: their mean
    # moves at half the limit from frame 14 to 25 (both passes step at the jump itself)
    # and matches the clip outside it
    np.testing.assert_allclose(out[:15, 0], 0.0, atol=1e-9)
    np.testing.assert_allclose(out[25:, 0], 1.2, atol=1e-9)
    np.testing.assert_allclose(speed[14:19], 6.0, rtol=1e-6)
    np.testing.assert_allclose(speed[19], 12.0, rtol=1e-6)
    np.testing.assert_allclose(speed[20:25], 6.0, rtol=1e-6)
    np.testing.assert_allclose(out[::-1, 0], 1.2 - out[:, 0], atol=1e-9)  # symmetric


def test_a_first_frame_glitch_no_longer_kicks() -> None:
    """The TWIST2 walk_001 case: frame 0 is 0.75 rad off the rest at 30 fps."""
    q = np.full((30, 1), 0.1)
    q[0] = 0.85
    out = limit_joint_speed(q, 30.0, 10.0)
    assert np.abs(np.diff(out[:, 0])).max() * 30.0 <= 10.0
    # frame 0: the forward pass keeps the glitch, the backward one steps 1/3 rad up to it
    assert out[0, 0] == pytest.approx((0.85 + 0.1 + 1 / 3) / 2)
    np.testing.assert_allclose(out[4:, 0], 0.1, atol=1e-9)


@pytest.mark.parametrize("bad", [0.0, -3.0, float("nan"), float("inf"), True, "10"])
def test_a_bad_limit_is_a_clear_error(bad: object) -> None:
    with pytest.raises(MotionError, match="max joint speed must be a finite number > 0"):
        limit_joint_speed(np.zeros((3, 2)), FPS, bad)  # type: ignore[arg-type]


def _jumping_clip(g1) -> MotionClip:
    n = 60
    joints = np.tile(g1.default_joint_pos_rad, (n, 1))
    elbow = g1.joint_names.index("left_elbow_joint")
    joints[30:, elbow] += 1.0  # an IK flip: 60 rad/s
    root = np.tile([0.0, 0.0, 0.78], (n, 1))
    quat = np.tile([1.0, 0.0, 0.0, 0.0], (n, 1))
    return MotionClip(name="flip", fps=FPS, root_pos_w=root, root_quat_w=quat, joint_pos=joints)


def test_repair_clip_and_import_limit_the_quality_figure(g1, tmp_path) -> None:
    clip = _jumping_clip(g1)
    assert clip_quality(clip).joint_speed_max_radps == pytest.approx(60.0)
    fixed = repair_clip(clip, 15.0)
    assert clip_quality(fixed).joint_speed_max_radps <= 15.0
    assert fixed.metadata["repair_max_joint_speed_radps"] == "15"
    # 0.25 rad per frame: frames 30-32 of the forward ramp, 27-29 of the backward one
    assert int(fixed.metadata["repair_frames_changed"]) == 6
    np.testing.assert_array_equal(fixed.root_pos_w, clip.root_pos_w)
    src = save_clip(clip, tmp_path / "src" / "flip.npz")
    import_motions([src], tmp_path / "out", max_joint_speed_radps=15.0)
    (loaded,) = load_motion_dir(tmp_path / "out")
    assert clip_quality(loaded).joint_speed_max_radps <= 15.0 + 1e-6
    with pytest.raises(MotionError, match="max joint speed"):
        import_motions([src], tmp_path / "none", max_joint_speed_radps=-1.0)
    assert not (tmp_path / "none").exists()


def test_import_cli_option(g1, tmp_path, capsys) -> None:
    from mjx_async.cli import main

    src = save_clip(_jumping_clip(g1), tmp_path / "src" / "flip.npz")
    assert main(["motions", "import", str(src), "--out", str(tmp_path / "o"),
                 "--max-joint-speed", "20"]) == 0  # fmt: skip
    (loaded,) = load_motion_dir(tmp_path / "o")
    assert loaded.metadata["repair_max_joint_speed_radps"] == "20"
