"""Export a trained Gaussian policy to a plain npz for ``mjx_async.numpy_policy``.

``export_policy(checkpoint_or_state, cfg, out_path, metadata=...)`` takes the policy mean
MLP and the observation normaliser from a training checkpoint file (``ckpt_*.npz`` /
``best.npz`` of ``mjx_async.train.checkpoint``, read with NumPy by leaf path) or from a
state object with ``.params.policy`` and ``.normalizer`` (e.g. ``ppo.TrainState``), and
writes them with everything a deployment needs that the network does not know: joint
order, default pose, action scale, PD gains, observation layout and timing. Those come
from ``ExportMetadata`` (the env / robot supply them), so this module stays generic.

The file layout is documented in ``mjx_async.numpy_policy`` (the reader owns the format);
the arrays are validated by that reader before anything is written, and the file is
written atomically.
"""

from __future__ import annotations

import dataclasses
import json
import math
import os
import zipfile
from collections.abc import Mapping, Sequence
from pathlib import Path
from typing import Any, Protocol

import numpy as np

from mjx_async.fileio import atomic_savez
from mjx_async.numpy_policy import ACTIVATIONS, FORMAT_VERSION, NumpyPolicy, PolicyFormatError

#: ``eps`` of ``mjx_async.train.normalizer.normalize`` as the PPO trainer calls it.
NORMALIZER_EPS = 1e-8


class ExportError(PolicyFormatError):
    """Bad input to ``export_policy`` (names the argument, field or leaf)."""


class PolicyConfigLike(Protocol):
    """The fields of ``ppo.PPOConfig`` that export reads."""

    activation: str
    normalize_obs: bool
    obs_clip: float
    policy_hidden: tuple[int, ...]


@dataclasses.dataclass(frozen=True)
class ExportMetadata:
    """Deployment facts the network does not know (supplied by the env / robot).

    Attributes:
      joint_names: actuated joints in action order ``[A]``.
      default_pose: joint targets for a zero action ``[A]`` (rad).
      action_scale: scalar or ``[A]``: ``target = default_pose + action_scale * action``.
      kp: PD stiffness, scalar or ``[A]``.
      kd: PD damping, scalar or ``[A]``.
      obs_segments: ``((name, size), ...)`` in observation order; sizes sum to ``O``.
      control_dt_s: control period (e.g. 0.02 for 50 Hz).
      planner_horizon: waypoints per plan ``H`` (0 if not applicable).
      waypoint_dt_s: waypoint spacing ``tau`` (0 if not applicable).
      extra: any further JSON-compatible metadata (robot name, git hash, ...).
    """

    joint_names: tuple[str, ...]
    default_pose: Sequence[float] | np.ndarray
    action_scale: float | Sequence[float] | np.ndarray
    kp: float | Sequence[float] | np.ndarray
    kd: float | Sequence[float] | np.ndarray
    obs_segments: tuple[tuple[str, int], ...]
    control_dt_s: float
    planner_horizon: int = 0
    waypoint_dt_s: float = 0.0
    extra: Mapping[str, Any] = dataclasses.field(default_factory=dict)


def _per_joint(name: str, value: Any, size: int) -> np.ndarray:
    arr = np.asarray(value, np.float32)
    if arr.ndim == 0:
        arr = np.full((size,), arr, np.float32)
    if arr.shape != (size,):
        raise ExportError(f"ExportMetadata.{name} must be a scalar or [{size}], got {arr.shape}")
    if not np.all(np.isfinite(arr)):
        raise ExportError(f"ExportMetadata.{name} has non-finite values")
    return arr


def _policy_from_checkpoint(path: Path) -> tuple[list[tuple[np.ndarray, np.ndarray]], dict]:
    """Layers ``[(w, b)]``, ``log_std`` and normaliser arrays of a checkpoint file."""
    try:
        with np.load(path, allow_pickle=False) as data:
            arrays = {k: data[k] for k in data.files}
    except FileNotFoundError as e:
        raise ExportError(f"checkpoint {path} does not exist") from e
    except (zipfile.BadZipFile, EOFError, OSError, ValueError) as e:
        raise ExportError(f"checkpoint {path} is corrupt or not an npz ({e})") from e
    layers = []
    while f"params.policy.mean[{len(layers)}].w" in arrays:
        i = len(layers)
        if f"params.policy.mean[{i}].b" not in arrays:
            raise ExportError(f"checkpoint {path}: leaf 'params.policy.mean[{i}].b' is missing")
        layers.append((arrays[f"params.policy.mean[{i}].w"], arrays[f"params.policy.mean[{i}].b"]))
    rest = {}
    for leaf in ("params.policy.log_std", "normalizer.count", "normalizer.mean", "normalizer.m2"):
        if leaf not in arrays:
            raise ExportError(
                f"checkpoint {path}: leaf {leaf!r} is missing (not a PPO TrainState checkpoint?)"
            )
        rest[leaf.split(".")[-1]] = arrays[leaf]
    if not layers:
        raise ExportError(f"checkpoint {path}: no 'params.policy.mean[i].w' leaves")
    return layers, rest


def _policy_from_state(state: Any) -> tuple[list[tuple[np.ndarray, np.ndarray]], dict]:
    try:
        policy, norm = state.params.policy, state.normalizer
        layers = [(np.asarray(d.w), np.asarray(d.b)) for d in policy.mean]
        rest = {
            "log_std": np.asarray(policy.log_std),
            "count": np.asarray(norm.count),
            "mean": np.asarray(norm.mean),
            "m2": np.asarray(norm.m2),
        }
    except AttributeError as e:
        raise ExportError(
            f"export_policy needs a checkpoint path or a state with .params.policy.mean, "
            f".params.policy.log_std and .normalizer; {type(state).__name__}: {e}"
        ) from e
    return layers, rest


def policy_arrays(
    checkpoint_or_state: str | os.PathLike[str] | Any,
    cfg: PolicyConfigLike,
    metadata: ExportMetadata,
) -> dict[str, np.ndarray]:
    """The npz arrays ``export_policy`` writes (validated by ``NumpyPolicy.from_arrays``)."""
    if isinstance(checkpoint_or_state, str | os.PathLike):
        layers, rest = _policy_from_checkpoint(Path(checkpoint_or_state))
    else:
        layers, rest = _policy_from_state(checkpoint_or_state)
    if cfg.activation not in ACTIVATIONS:
        raise ExportError(f"cfg.activation {cfg.activation!r} is not one of {ACTIVATIONS}")
    if len(layers) != len(cfg.policy_hidden) + 1:
        raise ExportError(
            f"the policy has {len(layers)} layers, cfg.policy_hidden={cfg.policy_hidden} "
            f"implies {len(cfg.policy_hidden) + 1}"
        )
    obs_size, action_size = int(layers[0][0].shape[0]), int(layers[-1][0].shape[-1])
    if len(metadata.joint_names) != action_size:
        raise ExportError(
            f"ExportMetadata.joint_names has {len(metadata.joint_names)} names, the policy "
            f"has {action_size} actions"
        )
    seg_names = [str(n) for n, _ in metadata.obs_segments]
    seg_sizes = [int(s) for _, s in metadata.obs_segments]
    if sum(seg_sizes) != obs_size or any(s < 1 for s in seg_sizes):
        raise ExportError(
            f"ExportMetadata.obs_segments sizes {seg_sizes} must be >= 1 and sum to the "
            f"policy's observation size {obs_size}"
        )
    for name in ("control_dt_s", "waypoint_dt_s"):
        v = getattr(metadata, name)
        if not (isinstance(v, int | float) and math.isfinite(v) and v >= 0):
            raise ExportError(f"ExportMetadata.{name} must be a finite number >= 0, got {v!r}")
    count = float(rest["count"])
    var = np.where(count > 0, rest["m2"] / max(count, 1.0), 1.0).astype(np.float32)
    arrays: dict[str, np.ndarray] = {
        "format_version": np.asarray(FORMAT_VERSION, np.int64),
        "activation": np.asarray(cfg.activation),
        "num_layers": np.asarray(len(layers), np.int64),
        "log_std": np.asarray(rest["log_std"], np.float32),
        "obs_normalize": np.asarray(bool(cfg.normalize_obs)),
        "obs_mean": np.asarray(rest["mean"], np.float32),
        "obs_var": var,
        "obs_std": np.sqrt(var + np.float32(NORMALIZER_EPS)).astype(np.float32),
        "obs_clip": np.asarray(cfg.obs_clip, np.float32),
        "obs_eps": np.asarray(NORMALIZER_EPS, np.float32),
        "action_scale": _per_joint("action_scale", metadata.action_scale, action_size),
        "default_pose": _per_joint("default_pose", metadata.default_pose, action_size),
        "joint_names": np.asarray([str(n) for n in metadata.joint_names]),
        "kp": _per_joint("kp", metadata.kp, action_size),
        "kd": _per_joint("kd", metadata.kd, action_size),
        "obs_segment_names": np.asarray(seg_names),
        "obs_segment_sizes": np.asarray(seg_sizes, np.int64),
        "control_dt_s": np.asarray(metadata.control_dt_s, np.float64),
        "planner_horizon": np.asarray(int(metadata.planner_horizon), np.int64),
        "waypoint_dt_s": np.asarray(metadata.waypoint_dt_s, np.float64),
        "metadata_json": np.asarray(json.dumps(dict(metadata.extra), sort_keys=True)),
    }
    for i, (w, b) in enumerate(layers):
        arrays[f"layer_{i}_w"] = np.asarray(w, np.float32)
        arrays[f"layer_{i}_b"] = np.asarray(b, np.float32)
    for key, arr in arrays.items():
        if arr.dtype.kind == "f" and not np.all(np.isfinite(arr)):
            raise ExportError(f"exported array {key!r} has non-finite values")
    NumpyPolicy.from_arrays(arrays, source="export_policy")  # the reader's checks
    return arrays


def export_policy(
    checkpoint_or_state: str | os.PathLike[str] | Any,
    cfg: PolicyConfigLike,
    out_path: str | os.PathLike[str],
    *,
    metadata: ExportMetadata,
) -> Path:
    """Write the deployable policy npz (no pickles) to ``out_path`` atomically.

    Args:
      checkpoint_or_state: a checkpoint file of ``mjx_async.train.checkpoint`` holding a
        PPO ``TrainState``, or a state with ``.params.policy`` and ``.normalizer``.
      cfg: the run's ``PPOConfig`` (activation, normalize_obs, obs_clip, policy_hidden).
      out_path: the npz to write.
      metadata: joint order, default pose, action scale, PD gains, observation layout,
        timing.

    Returns:
      ``out_path`` as a ``Path``.

    Raises:
      ExportError: unreadable checkpoint, missing leaves, or metadata that does not match
        the network's sizes (the message names which).
    """
    return atomic_savez(out_path, policy_arrays(checkpoint_or_state, cfg, metadata))
