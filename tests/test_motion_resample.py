"""Resampling: exact on an analytic motion (linear root and joints, constant yaw rate)."""

from __future__ import annotations

import numpy as np
import pytest

from mjx_async.errors import MotionError
from mjx_async.motion.clip import MotionClip
from mjx_async.motion.resample import resample, sample_times_s

V_MPS = np.array([0.5, -0.2, 0.05])
OMEGA_RADPS = 0.9
JOINT_RATE_RADPS = 0.05


def _analytic(g1, fps: float, num_frames: int) -> MotionClip:
    """Root moving at constant velocity, turning at a constant yaw rate; joints ramping."""
    t = np.arange(num_frames) / fps
    yaw = -0.4 + OMEGA_RADPS * t
    zeros = np.zeros_like(t)
    return MotionClip(
        name="analytic",
        fps=fps,
        root_pos_w=np.array([1.0, 2.0, 0.75]) + t[:, None] * V_MPS,
        root_quat_w=np.stack([np.cos(yaw / 2), zeros, zeros, np.sin(yaw / 2)], axis=1),
        joint_pos=g1.default_joint_pos_rad + JOINT_RATE_RADPS * t[:, None],
        source="test:analytic",
    )


def _yaw(q: np.ndarray) -> np.ndarray:
    return 2.0 * np.arctan2(q[:, 3], q[:, 0])


@pytest.mark.parametrize(("src_fps", "num_frames"), [(60.0, 61), (60.0, 60), (30.0, 37)])
def test_resample_analytic_motion(g1, src_fps, num_frames):
    clip = _analytic(g1, src_fps, num_frames)
    out = resample(clip, fps=50.0)
    assert out.fps == 50.0
    want_n = int(np.floor(clip.duration_s * 50.0 + 1e-9)) + 1
    assert out.num_frames == want_n
    t = np.arange(want_n) / 50.0
    assert t[-1] <= clip.duration_s + 1e-12  # last frame at or before the end
    assert clip.duration_s - t[-1] < 1.0 / 50.0
    np.testing.assert_allclose(out.root_pos_w, [1.0, 2.0, 0.75] + t[:, None] * V_MPS, atol=1e-12)
    np.testing.assert_allclose(
        out.joint_pos, g1.default_joint_pos_rad + JOINT_RATE_RADPS * t[:, None], atol=1e-12
    )
    np.testing.assert_allclose(_yaw(out.root_quat_w), -0.4 + OMEGA_RADPS * t, atol=1e-6)
    np.testing.assert_allclose(out.root_quat_w[:, 1:3], 0.0, atol=1e-7)
    # Same start time: the first frame is the source's first frame.
    np.testing.assert_array_equal(out.root_pos_w[0], clip.root_pos_w[0])
    np.testing.assert_array_equal(out.root_quat_w[0], clip.root_quat_w[0])
    assert out.metadata["source_fps"] == repr(src_fps)
    assert out.name == clip.name and out.source == clip.source


def test_sample_times_include_an_exact_end():
    # 1.0 s at 50 Hz: 51 samples, the last exactly at the end despite rounding.
    times = sample_times_s(60 / 60.0, 50.0)
    assert len(times) == 51 and times[-1] == pytest.approx(1.0)
    assert len(sample_times_s(0.999, 50.0)) == 50


def test_resample_is_idempotent(g1):
    once = resample(_analytic(g1, 60.0, 61), fps=50.0)
    twice = resample(once, fps=50.0)
    np.testing.assert_array_equal(twice.root_pos_w, once.root_pos_w)
    np.testing.assert_array_equal(twice.joint_pos, once.joint_pos)
    # MotionClip renormalizes quaternions, which may move them by an ulp.
    np.testing.assert_allclose(twice.root_quat_w, once.root_quat_w, atol=1e-15, rtol=0)
    assert twice.metadata["source_fps"] == repr(60.0)  # the original rate is kept


def test_resample_to_own_rate_copies_frames(g1):
    clip = _analytic(g1, 50.0, 30)
    out = resample(clip, fps=50.0)
    np.testing.assert_allclose(out.root_quat_w, clip.root_quat_w, atol=1e-15, rtol=0)
    np.testing.assert_array_equal(out.joint_pos, clip.joint_pos)
    np.testing.assert_array_equal(out.root_pos_w, clip.root_pos_w)


def test_upsampling_interpolates_between_frames(g1):
    clip = _analytic(g1, 10.0, 3)  # frames at 0, 0.1, 0.2 s
    out = resample(clip, fps=40.0)
    assert out.num_frames == 9
    mid = 0.5 * (clip.root_pos_w[0] + clip.root_pos_w[1])
    np.testing.assert_allclose(out.root_pos_w[2], mid, atol=1e-12)


@pytest.mark.parametrize("fps", [0.0, -50.0, float("nan"), float("inf")])
def test_resample_rejects_bad_fps(g1, fps):
    with pytest.raises(MotionError, match="fps"):
        resample(_analytic(g1, 60.0, 10), fps=fps)


def test_resample_rejects_clip_too_short_for_rate(g1):
    with pytest.raises(MotionError, match="too short"):
        resample(_analytic(g1, 1000.0, 3), fps=50.0)


def test_resampling_clips_of_new_lengths_compiles_nothing(g1):
    """Resampling is NumPy: clips of many lengths must not each compile JAX's eager ops
    (with ``geometry.slerp`` a 139-clip training set spent 150 s compiling on a CPU, and
    more on a GPU, before training started)."""
    import jax

    compiles: list[str] = []

    def listen(event: str, duration_s: float, **kwargs: object) -> None:
        if "backend_compile" in event:
            compiles.append(event)

    jax.monitoring.register_event_duration_secs_listener(listen)
    try:
        for n in (41, 43, 47):  # lengths no other test uses
            resample(_analytic(g1, 60.0, n), fps=50.0)
    finally:
        jax.monitoring.unregister_event_duration_listener(listen)
    assert compiles == []
