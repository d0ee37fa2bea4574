"""PPO math by hand and vs a plain loop; config validation; toy env contract; jit/vmap."""

from __future__ import annotations

import dataclasses
import math
from types import SimpleNamespace

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from mjx_async.errors import ConfigError
from mjx_async.train import ppo, rollout_common, runner
from mjx_async.train.env_protocol import Env
from mjx_async.train.toy import PointMass

# ----------------------------------------------------------------------------- GAE


def _gae_loop(rewards, values, boot, term, trunc, gamma, lam):
    """Reference GAE: a plain Python loop over envs and reversed time."""
    T, N = rewards.shape
    adv = np.zeros((T, N))
    for n in range(N):
        next_adv = 0.0
        for t in reversed(range(T)):
            if term[t, n]:
                delta = rewards[t, n] - values[t, n]
            else:
                delta = rewards[t, n] + gamma * boot[t, n] - values[t, n]
            ended = term[t, n] or trunc[t, n]  # the advantage does not cross episode ends
            next_adv = delta if ended else delta + gamma * lam * next_adv
            adv[t, n] = next_adv
    return adv, adv + values


def test_gae_three_steps_by_hand() -> None:
    # Column 0: truncated at t=1; column 1: terminated at t=1; column 2: no episode end.
    gamma, lam = 0.9, 0.8
    rewards = jnp.array([[1.0] * 3, [2.0] * 3, [3.0] * 3])
    values = jnp.array([[0.5] * 3, [1.0] * 3, [1.5] * 3])
    # V(s_{t+1}): V(s_1) = 1.0; at t=1 the final (pre-reset) obs has value 2.0; V(s_3) = 4.0.
    boot = jnp.array([[1.0] * 3, [2.0] * 3, [4.0] * 3])
    term = jnp.array([[False] * 3, [False, True, False], [False] * 3])
    trunc = jnp.array([[False] * 3, [True, False, False], [False] * 3])
    adv, ret = ppo.gae(rewards, values, boot, term, trunc, gamma, lam)
    # delta_0 = 1 + 0.9 * 1 - 0.5 = 1.4;  delta_2 = 3 + 0.9 * 4 - 1.5 = 5.1
    # truncated: delta_1 = 2 + 0.9 * 2 - 1 = 2.8, A_1 = 2.8, A_0 = 1.4 + 0.72 * 2.8 = 3.416
    # terminated: delta_1 = 2 - 1 = 1.0, A_1 = 1.0, A_0 = 1.4 + 0.72 * 1.0 = 2.12
    # no end: A_1 = 2.8 + 0.72 * 5.1 = 6.472, A_0 = 1.4 + 0.72 * 6.472 = 6.05984
    expected = np.array([[3.416, 2.12, 6.05984], [2.8, 1.0, 6.472], [5.1, 5.1, 5.1]])
    np.testing.assert_allclose(np.asarray(adv), expected, rtol=1e-6)
    np.testing.assert_allclose(np.asarray(ret), expected + np.asarray(values), rtol=1e-6)


def test_gae_matches_python_loop_with_mid_rollout_ends() -> None:
    rng = np.random.default_rng(0)
    T, N = 17, 5
    rewards = rng.normal(size=(T, N)).astype(np.float32)
    values = rng.normal(size=(T, N)).astype(np.float32)
    boot = rng.normal(size=(T, N)).astype(np.float32)
    term = rng.random((T, N)) < 0.15
    trunc = (rng.random((T, N)) < 0.15) & ~term
    term[5, 0], trunc[9, 0] = True, True  # at least one of each in the middle of column 0
    term[3, 1], trunc[3, 1] = True, True  # both at once: terminal wins (no bootstrap)
    adv, ret = ppo.gae(*map(jnp.asarray, (rewards, values, boot, term, trunc)), 0.97, 0.9)
    ref_adv, ref_ret = _gae_loop(rewards, values, boot, term, trunc, 0.97, 0.9)
    np.testing.assert_allclose(np.asarray(adv), ref_adv, rtol=1e-5, atol=1e-5)
    np.testing.assert_allclose(np.asarray(ret), ref_ret, rtol=1e-5, atol=1e-5)


# ----------------------------------------------------------------------------- losses


def test_policy_loss_by_hand() -> None:
    old = jnp.zeros(4)
    log_prob = jnp.log(jnp.array([1.5, 0.5, 1.0, 0.5]))
    adv = jnp.array([1.0, -1.0, 2.0, 1.0])
    loss, clip_frac = ppo.policy_loss(log_prob, old, adv, clip_eps=0.2)
    # min(r A, clip(r) A): min(1.5, 1.2) = 1.2; min(-0.5, -0.8) = -0.8; 2; min(0.5, 0.8) = 0.5
    assert float(loss) == pytest.approx(-(1.2 - 0.8 + 2.0 + 0.5) / 4, rel=1e-6)
    assert float(clip_frac) == pytest.approx(0.75)


def test_value_loss_by_hand() -> None:
    values = jnp.array([1.0, 2.0])
    old = jnp.array([0.5, 2.0])
    returns = jnp.array([2.0, 1.0])
    # Unclipped: 0.5 * mean(1, 1) = 0.5
    assert float(ppo.value_loss(values, old, returns, None)) == pytest.approx(0.5)
    # Clipped: V_c = [0.7, 2.0]; max(1, 1.69), max(1, 1) -> 0.5 * 2.69 / 2
    assert float(ppo.value_loss(values, old, returns, 0.2)) == pytest.approx(0.6725, rel=1e-6)


def test_entropy_and_kl_by_hand() -> None:
    log_std = jnp.array([[0.0, math.log(2.0)]])
    # (0.5 log(2 pi e)) + (log 2 + 0.5 log(2 pi e)) = log(4 pi e)
    assert float(ppo.entropy_bonus(log_std)) == pytest.approx(math.log(4 * math.pi * math.e))
    kl = ppo.approx_kl(jnp.array([math.log(2.0), 0.0]), jnp.zeros(2))
    assert float(kl) == pytest.approx((1.0 - math.log(2.0)) / 2, rel=1e-6)
    assert float(ppo.approx_kl(jnp.zeros(3), jnp.zeros(3))) == 0.0


# ----------------------------------------------------------------------------- config


@pytest.mark.parametrize(
    ("changes", "field"),
    [
        ({"num_envs": 0}, "num_envs"),
        ({"num_minibatches": 3}, "num_minibatches"),  # 256 * 32 not divisible by 3
        ({"gamma": 1.5}, "gamma"),
        ({"gae_lambda": -0.1}, "gae_lambda"),
        ({"clip_eps": 0.0}, "clip_eps"),
        ({"learning_rate": float("nan")}, "learning_rate"),
        ({"lr_schedule": "step"}, "lr_schedule"),
        ({"lr_min": 1e-3, "lr_max": 1e-4}, "lr_max"),
        ({"num_epochs": 2.0}, "num_epochs"),
        ({"normalize_obs": 1}, "normalize_obs"),
        ({"activation": "swish"}, "activation"),
        ({"init": "xavier"}, "init"),
        ({"policy_hidden": [64, 64]}, "policy_hidden"),
        ({"value_hidden": (64, 0)}, "value_hidden"),
        ({"value_clip_eps": -1.0}, "value_clip_eps"),
        ({"max_grad_norm": 0.0}, "max_grad_norm"),
        ({"adam": {"b1": 0.9}}, "adam"),
    ],
)
def test_ppo_config_rejects_bad_values(changes: dict, field: str) -> None:
    with pytest.raises(ConfigError, match=rf"PPOConfig\.{field}\b"):
        ppo.PPOConfig(**changes)


def test_ppo_config_is_frozen_and_hashable() -> None:
    cfg = ppo.PPOConfig()
    with pytest.raises(dataclasses.FrozenInstanceError):
        cfg.gamma = 0.5  # type: ignore[misc]
    assert hash(cfg) == hash(ppo.PPOConfig())
    assert cfg.batch_size == 256 * 32 and cfg.minibatch_size == 256 * 32 // 4


# ----------------------------------------------------------------------------- toy env


def test_point_mass_follows_protocol() -> None:
    env = PointMass()
    assert isinstance(env, Env)
    state = jax.jit(env.reset)(jax.random.PRNGKey(0))
    assert state.obs.shape == (env.observation_size,)
    assert state.reward.shape == () and state.terminated.dtype == bool
    state = jax.jit(env.step)(state, jnp.zeros(env.action_size))
    assert state.obs.shape == (6,) and bool(jnp.isfinite(state.reward))


def test_point_mass_truncates_and_auto_resets() -> None:
    env = PointMass(max_steps=3)
    step = jax.jit(env.step)
    state = env.reset(jax.random.PRNGKey(1))
    for _ in range(2):
        state = step(state, jnp.zeros(2))
        assert not bool(state.truncated)
        np.testing.assert_array_equal(np.asarray(state.final_obs), np.asarray(state.obs))
    before = state
    state = step(state, jnp.zeros(2))
    assert bool(state.truncated) and not bool(state.terminated)
    # final_obs is the pre-reset observation; obs is a fresh episode's.
    expected_pos = before.pos_m + env.dt_s * before.vel_mps * (1 - env.damping_per_s * env.dt_s)
    np.testing.assert_allclose(np.asarray(state.final_obs[:2]), np.asarray(expected_pos), atol=1e-6)
    assert int(state.step_count) == 0
    np.testing.assert_array_equal(np.asarray(state.obs[2:4]), 0.0)  # at rest after reset
    assert float(jnp.abs(state.obs - state.final_obs).max()) > 1e-3


def test_point_mass_terminates_on_leaving_the_arena() -> None:
    env = PointMass(max_steps=1000)
    step = jax.jit(env.step)
    state = env.reset(jax.random.PRNGKey(2))
    for _ in range(100):
        state = step(state, jnp.array([1.0, 0.0]))
        if bool(state.terminated):
            break
    assert bool(state.terminated) and not bool(state.truncated)
    assert float(state.final_obs[0]) > env.arena_half_size_m
    assert abs(float(state.obs[0])) <= 1.0  # reset inside [-1, 1]


# ----------------------------------------------------------------------------- jit / vmap


_SMALL = ppo.PPOConfig(
    num_envs=8,
    num_steps=8,
    num_iterations=2,
    num_epochs=2,
    num_minibatches=2,
    policy_hidden=(8,),
    value_hidden=(8,),
)


@dataclasses.dataclass
class _CountingEnv:
    """Wraps an env and counts how often its ``step`` is traced."""

    env: PointMass
    step_traces: int = 0

    @property
    def observation_size(self) -> int:
        return self.env.observation_size

    @property
    def action_size(self) -> int:
        return self.env.action_size

    def reset(self, key):
        return self.env.reset(key)

    def step(self, state, action):
        self.step_traces += 1
        return self.env.step(state, action)


def test_jitted_iteration_compiles_once() -> None:
    # adaptive_kl carries the learning rate in the state: the likeliest to change dtype.
    cfg = dataclasses.replace(_SMALL, lr_schedule="adaptive_kl")
    env = _CountingEnv(PointMass())
    iteration = ppo.make_iteration(cfg, env)
    state = ppo.init(cfg, env, jax.random.PRNGKey(0))
    for _ in range(4):
        state, metrics = iteration(state)
    jax.block_until_ready(state)
    assert env.step_traces == 1, "train_iteration was retraced across iterations"
    assert int(state.iteration) == 4
    assert int(state.opt_state.step) == 4 * cfg.num_epochs * cfg.num_minibatches
    assert float(state.normalizer.count) == 4 * cfg.batch_size
    assert bool(jnp.isfinite(metrics.update.total_loss))


def test_train_vmaps_over_seeds() -> None:
    cfg = dataclasses.replace(_SMALL, lr_schedule="linear", learning_rate=1e-3, lr_end=2e-4)
    train = ppo.make_train(cfg, PointMass())
    keys = jax.random.split(jax.random.PRNGKey(0), 2)
    states, metrics = jax.jit(jax.vmap(train))(keys)
    assert metrics.update.parts.policy_loss.shape == (2, _SMALL.num_iterations)
    assert states.env_state.obs.shape == (2, _SMALL.num_envs, 6)
    assert states.params.policy.log_std.shape == (2, 2)
    assert bool(jnp.all(jnp.isfinite(metrics.update.total_loss)))
    # The linear schedule runs over iterations: 1e-3 at 0, halfway to 2e-4 at 1 (of 2).
    np.testing.assert_allclose(np.asarray(metrics.update.lr), [[1e-3, 6e-4]] * 2, rtol=1e-6)
    # Different seeds give different runs.
    w = states.params.policy.mean[0].w
    assert float(jnp.abs(w[0] - w[1]).max()) > 1e-3


def test_rollout_bootstraps_from_final_obs() -> None:
    """Bootstrap values are V(next obs) inside an episode and V(final_obs) at its end."""
    cfg = dataclasses.replace(_SMALL, num_steps=7, normalize_obs=False)
    env = PointMass(max_steps=3)
    state = ppo.init(cfg, env, jax.random.PRNGKey(0))
    new_state, batch, stats = jax.jit(lambda s: ppo.rollout(cfg, env, s))(state)
    net = ppo.network_config(cfg, env.observation_size, env.action_size)
    value = np.asarray(batch.value)
    boot = np.asarray(batch.bootstrap_value)
    done = np.asarray(batch.terminated | batch.truncated)
    assert done[2].all() and done[5].all() and not done[3:5].any()  # truncated at 3 and 6
    inside = ~done[:-1]
    np.testing.assert_allclose(boot[:-1][inside], value[1:][inside], rtol=1e-5, atol=1e-6)
    # At a truncation the next obs belongs to the new episode; the bootstrap does not.
    assert np.abs(boot[2] - value[3]).max() > 1e-4
    # Replay the env from the initial state with the recorded actions: V(final_obs) at t=2.
    env_state = state.env_state
    for t in range(3):
        env_state = jax.vmap(env.step)(env_state, batch.action[t])
    expected = ppo.nets.value_apply(net.value, state.params.value, env_state.final_obs)
    np.testing.assert_allclose(boot[2], np.asarray(expected), rtol=1e-5, atol=1e-6)
    np.testing.assert_allclose(np.asarray(batch.obs[3]), np.asarray(env_state.obs), atol=1e-6)
    # Episode statistics: two truncations per env, each after 3 steps.
    assert int(stats.episodes) == 2 * cfg.num_envs
    assert float(stats.episode_length) == pytest.approx(3.0)
    np.testing.assert_array_equal(np.asarray(new_state.episode_length), 1)
    ep_return = np.asarray(batch.reward)[:3].sum(0).mean()
    ep_return2 = np.asarray(batch.reward)[3:6].sum(0).mean()
    assert float(stats.episode_return) == pytest.approx((ep_return + ep_return2) / 2, rel=1e-5)


def test_track_episodes_and_stats_by_hand() -> None:
    """rollout_common: two steps of three envs; env 0 ends at step 1, env 2 at step 2."""
    carry = rollout_common.episode_carry(
        None, jnp.array([1.0, 0.0, 2.0]), jnp.array([3, 0, 1]), jax.random.PRNGKey(0)
    )
    rewards = jnp.array([[1.0, 2.0, 3.0], [4.0, 5.0, 6.0]])
    ends = jnp.array([[True, False, False], [False, False, True]])
    for t in range(2):
        nxt = SimpleNamespace(reward=rewards[t], terminated=ends[t], truncated=jnp.zeros(3, bool))
        carry = rollout_common.track_episodes(carry, nxt, jax.random.PRNGKey(t + 1))
    np.testing.assert_array_equal(np.asarray(carry.episode_return), [4.0, 7.0, 0.0])
    np.testing.assert_array_equal(np.asarray(carry.episode_length), [1, 2, 0])
    np.testing.assert_array_equal(np.asarray(carry.key), np.asarray(jax.random.PRNGKey(2)))
    stats = rollout_common.episode_stats(carry, rewards)
    assert int(stats.episodes) == 2 and stats.reset_sampler is None
    assert float(stats.episode_return) == pytest.approx((2.0 + 11.0) / 2)  # 1+1, 2+3+6
    assert float(stats.episode_length) == pytest.approx((4 + 3) / 2)
    assert float(stats.reward) == pytest.approx(3.5)
    assert ppo.RolloutStats is rollout_common.RolloutStats
    assert stats.reward_terms == {} and stats.terminations == {}  # env without terms


def test_reward_term_means_and_termination_shares_by_hand() -> None:
    """Three envs, two steps: env 0 is ended by ``anchor_xy`` and ``ee_height`` at step 0,
    env 2 by ``ee_height`` at step 1, env 1 is truncated at step 1 (no term counts it)."""
    zero = jnp.zeros(3)
    no = jnp.zeros(3, bool)
    env0 = SimpleNamespace(
        reward_terms={"a": zero, "b": zero}, termination_terms={"anchor_xy": no, "ee_height": no}
    )
    carry = rollout_common.episode_carry(env0, zero, jnp.zeros(3, jnp.int32), jax.random.key(0))
    a = jnp.array([[1.0, 2.0, 3.0], [4.0, 5.0, 6.0]])
    b = jnp.array([[0.5, 0.0, 0.0], [0.0, -1.0, 0.0]])
    xy = jnp.array([[True, False, False], [False, False, False]])
    ee = jnp.array([[True, False, False], [False, False, True]])
    trunc = jnp.array([[False, False, False], [False, True, False]])
    for t in range(2):
        nxt = SimpleNamespace(
            reward=a[t] + b[t],
            reward_terms={"a": a[t], "b": b[t]},
            termination_terms={"anchor_xy": xy[t], "ee_height": ee[t]},
            terminated=xy[t] | ee[t],
            truncated=trunc[t],
        )
        carry = rollout_common.track_episodes(carry, nxt, jax.random.key(t + 1))
    stats = rollout_common.episode_stats(carry, a + b)
    assert int(stats.episodes) == 3
    assert float(stats.reward_terms["a"]) == pytest.approx(21.0 / 6)
    assert float(stats.reward_terms["b"]) == pytest.approx(-0.5 / 6)
    assert float(sum(stats.reward_terms.values())) == pytest.approx(float(stats.reward))
    assert float(stats.terminations["anchor_xy"]) == pytest.approx(1 / 3)
    assert float(stats.terminations["ee_height"]) == pytest.approx(2 / 3)
    # named reward/<term> and termination/<term> in the training log
    flat = runner.flatten_metrics({"rollout": stats})  # type: ignore[arg-type]
    assert flat["reward/a"] == pytest.approx(3.5)
    assert flat["termination/ee_height"] == pytest.approx(2 / 3)
    assert flat["episodes"] == 3.0 and "reward_terms" not in " ".join(flat)


def test_make_train_rejects_bad_env() -> None:
    class Broken(PointMass):
        @property
        def observation_size(self) -> int:
            return 0

    with pytest.raises(ConfigError, match=r"Broken\.observation_size"):
        ppo.make_train(_SMALL, Broken())
    with pytest.raises(ConfigError, match="reset"):
        ppo.make_iteration(_SMALL, SimpleNamespace(observation_size=3, action_size=1))


def test_ppo_loss_composes_its_terms() -> None:
    cfg = dataclasses.replace(_SMALL, vf_coef=0.7, ent_coef=0.05, normalize_advantages=False)
    net = ppo.network_config(cfg, 6, 2)
    state = ppo.init(cfg, PointMass(), jax.random.PRNGKey(0))
    k = jax.random.split(jax.random.PRNGKey(1), 4)
    mb = ppo.Minibatch(
        obs=jax.random.normal(k[0], (16, 6)),
        action=jax.random.normal(k[1], (16, 2)),
        log_prob=jnp.full((16,), -2.5),
        value=jnp.zeros(16),
        advantage=jax.random.normal(k[2], (16,)),
        target=jax.random.normal(k[3], (16,)),
    )
    total, parts = ppo.ppo_loss(cfg, net, state.params, mb)
    expected = parts.policy_loss + 0.7 * parts.value_loss - 0.05 * parts.entropy
    assert float(total) == pytest.approx(float(expected), rel=1e-6)
    # The parts are the standalone functions applied to the networks' outputs.
    mean, log_std = ppo.nets.policy_apply(net.policy, state.params.policy, mb.obs)
    log_prob = ppo.nets.gaussian_log_prob(mean, log_std, mb.action)
    pg, _ = ppo.policy_loss(log_prob, mb.log_prob, mb.advantage, cfg.clip_eps)
    assert float(parts.policy_loss) == pytest.approx(float(pg), rel=1e-6)
    assert float(parts.entropy) == pytest.approx(float(ppo.entropy_bonus(log_std)), rel=1e-6)
    # Gradients reach both networks and the log-std.
    grads = jax.grad(lambda p: ppo.ppo_loss(cfg, net, p, mb)[0])(state.params)
    assert float(jnp.abs(grads.policy.log_std).max()) > 0
    assert float(jnp.abs(grads.value[0].w).max()) > 0
    assert float(jnp.abs(grads.policy.mean[0].w).max()) > 0


def test_gae_limits_lambda_zero_and_one() -> None:
    rng = np.random.default_rng(1)
    T, N = 6, 3
    r, v, b = (jnp.asarray(rng.normal(size=(T, N)), jnp.float32) for _ in range(3))
    no = jnp.zeros((T, N), bool)
    # lambda = 0: the one-step TD error.
    adv, _ = ppo.gae(r, v, b, no, no, 0.9, 0.0)
    np.testing.assert_allclose(np.asarray(adv), np.asarray(r + 0.9 * b - v), rtol=1e-5, atol=1e-6)
    # lambda = 1, no episode end, consistent bootstraps (b_t = v_{t+1}): the Monte-Carlo
    # return  sum_k gamma^k r_{t+k} + gamma^(T-t) b_{T-1}  minus v_t.
    b = jnp.concatenate([v[1:], b[-1:]])
    _, ret = ppo.gae(r, v, b, no, no, 0.9, 1.0)
    rn, bn = np.asarray(r), np.asarray(b)
    mc = np.stack(
        [sum(0.9**k * rn[t + k] for k in range(T - t)) + 0.9 ** (T - t) * bn[-1] for t in range(T)]
    )
    np.testing.assert_allclose(np.asarray(ret), mc, rtol=1e-5, atol=1e-5)
