"""How much the test suite's XLA flags (tests/xla_flags.py) save on a cold MJX compile.

Each row runs in a fresh process with no compilation cache: build the sync_wsc env on the
two procedural clips the env tests use, then time the trace and the XLA compile of
``jit(vmap(env.step))`` at 2 envs and 50 compiled steps. Prints each row and the ratio of
the flagged compile to the baseline compile, both measured by this one call.

    JAX_PLATFORMS=cpu .venv/bin/python tools/bench_test_compile.py [--repeats N]
"""

from __future__ import annotations

import argparse
import json
import os
import subprocess
import sys
from pathlib import Path

_REPO = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(_REPO / "tests"))
from xla_flags import FAST_COMPILE_FLAGS  # noqa: E402

_ROW = """
import json, time
import jax, jax.numpy as jnp
from mjx_async.envs.registry import make_env
from mjx_async.motion.bank import MotionBank
from mjx_async.motion.procedural import generate_clip

bank = MotionBank.from_clips([generate_clip("reach", 0, 1.5), generate_clip("wave", 1, 2.0)])
env = make_env("sync_wsc", bank)
keys = jax.random.split(jax.random.PRNGKey(0), 2)
clips, frames = jnp.arange(2, dtype=jnp.int32), jnp.array([0, 13], jnp.int32)
state = jax.block_until_ready(jax.jit(jax.vmap(env.reset_at))(keys, clips, frames))
action = jnp.zeros((2, env.action_size))
t0 = time.perf_counter()
lowered = jax.jit(jax.vmap(env.step)).lower(state, action)
t1 = time.perf_counter()
step = lowered.compile()
t2 = time.perf_counter()
for _ in range(50):
    state = step(state, action)
jax.block_until_ready(state)
t3 = time.perf_counter()
print(json.dumps({"trace_s": t1 - t0, "compile_s": t2 - t1, "steps50_s": t3 - t2}))
"""


def measure(xla_flags: str) -> dict[str, float]:
    """One cold row in a fresh process under ``XLA_FLAGS=xla_flags``."""
    env = {**os.environ, "JAX_PLATFORMS": "cpu", "XLA_FLAGS": xla_flags}
    env.pop("JAX_COMPILATION_CACHE_DIR", None)
    out = subprocess.run(
        [sys.executable, "-c", _ROW], env=env, capture_output=True, text=True, check=False
    )
    if out.returncode != 0:
        raise SystemExit(f"bench_test_compile: row {xla_flags!r} failed:\n{out.stderr[-2000:]}")
    return json.loads(out.stdout.strip().splitlines()[-1])


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--repeats", type=int, default=1, help="rows per flag set (>= 1)")
    args = parser.parse_args(argv)
    if args.repeats < 1:
        parser.error(f"--repeats must be >= 1, got {args.repeats}")
    rows = {"baseline": "", "test flags": " ".join(FAST_COMPILE_FLAGS)}
    best: dict[str, dict[str, float]] = {}
    for _ in range(args.repeats):
        for name, flags in rows.items():
            r = measure(flags)
            print(
                f"{name:>10}: trace {r['trace_s']:5.1f} s  compile {r['compile_s']:5.1f} s  "
                f"50 steps {r['steps50_s']:5.2f} s",
                flush=True,
            )
            if name not in best or r["compile_s"] < best[name]["compile_s"]:
                best[name] = r
    base, fast = best["baseline"], best["test flags"]
    print(
        f"compile ratio (test flags / baseline): {fast['compile_s'] / base['compile_s']:.2f}; "
        f"step-time ratio: {fast['steps50_s'] / base['steps50_s']:.2f}"
    )
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
