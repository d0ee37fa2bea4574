"""The plain-XLA CPU Cholesky that stands in for jaxlib 0.10.x's deadlocking LAPACK path."""

from __future__ import annotations

import subprocess
import sys
import textwrap

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from mjx_async import jax_compat


def _spd(n: int, size: int, seed: int = 0) -> np.ndarray:
    x = np.random.default_rng(seed).normal(size=(n, size, size))
    return (x @ x.transpose(0, 2, 1) + size * np.eye(size)).astype(np.float32)


def test_affected_releases() -> None:
    assert jax_compat.cpu_cholesky_affected((0, 10, 2))
    assert jax_compat.cpu_cholesky_affected((0, 11, 0))
    assert not jax_compat.cpu_cholesky_affected((0, 9, 2))
    assert not jax_compat.cpu_cholesky_affected((0, 11, 2))


def test_columns_match_numpy_and_lapack_conventions() -> None:
    a = _spd(6, 35)
    a_sym_upper_garbage = np.tril(a) + np.triu(np.full_like(a, 7.0), 1)  # lower triangle read
    got = np.asarray(jax.jit(jax_compat.cholesky_columns)(a_sym_upper_garbage))
    want = np.linalg.cholesky(a.astype(np.float64))
    np.testing.assert_allclose(got, want, rtol=1e-5, atol=1e-5 * np.abs(want).max())
    assert np.all(np.triu(got, 1) == 0.0)
    bad = a.copy()
    bad[2] = -bad[2]  # not positive definite: all NaN, the others untouched
    out = np.asarray(jax.jit(jax_compat.cholesky_columns)(bad))
    assert np.isnan(out[2]).all() and np.isfinite(out[[0, 1, 3, 4, 5]]).all()


def test_installed_lowering_is_used_by_cho_factor() -> None:
    """After ``put_model``'s install, ``jax.scipy.linalg.cho_factor`` (what MJX calls) and
    its solve give LAPACK's answers, with gradients."""
    jax_compat.install_cpu_cholesky(force=True)
    a = jnp.asarray(_spd(4, 12, seed=1))
    b = jnp.asarray(np.random.default_rng(2).normal(size=(4, 12)).astype(np.float32))

    def solve(a: jax.Array, b: jax.Array) -> jax.Array:
        f = jax.scipy.linalg.cho_factor(a)
        return jax.vmap(lambda c, x: jax.scipy.linalg.cho_solve((c, False), x))(f[0], b)

    x = np.asarray(jax.jit(solve)(a, b))
    want = np.linalg.solve(np.asarray(a, np.float64), np.asarray(b, np.float64)[..., None])
    np.testing.assert_allclose(x, want[..., 0], rtol=1e-4, atol=1e-5)
    grad = jax.grad(lambda a: jnp.sum(jnp.linalg.cholesky(a)))(a)
    assert np.isfinite(np.asarray(grad)).all()


@pytest.mark.skipif(not jax_compat.cpu_cholesky_affected(), reason="jaxlib not affected")
def test_two_concurrent_batched_choleskys_do_not_hang() -> None:
    """The repro of the deadlock: two independent batched Cholesky ops of 256 matrices,
    repeated. With LAPACK's lowering this hangs on a 2-core machine within a few calls;
    run in a subprocess with a timeout so that a regression fails instead of hanging."""
    code = textwrap.dedent(
        """
        import jax, jax.numpy as jnp
        from mjx_async.jax_compat import install_cpu_cholesky
        assert install_cpu_cholesky()
        x = jax.random.normal(jax.random.PRNGKey(0), (256, 35, 35))
        a = x @ x.transpose(0, 2, 1) + 35 * jnp.eye(35)
        f = jax.jit(lambda a, b: jnp.linalg.cholesky(a).sum() + jnp.linalg.cholesky(b).sum())
        for i in range(100):
            f(a, 2 * a + i).block_until_ready()
        print("ok")
        """
    )
    env = {"JAX_PLATFORMS": "cpu", "PATH": "/usr/bin:/bin"}
    out = subprocess.run(
        [sys.executable, "-c", code], capture_output=True, text=True, timeout=120, env=env
    )
    assert out.returncode == 0 and out.stdout.strip().endswith("ok"), out.stderr[-2000:]
