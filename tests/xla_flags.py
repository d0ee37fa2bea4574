"""XLA flags that make the suite's CPU compiles faster, set by ``conftest.py`` before JAX loads.

XLA's CPU compiles dominate a cold run of the suite, and CI always starts cold (a clean clone
has no compilation cache). These three flags together halve the compile of an MJX env step
for a step that runs about 1.4x slower, which the tests' short rollouts do not feel
(``tools/bench_test_compile.py``; docs/log/benchmarks_2026-12.md, "Test-suite compile
flags"). They are
set only under the pinned jaxlib, whose XLA knows them (an unknown flag in ``XLA_FLAGS``
aborts the process), never override a flag the user set, and
``MJX_ASYNC_TEST_XLA_FLAGS=0`` turns them off. Training and benchmarks never use them.
"""

from __future__ import annotations

import os
from importlib.metadata import PackageNotFoundError, version

#: The jaxlib these flags were measured with (pyproject.toml pins it).
JAXLIB_VERSION = "0.10.2"

FAST_COMPILE_FLAGS: tuple[str, ...] = (
    "--xla_cpu_use_thunk_runtime=false",
    "--xla_cpu_use_fusion_emitters=false",
    "--xla_backend_optimization_level=0",
)


def fast_compile_flags_apply() -> bool:
    """Whether the flags are wanted (not turned off) and known (the pinned jaxlib)."""
    if os.environ.get("MJX_ASYNC_TEST_XLA_FLAGS", "1") == "0":
        return False
    try:
        return version("jaxlib") == JAXLIB_VERSION
    except PackageNotFoundError:
        return False


def _flag_name(flag: str) -> str:
    return flag.split("=")[0]


def flag_names(xla_flags: str) -> set[str]:
    """The names (``--name`` without ``=value``) that an ``XLA_FLAGS`` string sets."""
    return {_flag_name(f) for f in xla_flags.split()}


def with_fast_compile_flags(xla_flags: str) -> str:
    """``xla_flags`` plus every fast-compile flag whose name it does not already set."""
    user = flag_names(xla_flags)
    added = [f for f in FAST_COMPILE_FLAGS if _flag_name(f) not in user]
    return " ".join([*xla_flags.split(), *added])


def apply_fast_compile_flags() -> None:
    """Add the flags to ``os.environ["XLA_FLAGS"]`` when they apply (before JAX loads)."""
    if fast_compile_flags_apply():
        os.environ["XLA_FLAGS"] = with_fast_compile_flags(os.environ.get("XLA_FLAGS", ""))
