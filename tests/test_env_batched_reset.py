"""Batch-level auto-reset with failure-weighted reset sampling (``envs.batched``).

On the MJX env (2 envs, the 2 procedural clips of ``test_env_tracking``): ONE new compile,
a jitted pair ``(batch_step(None, ...), batch_step(sampler, ...))``, shared by every check;
the reference ``jax.vmap(env.step)`` is ``env_fns.CompiledEnv`` (the same program as in
``test_env_tracking``, so the persistent cache usually holds it). Then the sampler's
inverse-CDF draw and summary by hand, and the training plumbing (PPO / distillation state,
metrics, checkpoints, exact resume) on ``sampled_toy.SampledPointMass``.
"""

from __future__ import annotations

import dataclasses
from pathlib import Path

import jax
import jax.numpy as jnp
import numpy as np
import pytest
from env_fns import CompiledEnv
from sampled_toy import SampledPointMass

from mjx_async.envs import TrackingEnv, batched, sampling, student_config
from mjx_async.envs.config import ResetSamplingConfig
from mjx_async.motion.bank import MotionBank
from mjx_async.motion.procedural import generate_clip
from mjx_async.train import checkpoint as ckpt
from mjx_async.train import distill, ppo, runner, toy
from mjx_async.train.env_protocol import BatchStepEnv, batched_step, init_reset_sampler

NUM_ENVS = 2
HOT_CLIP, HOT_FRAME = 1, 30  # env 0 terminates on the step from this frame (-> 31, bin 3)
BIN_STEPS = 10
_KEY = jax.random.PRNGKey(0)


def _leaves_equal(a, b) -> list[str]:
    """Tree paths whose leaves differ (bitwise; NaN == NaN)."""
    bad = []
    for (path, x), (_, y) in zip(
        jax.tree_util.tree_flatten_with_path(a)[0],
        jax.tree_util.tree_flatten_with_path(b)[0],
        strict=True,
    ):
        x, y = np.asarray(x), np.asarray(y)
        if x.shape != y.shape or not np.array_equal(x, y, equal_nan=x.dtype.kind == "f"):
            bad.append(jax.tree_util.keystr(path))
    return bad


@pytest.fixture(scope="module")
def bank() -> MotionBank:
    return MotionBank.from_clips([generate_clip("reach", 0, 1.5), generate_clip("wave", 1, 2.0)])


@pytest.fixture(scope="module")
def env(bank) -> TrackingEnv:
    return TrackingEnv(bank, student_config())


@pytest.fixture(scope="module")
def fns(env) -> CompiledEnv:
    return CompiledEnv(env)


@pytest.fixture(scope="module")
def hot_sampler(bank) -> sampling.SamplerState:
    """All adaptive mass on the failures (no uniform part): restarts are deterministic."""
    return sampling.init(np.asarray(bank.lengths), bin_steps=BIN_STEPS, uniform_ratio=0.0)


@pytest.fixture(scope="module")
def stepped(env, fns, bank, hot_sampler):
    """One step of 2 envs: env 0 falls (terminated) at (HOT_CLIP, HOT_FRAME), env 1 reaches
    the end of clip 0 (truncated). Returns (start, vmap(step), uniform batch_step,
    adaptive sampler, adaptive batch_step)."""
    clips = jnp.asarray([HOT_CLIP, 0], jnp.int32)
    frames = jnp.asarray([HOT_FRAME, int(bank.lengths[0]) - 2], jnp.int32)
    start = fns.reset_at(jax.random.split(jax.random.PRNGKey(11), NUM_ENVS), clips, frames)
    # drop env 0's pelvis 0.5 m below the reference: anchor height error > 0.25 m
    start = start.replace(data=start.data.replace(qpos=start.data.qpos.at[0, 2].add(-0.5)))
    action = jnp.zeros((NUM_ENVS, env.action_size))

    @jax.jit
    def both(sampler, state, action):
        return env.batch_step(None, state, action), env.batch_step(sampler, state, action)

    (none, uniform), (sampler, adaptive) = both(hot_sampler, start, action)
    assert none is None
    return start, fns.step(start, action), uniform, sampler, adaptive


# ----------------------------------------------------------------------------- MJX env


def test_config_selects_the_sampler(env, bank) -> None:
    assert env.config.reset_sampling.mode == "adaptive"  # the registered factories' default
    s = env.init_sampler()
    assert isinstance(s, sampling.SamplerState)
    assert s.bin_steps == 25 and s.uniform_ratio == 0.1 and s.decay == 0.999
    np.testing.assert_array_equal(s.last_start, np.asarray(bank.lengths) - 2)
    cfg = dataclasses.replace(env.config, reset_sampling=ResetSamplingConfig())
    assert TrackingEnv(bank, cfg, robot=env.robot).init_sampler() is None
    assert isinstance(env, BatchStepEnv)
    assert not isinstance(toy.PointMass(), BatchStepEnv)


def test_batch_step_on_the_mjx_env(stepped, hot_sampler) -> None:
    """All checks of the one compiled batch step (one test: one compile per xdist worker)."""
    _, reference, uniform, sampler, adaptive = stepped
    # uniform restarts: jax.vmap(env.step) bit for bit
    assert _leaves_equal(reference, uniform) == []
    assert np.asarray(reference.terminated).tolist() == [True, False]
    assert np.asarray(reference.truncated).tolist() == [False, True]

    # the termination feeds the sampler at its (clip, bin); the truncation does not
    failures = np.asarray(sampler.failures)
    expected = np.zeros_like(failures)
    expected[HOT_CLIP, (HOT_FRAME + 1) // BIN_STEPS] = 1.0
    np.testing.assert_array_equal(failures, expected)
    p0 = np.asarray(sampling.probabilities(hot_sampler))[HOT_CLIP, 3]
    assert float(sampling.probabilities(sampler)[HOT_CLIP, 3]) == 1.0 > p0

    # both finished envs restart in the hot bin, on the reference, with fresh counters
    assert np.asarray(adaptive.clip_idx).tolist() == [HOT_CLIP, HOT_CLIP]
    assert (np.asarray(adaptive.frame_idx) // BIN_STEPS == 3).all()
    assert (np.asarray(adaptive.step_count) == 0).all()
    np.testing.assert_allclose(adaptive.robot.joint_pos, adaptive.ref.joint_pos, atol=1e-5)

    # ... keeping the fields that describe the finished step, exactly as step does
    for field in ("reward", "reward_terms", "terminated", "truncated", "metrics", "final_obs"):
        assert _leaves_equal(getattr(uniform, field), getattr(adaptive, field)) == [], field
    assert _leaves_equal(uniform.key, adaptive.key) == []
    assert not np.array_equal(np.asarray(uniform.obs), np.asarray(adaptive.obs))


def test_draw_starts_uniform_is_resets_draw(env, bank) -> None:
    keys = jax.random.split(jax.random.PRNGKey(3), 64)
    clip, frame, k_rest = batched.draw_starts(env, None, keys)
    for i in (0, 17, 63):
        k_clip, k_frame, k_r = jax.random.split(keys[i], 3)
        c, f = env.uniform_start(k_clip, k_frame)
        assert (int(clip[i]), int(frame[i])) == (int(c), int(f))
        np.testing.assert_array_equal(k_rest[i], k_r)
    last = np.asarray(bank.lengths)[np.asarray(clip)] - 2
    assert ((np.asarray(frame) >= 0) & (np.asarray(frame) <= last)).all()


# ----------------------------------------------------------------------------- sampler math


def _sampler() -> sampling.SamplerState:
    # last_start 20 and 30, bins of 10: clip 0 bins {0, 1, 2}, clip 1 bins {0, 1, 2, 3}
    return sampling.init(np.array([22, 32]), bin_steps=10, uniform_ratio=0.5, decay=1.0)


def test_sample_at_inverts_the_cdf() -> None:
    s = sampling.update(_sampler(), jnp.array([1]), jnp.array([35]), jnp.array([True]))
    p = np.asarray(sampling.probabilities(s)).reshape(-1)  # 7 valid bins, flat index 7 hot
    cdf = np.cumsum(p)
    u = np.array([0.0, cdf[0] - 1e-4, cdf[0] + 1e-4, cdf[6] + 1e-4, 0.999999, 1.0 - 1e-9])
    clip, frame = sampling.sample_at(s, jnp.asarray(u), jnp.zeros(6))
    flat = np.asarray(clip) * 4 + np.asarray(frame) // 10
    assert flat.tolist() == [0, 0, 1, 7, 7, 7]  # flat 3 (clip 0, bin 3) is never drawn
    _, frame = sampling.sample_at(s, jnp.full(3, 0.99), jnp.array([0.0, 0.5, 0.999]))
    assert np.asarray(frame).tolist() == [30, 30, 30]  # bin 3 of clip 1 holds frame 30 only
    clip, frame = sampling.sample_at(s, jnp.full(2, 0.1), jnp.array([0.0, 0.999]))
    assert np.asarray(frame).tolist() == [10, 19]


def test_sample_at_frequencies_follow_the_probabilities() -> None:
    s = sampling.update(_sampler(), jnp.array([0, 0]), jnp.array([12, 15]), jnp.ones(2, bool))
    k1, k2 = jax.random.split(jax.random.PRNGKey(0))
    u1, u2 = jax.random.uniform(k1, (20000,)), jax.random.uniform(k2, (20000,))
    clip, frame = sampling.sample_at(s, u1, u2)
    counts = np.zeros((2, 4))
    np.add.at(counts, (np.asarray(clip), np.asarray(frame) // 10), 1)
    np.testing.assert_allclose(counts / 20000, sampling.probabilities(s), atol=0.015)


def test_summary_by_hand() -> None:
    s = _sampler()
    u = sampling.summary(s)
    assert float(u.reset_bin_entropy) == pytest.approx(1.0)
    assert float(u.reset_top10_mass) == pytest.approx(1 / 7)  # ceil(0.7) = 1 bin of 7
    assert float(u.reset_failures) == 0.0
    s = sampling.update(s, jnp.array([1]), jnp.array([35]), jnp.array([True]))
    u = sampling.summary(s)
    p = np.asarray(sampling.probabilities(s))
    p = p[p > 0]
    assert float(u.reset_bin_entropy) == pytest.approx(-np.sum(p * np.log(p)) / np.log(7))
    assert float(u.reset_top10_mass) == pytest.approx(0.5 + 0.5 / 7)
    assert float(u.reset_failures) == 1.0


# ----------------------------------------------------------------------------- training


def _small_cfg(**changes) -> ppo.PPOConfig:
    return toy.point_mass_ppo_config(
        num_envs=16, num_steps=16, num_epochs=1, num_minibatches=2, **changes
    )


def test_toy_envs_keep_their_state_structure() -> None:
    state = jax.eval_shape(lambda k: ppo.init(_small_cfg(), toy.PointMass(), k), _KEY)
    assert state.reset_sampler is None
    paths = [ckpt.leaf_key(p) for p, _ in jax.tree_util.tree_flatten_with_path(state)[0]]
    assert not any("reset_sampler" in k for k in paths)
    sampler, _ = batched_step(toy.PointMass())(None, *_toy_batch())
    assert sampler is None
    assert init_reset_sampler(toy.PointMass()) is None


def _toy_batch():
    env = toy.PointMass()
    states = jax.vmap(env.reset)(jax.random.split(jax.random.PRNGKey(0), 4))
    return states, jnp.zeros((4, 2))


def test_ppo_carries_and_updates_the_sampler() -> None:
    env, cfg = SampledPointMass(), _small_cfg()
    state = jax.jit(lambda k: ppo.init(cfg, env, k))(jax.random.PRNGKey(1))
    np.testing.assert_array_equal(state.reset_sampler.failures, 0.0)
    state, metrics = ppo.make_iteration(cfg, env)(state)
    assert float(jnp.sum(state.reset_sampler.failures)) > 0  # the small arena fails often
    stats = metrics.rollout.reset_sampler
    assert 0.0 < float(stats.reset_bin_entropy) < 1.0
    assert float(stats.reset_failures) == pytest.approx(
        float(jnp.sum(state.reset_sampler.failures))
    )
    flat = runner.flatten_metrics(metrics)
    assert {"reset_bin_entropy", "reset_top10_mass", "reset_failures", "entropy"} <= set(flat)


def test_distill_carries_the_sampler() -> None:
    cfg = distill.student_scratch_config(
        ppo=_small_cfg(),
        student=distill.StudentArch(
            encoder_hidden=(8,), latent_size=4, estimator_hidden=(4,), policy_hidden=(8,)
        ),
    )
    env = _HistorySampled(mass=SampledPointMass())
    state = jax.jit(lambda k: distill.init(cfg, env, None, k))(jax.random.PRNGKey(2))
    assert state.reset_sampler is not None
    state, metrics = distill.make_distill_iteration(cfg, env, None)(state)
    assert float(jnp.sum(state.reset_sampler.failures)) > 0
    assert metrics.rollout.reset_sampler is not None


@dataclasses.dataclass(frozen=True)
class _HistorySampled(toy.HistoryPointMass):
    """``HistoryPointMass`` whose batch step only feeds a sampler (distillation plumbing)."""

    def init_sampler(self):
        return self.mass.init_sampler()

    def batch_step(self, sampler, state, action):
        nxt = jax.vmap(self.step)(state, action)
        clip = (nxt.final_obs[:, 0] >= 0).astype(jnp.int32)
        frame = state.mass.step_count + 1
        return sampling.update(sampler, clip, frame, nxt.terminated), nxt

    def sampler_stats(self, sampler):
        return sampling.summary(sampler)


def _run(run_dir: Path, total: int, resume: bool = False) -> runner.RunResult:
    return runner.run_training(
        _small_cfg(num_iterations=4),
        SampledPointMass(),
        run_dir,
        resume=resume,
        num_iterations=total,
        seed=3,
        progress=False,
        checkpoint_every=2,
        tensorboard=False,
        plots=False,
        checkpoint_env_state=True,
    )


def test_sampler_checkpoints_and_resumes_exactly(tmp_path: Path) -> None:
    straight = _run(tmp_path / "straight", 4)
    _run(tmp_path / "split", 2)
    path = ckpt.latest_checkpoint(tmp_path / "split")
    arrays, _ = ckpt.read_checkpoint(path)
    assert {"reset_sampler.failures", "reset_sampler.valid", "reset_sampler.last_start"} <= set(
        arrays
    )
    resumed = _run(tmp_path / "split", 4, resume=True)
    assert _leaves_equal(straight.state, resumed.state) == []
    assert float(jnp.sum(straight.state.reset_sampler.failures)) > 0
    assert "reset_bin_entropy" in straight.history[-1]
