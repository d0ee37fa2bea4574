"""MotionBank: shapes, padding, clamping, interpolation, jit and vmap."""

from __future__ import annotations

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from mjx_async import geometry as geo
from mjx_async.errors import MotionError
from mjx_async.motion.bank import FRAME_FIELDS, MotionBank, bank_frame, bank_frame_at_time
from mjx_async.motion.clip import MotionClip
from mjx_async.motion.kinematics import clip_kinematics
from mjx_async.motion.resample import resample


def _clip(g1, name: str, fps: float, num_frames: int, phase: float) -> MotionClip:
    t = np.arange(num_frames) / fps
    yaw = phase + 0.6 * t
    z = np.zeros_like(t)
    return MotionClip(
        name=name,
        fps=fps,
        root_pos_w=np.stack([0.4 * t + phase, 0.1 * t, 0.78 + 0.02 * np.sin(3 * t)], axis=1),
        root_quat_w=np.stack([np.cos(yaw / 2), z, z, np.sin(yaw / 2)], axis=1),
        joint_pos=g1.default_joint_pos_rad + 0.1 * np.sin(2 * t + phase)[:, None],
    )


@pytest.fixture(scope="module")
def clips(g1) -> list[MotionClip]:
    return [
        _clip(g1, "a", 60.0, 61, 0.0),  # 1.0 s -> 51 frames at 50 Hz
        _clip(g1, "b", 30.0, 16, 0.5),  # 0.5 s -> 26 frames
        _clip(g1, "c", 50.0, 40, 1.0),  # 0.78 s -> 40 frames
    ]


@pytest.fixture(scope="module")
def bank(clips) -> MotionBank:
    return MotionBank.from_clips(clips)


def test_shapes_and_static_fields(bank, g1):
    n, t, nb = 3, 51, len(g1.body_names)
    assert bank.num_clips == n and bank.max_frames == t
    assert bank.fps == 50.0 and bank.names == ("a", "b", "c")
    assert bank.lengths.tolist() == [51, 26, 40]
    shapes = {
        "root_pos_w": (n, t, 3),
        "root_quat_w": (n, t, 4),
        "joint_pos": (n, t, 29),
        "joint_vel": (n, t, 29),
        "root_linvel_w": (n, t, 3),
        "root_angvel_w": (n, t, 3),
        "body_pos_w": (n, t, nb, 3),
        "body_quat_w": (n, t, nb, 4),
        "body_linvel_w": (n, t, nb, 3),
        "body_angvel_w": (n, t, nb, 3),
        "keypoint_pose_w": (n, t, 3, 7),
        "foot_pos_w": (n, t, 2, 3),
    }
    assert set(shapes) == set(FRAME_FIELDS)
    for field, shape in shapes.items():
        arr = getattr(bank, field)
        assert isinstance(arr, jax.Array) and arr.shape == shape, field
        assert arr.dtype == jnp.float32
    np.testing.assert_allclose(bank.durations_s, [1.0, 0.5, 0.78], atol=1e-6)
    # Static fields are part of the tree structure, arrays are leaves.
    assert len(jax.tree.leaves(bank)) == 1 + len(FRAME_FIELDS)


def test_contents_match_resampled_clip_kinematics(bank, clips):
    r = resample(clips[1], 50.0)
    k = clip_kinematics(r)
    n = r.num_frames
    np.testing.assert_allclose(bank.root_pos_w[1, :n], r.root_pos_w, atol=1e-6)
    np.testing.assert_allclose(bank.joint_pos[1, :n], r.joint_pos, atol=1e-6)
    np.testing.assert_allclose(bank.keypoint_pose_w[1, :n], k.keypoint_pose_w, atol=1e-6)
    np.testing.assert_allclose(bank.joint_vel[1, :n], k.joint_vel, atol=1e-5)
    np.testing.assert_allclose(bank.root_angvel_w[1, :n], k.root_angvel_w, atol=1e-5)


def test_padding_repeats_the_last_frame(bank):
    for c, length in enumerate(bank.lengths.tolist()):
        for field in FRAME_FIELDS:
            arr = np.asarray(getattr(bank, field)[c])
            np.testing.assert_array_equal(
                arr[length:], np.broadcast_to(arr[length - 1], arr[length:].shape)
            )


def test_bank_frame_clamps_and_jits(bank):
    frame = jax.jit(bank_frame)
    last_b = int(bank.lengths[1]) - 1
    f = frame(bank, 1, 10_000)
    np.testing.assert_array_equal(f.root_pos_w, bank.root_pos_w[1, last_b])
    np.testing.assert_array_equal(frame(bank, 1, -7).joint_pos, bank.joint_pos[1, 0])
    np.testing.assert_array_equal(frame(bank, 2, 5).body_quat_w, bank.body_quat_w[2, 5])
    assert f.keypoint_pose_w.shape == (3, 7) and f.body_pos_w.shape == bank.body_pos_w.shape[2:]


def test_bank_frame_vmaps(bank):
    clip_idx = jnp.array([0, 1, 2, 1, 0])
    frame_idx = jnp.array([0, 25, 39, 40, 60])
    batched = jax.jit(jax.vmap(bank_frame, in_axes=(None, 0, 0)))(bank, clip_idx, frame_idx)
    assert batched.root_pos_w.shape == (5, 3) and batched.keypoint_pose_w.shape == (5, 3, 7)
    want_frames = [0, 25, 39, 25, 50]  # clamped to each clip's last frame
    for i, (c, k) in enumerate(zip(clip_idx.tolist(), want_frames, strict=True)):
        np.testing.assert_array_equal(batched.root_quat_w[i], bank.root_quat_w[c, k])
        np.testing.assert_array_equal(batched.joint_vel[i], bank.joint_vel[c, k])


def test_bank_frame_at_time(bank):
    at_time = jax.jit(jax.vmap(bank_frame_at_time, in_axes=(None, 0, 0)))
    dt = 1.0 / bank.fps
    clip_idx = jnp.array([0, 0, 1, 2, 2])
    t_s = jnp.array([10 * dt, 10.5 * dt, 99.0, -1.0, 7.25 * dt])
    out = at_time(bank, clip_idx, t_s)
    # On a frame: that frame.
    np.testing.assert_allclose(out.root_pos_w[0], bank.root_pos_w[0, 10], atol=1e-6)
    np.testing.assert_allclose(out.body_quat_w[0], bank.body_quat_w[0, 10], atol=1e-6)
    # Half-way: the mean for linear fields, the slerp midpoint for quaternions.
    mid = 0.5 * (bank.joint_pos[0, 10] + bank.joint_pos[0, 11])
    np.testing.assert_allclose(out.joint_pos[1], mid, atol=1e-6)
    q_mid = geo.slerp(bank.root_quat_w[0, 10], bank.root_quat_w[0, 11], 0.5)
    np.testing.assert_allclose(out.root_quat_w[1], q_mid, atol=1e-6)
    np.testing.assert_allclose(np.linalg.norm(out.body_quat_w[1], axis=-1), 1.0, atol=1e-6)
    kp_mid = geo.se3_interpolate(bank.keypoint_pose_w[0, 10], bank.keypoint_pose_w[0, 11], 0.5)
    np.testing.assert_allclose(out.keypoint_pose_w[1], kp_mid, atol=1e-6)
    # Past the end and before the start: clamped.
    np.testing.assert_allclose(out.root_pos_w[2], bank.root_pos_w[1, 25], atol=1e-6)
    np.testing.assert_allclose(out.root_pos_w[3], bank.root_pos_w[2, 0], atol=1e-6)
    a = 0.25
    want = (1 - a) * bank.root_pos_w[2, 7] + a * bank.root_pos_w[2, 8]
    np.testing.assert_allclose(out.root_pos_w[4], want, atol=1e-6)


def test_bank_is_a_jit_argument(bank):
    @jax.jit
    def mean_height(b: MotionBank):
        return jnp.mean(b.root_pos_w[..., 2])

    assert float(mean_height(bank)) == pytest.approx(float(jnp.mean(bank.root_pos_w[..., 2])))


def test_from_clips_rejects_bad_sets(clips):
    with pytest.raises(MotionError, match="at least one clip"):
        MotionBank.from_clips([])
    with pytest.raises(MotionError, match="clip name 'a' appears twice"):
        MotionBank.from_clips([clips[0], clips[0]])


def test_frame_interval_snaps_exact_frame_times() -> None:
    """float32 ``t * fps`` at a whole frame time must give that frame, not the previous."""
    import jax.numpy as jnp

    from mjx_async.motion.bank import frame_interval
    from mjx_async.motion.procedural import generate_clip

    bank = MotionBank.from_clips([generate_clip("reach", 0, 3.0)])
    t = jnp.arange(0, 140, dtype=jnp.float32) * jnp.float32(0.02)  # frames 0..139
    i0, i1, alpha = frame_interval(bank, 0, t)
    np.testing.assert_array_equal(np.asarray(i0), np.arange(140))
    np.testing.assert_array_equal(np.asarray(alpha), 0.0)
    i0, _, alpha = frame_interval(bank, 0, jnp.float32(0.031))
    assert int(i0) == 1 and abs(float(alpha) - 0.55) < 1e-4
    last = int(bank.lengths[0]) - 1
    i0, i1, alpha = frame_interval(bank, 0, jnp.float32(1e3))
    assert int(i0) == int(i1) == last and float(alpha) == 0.0
