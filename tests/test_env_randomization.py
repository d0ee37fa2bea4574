"""Domain randomization: sampled ranges, nominal equivalence, physics effect, delay, contract.

One randomized student env and one plain env on 2 short procedural clips, 2 envs each; the
jitted functions are module-scoped and shared.
"""

from __future__ import annotations

import dataclasses

import jax
import jax.numpy as jnp
import numpy as np
import pytest
from env_fns import CompiledEnv

from mjx_async.envs import TrackingEnv, student_config
from mjx_async.envs.config import DomainRandConfig
from mjx_async.envs.physics import physics_preset
from mjx_async.envs.randomization import DomainParams
from mjx_async.errors import ConfigError
from mjx_async.motion.bank import MotionBank
from mjx_async.motion.procedural import generate_clip

NUM_ENVS = 2
# Foot contacts only, with the shipped solver settings (5 / 8 iterations): with the fast
# preset's 2 unconverged iterations, two differently fused but equal-valued programs
# drift apart by ~1e-5 rad in 10 steps, which would hide what these tests check (the
# plumbing); 6 pairs instead of 49 keep the compile short.
_CFG = dataclasses.replace(
    student_config(),
    physics=dataclasses.replace(physics_preset("faithful"), contacts="feet", timestep_s=0.005),
)
DR = DomainRandConfig(
    enabled=True,
    push_interval_steps=(3, 6),
    obs_noise=(("proprio", 0.02),),
)


@pytest.fixture(scope="module")
def bank() -> MotionBank:
    return MotionBank.from_clips([generate_clip("reach", 0, 1.5), generate_clip("wave", 1, 2.0)])


@pytest.fixture(scope="module")
def dr_env(bank) -> TrackingEnv:
    return TrackingEnv(bank, dataclasses.replace(_CFG, domain_rand=DR))


@pytest.fixture(scope="module")
def plain_env(bank) -> TrackingEnv:
    return TrackingEnv(bank, _CFG)


@pytest.fixture(scope="module")
def dr(dr_env) -> CompiledEnv:
    return CompiledEnv(dr_env)


@pytest.fixture(scope="module")
def plain(plain_env) -> CompiledEnv:
    return CompiledEnv(plain_env)


def _neutral(env: TrackingEnv, n: int = NUM_ENVS) -> DomainParams:
    d = env.domain
    assert d is not None
    return DomainParams(
        friction_scale=jnp.ones((n,)),
        mass_scale=jnp.ones((n, len(DR.mass_bodies))),
        com_offset_m=jnp.zeros((n, 3)),
        kp_scale=jnp.ones((n, d.num_actuators)),
        kd_scale=jnp.ones((n, d.num_actuators)),
        delay_steps=jnp.zeros((n,), jnp.int32),
        action_buffer=jnp.zeros((n, d.max_delay + 1, env.action_size)),
        steps_to_push=jnp.full((n,), 10**6, jnp.int32),
    )


@pytest.fixture(scope="module")
def start(plain_env, plain, dr):
    """The same start (clip 0, frame 5) in both envs; the DR one with the plain data."""
    keys = jax.random.split(jax.random.PRNGKey(7), NUM_ENVS)
    clip = jnp.zeros((NUM_ENVS,), jnp.int32)
    frame = jnp.full((NUM_ENVS,), 5, jnp.int32)
    p = plain.reset_at(keys, clip, frame)
    d = dr.reset_at(keys, clip, frame)
    return p, d.replace(data=p.data)


def _actions(key: int, steps: int, size: int) -> np.ndarray:
    rng = np.random.default_rng(key)
    return rng.uniform(-1.0, 1.0, (steps, NUM_ENVS, size)).astype(np.float32)


def _run(step, state, actions) -> list:
    out = []
    for a in actions:
        state = step(state, jnp.asarray(a))
        out.append(np.asarray(state.data.qpos))
    return out


# ----------------------------------------------------------------------------- config


def test_config_off_by_default_and_validated() -> None:
    assert student_config().domain_rand.enabled is False
    with pytest.raises(ConfigError, match="mass_scale"):
        DomainRandConfig(mass_scale=(1.2, 0.8))
    with pytest.raises(ConfigError, match="action_delay_steps"):
        DomainRandConfig(action_delay_steps=(0, -1))
    with pytest.raises(ConfigError, match="obs_noise"):
        DomainRandConfig(obs_noise=(("no_such_term", 0.1),))


def test_unknown_body_name_is_rejected(bank) -> None:
    bad = dataclasses.replace(DR, mass_bodies=("torso_link", "no_such_body"))
    with pytest.raises(ConfigError, match="no_such_body"):
        TrackingEnv(bank, dataclasses.replace(student_config(), domain_rand=bad))


def test_plain_env_has_no_domain_state(plain_env, start) -> None:
    assert plain_env.domain is None
    assert start[0].domain is None


# ----------------------------------------------------------------------------- sampling


def test_sampled_values_lie_in_the_configured_ranges(dr_env) -> None:
    p = jax.jit(jax.vmap(dr_env.domain.sample))(jax.random.split(jax.random.PRNGKey(0), 512))
    for field, (lo, hi) in (
        ("friction_scale", DR.friction_scale),
        ("mass_scale", DR.mass_scale),
        ("kp_scale", DR.kp_scale),
        ("kd_scale", DR.kd_scale),
    ):
        v = np.asarray(getattr(p, field))
        assert v.min() >= lo and v.max() <= hi, field
        assert v.max() - v.min() > 0.5 * (hi - lo), f"{field} does not spread over its range"
    assert np.abs(np.asarray(p.com_offset_m)).max() <= DR.com_offset_m
    assert set(np.unique(p.delay_steps)) == set(range(DR.action_delay_steps[1] + 1))
    s = np.asarray(p.steps_to_push)
    assert s.min() >= DR.push_interval_steps[0] and s.max() <= DR.push_interval_steps[1]
    assert p.action_buffer.shape == (512, DR.action_delay_steps[1] + 1, dr_env.action_size)
    assert not np.asarray(p.action_buffer).any()


def test_obs_noise_std_covers_only_the_named_segment(dr_env) -> None:
    std = np.asarray(dr_env.domain.obs_noise_std)
    assert std.shape == (dr_env.observation_size,)
    n_prop = 2 * dr_env.num_joints + 6
    np.testing.assert_allclose(std[:n_prop], 0.02, rtol=1e-6)
    np.testing.assert_array_equal(std[n_prop:], 0.0)


# ----------------------------------------------------------------------------- physics


def test_neutral_params_reproduce_the_unrandomized_physics(
    plain_env, dr_env, plain, dr, start
) -> None:
    p, d = start
    d = d.replace(domain=_neutral(dr_env))
    acts = _actions(0, 10, plain_env.action_size)
    q_plain = _run(plain.step_no_reset, p, acts)
    q_dr = _run(dr.step_no_reset, d, acts)
    # Equal values in two differently fused float32 programs: ~1e-6 rad after 10 steps
    # (a real parameter change moves the state by > 1e-4, see the next test).
    for a, b in zip(q_plain, q_dr, strict=True):
        np.testing.assert_allclose(a, b, rtol=0, atol=5e-6)


def test_friction_and_mass_change_the_physics(dr_env, dr, start) -> None:
    _, d = start
    acts = _actions(1, 15, dr_env.action_size)
    neutral = _neutral(dr_env)
    for changed in (
        neutral.replace(friction_scale=jnp.array([1.0, 0.05])),
        neutral.replace(mass_scale=neutral.mass_scale.at[1, 0].set(3.0)),
    ):
        q = _run(dr.step_no_reset, d.replace(domain=changed), acts)
        gap = np.abs(q[-1][0] - q[-1][1]).max()
        assert gap > 1e-4, f"no physics change (max |dq| = {gap})"


def test_friction_scale_reaches_the_explicit_foot_floor_pairs(dr_env) -> None:
    """The scene's foot contacts are <pair>s with their own friction: it is scaled too."""
    d = dr_env.domain
    params = _neutral(dr_env, 1)
    params = jax.tree.map(lambda x: x[0], params).replace(friction_scale=jnp.float32(0.5))
    model = d.model(params)
    nominal = np.asarray(dr_env.mjx_model.pair_friction)
    scaled = np.asarray(model.pair_friction)
    m = dr_env.robot.model
    foot = [i for i in range(m.npair) if m.pair(i).name.endswith("_floor")]
    assert foot, "the env model has no floor pairs"
    np.testing.assert_allclose(scaled[foot, :2], 0.5 * nominal[foot, :2], rtol=1e-6)
    np.testing.assert_array_equal(scaled[foot, 2:], nominal[foot, 2:])


def test_action_delay_shifts_the_trajectory(dr_env, dr, start) -> None:
    _, d = start
    k, steps = 2, 10
    acts = _actions(2, steps, dr_env.action_size)
    neutral = _neutral(dr_env)
    delayed = neutral.replace(delay_steps=jnp.array([0, k], jnp.int32))
    shifted = acts.copy()
    # env 0: undelayed, fed env 1's actions k steps late (zeros first)
    shifted[:, 0] = np.concatenate([np.zeros_like(acts[:k, 1]), acts[: steps - k, 1]])
    q = _run(dr.step_no_reset, d.replace(domain=delayed), shifted)
    for t, qt in enumerate(q):
        np.testing.assert_array_equal(qt[0], qt[1], err_msg=f"step {t}")
    # and the delay matters: the same actions undelayed give another trajectory
    q_undelayed = _run(dr.step_no_reset, d.replace(domain=neutral), acts)
    assert np.abs(q_undelayed[-1][1] - q[-1][1]).max() > 1e-4


# ----------------------------------------------------------------------------- contract


def test_randomized_env_compiles_once_without_nan(dr_env, dr) -> None:
    state = dr.reset(jax.random.split(jax.random.PRNGKey(3), NUM_ENVS))
    assert not np.allclose(state.domain.friction_scale[0], state.domain.friction_scale[1])
    pushes = 0
    key = jax.random.PRNGKey(4)
    for _ in range(30):
        key, k = jax.random.split(key)
        a = jax.random.uniform(k, (NUM_ENVS, dr_env.action_size), minval=-1.0, maxval=1.0)
        before = np.asarray(state.domain.steps_to_push)
        state = dr.step(state, a)
        pushes += int((np.asarray(state.domain.steps_to_push) > before).sum())
        for leaf in jax.tree.leaves((state.obs, state.reward, state.data.qpos, state.metrics)):
            assert np.isfinite(np.asarray(leaf, np.float64)).all()
    assert dr.step_traces == 1
    assert pushes > 0
