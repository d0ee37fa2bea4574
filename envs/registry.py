"""Env names -> (env class, config factory)."""

from __future__ import annotations

from collections.abc import Callable
from typing import NamedTuple

from mjx_async.envs.config import (
    EnvConfig,
    student_config,
    student_no_time_index_config,
    teacher_config,
)
from mjx_async.envs.tracking import TrackingEnv
from mjx_async.errors import ConfigError
from mjx_async.motion.bank import MotionBank


class EnvEntry(NamedTuple):
    env_class: type[TrackingEnv]
    config_factory: Callable[[], EnvConfig]


ENVS: dict[str, EnvEntry] = {
    "teacher": EnvEntry(TrackingEnv, teacher_config),
    "async3pt": EnvEntry(TrackingEnv, student_config),
    "async3pt_no_time_index": EnvEntry(TrackingEnv, student_no_time_index_config),
}


def get_config(name: str) -> EnvConfig:
    """A fresh config of the named env."""
    if name not in ENVS:
        raise ConfigError(f"unknown env {name!r}; known: {sorted(ENVS)}")
    return ENVS[name].config_factory()


def make_env(name: str, bank: MotionBank, config: EnvConfig | None = None) -> TrackingEnv:
    """Build the named env on ``bank`` (its default config unless one is given)."""
    cfg = get_config(name) if config is None else config
    return ENVS[name].env_class(bank, cfg)
