"""Data-parallel training (``train.sharding``): the sharded update matches one device,
checkpoints move between device counts, bad batch splits are refused, multi-process
start-up reads the environment, and the scaling benchmark's plumbing runs.

The multi-device checks run ``tests/sharded_worker.py`` in a fresh process with 4 fake CPU
devices (``--xla_force_host_platform_device_count=4``): the device count is fixed when JAX
starts, and this pytest process has started it already.
"""

from __future__ import annotations

import json
import os
import subprocess
import sys
from pathlib import Path

import jax
import pytest

from mjx_async.cli import build_parser
from mjx_async.errors import ConfigError
from mjx_async.train import distributed, sharding, toy
from mjx_async.train.runner import run_training

WORKER = Path(__file__).with_name("sharded_worker.py")
FAKE_DEVICES = 4
#: Max |difference| of parameters allowed between device counts, relative to their scale
#: (float32 sums in another order: observed ~3e-7 here).
TOLERANCE = 2e-5


def _fake_devices_env() -> dict[str, str]:
    env = dict(os.environ)
    flag = f"--xla_force_host_platform_device_count={FAKE_DEVICES}"
    env["XLA_FLAGS"] = f"{env.get('XLA_FLAGS', '')} {flag}".strip()
    env["JAX_PLATFORMS"] = "cpu"
    return env


def _run_worker(check: str, tmp_path: Path) -> dict:
    out = tmp_path / f"{check}.json"
    proc = subprocess.run(
        [sys.executable, str(WORKER), check, str(out), str(tmp_path)],
        env=_fake_devices_env(),
        capture_output=True,
        text=True,
        timeout=300,
    )
    assert proc.returncode == 0, proc.stdout[-3000:] + proc.stderr[-3000:]
    result = json.loads(out.read_text())
    assert result["device_count"] == FAKE_DEVICES
    return result


def _assert_matches(result: dict) -> None:
    # really sharded: envs split over all 4 devices, parameters replicated
    assert result["devices"] == FAKE_DEVICES
    assert result["env_spec"] == "P('data',)"
    assert result["param_spec"] == "P()"
    scale = max(1.0, result["param_scale"])
    assert result["param_diff"] <= TOLERANCE * scale, result
    assert result["opt_diff"] <= TOLERANCE * scale, result
    assert result["normalizer_diff"] <= 1e-4, result  # global statistics, [0, ~1] values
    assert result["env_diff"] <= 1e-4, result  # the same rollouts
    assert result["metrics_diff"] <= 1e-4, result
    assert result["key_equal"]


def test_sharded_ppo_iteration_matches_one_device(tmp_path: Path) -> None:
    _assert_matches(_run_worker("ppo", tmp_path))


def test_sharded_reset_sampler_matches_one_device(tmp_path: Path) -> None:
    result = _run_worker("ppo_sampled", tmp_path)
    _assert_matches(result)
    assert result["sampler_spec"] == "P()"  # replicated
    assert result["sampler_failures"] > 0
    assert result["sampler_diff"] <= 1e-4, result  # the same global failure counts


def test_sharded_distill_iteration_matches_one_device(tmp_path: Path) -> None:
    result = _run_worker("distill", tmp_path)
    _assert_matches(result)
    assert result["action_loss"] > 0  # the teacher term is live


def test_sharded_post_iterations_match_one_device(tmp_path: Path) -> None:
    result = _run_worker("post", tmp_path)
    _assert_matches(result)
    assert result["warm_actor_diff"] == 0.0  # the warm-up held pi_1 still on both
    assert result["actor_moved"] > 0.0  # then it moved


def test_checkpoints_resume_across_device_counts(tmp_path: Path) -> None:
    r = _run_worker("resume", tmp_path)
    assert r["first_part_devices"] == FAKE_DEVICES and r["resumed_devices"] == FAKE_DEVICES
    assert r["iterations"] == [4, 4]
    assert r["recorded_devices"] == FAKE_DEVICES and r["history_rows"] == 4
    scale = max(1.0, r["param_scale"])
    for name in ("straight4_diff", "four_then_one_diff", "one_then_four_diff"):
        assert r[name] <= TOLERANCE * scale, (name, r)


def test_bad_divisibility_names_num_envs_and_device_count(tmp_path: Path) -> None:
    r = _run_worker("divisibility", tmp_path)
    for key in ("ppo_error", "make_iteration_error"):
        assert "num_envs=6" in r[key] and "device count 4" in r[key], r[key]
    assert "devices=5" in r["too_many_error"] and "4 cpu device" in r["too_many_error"]
    assert r["all_devices"] == FAKE_DEVICES


def test_scaling_benchmark_plumbing(tmp_path: Path) -> None:
    out = tmp_path / "scaling.json"
    argv = [sys.executable, "-P", "-m", "mjx_async.bench.scaling", "--env", "toy"]
    argv += ["--devices", "1", "2", "4", "--quick", "--envs", "8", "--steps", "4"]
    argv += ["--iterations", "1", "--json", str(out)]
    proc = subprocess.run(argv, env=_fake_devices_env(), capture_output=True, text=True)
    assert proc.returncode == 0, proc.stdout[-3000:] + proc.stderr[-3000:]
    assert "| devices | num_envs |" in proc.stdout and "device: cpu" in proc.stdout
    rows = json.loads(out.read_text())
    assert [r["devices"] for r in rows] == [1, 2, 4]
    assert all(r["num_envs"] == 8 and r["finite"] for r in rows)
    assert all(r["env_steps_per_s"] > 0 and r["iteration_s"] > 0 for r in rows)
    assert rows[0]["speedup"] == 1.0
    assert rows[2]["efficiency"] == pytest.approx(rows[2]["speedup"] / 4)


# ----------------------------------------------------------------------------- one process


def test_resolve_devices_in_one_device_process() -> None:
    assert sharding.resolve_devices(1) == (jax.local_devices()[0],)
    assert sharding.resolve_devices("1") == sharding.resolve_devices(None)
    assert len(sharding.resolve_devices("all")) == jax.device_count()
    assert sharding.mesh_for(1) is None and sharding.num_devices(None) == 1
    for bad in (0, -2, "two", True, []):
        with pytest.raises(ConfigError, match="devices"):
            sharding.resolve_devices(bad)
    with pytest.raises(ConfigError, match=r"devices=\d+ but this process has only"):
        sharding.resolve_devices(jax.local_device_count() + 1)


def test_check_env_batch_message() -> None:
    sharding.check_env_batch(7, None)  # one device: anything goes
    mesh = sharding.data_mesh(1)
    sharding.check_env_batch(7, mesh)
    with pytest.raises(ConfigError, match=r"num_envs=6 must be divisible by the device count"):
        sharding.check_env_batch(6, type("M", (), {"devices": type("D", (), {"size": 4})()})())


def test_run_training_refuses_more_devices_than_there_are(tmp_path: Path) -> None:
    cfg = toy.point_mass_ppo_config(num_envs=8, num_steps=4, num_minibatches=2)
    with pytest.raises(ConfigError, match="devices="):
        run_training(cfg, toy.PointMass(), tmp_path, progress=False, devices=jax.device_count() + 1)
    assert not (tmp_path / "checkpoints").exists()


def test_launch_kind_reads_the_environment() -> None:
    assert distributed.launch_kind({}) is None
    explicit = {
        "JAX_COORDINATOR_ADDRESS": "10.0.0.1:1234",
        "JAX_NUM_PROCESSES": "2",
        "JAX_PROCESS_ID": "1",
    }
    assert distributed.launch_kind(explicit) == "explicit"
    with pytest.raises(ConfigError, match="JAX_PROCESS_ID missing"):
        distributed.launch_kind({k: v for k, v in explicit.items() if k != "JAX_PROCESS_ID"})
    with pytest.raises(ConfigError, match="JAX_NUM_PROCESSES='two'"):
        distributed.launch_kind({**explicit, "JAX_NUM_PROCESSES": "two"})
    with pytest.raises(ConfigError, match=r"JAX_PROCESS_ID=2 must be in \[0"):
        distributed.launch_kind({**explicit, "JAX_PROCESS_ID": "2"})
    assert distributed.launch_kind({"SLURM_JOB_ID": "7", "SLURM_NTASKS": "4"}) == "slurm"
    assert distributed.launch_kind({"SLURM_JOB_ID": "7", "SLURM_NTASKS": "1"}) is None
    assert distributed.launch_kind({"OMPI_COMM_WORLD_SIZE": "2"}) == "mpi"
    assert distributed.initialize_from_env({}, verbose=False) is False
    assert distributed.is_main_process() and distributed.agree(True) and not distributed.agree(0)


def test_nvlink_multicast_off_sets_unset_variables_only() -> None:
    environ: dict[str, str] = {"NVSHMEM_DISABLE_NVLS": "1"}
    changed = distributed.nvlink_multicast_off(environ)
    assert environ["NCCL_NVLS_ENABLE"] == "0" and "NVSHMEM_DISABLE_NVLS" not in changed
    assert environ["TORCH_SYMM_MEM_DISABLE_MULTICAST"] == "1"
    with pytest.warns(UserWarning, match="NCCL_NVLS_ENABLE='1'"):
        distributed.nvlink_multicast_off({"NCCL_NVLS_ENABLE": "1"})


@pytest.mark.parametrize(("given", "parsed"), [(None, "1"), ("4", "4"), ("all", "all")])
def test_train_devices_flag(given: str | None, parsed: str) -> None:
    argv = ["train", "teacher", "--preset", "quick", "--out", "run"]
    args = build_parser().parse_args(argv + ([] if given is None else ["--devices", given]))
    assert args.devices == parsed


def test_train_devices_flag_rejects_bad_values(capsys) -> None:
    with pytest.raises(SystemExit):
        build_parser().parse_args(
            ["train", "teacher", "--preset", "quick", "--out", "r", "--devices", "0"]
        )
    assert "positive integer or 'all'" in capsys.readouterr().err


def test_only_process_zero_writes_the_run_folder(tmp_path: Path, monkeypatch) -> None:
    from mjx_async.train import runner

    cfg = toy.point_mass_ppo_config(num_envs=8, num_steps=4, num_minibatches=2, num_epochs=1)
    monkeypatch.setattr(distributed, "is_main_process", lambda: False)
    result = runner.run_training(
        cfg, toy.PointMass(), tmp_path / "run", num_iterations=2, progress=False, plots=False
    )
    assert len(result.history) == 2 and int(result.state.iteration) == 2
    assert list((tmp_path / "run").iterdir()) == []  # no config, CSV, TensorBoard, checkpoints
