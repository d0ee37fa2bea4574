"""Optax-free Adam / AdamW, clipping and schedules against optax and hand-derived values."""

from __future__ import annotations

import math

import jax
import jax.numpy as jnp
import numpy as np
import optax
import pytest

from mjx_async.errors import ConfigError
from mjx_async.train import optim


def _problem():
    """A small MLP regression problem: params pytree (dict of arrays) and a loss."""
    k = jax.random.split(jax.random.PRNGKey(0), 4)
    params = {
        "w1": jax.random.normal(k[0], (3, 8)) * 0.5,
        "b1": jnp.zeros((8,)),
        "w2": jax.random.normal(k[1], (8, 1)) * 0.5,
        "b2": jnp.zeros((1,)),
    }
    x = jax.random.normal(k[2], (32, 3))
    y = jnp.sin(x[:, :1]) + 0.3 * x[:, 1:2] ** 2

    def loss(p):
        h = jnp.tanh(x @ p["w1"] + p["b1"])
        return jnp.mean((h @ p["w2"] + p["b2"] - y) ** 2)

    return params, jax.grad(loss)


def _run_ours(cfg: optim.AdamConfig, lr: float, steps: int = 100, max_norm: float | None = None):
    params, grad = _problem()

    @jax.jit
    def step(p, s):
        g = grad(p)
        if max_norm is not None:
            g, _ = optim.clip_by_global_norm(g, max_norm)
        return optim.adam_step(p, g, s, lr, cfg)

    state = optim.adam_init(params)
    for _ in range(steps):
        params, state = step(params, state)
    return params, state


def _run_optax(tx, steps: int = 100):
    params, grad = _problem()
    opt_state = tx.init(params)

    @jax.jit
    def step(p, s):
        updates, s = tx.update(grad(p), s, p)
        return optax.apply_updates(p, updates), s

    for _ in range(steps):
        params, opt_state = step(params, opt_state)
    return params


def _assert_trees_close(a, b, atol: float) -> None:
    for x, y in zip(jax.tree_util.tree_leaves(a), jax.tree_util.tree_leaves(b), strict=True):
        np.testing.assert_allclose(np.asarray(x), np.asarray(y), atol=atol, rtol=0)


def test_adam_matches_optax_over_100_steps() -> None:
    ours, state = _run_ours(optim.AdamConfig(), lr=1e-2)
    ref = _run_optax(optax.adam(1e-2))
    _assert_trees_close(ours, ref, atol=1e-6)
    assert int(state.step) == 100
    # The parameters actually moved (the comparison is not between two no-ops).
    start, _ = _problem()
    assert float(jnp.max(jnp.abs(ours["w1"] - start["w1"]))) > 0.1


def test_adamw_matches_optax_over_100_steps() -> None:
    cfg = optim.AdamConfig(b1=0.8, b2=0.99, eps=1e-7, weight_decay=0.05)
    ours, _ = _run_ours(cfg, lr=5e-3)
    ref = _run_optax(optax.adamw(5e-3, b1=0.8, b2=0.99, eps=1e-7, weight_decay=0.05))
    _assert_trees_close(ours, ref, atol=1e-6)
    # Weight decay changes the result: plain Adam with the same moments differs.
    plain, _ = _run_ours(optim.AdamConfig(b1=0.8, b2=0.99, eps=1e-7), lr=5e-3)
    assert float(jnp.max(jnp.abs(plain["w1"] - ours["w1"]))) > 1e-4


def test_clipped_adam_matches_optax_chain() -> None:
    ours, _ = _run_ours(optim.AdamConfig(), lr=1e-2, max_norm=0.05)
    ref = _run_optax(optax.chain(optax.clip_by_global_norm(0.05), optax.adam(1e-2)))
    _assert_trees_close(ours, ref, atol=1e-6)


@pytest.mark.parametrize("max_norm", [0.1, 1.0, 100.0])
def test_clip_by_global_norm_matches_optax(max_norm: float) -> None:
    grads = {"a": jnp.array([3.0, 0.0]), "b": (jnp.array([[0.0, 4.0]]), jnp.array(12.0))}
    clipped, norm = optim.clip_by_global_norm(grads, max_norm)
    assert float(norm) == pytest.approx(13.0)  # sqrt(9 + 16 + 144)
    ref, _ = optax.clip_by_global_norm(max_norm).update(grads, optax.EmptyState())
    _assert_trees_close(clipped, ref, atol=1e-7)
    assert float(optim.global_norm(clipped)) == pytest.approx(min(13.0, max_norm), rel=1e-6)


def test_schedules_hand_values() -> None:
    const = optim.ScheduleConfig("constant", 1e-3, 0.0, 10)
    lin = optim.ScheduleConfig("linear", 1e-3, 1e-4, 10)
    cos = optim.ScheduleConfig("cosine", 1e-3, 1e-4, 10)
    assert float(optim.schedule_value(const, 7)) == pytest.approx(1e-3)
    assert float(optim.schedule_value(lin, 0)) == pytest.approx(1e-3)
    assert float(optim.schedule_value(lin, 5)) == pytest.approx(5.5e-4)
    assert float(optim.schedule_value(lin, 10)) == pytest.approx(1e-4)
    assert float(optim.schedule_value(lin, 25)) == pytest.approx(1e-4)  # clamped
    # cosine at 1/4: end + (init - end) * (1 + cos(pi/4)) / 2
    expected = 1e-4 + 9e-4 * 0.5 * (1 + math.cos(math.pi / 4))
    assert float(optim.schedule_value(cos, 2.5)) == pytest.approx(expected, rel=1e-6)
    assert float(optim.schedule_value(cos, 5)) == pytest.approx(5.5e-4, rel=1e-6)
    assert float(optim.schedule_value(cos, 10)) == pytest.approx(1e-4, rel=1e-5)
    # Matches optax's schedules too.
    ref_cos = optax.cosine_decay_schedule(1e-3, 10, alpha=0.1)
    ref_lin = optax.linear_schedule(1e-3, 1e-4, 10)
    for step in range(12):
        assert float(optim.schedule_value(cos, step)) == pytest.approx(
            float(ref_cos(step)), rel=1e-5
        )
        assert float(optim.schedule_value(lin, step)) == pytest.approx(
            float(ref_lin(step)), rel=1e-5
        )
    # Traced steps work.
    jitted = jax.jit(lambda s: optim.schedule_value(lin, s))
    assert float(jitted(jnp.int32(5))) == pytest.approx(5.5e-4)


def test_kl_adaptive_lr() -> None:
    target = 0.01
    assert float(optim.kl_adaptive_lr(1e-3, 0.05, target, 1e-5, 1e-2)) == pytest.approx(1e-3 / 1.5)
    assert float(optim.kl_adaptive_lr(1e-3, 0.001, target, 1e-5, 1e-2)) == pytest.approx(1.5e-3)
    assert float(optim.kl_adaptive_lr(1e-3, 0.01, target, 1e-5, 1e-2)) == pytest.approx(1e-3)
    # Boundaries: exactly 2 * target and target / 2 leave the rate alone.
    assert float(optim.kl_adaptive_lr(1e-3, 0.02, target, 1e-5, 1e-2)) == pytest.approx(1e-3)
    assert float(optim.kl_adaptive_lr(1e-3, 0.005, target, 1e-5, 1e-2)) == pytest.approx(1e-3)
    # Clipped to the bounds.
    assert float(optim.kl_adaptive_lr(9e-3, 0.0, target, 1e-5, 1e-2)) == pytest.approx(1e-2)
    assert float(optim.kl_adaptive_lr(1.2e-5, 1.0, target, 1e-5, 1e-2)) == pytest.approx(1e-5)


@pytest.mark.parametrize(
    ("kwargs", "field"),
    [
        ({"b1": 1.0}, "b1"),
        ({"b2": -0.1}, "b2"),
        ({"eps": float("nan")}, "eps"),
        ({"weight_decay": -1.0}, "weight_decay"),
    ],
)
def test_adam_config_rejects_bad_values(kwargs: dict, field: str) -> None:
    with pytest.raises(ConfigError, match=rf"AdamConfig\.{field}"):
        optim.AdamConfig(**kwargs)


def test_schedule_config_rejects_bad_values() -> None:
    with pytest.raises(ConfigError, match=r"ScheduleConfig\.kind"):
        optim.ScheduleConfig("exponential")  # type: ignore[arg-type]
    with pytest.raises(ConfigError, match=r"ScheduleConfig\.total_steps"):
        optim.ScheduleConfig("linear", 1e-3, 0.0, 0)


def test_a_leaf_held_by_step_scale_starts_at_steps_of_lr_not_several_times_it() -> None:
    """Post-training's critic warm-up holds the actor still for hundreds of steps. Held by
    ``step_scale = 0`` its moments follow its gradient, and its first step is ~lr; held by
    a zero gradient, its moments start from zero late in the shared step count and its
    first steps are 2-4.4x lr (the first actor iteration's KL blow-up)."""
    cfg = optim.AdamConfig()
    lr, g, held = 1e-3, {"w": jnp.full((3,), 0.5)}, 600
    p0 = {"w": jnp.zeros((3,))}

    def first_steps(scale_held: float, grad_held: float) -> np.ndarray:
        params, state = p0, optim.adam_init(p0)
        for _ in range(held):
            gh = jax.tree_util.tree_map(lambda x: grad_held * x, g)
            params, state = optim.adam_step(params, gh, state, lr, cfg, {"w": scale_held})
        assert np.all(np.asarray(params["w"]) == 0.0)  # held still either way
        sizes = []
        for _ in range(20):
            before = np.asarray(params["w"])
            params, state = optim.adam_step(params, g, state, lr, cfg, {"w": 1.0})
            sizes.append(float(np.max(np.abs(np.asarray(params["w"]) - before))))
        return np.asarray(sizes)

    by_scale = first_steps(0.0, 1.0)
    by_zero_grad = first_steps(1.0, 0.0)
    np.testing.assert_allclose(by_scale, lr, rtol=1e-4)
    assert by_zero_grad[0] > 2.0 * lr and by_zero_grad.max() > 4.0 * lr


def test_step_scale_none_is_the_plain_step_bitwise() -> None:
    params, grad = _problem()
    state = optim.adam_init(params)
    g = grad(params)
    ones = jax.tree_util.tree_map(lambda _: jnp.ones(()), params)
    a, sa = optim.adam_step(params, g, state, 1e-3, optim.AdamConfig())
    b, sb = optim.adam_step(params, g, state, 1e-3, optim.AdamConfig(), ones)
    leaves_a, leaves_b = jax.tree_util.tree_leaves((a, sa)), jax.tree_util.tree_leaves((b, sb))
    for x, y in zip(leaves_a, leaves_b, strict=True):
        assert np.asarray(x).tobytes() == np.asarray(y).tobytes()
