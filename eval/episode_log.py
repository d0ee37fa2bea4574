"""Glue from recorded env rollouts to MCAP episode logs and to the paper metrics.

A *record* is the per-step history of ``EnvState`` fields, moved to NumPy (for example
``jax.device_get`` of a ``lax.scan`` over ``step``, whose leaves are ``[T, ...]`` or
``[T, N, ...]`` for ``N`` vmapped envs). Either form works:

* the stacked ``EnvState`` itself (or any object with the same attribute paths), or
* a flat mapping keyed by the dotted field paths below (``"robot.joint_pos"`` ...).

Fields read (dotted ``EnvState`` paths; shapes per env and step):

* ``robot.joint_pos`` [29] rad, ``robot.root_pose_w`` [7], ``robot.keypoint_pose_w`` [3, 7]
* ``cache.plan_bk`` [H, 3, 7], ``cache.base_pose_w`` [7], ``cache.steps_since_update`` []
* ``metrics.<field>`` [] for every ``Metrics`` field (``METRIC_FIELDS``)
* optional: ``reward`` [], ``terminated`` [], ``truncated`` [] (logged as metrics, and used
  to cut an episode at its first done step).

This module imports NumPy, ``mjx_async.mcap_io`` and the metrics only (no JAX).
"""

from __future__ import annotations

import os
from collections.abc import Mapping, Sequence
from pathlib import Path
from typing import Any

import numpy as np

from mjx_async.eval.metrics import RolloutBatch
from mjx_async.mcap_io import EpisodeLogError, McapEpisode, write_episode_mcap
from mjx_async.robot import JOINT_NAMES, KEYPOINT_NAMES

#: ``EnvState.metrics`` fields, in ``envs.state.Metrics`` order.
METRIC_FIELDS: tuple[str, ...] = (
    "planning_pos_err_m",
    "planning_rot_err_rad",
    "local_pos_err_m",
    "local_rot_err_rad",
    "joint_limit_margin",
    "fallen",
)

#: Optional top-level ``EnvState`` fields logged on ``/metrics`` when present.
EXTRA_SCALARS: tuple[str, ...] = ("reward", "terminated", "truncated")

_MISSING = object()


def get_field(record: Any, path: str, default: Any = _MISSING) -> Any:
    """``record[path]`` for a flat mapping, else follow ``path``'s dots through attributes
    or mapping keys (``"robot.joint_pos"`` -> ``record.robot.joint_pos``)."""
    if isinstance(record, Mapping) and path in record:
        return record[path]
    node = record
    for part in path.split("."):
        if isinstance(node, Mapping) and part in node:
            node = node[part]
        elif not isinstance(node, Mapping) and hasattr(node, part):
            node = getattr(node, part)
        else:
            if default is _MISSING:
                raise EpisodeLogError(f"record: missing field {path!r}")
            return default
    return node


def _arr(record: Any, path: str, env_index: int | None, per_step_ndim: int) -> np.ndarray:
    """Field ``path`` as ``[T, ...]``: selects env ``env_index`` of a ``[T, N, ...]`` leaf."""
    a = np.asarray(get_field(record, path))
    if env_index is None:
        if a.ndim != 1 + per_step_ndim:
            raise EpisodeLogError(
                f"record field {path!r}: expected {1 + per_step_ndim} dims [T, ...], got shape "
                f"{list(a.shape)} (pass env_index for a [T, N, ...] batch)"
            )
        return a
    if a.ndim != 2 + per_step_ndim:
        raise EpisodeLogError(
            f"record field {path!r}: expected [T, N, ...] ({2 + per_step_ndim} dims), "
            f"got {list(a.shape)}"
        )
    if not 0 <= env_index < a.shape[1]:
        raise EpisodeLogError(
            f"env_index {env_index} out of range for {a.shape[1]} envs ({path!r})"
        )
    return a[:, env_index]


def episode_from_record(
    record: Any,
    *,
    env_index: int | None = None,
    control_dt_s: float = 0.02,
    until_done: bool = True,
    joint_names: Sequence[str] = JOINT_NAMES,
    keypoint_names: Sequence[str] = KEYPOINT_NAMES,
    name: str = "episode",
) -> McapEpisode:
    """A ``McapEpisode`` of one env of a record (see the module docstring).

    Args:
      record: stacked ``EnvState`` or flat mapping of dotted paths, leaves ``[T, ...]``
        (``env_index=None``) or ``[T, N, ...]``.
      env_index: which env of a batched record.
      control_dt_s: step period; step ``s`` is logged at ``s * control_dt_s``.
      until_done: keep steps up to and including the first ``terminated | truncated``
        (after it an auto-reset env shows a new episode); no-op without those fields.
      joint_names / keypoint_names: names written to the log (J and K must match).
      name: episode name stored in the file's metadata.
    """
    qpos = _arr(record, "robot.joint_pos", env_index, 1)
    root = _arr(record, "robot.root_pose_w", env_index, 1)
    kp = _arr(record, "robot.keypoint_pose_w", env_index, 2)
    plan = _arr(record, "cache.plan_bk", env_index, 3)
    base = _arr(record, "cache.base_pose_w", env_index, 1)
    metrics: dict[str, np.ndarray] = {
        "steps_since_update": _arr(record, "cache.steps_since_update", env_index, 0)
    }
    for f in METRIC_FIELDS:
        metrics[f] = _arr(record, f"metrics.{f}", env_index, 0)
    for f in EXTRA_SCALARS:
        if get_field(record, f, None) is not None:
            metrics[f] = _arr(record, f, env_index, 0)
    t = qpos.shape[0]
    for key, a in [("cache.plan_bk", plan), ("robot.root_pose_w", root), *metrics.items()]:
        if a.shape[0] != t:
            raise EpisodeLogError(
                f"record field {key!r}: {a.shape[0]} steps, robot.joint_pos has {t}"
            )
    stop = t
    if until_done and "terminated" in metrics and "truncated" in metrics:
        done = np.flatnonzero(
            metrics["terminated"].astype(bool) | metrics["truncated"].astype(bool)
        )
        if done.size:
            stop = int(done[0]) + 1
    if not control_dt_s > 0:
        raise EpisodeLogError(f"control_dt_s: must be > 0, got {control_dt_s}")
    return McapEpisode(
        time_s=control_dt_s * np.arange(stop, dtype=np.float64),
        joint_pos_rad=qpos[:stop],
        root_pose_w=root[:stop],
        keypoint_pose_w=kp[:stop],
        plan_bk=plan[:stop],
        plan_base_pose_w=base[:stop],
        metrics={k: np.asarray(v[:stop], np.float64) for k, v in metrics.items()},
        joint_names=joint_names,
        keypoint_names=keypoint_names,
        name=name,
    )


def write_episode_log(path: str | os.PathLike[str], record: Any, **kwargs: Any) -> Path:
    """``write_episode_mcap(path, episode_from_record(record, **kwargs))``."""
    return write_episode_mcap(path, episode_from_record(record, **kwargs))


def rollout_batch_from_record(
    record: Any,
    joint_range_rad: np.ndarray | None = None,
    *,
    clip_idx: np.ndarray | None = None,
    until_done: bool = True,
) -> RolloutBatch:
    """A metrics ``RolloutBatch`` from a ``[T, N, ...]`` record of ``N`` envs.

    Uses the per-step ``metrics.*`` errors and ``cache.steps_since_update``. The joint-limit
    margin is recomputed from ``robot.joint_pos`` when ``joint_range_rad [J, 2]`` is given,
    else ``metrics.joint_limit_margin`` is used. With ``until_done`` each env's steps after
    its first ``terminated | truncated`` are marked invalid (they belong to a new episode);
    ``clip_idx [N]`` defaults to ``record``'s ``clip_idx`` at the first step, if present.
    """

    def f(path: str) -> np.ndarray:
        a = np.asarray(get_field(record, path))
        if a.ndim != 2:
            raise EpisodeLogError(f"record field {path!r}: expected [T, N], got {list(a.shape)}")
        return a.T  # [N, T]

    fallen = f("metrics.fallen")
    valid = np.ones(fallen.shape, bool)
    if until_done and get_field(record, "terminated", None) is not None:
        done = f("terminated").astype(bool) | f("truncated").astype(bool)
        first = np.where(done.any(axis=1), done.argmax(axis=1), done.shape[1] - 1)
        valid = np.arange(done.shape[1])[None, :] <= first[:, None]
    if clip_idx is None and get_field(record, "clip_idx", None) is not None:
        clip_idx = np.asarray(get_field(record, "clip_idx"))[0]
    kw: dict[str, Any] = {}
    if joint_range_rad is not None:
        q = np.asarray(get_field(record, "robot.joint_pos"))
        if q.ndim != 3:
            raise EpisodeLogError(
                f"record field 'robot.joint_pos': expected [T, N, J], got {list(q.shape)}"
            )
        kw = {"joint_pos_rad": np.swapaxes(q, 0, 1), "joint_range_rad": joint_range_rad}
    else:
        kw = {"joint_limit_margin": f("metrics.joint_limit_margin")}
    return RolloutBatch(
        fallen=fallen,
        steps_since_update=f("cache.steps_since_update"),
        planning_pos_err_m=f("metrics.planning_pos_err_m"),
        planning_rot_err_rad=f("metrics.planning_rot_err_rad"),
        local_pos_err_m=f("metrics.local_pos_err_m"),
        local_rot_err_rad=f("metrics.local_rot_err_rad"),
        valid=valid,
        clip_idx=clip_idx,
        **kw,
    )
