"""``mjx-async bench ppo`` plumbing on the toy point mass (ours and brax's PPO, CPU).

The MJX envs go through the same code (only ``make_bench_envs`` differs); their numbers
count only from the GPU, so they are not run here.
"""

from __future__ import annotations

import math

import jax
import pytest

from mjx_async.bench import ppo as bench
from mjx_async.cli import main as cli_main
from mjx_async.envs.brax_env import device_put_replicated
from mjx_async.errors import ConfigError

SIZES = dict(num_envs=4, num_steps=8, iterations=2, num_epochs=1, num_minibatches=2)


@pytest.fixture(scope="module")
def result() -> bench.PPOBenchResult:
    return bench.run_bench_ppo(
        "toy", policy_hidden=(8,), value_hidden=(8, 8), brax_epochs=1, **SIZES
    )


def test_numbers_are_positive_and_finite(result) -> None:
    assert result.finite
    for name in (
        "compile_rollout_s",
        "compile_update_s",
        "compile_iteration_s",
        "rollout_s",
        "update_s",
        "iteration_s",
        "env_steps_per_s",
        "brax_first_epoch_s",
        "brax_epoch_s",
        "brax_env_steps_per_s",
        "brax_callback_env_steps_per_s",
        "update_fraction",
        "ratio",
    ):
        value = getattr(result, name)
        assert math.isfinite(value) and value > 0, (name, value)
    assert 0 < result.update_fraction < 1
    assert result.env_steps_per_s == pytest.approx(4 * 8 / result.iteration_s)
    assert (result.policy_hidden, result.value_hidden) == ((8,), (8, 8))
    # the jax stand-in is removed again afterwards
    assert getattr(jax, "device_put_replicated", None) is not device_put_replicated


def test_table(result) -> None:
    table = bench.format_table(result, device="cpu")
    header = (
        "| ours rollout s | ours update s | update fraction | ours env steps/s "
        "| brax env steps/s | ours / brax |"
    )
    assert header in table
    row = table.splitlines()[table.splitlines().index(header) + 2]
    cells = [c.strip() for c in row.strip("|").split("|")]
    assert len(cells) == 6
    assert float(cells[0]) == pytest.approx(result.rollout_s, abs=1e-4)
    assert cells[2].endswith("%") and cells[5].endswith("x")
    assert float(cells[5][:-1]) == pytest.approx(result.ratio, abs=0.01)
    assert "env `toy`, 4 envs x 8 steps" in table


def test_brax_arguments_match_our_config() -> None:
    cfg = bench.bench_ppo_config(64, 16, 3, (32, 16), (64,), num_epochs=3, num_minibatches=4)
    kw = bench.brax_train_kwargs(cfg)
    assert kw["num_envs"] == 64 and kw["unroll_length"] == 16
    # brax's env steps per training step = batch_size * unroll_length * num_minibatches
    assert kw["batch_size"] * kw["unroll_length"] * kw["num_minibatches"] == cfg.batch_size
    assert kw["num_updates_per_batch"] == 3
    assert kw["learning_rate_schedule"] == "ADAPTIVE_KL"  # the paper preset's schedule
    assert kw["normalize_observations"] is cfg.normalize_obs is True
    assert kw["network_factory"].keywords["policy_hidden_layer_sizes"] == (32, 16)
    assert kw["network_factory"].keywords["value_hidden_layer_sizes"] == (64,)


def test_bad_arguments() -> None:
    with pytest.raises(ConfigError, match="num_minibatches"):
        bench.bench_ppo_config(6, 4, 1, num_minibatches=4)
    with pytest.raises(ConfigError, match="unknown env"):
        bench.make_bench_envs("nope")
    with pytest.raises(ConfigError, match="iterations"):
        bench.run_bench_ppo("toy", iterations=0)


def test_cli_prints_the_table(capsys) -> None:
    argv = ["--env", "toy", "--quick", "--envs", "4", "--hidden", "8", "--no-brax"]
    assert bench.main(argv) == 0
    out = capsys.readouterr().out
    assert "| ours rollout s |" in out and "env `toy`, 4 envs x 8 steps" in out
    assert "networks 8," in out
    with pytest.raises(SystemExit):
        cli_main(["bench", "ppo", "--hidden", "8,x"])


def test_help_is_light() -> None:
    import subprocess
    import sys

    code = (
        "import sys; from mjx_async.cli import main\n"
        "try: main(['bench', 'ppo', '--help'])\n"
        "except SystemExit: pass\n"
        "print(any(m in sys.modules for m in ('jax', 'mujoco', 'brax')))"
    )
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True)
    assert "usage: mjx-async bench ppo" in out.stdout
    assert out.stdout.strip().endswith("False")
