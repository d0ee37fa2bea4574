"""Shared test set-up: CPU JAX, a persistent compilation cache, hypothesis profile."""

from __future__ import annotations

import os
from pathlib import Path

# Tests run on CPU; without this JAX can stall probing for accelerators.
os.environ.setdefault("JAX_PLATFORMS", "cpu")
_REPO = Path(__file__).resolve().parents[1]
os.environ.setdefault("JAX_COMPILATION_CACHE_DIR", str(_REPO / ".jax_cache"))

# Faster XLA CPU compiles for the cold runs of CI (tests/xla_flags.py says which and why).
from xla_flags import apply_fast_compile_flags  # noqa: E402

apply_fast_compile_flags()

import jax  # noqa: E402
import pytest  # noqa: E402
from hypothesis import HealthCheck, settings  # noqa: E402

jax.config.update("jax_compilation_cache_dir", os.environ["JAX_COMPILATION_CACHE_DIR"])
jax.config.update("jax_persistent_cache_min_compile_time_secs", 1.0)

# "ci" (the default) draws the same examples on every run, so that a landing never fails
# on a case no earlier run saw; HYPOTHESIS_PROFILE=explore draws new ones each time.
settings.register_profile(
    "ci",
    max_examples=60,
    deadline=None,
    derandomize=True,
    suppress_health_check=[HealthCheck.too_slow],
)
settings.register_profile(
    "explore", max_examples=300, deadline=None, suppress_health_check=[HealthCheck.too_slow]
)
settings.load_profile(os.environ.get("HYPOTHESIS_PROFILE", "ci"))

#: Real G1 clips shipped beside the repository (optional; tests using them skip if absent).
SHARED_MOTIONS = Path(
    os.environ.get("MJX_ASYNC_SHARED_MOTIONS", _REPO.parent / "shared" / "motions")
)


@pytest.fixture(scope="session")
def shared_motions() -> Path:
    if not SHARED_MOTIONS.is_dir():
        pytest.skip(f"real motion clips not present at {SHARED_MOTIONS}")
    return SHARED_MOTIONS


@pytest.fixture(scope="session")
def egl():
    """Skip unless offscreen OpenGL through EGL works here (checked in a subprocess)."""
    import subprocess
    import sys

    code = (
        "import mujoco; m = mujoco.MjModel.from_xml_string('<mujoco/>');"
        "r = mujoco.Renderer(m, 8, 8); r.close()"
    )
    env = {**os.environ, "MUJOCO_GL": "egl"}
    try:
        ok = subprocess.run([sys.executable, "-c", code], env=env, timeout=60).returncode == 0
    except subprocess.TimeoutExpired:
        ok = False
    if not ok:
        pytest.skip("no offscreen OpenGL (EGL) on this machine")
    return env


@pytest.fixture(scope="session")
def g1():
    from mjx_async.robot import load_g1

    return load_g1()
