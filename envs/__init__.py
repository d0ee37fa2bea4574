"""MJX environments (installed as ``mjx_async.envs``).

Importing this package is cheap: the env class and registry are imported lazily.
"""

from __future__ import annotations

from typing import Any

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

__all__ = [
    "ENVS",
    "EnvConfig",
    "EnvState",
    "PlannerConfig",
    "ResetSamplingConfig",
    "RewardConfig",
    "RewardTerm",
    "TerminationConfig",
    "TrackingEnv",
    "make_env",
    "student_config",
    "student_no_time_index_config",
    "teacher_config",
]

_LAZY = {
    "TrackingEnv": "mjx_async.envs.tracking",
    "EnvState": "mjx_async.envs.state",
    "ENVS": "mjx_async.envs.registry",
    "make_env": "mjx_async.envs.registry",
}


def __getattr__(name: str) -> Any:
    if name in _LAZY:
        import importlib

        return getattr(importlib.import_module(_LAZY[name]), name)
    raise AttributeError(f"module 'mjx_async.envs' has no attribute {name!r}")
