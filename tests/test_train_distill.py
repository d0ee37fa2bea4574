"""Distillation: losses by hand, observation split, annealing, gradient routing, a synthetic
learning check, and one compiled iteration on the real ASYNC-3PT TrackingEnv."""

from __future__ import annotations

import dataclasses
from pathlib import Path
from typing import Any

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from mjx_async.envs.state import EstimatorTarget
from mjx_async.errors import ConfigError
from mjx_async.pytree import pytree_dataclass
from mjx_async.train import distill as ds
from mjx_async.train import networks as nets
from mjx_async.train import ppo
from mjx_async.train.inference import make_inference_fn
from mjx_async.train.normalizer import normalizer_init, normalizer_update

# ----------------------------------------------------------------------------- synthetic env


@pytree_dataclass
class SynthState:
    """One synthetic env: random features each step, a 4-step frame history."""

    head: jax.Array  # [3]
    hist: jax.Array  # [4, 3] oldest first
    tail: jax.Array  # [2]
    step_count: jax.Array
    key: jax.Array
    obs: jax.Array  # [17]
    final_obs: jax.Array
    teacher_obs: jax.Array  # [18]
    estimator: EstimatorTarget
    reward: jax.Array
    terminated: jax.Array
    truncated: jax.Array


@dataclasses.dataclass(frozen=True)
class SynthEnv:
    """Obs ``[head 3, hist[:, :2] (4 x 2), hist[:, 2:] (4 x 1), tail 2]``; teacher obs = obs
    plus a constant 1; estimator targets are a fixed linear map of the history; reward 0
    (PPO alone has nothing to learn); truncation every 5 steps."""

    episode_steps: int = 5

    observation_size = 17
    action_size = 2
    teacher_observation_size = 18
    student_obs_layout = ds.ObsLayout(
        head_size=3, history_len=4, history_blocks=(2, 1), tail_size=2
    )

    @staticmethod
    def _estimator(hist: jax.Array) -> EstimatorTarget:
        w = jax.random.normal(jax.random.PRNGKey(42), (12, 10)) / jnp.sqrt(12.0)
        y = hist.reshape(-1) @ w
        return EstimatorTarget(drift_pos=y[:3], drift_rot6d=y[3:9], base_height_m=y[9])

    def _fill(self, state: SynthState) -> SynthState:
        obs = jnp.concatenate(
            [state.head, state.hist[:, :2].reshape(-1), state.hist[:, 2:].reshape(-1), state.tail]
        )
        return state.replace(
            obs=obs,
            final_obs=obs,
            teacher_obs=jnp.concatenate([obs, jnp.ones((1,))]),
            estimator=self._estimator(state.hist),
        )

    def reset(self, key: jax.Array) -> SynthState:
        key, k1, k2, k3 = jax.random.split(key, 4)
        z = jnp.zeros((), jnp.float32)
        s = SynthState(
            head=jax.random.normal(k1, (3,)),
            hist=jax.random.normal(k2, (4, 3)),
            tail=jax.random.normal(k3, (2,)),
            step_count=jnp.zeros((), jnp.int32),
            key=key,
            obs=jnp.zeros((17,)),
            final_obs=jnp.zeros((17,)),
            teacher_obs=jnp.zeros((18,)),
            estimator=EstimatorTarget(jnp.zeros((3,)), jnp.zeros((6,)), z),
            reward=z,
            terminated=jnp.zeros((), bool),
            truncated=jnp.zeros((), bool),
        )
        return self._fill(s)

    def step(self, state: SynthState, action: jax.Array) -> SynthState:
        key, k1, k2, k3, k_reset = jax.random.split(state.key, 5)
        hist = jnp.concatenate([state.hist[1:], jax.random.normal(k2, (1, 3))])
        count = state.step_count + 1
        nxt = self._fill(
            state.replace(
                head=jax.random.normal(k1, (3,)),
                hist=hist,
                tail=jax.random.normal(k3, (2,)),
                step_count=count,
                key=key,
                reward=jnp.zeros((), jnp.float32),
                truncated=count >= self.episode_steps,
            )
        )
        fresh = self.reset(k_reset).replace(
            final_obs=nxt.obs, truncated=nxt.truncated, reward=nxt.reward
        )
        return jax.tree_util.tree_map(lambda f, s: jnp.where(nxt.truncated, f, s), fresh, nxt)


def _synth_cfg(**changes: Any) -> ds.DistillConfig:
    base = ds.DistillConfig(
        ppo=ppo.PPOConfig(
            num_envs=16,
            num_steps=8,
            num_iterations=30,
            num_epochs=4,
            num_minibatches=2,
            learning_rate=3e-3,
            value_hidden=(16,),
            normalize_obs=False,
        ),
        student=ds.StudentArch(
            encoder_hidden=(32,), latent_size=16, estimator_hidden=(16,), policy_hidden=(32,)
        ),
    )
    return dataclasses.replace(base, **changes)


def _synth_teacher() -> ds.Teacher:
    return ds.random_teacher(jax.random.PRNGKey(7), 18, 2, hidden=(16,), mean_scale=1.0)


# ----------------------------------------------------------------------------- pure pieces


def test_action_loss_by_hand() -> None:
    stu = jnp.array([[1.0, 2.0], [0.0, -1.0]])
    tea = jnp.array([[0.0, 0.0], [1.0, 1.0]])
    # sample 0: 1 + 4 = 5; sample 1: 1 + 4 = 5 -> mean 5; shift sample 1 to get 4.
    assert float(ds.action_loss(stu, tea)) == pytest.approx(5.0)
    assert float(ds.action_loss(stu, tea.at[1, 1].set(0.0))) == pytest.approx((5.0 + 2.0) / 2)


def test_estimator_loss_by_hand() -> None:
    est = jnp.zeros((2, 10))
    tgt = jnp.zeros((2, 10))
    tgt = tgt.at[0, 0].set(1.0).at[0, 2].set(2.0)  # pos error 1 + 4 = 5 (sample 0)
    tgt = tgt.at[1, 3].set(3.0)  # rot error 9 (sample 1)
    tgt = tgt.at[0, 9].set(0.5).at[1, 9].set(-1.5)  # height 0.25, 2.25
    out = ds.estimator_loss(est, tgt, pos_weight=2.0, rot_weight=0.5, height_weight=10.0)
    assert float(out.frame_pos) == pytest.approx(2.5)
    assert float(out.frame_rot) == pytest.approx(4.5)
    assert float(out.height) == pytest.approx(1.25)
    assert float(out.total) == pytest.approx(2.0 * 2.5 + 0.5 * 4.5 + 10.0 * 1.25)


def test_estimator_targets_layout() -> None:
    t = EstimatorTarget(jnp.array([1.0, 2, 3]), jnp.arange(4.0, 10.0), jnp.asarray(10.0))
    np.testing.assert_array_equal(np.asarray(ds.estimator_targets(t)), np.arange(1.0, 11.0))


def test_split_obs_by_hand() -> None:
    layout = ds.ObsLayout(head_size=2, history_len=3, history_blocks=(2, 1), tail_size=1)
    assert layout.size == 2 + 3 * 3 + 1 and layout.current_size == 3 and layout.frame_size == 3
    obs = jnp.arange(12.0)
    current, history = ds.split_obs(layout, obs)
    np.testing.assert_array_equal(np.asarray(current), [0.0, 1.0, 11.0])
    # block A rows [2,3], [4,5], [6,7]; block B rows [8], [9], [10]
    np.testing.assert_array_equal(np.asarray(history), [[2, 3, 8], [4, 5, 9], [6, 7, 10]])
    c2, h2 = ds.split_obs(layout, jnp.stack([obs, obs + 100]))
    assert c2.shape == (2, 3) and h2.shape == (2, 3, 3)
    np.testing.assert_array_equal(np.asarray(h2[1]), np.asarray(history) + 100)


def test_weights_at_anneal_schedule() -> None:
    cfg = ds.distill_config(
        lambda_act=1.0, lambda_act_end=0.2, lambda_se=0.5, anneal_start=2, anneal_iterations=4
    )
    got = [float(ds.weights_at(cfg, i)[0]) for i in range(8)]
    np.testing.assert_allclose(got, [1.0, 1.0, 1.0, 0.8, 0.6, 0.4, 0.2, 0.2], rtol=1e-6)
    assert all(float(ds.weights_at(cfg, i)[1]) == 0.5 for i in range(8))
    # Default length: until ppo.num_iterations.
    cfg2 = ds.distill_config(lambda_se=1.0, lambda_se_end=0.0, ppo=ppo.PPOConfig(num_iterations=10))
    assert float(ds.weights_at(cfg2, 5)[1]) == pytest.approx(0.5)
    assert float(ds.weights_at(cfg2, jnp.asarray(10, jnp.int32))[1]) == pytest.approx(0.0)


@pytest.mark.parametrize(
    ("changes", "field"),
    [
        ({"lambda_act": -1.0}, "lambda_act"),
        ({"lambda_se": float("nan")}, "lambda_se"),
        ({"lambda_act_end": "x"}, "lambda_act_end"),
        ({"anneal_iterations": 0}, "anneal_iterations"),
        ({"anneal_start": -1}, "anneal_start"),
        ({"rl_coef": True}, "rl_coef"),
        ({"ppo": {}}, "ppo"),
        ({"student": None}, "student"),
    ],
)
def test_distill_config_rejects_bad_values(changes: dict, field: str) -> None:
    with pytest.raises(ConfigError, match=rf"DistillConfig\.{field}\b"):
        ds.distill_config(**changes)


def test_student_arch_rejects_bad_values() -> None:
    with pytest.raises(ConfigError, match=r"StudentArch\.encoder"):
        ds.StudentArch(encoder="rnn")  # type: ignore[arg-type]


def test_student_scratch_is_ppo_only() -> None:
    cfg = ds.student_scratch_config()
    assert (cfg.lambda_act, cfg.lambda_se, cfg.rl_coef) == (0.0, 0.0, 1.0)
    assert hash(cfg) == hash(ds.student_scratch_config())


# ----------------------------------------------------------------------------- networks / loss


@pytest.fixture(scope="module")
def synth() -> tuple[ds.DistillConfig, SynthEnv, ds.StudentNetworks, Any, ds.DistillMinibatch]:
    cfg = _synth_cfg()
    env = SynthEnv()
    net = ds.network_config(cfg, env)
    params = ds.StudentActorCriticParams(
        student=nets.student_init(jax.random.PRNGKey(0), net.student),
        value=nets.value_init(jax.random.PRNGKey(1), net.value),
    )
    k = jax.random.split(jax.random.PRNGKey(2), 8)
    B = 6
    mb = ds.DistillMinibatch(
        obs=jax.random.normal(k[0], (B, 17)),
        action=jax.random.normal(k[1], (B, 2)),
        log_prob=jax.random.normal(k[2], (B,)) - 2.0,
        value=jax.random.normal(k[3], (B,)),
        advantage=jax.random.normal(k[4], (B,)),
        target=jax.random.normal(k[5], (B,)),
        teacher_action=jax.random.normal(k[6], (B, 2)),
        estimator_target=jax.random.normal(k[7], (B, 10)),
    )
    return cfg, env, net, params, mb


def test_student_forward_matches_student_apply(synth) -> None:
    _, _, net, params, mb = synth
    out = ds.student_forward(net, params.student, mb.obs)
    current, history = ds.split_obs(net.layout, mb.obs)
    ref = nets.student_apply(net.student, params.student, current, history)
    for a, b in zip(jax.tree.leaves(out), jax.tree.leaves(ref), strict=True):
        np.testing.assert_allclose(np.asarray(a), np.asarray(b), rtol=1e-6, atol=1e-7)
    assert out.estimate.shape == (6, ds.ESTIMATE_SIZE) and out.mean.shape == (6, 2)


def test_distill_loss_composes_its_terms(synth) -> None:
    cfg, _, net, params, mb = synth
    cfg = dataclasses.replace(
        cfg, rl_coef=0.7, ppo=dataclasses.replace(cfg.ppo, ent_coef=0.01, vf_coef=0.3)
    )
    total, parts = ds.distill_loss(cfg, net, params, mb, 2.0, 3.0)
    expected = (
        0.7 * (parts.policy_loss - 0.01 * parts.entropy)
        + 0.3 * parts.value_loss
        + 2.0 * parts.action_loss
        + 3.0 * parts.estimator_loss
    )
    np.testing.assert_allclose(float(total), float(expected), rtol=1e-6)
    out = ds.student_forward(net, params.student, mb.obs)
    np.testing.assert_allclose(
        float(parts.action_loss),
        float(np.mean(np.sum((np.asarray(out.mean) - np.asarray(mb.teacher_action)) ** 2, -1))),
        rtol=1e-6,
    )
    # The imitation weights enter linearly.
    t0, _ = ds.distill_loss(cfg, net, params, mb, 0.0, 3.0)
    np.testing.assert_allclose(float(total - t0), 2.0 * float(parts.action_loss), rtol=1e-5)


def test_distill_loss_and_its_gradient_are_the_hand_composed_ones_bitwise(synth) -> None:
    """``distill_loss`` (``ppo.loss_parts`` plus the imitation terms) and its gradient equal,
    bit for bit, the module docstring's loss composed here from the pure pieces."""
    cfg, _, net, params, mb = synth
    cfg = dataclasses.replace(
        cfg, rl_coef=0.7, ppo=dataclasses.replace(cfg.ppo, ent_coef=0.01, vf_coef=0.3)
    )
    p = cfg.ppo

    def by_hand(prm: Any) -> jax.Array:
        out = ds.student_forward(net, prm.student, mb.obs)
        log_prob = nets.gaussian_log_prob(out.mean, out.log_std, mb.action)
        adv = (mb.advantage - jnp.mean(mb.advantage)) / (jnp.std(mb.advantage) + 1e-8)
        pg, _ = ppo.policy_loss(log_prob, mb.log_prob, adv, p.clip_eps)
        values = nets.value_apply(net.value, prm.value, mb.obs)
        vl = ppo.value_loss(values, mb.value, mb.target, p.value_clip_eps)
        ent = ppo.entropy_bonus(out.log_std)
        act = ds.action_loss(out.mean, mb.teacher_action)
        se = ds.estimator_loss(out.estimate, mb.estimator_target, 1.0, 1.0, 1.0)
        return cfg.rl_coef * (pg - p.ent_coef * ent) + p.vf_coef * vl + 2.0 * act + 3.0 * se.total

    want, g_want = jax.value_and_grad(by_hand)(params)
    got, g_got = jax.value_and_grad(lambda prm: ds.distill_loss(cfg, net, prm, mb, 2.0, 3.0)[0])(
        params
    )
    assert np.asarray(got).tobytes() == np.asarray(want).tobytes()
    for a, b in zip(jax.tree.leaves(g_got), jax.tree.leaves(g_want), strict=True):
        np.testing.assert_array_equal(np.asarray(a), np.asarray(b))


def _grads(cfg, net, params, mb, lam_act, lam_se):
    return jax.grad(lambda p: ds.distill_loss(cfg, net, p, mb, lam_act, lam_se)[0])(params)


def _norm(tree) -> float:
    return float(sum(jnp.sum(jnp.square(x)) for x in jax.tree.leaves(tree)))


def test_estimator_head_learns_only_through_lambda_se(synth) -> None:
    cfg, _, net, params, mb = synth
    g0 = _grads(cfg, net, params, mb, 1.0, 0.0)
    assert _norm(g0.student.estimator) == 0.0, "PPO / imitation gradients reached the estimator"
    assert _norm(g0.student.policy) > 0.0 and _norm(g0.student.encoder) > 0.0
    g1 = _grads(cfg, net, params, mb, 1.0, 0.5)
    assert _norm(g1.student.estimator) > 1e-8
    # lambda_se scales the estimator head's gradient linearly.
    g2 = _grads(cfg, net, params, mb, 1.0, 1.0)
    for a, b in zip(
        jax.tree.leaves(g1.student.estimator), jax.tree.leaves(g2.student.estimator), strict=True
    ):
        np.testing.assert_allclose(2.0 * np.asarray(a), np.asarray(b), rtol=1e-4, atol=1e-7)


def test_imitation_gradient_only_through_lambda_act(synth) -> None:
    cfg, _, net, params, mb = synth
    cfg = dataclasses.replace(cfg, rl_coef=0.0)
    g0 = _grads(cfg, net, params, mb, 0.0, 0.0)
    assert _norm(g0.student) == 0.0
    g1 = _grads(cfg, net, params, mb, 1.0, 0.0)
    assert _norm(g1.student.policy.mean) > 0.0
    assert _norm(g1.student.policy.log_std) == 0.0  # L_act uses the mean only


def test_hold_log_std_stops_only_the_log_std_gradient(synth) -> None:
    """``hold_log_std``: the PPO and entropy terms no longer reach the log-std, every other
    gradient is unchanged, and training leaves the log-std where ``init`` put it."""
    cfg, env, net, params, mb = synth
    cfg = dataclasses.replace(cfg, ppo=dataclasses.replace(cfg.ppo, ent_coef=0.01))
    held = dataclasses.replace(cfg, hold_log_std=True)
    g_free = _grads(cfg, net, params, mb, 1.0, 0.5)
    g_held = _grads(held, net, params, mb, 1.0, 0.5)
    assert _norm(g_free.student.policy.log_std) > 0.0
    assert _norm(g_held.student.policy.log_std) == 0.0
    for a, b in zip(
        jax.tree.leaves(g_free.student.policy.mean),
        jax.tree.leaves(g_held.student.policy.mean),
        strict=True,
    ):
        np.testing.assert_allclose(np.asarray(a), np.asarray(b), rtol=1e-6, atol=1e-8)
    for a, b in zip(jax.tree.leaves(g_free.value), jax.tree.leaves(g_held.value), strict=True):
        np.testing.assert_array_equal(np.asarray(a), np.asarray(b))
    # The loss itself is the same number.
    np.testing.assert_array_equal(
        np.asarray(ds.distill_loss(cfg, net, params, mb, 1.0, 0.5)[0]),
        np.asarray(ds.distill_loss(held, net, params, mb, 1.0, 0.5)[0]),
    )
    teacher = _synth_teacher()
    teacher = teacher.replace(
        params=teacher.params.replace(log_std=jnp.array([-1.3, -0.7], jnp.float32))
    )
    short = dataclasses.replace(held.ppo, num_iterations=3)
    for hold in (True, False):
        run_cfg = dataclasses.replace(held, ppo=short, hold_log_std=hold, log_std_from_teacher=True)
        final, _ = jax.jit(ds.make_distill_train(run_cfg, env, teacher))(jax.random.PRNGKey(3))
        log_std = np.asarray(final.params.student.policy.log_std)
        if hold:
            np.testing.assert_array_equal(log_std, np.float32([-1.3, -0.7]))
        else:
            assert not np.array_equal(log_std, np.float32([-1.3, -0.7]))
    with pytest.raises(ConfigError, match="hold_log_std must be true or false"):
        _synth_cfg(hold_log_std="yes")
    decay = dataclasses.replace(cfg.ppo, adam=dataclasses.replace(cfg.ppo.adam, weight_decay=1e-4))
    with pytest.raises(ConfigError, match="weight decay"):
        _synth_cfg(hold_log_std=True, ppo=decay)


def test_student_log_std_starts_at_the_teachers() -> None:
    """The student explores with the teacher's learned noise (log_std_from_teacher), its
    mean network freshly initialised; student-scratch and a teacher-less run keep
    StudentArch.init_log_std."""
    env = SynthEnv()
    teacher = _synth_teacher()
    tea_log_std = jnp.array([-1.3, -0.7], jnp.float32)
    teacher = teacher.replace(params=teacher.params.replace(log_std=tea_log_std))
    key = jax.random.PRNGKey(0)
    state = ds.init(_synth_cfg(log_std_from_teacher=True), env, teacher, key)
    np.testing.assert_array_equal(np.asarray(state.params.student.policy.log_std), tea_log_std)
    own = ds.init(_synth_cfg(), env, teacher, key)  # off by default
    np.testing.assert_array_equal(np.asarray(own.params.student.policy.log_std), [0.0, 0.0])
    for a, b in zip(
        jax.tree.leaves(state.params.student.policy.mean),
        jax.tree.leaves(own.params.student.policy.mean),
        strict=True,
    ):
        np.testing.assert_array_equal(np.asarray(a), np.asarray(b))
    scratch = ds.student_scratch_config(ppo=_synth_cfg().ppo, student=_synth_cfg().student)
    assert not scratch.log_std_from_teacher
    none = ds.init(_synth_cfg(log_std_from_teacher=True), env, None, key)
    np.testing.assert_array_equal(np.asarray(none.params.student.policy.log_std), [0.0, 0.0])
    with pytest.raises(ConfigError, match="log_std_from_teacher must be true or false"):
        _synth_cfg(log_std_from_teacher=1)


def test_check_env_rejects_teacher_mismatch() -> None:
    env = SynthEnv()
    with pytest.raises(ConfigError, match="teacher obs_size"):
        ds.check_env(env, ds.random_teacher(jax.random.PRNGKey(0), 17, 2))
    with pytest.raises(ConfigError, match="teacher action_size"):
        ds.check_env(env, ds.random_teacher(jax.random.PRNGKey(0), 18, 3))


def test_teacher_none_needs_zero_lambda_act() -> None:
    with pytest.raises(ConfigError, match=r"DistillConfig\.lambda_act"):
        ds.make_distill_train(_synth_cfg(), SynthEnv(), None)
    with pytest.raises(ConfigError, match=r"DistillConfig\.lambda_act"):
        ds.make_distill_iteration(_synth_cfg(lambda_act=0.0, lambda_act_end=0.1), SynthEnv(), None)


def test_teacher_from_ppo_uses_its_normalizer() -> None:
    pcfg = ppo.PPOConfig(num_envs=2, num_steps=2, num_minibatches=1, policy_hidden=(4,))
    net = ppo.network_config(pcfg, 3, 2)
    params = ppo.ActorCriticParams(
        policy=nets.policy_init(jax.random.PRNGKey(0), net.policy),
        value=nets.value_init(jax.random.PRNGKey(1), net.value),
    )
    norm = normalizer_update(normalizer_init(3), jnp.array([[1.0, 2, 3], [3.0, 6, 9]]))
    state = SimpleState(params=params, normalizer=norm)
    teacher = ds.teacher_from_ppo(pcfg, state, 3, 2)  # type: ignore[arg-type]
    x = jnp.array([2.0, 4.0, 6.0])  # the mean: normalises to 0
    expected, _ = nets.policy_apply(net.policy, params.policy, jnp.zeros(3))
    np.testing.assert_allclose(
        np.asarray(ds.teacher_action(teacher, x)), np.asarray(expected), rtol=1e-5, atol=1e-6
    )


def test_teacher_acts_through_make_inference_fn() -> None:
    """``teacher_action`` is ``inference.make_inference_fn`` of the teacher's policy and
    frozen normaliser, bit for bit, normalising or not."""
    teacher = _synth_teacher()
    raw = 3.0 * jax.random.normal(jax.random.PRNGKey(9), (7, 18)) + 1.0
    teacher = teacher.replace(normalizer=normalizer_update(teacher.normalizer, raw))
    for normalize_obs in (True, False):
        t = teacher.replace(normalize_obs=normalize_obs, obs_clip=2.0)
        act = make_inference_fn(
            t.config, t.params, t.normalizer, normalize_obs=normalize_obs, obs_clip=2.0
        )
        np.testing.assert_array_equal(np.asarray(ds.teacher_action(t, raw)), np.asarray(act(raw)))


@dataclasses.dataclass
class SimpleState:
    params: Any
    normalizer: Any


# ----------------------------------------------------------------------------- learning


@pytest.fixture(scope="module")
def synth_runs() -> dict[str, tuple[ds.DistillState, ds.DistillIterationMetrics]]:
    """30-iteration runs on the synthetic env: distillation (vmapped over 2 seeds) and
    student-scratch (PPO only, seed 0)."""
    env, teacher = SynthEnv(), _synth_teacher()
    distill = jax.jit(jax.vmap(ds.make_distill_train(_synth_cfg(), env, teacher)))
    scratch = jax.jit(
        ds.make_distill_train(_synth_cfg(lambda_act=0.0, lambda_se=0.0), env, teacher)
    )
    return {
        "distill": distill(jnp.stack([jax.random.PRNGKey(0), jax.random.PRNGKey(1)])),
        "scratch": scratch(jax.random.PRNGKey(0)),
    }


@pytest.mark.parametrize("seed", [0, 1])
def test_distillation_reduces_action_gap(synth_runs, seed: int) -> None:
    _, m = synth_runs["distill"]
    gap = np.asarray(m.rollout.action_mse[seed])
    assert gap.shape == (30,)
    assert np.all(np.isfinite(gap))
    assert gap[0] > 0.5, f"teacher actions too close to the initial student: {gap[0]}"
    assert gap[-3:].mean() < 0.2 * gap[0], f"action gap {gap[0]:.3f} -> {gap[-3:]}"
    # The estimator head learns its linear targets too.
    est = np.asarray(m.rollout.estimator_mse[seed])
    assert est[-3:].mean() < 0.5 * est[0], f"estimator error {est[0]:.3f} -> {est[-3:]}"


def test_train_vmaps_over_seeds(synth_runs) -> None:
    states, metrics = synth_runs["distill"]
    assert metrics.update.parts.action_loss.shape == (2, 30)
    assert states.env_state.obs.shape == (2, 16, 17)
    np.testing.assert_array_equal(np.asarray(states.iteration), [30, 30])
    w = states.params.student.policy.mean[0].w
    assert float(jnp.abs(w[0] - w[1]).max()) > 1e-3  # different seeds, different runs
    # Seed 0 of the vmapped run equals the unbatched init (same key -> same first rollout).
    _, scratch = synth_runs["scratch"]
    np.testing.assert_allclose(
        float(metrics.rollout.action_mse[0, 0]), float(scratch.rollout.action_mse[0]), rtol=1e-5
    )


def test_without_imitation_the_gap_stays(synth_runs) -> None:
    state, m = synth_runs["scratch"]
    gap = np.asarray(m.rollout.action_mse)
    assert gap[-3:].mean() > 0.5 * gap[0], f"gap closed without lambda_act: {gap[0]} -> {gap[-3:]}"
    # lambda_se = 0: the estimator head never moved from its initialisation.
    net = ds.network_config(_synth_cfg(), SynthEnv())
    init = nets.student_init(jax.random.split(jax.random.PRNGKey(0), 4)[1], net.student)
    for a, b in zip(
        jax.tree.leaves(state.params.student.estimator),
        jax.tree.leaves(init.estimator),
        strict=True,
    ):
        np.testing.assert_array_equal(np.asarray(a), np.asarray(b))
    np.testing.assert_allclose(np.asarray(m.update.parts.lambda_act), 0.0)
    assert int(state.env_steps) == 30 * 16 * 8 and int(state.iteration) == 30


def committed_log_names(run: str) -> list[str]:
    """The columns of a committed run's ``metrics.csv`` that a run of an env without reward
    terms, terminations or reset sampler logs besides the runner's own."""
    from mjx_async.train import runner

    csv = Path(__file__).parents[1] / "docs/results/checkpoints" / run / runner.CSV_NAME
    header = csv.read_text().splitlines()[0].split(",")
    return [
        n
        for n in header
        if n not in runner.CSV_COLUMNS and "/" not in n and not n.startswith("reset_")
    ]


def test_logged_names_are_those_of_the_committed_student_run(synth_runs) -> None:
    """A distillation iteration logs the names, in order, of the committed student run's
    metrics.csv (plots, reports and resumed runs read them by name)."""
    from mjx_async.train import runner

    _, m = synth_runs["scratch"]
    names = list(runner.flatten_metrics(jax.tree.map(lambda x: x[0], m)))
    assert names == committed_log_names("student")


def test_student_scratch_runs_without_a_teacher(synth_runs) -> None:
    """student-scratch with teacher=None: the same run as with a zero-weighted teacher."""
    cfg = ds.student_scratch_config(ppo=_synth_cfg().ppo, student=_synth_cfg().student)
    iteration = ds.make_distill_iteration(cfg, SynthEnv(), None)
    state = jax.jit(lambda k: ds.init(cfg, SynthEnv(), None, k))(jax.random.PRNGKey(0))
    for _ in range(3):
        state, m = iteration(state)
    _, ref_m = synth_runs["scratch"]
    np.testing.assert_allclose(
        np.asarray(m.update.parts.policy_loss),
        np.asarray(ref_m.update.parts.policy_loss[2]),
        rtol=1e-5,
    )
    assert float(m.rollout.action_mse) == 0.0
    assert int(state.iteration) == 3


# ----------------------------------------------------------------------------- TrackingEnv


class _CountingEnv:
    """Delegates to an env, counting traces of ``step``."""

    def __init__(self, env: Any) -> None:
        self.env = env
        self.step_traces = 0

    def __getattr__(self, name: str) -> Any:
        return getattr(self.env, name)

    def step(self, state: Any, action: jax.Array) -> Any:
        self.step_traces += 1
        return self.env.step(state, action)

    def batch_step(self, sampler: Any, state: Any, action: jax.Array) -> Any:
        self.step_traces += 1  # the trainer's step of an env with a batch step
        return self.env.batch_step(sampler, state, action)


@pytest.fixture(scope="module")
def tracking_env():
    from mjx_async.envs.registry import make_env
    from mjx_async.motion.bank import MotionBank
    from mjx_async.motion.procedural import generate_clip

    bank = MotionBank.from_clips([generate_clip("reach", 0, 1.5), generate_clip("wave", 1, 2.0)])
    return make_env("async3pt", bank)


def test_obs_layout_of_tracking_env(tracking_env) -> None:
    layout = ds.obs_layout(tracking_env)
    assert layout == ds.ObsLayout(64, 25, (64, 29), 1 + 540 + 18)
    assert layout.size == tracking_env.observation_size


def test_distill_iteration_on_tracking_env(tracking_env) -> None:
    env = _CountingEnv(tracking_env)
    cfg = ds.DistillConfig(
        ppo=ppo.PPOConfig(
            num_envs=2,
            num_steps=4,
            num_iterations=2,
            num_epochs=1,
            num_minibatches=2,
            value_hidden=(16,),
            lr_schedule="adaptive_kl",
        ),
        lambda_act_end=0.5,
        student=ds.StudentArch(
            encoder_hidden=(32,), latent_size=8, estimator_hidden=(16,), policy_hidden=(32,)
        ),
    )
    teacher = ds.random_teacher(
        jax.random.PRNGKey(1), env.teacher_observation_size, env.action_size, hidden=(16,)
    )
    state = jax.jit(lambda k: ds.init(cfg, env, teacher, k))(jax.random.PRNGKey(0))
    iteration = ds.make_distill_iteration(cfg, env, teacher)
    traces_after_init = env.step_traces
    for _ in range(2):
        state, metrics = iteration(state)
    jax.block_until_ready(state)
    assert env.step_traces - traces_after_init == 1, "the iteration was retraced"
    assert int(state.iteration) == 2 and int(state.env_steps) == 2 * 2 * 4
    assert state.reset_sampler is not None  # async3pt trains with adaptive reset sampling
    for leaf in jax.tree.leaves((metrics, state.params)):
        assert bool(jnp.all(jnp.isfinite(leaf)))
    assert float(metrics.rollout.action_mse) > 0.0
    assert float(metrics.update.parts.estimator_loss) > 0.0
    lambda_act = float(metrics.update.parts.lambda_act)
    np.testing.assert_allclose(lambda_act, 0.75, rtol=1e-6)  # iteration 1


def test_the_training_iteration_takes_the_clips_as_an_argument(tracking_env) -> None:
    """Closed over, every clip (and any MPC guidance) is a constant of the compiled
    iteration: GBs with long real clips, compiled slowly. JAX warns above
    ``jax_captured_constants_warn_bytes``; set to a quarter of the bank, it stays quiet."""
    import warnings

    bank_bytes = sum(np.asarray(x).nbytes for x in jax.tree.leaves(tracking_env.bank))
    cfg = ds.DistillConfig(
        ppo=ppo.PPOConfig(
            num_envs=2,
            num_steps=2,
            num_iterations=1,
            num_epochs=1,
            num_minibatches=1,
            value_hidden=(8,),
        ),
        student=ds.StudentArch(
            encoder_hidden=(8,), latent_size=4, estimator_hidden=(8,), policy_hidden=(8,)
        ),
    )
    teacher = ds.random_teacher(
        jax.random.PRNGKey(1),
        tracking_env.teacher_observation_size,
        tracking_env.action_size,
        hidden=(8,),
    )
    from mjx_async.train.env_protocol import env_data, env_with_data

    data = env_data(tracking_env)
    old = jax.config.jax_captured_constants_warn_bytes
    jax.config.update("jax_captured_constants_warn_bytes", bank_bytes // 4)
    try:
        with warnings.catch_warnings(record=True) as caught:
            warnings.simplefilter("always")
            init = jax.jit(lambda k, d: ds.init(cfg, env_with_data(tracking_env, d), teacher, k))
            state = init(jax.random.PRNGKey(0), data)
            state, _ = ds.make_distill_iteration(cfg, tracking_env, teacher)(state)
            jax.block_until_ready(state)
            # the same iteration closing over the env does capture the clips
            jax.jit(lambda s: ds.train_iteration(cfg, tracking_env, teacher, s)).lower(state)
    finally:
        jax.config.update("jax_captured_constants_warn_bytes", old)
    big = [str(w.message) for w in caught if "large amount of constants" in str(w.message)]
    assert len(big) == 1, big  # the closing-over trace only
