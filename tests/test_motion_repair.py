"""``motion.repair``: joint-speed limiting of retargeting jumps, trimming of a capture's
glitched first frames, and ``motions import --max-joint-speed / --trim-start-glitches``."""

from __future__ import annotations

import numpy as np
import pytest

from mjx_async.errors import MotionError
from mjx_async.motion.clip import MotionClip, save_clip
from mjx_async.motion.io import import_motions, load_motion_dir
from mjx_async.motion.quality import clip_quality
from mjx_async.motion.repair import (
    limit_joint_speed,
    repair_clip,
    start_glitch_frames,
    trim_start_glitches,
)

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


def _walk(g1, n: int = 90, fps: float = 30.0, speed_mps: float = 0.05) -> MotionClip:
    """A slow walk along x: the root moves ``speed_mps``, one hip swings gently."""
    t = np.arange(n) / fps
    joints = np.tile(g1.default_joint_pos_rad, (n, 1))
    hip = g1.joint_names.index("left_hip_pitch_joint")
    joints[:, hip] += 0.1 * np.sin(2.0 * t)  # at most 0.2 rad/s
    root = np.stack([speed_mps * t, np.zeros(n), np.full(n, 0.78)], axis=1)
    quat = np.tile([1.0, 0.0, 0.0, 0.0], (n, 1))
    return MotionClip(name="walk", fps=fps, root_pos_w=root, root_quat_w=quat, joint_pos=joints)


def _with_glitch(clip: MotionClip, frames: int, root_jump_m: float, joint_jump_rad: float):
    root, joints = clip.root_pos_w.copy(), clip.joint_pos.copy()
    root[:frames, 0] -= root_jump_m * np.arange(frames, 0, -1)
    joints[:frames, 0] += joint_jump_rad
    return clip.replace(name="glitchy", root_pos_w=root, joint_pos=joints)


def test_a_first_frame_off_the_motion_is_counted_and_dropped(g1) -> None:
    """TWIST2 walk_001: frame 0 is 3.2 cm and 0.75 rad from frame 1 at 30 fps."""
    clean = _walk(g1)
    assert start_glitch_frames(clean) == 0
    assert clip_quality(clean).start_glitch_frames == 0
    bad = _with_glitch(clean, 1, 0.032, 0.75)
    assert start_glitch_frames(bad) == 1
    assert clip_quality(bad).start_glitch_frames == 1
    fixed = trim_start_glitches(bad)
    assert fixed.num_frames == clean.num_frames - 1
    np.testing.assert_array_equal(fixed.root_pos_w, bad.root_pos_w[1:])
    np.testing.assert_array_equal(fixed.joint_pos, bad.joint_pos[1:])
    np.testing.assert_array_equal(fixed.root_quat_w, bad.root_quat_w[1:])
    assert fixed.metadata["repair_start_frames_dropped"] == "1"
    assert start_glitch_frames(fixed) == 0
    # root alone (1.3 cm at 30 fps = 0.39 m/s, as walk_002) or joints alone both count
    assert start_glitch_frames(_with_glitch(clean, 1, 0.013, 0.0)) == 1
    assert start_glitch_frames(_with_glitch(clean, 1, 0.0, 0.3)) == 1
    # under the floors (0.3 m/s, 6 rad/s) nothing counts, however still the rest is
    assert start_glitch_frames(_with_glitch(clean, 1, 0.008, 0.15)) == 0


def test_two_glitched_frames_and_a_clip_that_starts_moving(g1) -> None:
    clean = _walk(g1)
    assert start_glitch_frames(_with_glitch(clean, 2, 0.5, 0.0)) == 2
    assert trim_start_glitches(_with_glitch(clean, 2, 0.5, 0.0)).num_frames == 88
    # a walk at 1.2 m/s from its first frame: every step is fast, none stands out
    running = _walk(g1, speed_mps=1.2)
    assert start_glitch_frames(running) == 0
    assert trim_start_glitches(running).num_frames == running.num_frames


def test_a_start_that_never_settles_is_a_clear_error(g1) -> None:
    clean = _walk(g1)
    root = clean.root_pos_w.copy()
    # steps of 50, 10, 2, 0.4, 0.08 and 0.04 m into the walk: each far above the frames
    # after it, so the count runs into its limit of 5
    steps = np.array([50.0, 10.0, 2.0, 0.4, 0.08, 0.04])
    root[:6, 0] -= np.cumsum(steps[::-1])[::-1]
    assert start_glitch_frames(clean.replace(root_pos_w=root), max_frames=9) == 6
    with pytest.raises(MotionError, match="clip 'shaky': its first 5 frames all jump"):
        trim_start_glitches(clean.replace(name="shaky", root_pos_w=root))


def test_import_trims_start_glitches_before_the_speed_limit(g1, tmp_path, capsys) -> None:
    from mjx_async.cli import main

    bad = _with_glitch(_walk(g1), 1, 0.032, 0.75)
    src = save_clip(bad, tmp_path / "src" / "glitchy.npz")
    import_motions([src], tmp_path / "kept")
    (kept,) = load_motion_dir(tmp_path / "kept")
    assert kept.num_frames == bad.num_frames and "repair_start_frames_dropped" not in kept.metadata
    assert main(["motions", "import", str(src), "--out", str(tmp_path / "o"),
                 "--trim-start-glitches", "--max-joint-speed", "5"]) == 0  # fmt: skip
    (loaded,) = load_motion_dir(tmp_path / "o")
    assert loaded.metadata["repair_start_frames_dropped"] == "1"
    # nothing left to ramp: the glitch went before the limiter ran
    assert loaded.metadata["repair_frames_changed"] == "0"
    np.testing.assert_allclose(loaded.joint_pos, bad.joint_pos[1:], atol=1e-6)
    assert main(["motions", "info", str(src)]) == 0
    assert "start glitch: the first 1 frame(s) jump" in capsys.readouterr().out


def test_real_twist2_walks_start_glitches(shared_motions) -> None:
    from mjx_async.motion.io import load_motion

    counts = {
        p.stem: start_glitch_frames(load_motion(p))
        for p in sorted((shared_motions / "twist2_walk").glob("*.pkl"))
    }
    assert counts == {"walk_001": 1, "walk_002": 1, "walk_003": 0, "walk_004": 3, "walk_005": 1}
    for p in sorted((shared_motions / "g1_moves").glob("*.csv"))[:4]:
        assert start_glitch_frames(load_motion(p, fps=60.0)) == 0, p.name
