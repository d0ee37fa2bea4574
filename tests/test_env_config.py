"""Env configs: validation errors name the field and value; factories return fresh objects."""

from __future__ import annotations

import dataclasses

import pytest

from mjx_async.envs.config import (
    EnvConfig,
    PlannerConfig,
    ResetSamplingConfig,
    RewardConfig,
    RewardTerm,
    TerminationConfig,
    student_config,
    student_no_time_index_config,
    teacher_config,
)
from mjx_async.envs.registry import ENVS, get_config
from mjx_async.errors import ConfigError


def test_defaults_follow_the_paper() -> None:
    cfg = student_config()
    assert cfg.control_dt_s == 0.02
    assert cfg.history_len == 25
    assert cfg.planner.update_rate_hz == 1.0
    assert cfg.planner.horizon == 20
    assert cfg.planner.waypoint_rate_hz == 20.0
    assert cfg.planner.update_period_steps(cfg.control_dt_s) == 50
    assert cfg.substeps(0.004) == 5
    assert cfg.reward.terms[0].name == "track_3pt"
    params = cfg.reward.terms[0].param_dict()
    assert params == {"w_p": 40.0, "w_R": 40.0, "sigma_p": 0.05, "sigma_R": 0.3}


def test_factories_return_fresh_equal_objects() -> None:
    assert teacher_config() == teacher_config()
    assert teacher_config() is not teacher_config()
    assert teacher_config().observation_set == "teacher"
    assert student_no_time_index_config().use_time_index is False
    assert dataclasses.replace(student_config(), history_len=3).history_len == 3


def test_synchronous_planner_refreshes_every_step() -> None:
    p = PlannerConfig(synchronous=True, update_rate_hz=50.0)
    assert p.update_period_steps(0.02) == 1
    assert PlannerConfig(update_rate_hz=10.0).update_period_steps(0.02) == 5


@pytest.mark.parametrize(
    ("make", "field"),
    [
        (lambda: PlannerConfig(update_rate_hz=20.0), "update_rate_hz"),
        (lambda: PlannerConfig(update_rate_hz=0.1), "update_rate_hz"),
        (lambda: PlannerConfig(horizon=0), "horizon"),
        (lambda: PlannerConfig(drop_prob=1.5), "drop_prob"),
        (lambda: PlannerConfig(latency_steps=-1), "latency_steps"),
        (lambda: EnvConfig(observation_set="oracle"), "observation_set"),  # type: ignore[arg-type]
        (lambda: EnvConfig(history_len=0), "history_len"),
        (lambda: EnvConfig(teacher_future_frames=()), "teacher_future_frames"),
        (lambda: TerminationConfig(anchor_height_error_m=-1.0), "anchor_height_error_m"),
        (lambda: TerminationConfig(terms=("lava",)), "terms"),
        (lambda: RewardConfig(terms=(RewardTerm("nope", 1.0),)), "nope"),
        (lambda: RewardConfig(terms=(RewardTerm("torque", 1.0),) * 2), "more than once"),
        (lambda: RewardTerm("torque", float("nan")), "weight"),
        (lambda: ResetSamplingConfig(mode="weighted"), "mode"),  # type: ignore[arg-type]
        (lambda: ResetSamplingConfig(bin_steps=0), "bin_steps"),
        (lambda: ResetSamplingConfig(bin_steps=2.5), "bin_steps"),  # type: ignore[arg-type]
        (lambda: ResetSamplingConfig(uniform_ratio=1.5), "uniform_ratio"),
        (lambda: ResetSamplingConfig(decay=-0.1), "decay"),
        (lambda: EnvConfig(reset_sampling="adaptive"), "reset_sampling"),  # type: ignore[arg-type]
    ],
)
def test_invalid_values_raise_config_error_naming_the_field(make, field) -> None:
    with pytest.raises(ConfigError, match=field):
        make()


def test_substeps_must_divide_the_control_period() -> None:
    with pytest.raises(ConfigError, match="control_dt_s"):
        EnvConfig(control_dt_s=0.021).substeps(0.004)


def test_registry_names() -> None:
    assert {"teacher", "async3pt", "async3pt_no_time_index"} <= set(ENVS)
    assert get_config("async3pt") == student_config()
    with pytest.raises(ConfigError, match="unknown env"):
        get_config("nope")


def test_registered_envs_train_with_adaptive_reset_sampling() -> None:
    assert EnvConfig().reset_sampling == ResetSamplingConfig(mode="uniform")
    for name in ENVS:
        rs = get_config(name).reset_sampling
        assert (rs.mode, rs.bin_steps, rs.uniform_ratio, rs.decay) == ("adaptive", 25, 0.1, 0.999)


# --------------------------------------------------------------------------- reward params


@pytest.mark.parametrize(
    ("params", "match"),
    [
        ((("sigm", 0.3),), r"RewardTerm\(anchor_pos\)\.params: unknown key 'sigm'.*\['sigma'\]"),
        ((("sigma", "0.3"),), r"RewardTerm\(anchor_pos\)\.params\['sigma'\] must be a finite"),
        ((("sigma", True),), r"RewardTerm\(anchor_pos\)\.params\['sigma'\] must be a finite"),
        ((("sigma", float("inf")),), r"params\['sigma'\] must be a finite number"),
        ((("sigma", 0.3), ("sigma", 0.4)), r"key 'sigma' is given twice"),
    ],
)
def test_reward_params_are_checked_when_the_term_is_built(params, match) -> None:
    with pytest.raises(ConfigError, match=match):
        RewardTerm("anchor_pos", 1.0, params)


def test_reward_params_take_the_declared_defaults() -> None:
    from mjx_async.envs import rewards

    with pytest.raises(ConfigError, match=r"RewardTerm\(torque\)\.params: unknown key 'w'.*no"):
        RewardTerm("torque", 1.0, (("w", 1.0),))
    assert set(rewards.REWARD_TERMS) == set(rewards.REWARD_SPECS)
    assert RewardTerm("anchor_pos", 1.0).typed_params() == rewards.KernelParams(sigma=0.3)
    assert RewardTerm("joint_limit", 1.0, (("soft_fraction", 1),)).typed_params() == (
        rewards.JointLimitParams(soft_fraction=1.0)
    )
    teacher = {t.name: t for t in get_config("teacher").reward.terms}
    assert teacher["body_angvel"].param_dict() == {"sigma": 3.14}  # written out in full
    assert teacher["joint_limit"].param_dict() == {"soft_fraction": 0.95}  # an override


def test_saved_run_configs_still_load() -> None:
    """The committed runs' config.json files rebuild, their reward params typed."""
    import json
    from pathlib import Path

    from mjx_async.train.presets import config_from_json

    files = sorted(
        Path(__file__).resolve().parents[1].glob("docs/results/checkpoints/*/config.json")
    )
    assert files
    for path in files:
        env = config_from_json(json.loads(path.read_text())["env"], f"{path}:env")
        for term in env.reward.terms:
            term.typed_params()
