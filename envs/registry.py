"""Env names -> (env class, config factory).

``teacher``, ``async3pt`` (ASYNC-3PT), ``async3pt_no_time_index`` (Table II ablation),
``sync_wsc`` / ``sync_wasc`` (Table I synchronous baselines, one observation layout) and
``async_ca`` (ASYNC-CA; give it MPC guidance with ``make_env(..., guidance=...)``, else the
motion's own base and joints stand in) and ``decoupled`` (the Decoupled baseline of Table I:
the ASYNC-CA env with its reward split into a lower-body and an upper-body group, one per
control module; ``config.decoupled_config``, trained by ``train.decoupled``).
"""

from __future__ import annotations

from collections.abc import Callable
from typing import NamedTuple

from mjx_async.envs.config import (
    EnvConfig,
    async_ca_config,
    decoupled_config,
    student_config,
    student_no_time_index_config,
    sync_wasc_config,
    sync_wsc_config,
    teacher_config,
)
from mjx_async.envs.guidance import GuidanceBank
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
    "sync_wsc": EnvEntry(TrackingEnv, sync_wsc_config),
    "sync_wasc": EnvEntry(TrackingEnv, sync_wasc_config),
    "async_ca": EnvEntry(TrackingEnv, async_ca_config),
    "decoupled": EnvEntry(TrackingEnv, decoupled_config),
}


def get_config(name: str) -> EnvConfig:
    """A fresh config of the named env."""
    if name not in ENVS:
        raise ConfigError(f"unknown env {name!r}; known: {sorted(ENVS)}")
    return ENVS[name].config_factory()


def make_env(
    name: str,
    bank: MotionBank,
    config: EnvConfig | None = None,
    guidance: GuidanceBank | None = None,
) -> TrackingEnv:
    """Build the named env on ``bank`` (its default config unless one is given).

    ``guidance``: MPC guidance for an env that uses it (``async_ca``, ``decoupled``;
    ``envs.guidance.load_guidance_bank``).
    """
    cfg = get_config(name) if config is None else config
    if guidance is None:
        return ENVS[name].env_class(bank, cfg)
    return ENVS[name].env_class(bank, cfg, guidance=guidance)
