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
