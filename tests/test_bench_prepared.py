"""``bench.physics.PreparedBench``: rollouts compiled up front (several at once) and
timed afterwards give the same results as compiling each when it runs."""

from __future__ import annotations

import jax
import jax.numpy as jnp
import numpy as np

from mjx_async.bench.physics import PreparedBench, compile_all, run_prepared


def _prepared(scale: float) -> PreparedBench:
    def rollout(x: jax.Array, key: jax.Array) -> jax.Array:
        return x * scale + jax.random.uniform(key, x.shape)

    x0 = jnp.arange(6.0)
    return PreparedBench(
        lowered=jax.jit(rollout, donate_argnums=0).lower(x0, jax.random.PRNGKey(0)),
        state=x0,
        arg=lambda i: jax.random.PRNGKey(i),
        num_envs=6,
        control_steps=1,
    )


def _expected(scale: float, calls: int) -> np.ndarray:
    x = np.arange(6.0, dtype=np.float32)
    for i in range(calls + 1):
        x = x * np.float32(scale) + np.asarray(jax.random.uniform(jax.random.PRNGKey(i), (6,)))
    return x


def test_compiled_in_threads_then_timed_matches_compiled_on_demand() -> None:
    scales = (0.5, 1.0, 2.0, 3.0)
    together = [_prepared(s) for s in scales]
    compile_all(together, threads=4)
    assert all(p.compiled is not None and p.compile_s >= 0 for p in together)
    for s, p in zip(scales, together, strict=True):
        state, seconds, first_s = run_prepared(p, calls=3)
        np.testing.assert_allclose(np.asarray(state), _expected(s, 3), rtol=1e-6)
        assert seconds > 0 and first_s > 0 and p.state is None  # the input was consumed
    lazy = _prepared(2.0)
    state, _, _ = run_prepared(lazy, calls=3)  # compiles on demand
    assert lazy.compiled is not None
    np.testing.assert_allclose(np.asarray(state), _expected(2.0, 3), rtol=1e-6)
    one_by_one = [_prepared(s) for s in scales]
    compile_all(one_by_one, threads=1)
    assert all(p.compiled is not None for p in one_by_one)


def test_bench_env_writes_the_study_table_with_up_front_compiles(tmp_path) -> None:
    """``mjx-async bench env`` (the physics study for one preset) end to end on CPU, raw
    physics only (no env names): C MuJoCo first, then the preset's MJX rollout compiled
    up front and timed, the table written to --out."""
    from mjx_async.cli import main

    out = tmp_path / "study.md"
    argv = ["bench", "env", "--envs", "2", "--names", "--steps", "2", "--calls", "1"]
    argv += ["--cpu-batch", "2", "--compile-threads", "2", "--out", str(out)]
    assert main(argv) == 0
    lines = out.read_text().splitlines()
    assert lines[0].startswith("| what | physics | envs | env steps/s")
    c_row = next(x for x in lines if x.startswith("| C MuJoCo rollout"))
    raw = next(x for x in lines if x.startswith("| raw MJX physics | fast | 2 |"))
    assert float(raw.split("|")[4].replace(",", "")) > 0
    assert raw.split("|")[6].strip() == "1.00" and "faithful" in c_row
    assert not [x for x in lines if "skipped" in x or x.startswith("| env ")]


def test_a_failing_row_is_reported_and_the_study_goes_on(tmp_path, monkeypatch) -> None:
    """MJX has no elliptic cone for condim-1 contacts (the hand-leg pairs; refused by
    ``put_model``): that variant's row says FAILED with the reason; the rows around it
    are still measured."""
    from mjx_async.bench import physics_study
    from mjx_async.envs.physics import PhysicsConfig

    bad = PhysicsConfig(contacts="feet_hands_legs", cone="elliptic")
    good = PhysicsConfig(contacts="feet", solver_iterations=2, ls_iterations=4, timestep_s=0.005)
    monkeypatch.setattr(physics_study, "VARIANTS", (("bad", bad), ("good", good)))
    out = tmp_path / "study.md"
    argv = ["--env-presets", "fast=2", "--names", "--variant-envs", "2", "--steps", "2"]
    argv += ["--calls", "1", "--cpu-batch", "2", "--compile-threads", "2", "--out", str(out)]
    assert physics_study.main(argv) == 0
    lines = out.read_text().splitlines()
    failed = [x for x in lines if "FAILED" in x]
    assert len(failed) == 1 and failed[0].startswith("| variant bad: FAILED (ConfigError")
    assert "no elliptic cone for condim-1" in failed[0]
    good_row = next(x for x in lines if x.startswith("| raw MJX physics | good | 2 |"))
    assert float(good_row.split("|")[4].replace(",", "")) > 0
    assert any(x.startswith("| raw MJX physics | fast | 2 |") for x in lines)
