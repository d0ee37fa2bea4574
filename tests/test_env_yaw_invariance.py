"""The envs see the world only through frames that turn with the robot: a clip rotated
about the vertical and shifted on the floor gives the same observations and rewards. A
world-frame quantity leaking into an observation would make a policy fail after the robot
has turned, and breaks this: it shows as an order-1 gap.

Only the reset and the first steps are compared. Float32 contact dynamics under random
actions are chaotic: even a pure shift of 1.5 m changes the rounding enough that the two
rollouts part after 5-10 steps. The pyramidal friction cone is also not exactly
yaw-symmetric."""

from __future__ import annotations

import jax
import jax.numpy as jnp
import numpy as np
import pytest
from env_fns import CompiledEnv

from mjx_async import geometry_np as gnp
from mjx_async.envs import TrackingEnv, student_config, teacher_config
from mjx_async.motion.bank import MotionBank
from mjx_async.motion.clip import MotionClip
from mjx_async.motion.procedural import generate_clip

YAW_RAD = 2.0  # 115 degrees
SHIFT_M = np.array([1.5, -0.7, 0.0])
STEPS = 3
FRAMES = (0, 10, 40)


def _turned(clip: MotionClip, yaw: float, shift: np.ndarray) -> MotionClip:
    turn = gnp.quat_from_yaw(np.float64(yaw))
    return clip.replace(
        name=clip.name + "_turned",
        root_pos_w=gnp.quat_rotate(turn, clip.root_pos_w) + shift,
        root_quat_w=gnp.quat_mul(turn, clip.root_quat_w),
    )


@pytest.mark.parametrize(
    "make_config", [student_config, teacher_config], ids=["student", "teacher"]
)
def test_observations_and_rewards_do_not_depend_on_world_yaw(make_config) -> None:
    clip = generate_clip("turn_in_place", 3, 3.0)
    env = TrackingEnv(MotionBank.from_clips([clip, _turned(clip, YAW_RAD, SHIFT_M)]), make_config())
    fns = CompiledEnv(env)
    n = len(FRAMES)
    keys = jnp.stack([jax.random.PRNGKey(5)] * (2 * n))
    clips = jnp.array([0] * n + [1] * n)
    state = fns.reset_at(keys, clips, jnp.array(FRAMES * 2))
    pose = np.asarray(state.robot.root_pose_w)
    assert np.linalg.norm(pose[n:, :2] - pose[:n, :2], axis=-1).min() > 1.0  # far apart
    np.testing.assert_allclose(state.obs[n:], state.obs[:n], atol=1e-4)
    key = jax.random.PRNGKey(6)
    for _ in range(STEPS):
        key, k = jax.random.split(key)
        action = jax.random.uniform(k, (n, env.action_size), minval=-1.0, maxval=1.0)
        state = fns.step_no_reset(state, jnp.concatenate([action, action]))
        assert np.all(np.isfinite(state.obs)) and not np.any(np.asarray(state.terminated))
        np.testing.assert_allclose(state.obs[n:], state.obs[:n], atol=1e-2)
        np.testing.assert_allclose(state.reward[n:], state.reward[:n], atol=1e-2)
