"""A work-around for a deadlock of jaxlib 0.10.x's batched CPU Cholesky.

jaxlib 0.10.0 to 0.11.0 split a batched LAPACK Cholesky (``potrf``) into chunks that run
on XLA:CPU's intra-op thread pool, and the calling pool thread blocks until the chunks
finish. When as many independent batched Cholesky ops run at once as the pool has
threads (two on a 2-core machine), every pool thread waits for chunks that no thread is
left to run, and the process hangs with the CPU idle. MJX factorizes the mass matrix and
the constraint solver's Hessian with ``jax.scipy.linalg.cho_factor``, so a vmapped MJX
step over more than about 32 envs can hang on CPU (seen here: a CPU training run of 256
envs stopped for good in its first iteration; a two-op repro hangs at batch 64).
jaxlib 0.11.1 and later builds leave the parallel path out; our GPU machine's 0.11.2 is
not affected, nor is any GPU (cuSOLVER).

``install_cpu_cholesky()`` replaces the CPU lowering of ``cholesky_p`` for real
dtypes by a column-by-column Cholesky in plain XLA ops (a ``fori_loop`` over columns):
no LAPACK call, so nothing blocks on the pool. It matches LAPACK to float rounding
(1e-6 relative in float32) with LAPACK's failure convention (a matrix that is not
positive definite comes back all NaN), compiles in a fraction of a second and runs at
LAPACK's speed for MJX's 35 x 35 matrices (0.86 vs 0.92 ms for 32 of them on 2 cores).
It is installed by ``envs.physics.put_model``, before any MJX model is used, and only on
affected jaxlib releases; it applies to the whole process (the lowering is per
primitive). Set ``MJX_ASYNC_LAPACK_CHOLESKY=1`` to keep LAPACK.
"""

from __future__ import annotations

import os
from typing import Any

#: jaxlib releases with the blocking parallel LAPACK batch path (first and past-last).
AFFECTED_JAXLIB = ((0, 10, 0), (0, 11, 1))
_installed = False


def _jaxlib_version() -> tuple[int, ...]:
    import jaxlib

    parts = []
    for p in jaxlib.__version__.split(".")[:3]:
        digits = "".join(c for c in p if c.isdigit())
        parts.append(int(digits or 0))
    return tuple(parts)


def cpu_cholesky_affected(version: tuple[int, ...] | None = None) -> bool:
    """Whether this jaxlib (or ``version``) has the blocking batched CPU Cholesky."""
    v = _jaxlib_version() if version is None else tuple(version)
    return AFFECTED_JAXLIB[0] <= v < AFFECTED_JAXLIB[1]


def cholesky_columns(a: Any) -> Any:
    """Lower Cholesky factor of the (batched) symmetric positive definite ``a``.

    Reads the lower triangle only, as LAPACK's ``potrf('L')`` does; returns zeros above
    the diagonal, and an all-NaN matrix where ``a`` is not positive definite.
    """
    import jax
    import jax.numpy as jnp

    n = a.shape[-1]
    idx = jnp.arange(n)

    def column(j: Any, lower: Any) -> Any:
        row_j = jax.lax.dynamic_index_in_dim(lower, j, axis=-2, keepdims=False)
        row_j = jnp.where(idx < j, row_j, 0.0)  # L[j, :j]
        a_j = jax.lax.dynamic_index_in_dim(a, j, axis=-1, keepdims=False)  # a[:, j]
        v = a_j - jnp.einsum("...ik,...k->...i", lower, row_j)
        pivot = jax.lax.dynamic_index_in_dim(v, j, axis=-1, keepdims=False)
        col = jnp.where(idx >= j, v / jnp.sqrt(pivot)[..., None], 0.0)
        return jax.lax.dynamic_update_index_in_dim(lower, col[..., :, None], j, axis=-1)

    lower = jax.lax.fori_loop(0, n, column, jnp.zeros_like(a))
    diag = jnp.diagonal(lower, axis1=-2, axis2=-1)
    ok = jnp.all(jnp.isfinite(diag) & (diag > 0), axis=-1)
    return jnp.where(ok[..., None, None], lower, jnp.nan)


def install_cpu_cholesky(force: bool = False) -> bool:
    """Lower ``cholesky_p`` on CPU without LAPACK (real dtypes); idempotent.

    Returns whether the plain-XLA lowering is in place. Does nothing (returns False)
    on unaffected jaxlib releases unless ``force``, or when ``MJX_ASYNC_LAPACK_CHOLESKY=1``.
    """
    global _installed
    if _installed:
        return True
    if os.environ.get("MJX_ASYNC_LAPACK_CHOLESKY") == "1":
        return False
    if not (force or cpu_cholesky_affected()):
        return False
    import numpy as np
    from jax._src.interpreters import mlir
    from jax._src.lax import linalg as lax_linalg

    lapack_rule = lax_linalg._cholesky_cpu_lowering
    columns_rule = mlir.lower_fun(cholesky_columns, multiple_results=False)

    def rule(ctx: Any, operand: Any) -> Any:
        if np.issubdtype(ctx.avals_in[0].dtype, np.complexfloating):
            return lapack_rule(ctx, operand)
        return columns_rule(ctx, operand)

    mlir.register_lowering(lax_linalg.cholesky_p, rule, platform="cpu")
    _installed = True
    return True
