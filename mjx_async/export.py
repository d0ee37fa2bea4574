"""Export a trained policy to a plain npz for ``mjx_async.numpy_policy``.

* ``export_policy(checkpoint_or_state, cfg, out_path, metadata=...)``: a teacher / PPO run.
  Takes the policy mean MLP and the observation normaliser from a training checkpoint file
  (``ckpt_*.npz`` / ``best.npz`` of ``mjx_async.train.checkpoint``, read with NumPy by leaf
  path) or from a state object with ``.params.policy`` and ``.normalizer`` (e.g.
  ``ppo.TrainState``).
* ``export_student_policy(checkpoint_or_state, cfg, net, out_path, metadata=...)``: a
  distilled student run (``distill.DistillState``: ``.params.student`` and
  ``.normalizer``): the history encoder (MLP or conv), the estimator head and the policy
  MLP, with the observation split (``net.layout``, a ``distill.ObsLayout``).
* ``export_decoupled_policy(checkpoint, cfg, parts, out_path, metadata=...)``: a
  Decoupled run (``train.decoupled``): one file holding one student sub-policy per module
  and the maps of their observation features and joints.

Both write everything a deployment needs that the network does not know: joint order,
default pose, action scale, PD gains, observation layout (and a JSON description of it)
and timing. Those come from ``ExportMetadata`` (the env / robot supply them), so this
module stays generic (it imports nothing of ``mjx_async.train``: the configs are read
through the small protocols below).

The file layout is documented in ``mjx_async.numpy_policy`` (the reader owns the format);
the arrays are validated by that reader before anything is written, and the file is
written atomically.
"""

from __future__ import annotations

import dataclasses
import json
import math
import os
from collections.abc import Mapping, Sequence
from pathlib import Path
from typing import Any, Protocol

import numpy as np

from mjx_async.fileio import atomic_savez
from mjx_async.numpy_policy import (
    ACTIVATIONS,
    FORMAT_VERSION,
    NORMALIZER_EPS,
    NumpyPolicy,
    PolicyFormatError,
)

# NORMALIZER_EPS is defined with the deployment normaliser (numpy_policy) and stays
# importable from here as ``mjx_async.export.NORMALIZER_EPS``.

Layers = list[tuple[np.ndarray, np.ndarray]]


class ExportError(PolicyFormatError):
    """Bad input to ``export_policy`` (names the argument, field or leaf)."""


class PolicyConfigLike(Protocol):
    """The fields of ``ppo.PPOConfig`` that export reads."""

    activation: str
    normalize_obs: bool
    obs_clip: float
    policy_hidden: tuple[int, ...]


class DistillConfigLike(Protocol):
    """The field of ``distill.DistillConfig`` that export reads (``ppo.normalize_obs``,
    ``ppo.obs_clip``)."""

    @property
    def ppo(self) -> Any: ...


class ObsLayoutLike(Protocol):
    """``distill.ObsLayout``."""

    head_size: int
    history_len: int
    history_blocks: tuple[int, ...]
    tail_size: int


class StudentConfigLike(Protocol):
    """The fields of ``networks.StudentConfig`` that export reads."""

    current_size: int
    history_len: int
    frame_size: int
    action_size: int
    estimate_size: int
    encoder: str
    encoder_hidden: tuple[int, ...]
    conv_channels: tuple[int, ...]
    conv_kernel: int
    conv_stride: int
    latent_size: int
    estimator_hidden: tuple[int, ...]
    policy_hidden: tuple[int, ...]
    activation: str


class StudentNetworksLike(Protocol):
    """``distill.StudentNetworks`` (``distill.network_config(cfg, env)``)."""

    @property
    def layout(self) -> ObsLayoutLike: ...

    @property
    def student(self) -> StudentConfigLike: ...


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
      horizon: the planner's waypoints per plan ``H`` (0 if not applicable).
      tau_s: the planner's waypoint spacing ``tau`` in s (0 if not applicable).
      extra: any further JSON-compatible metadata (robot name, git hash, ...).
      obs_descriptions: ``{segment name: text}``: how to build each segment (content,
        frame, order); written to ``obs_layout_json`` (optional).
      history_block_names: a student's history block names in ``ObsLayout.history_blocks``
        order (default ``history_block_<i>``).
      estimate_segments: ``((name, size), ...)`` of a student's estimate (default one
        segment ``estimate``).
    """

    joint_names: tuple[str, ...]
    default_pose: Sequence[float] | np.ndarray
    action_scale: float | Sequence[float] | np.ndarray
    kp: float | Sequence[float] | np.ndarray
    kd: float | Sequence[float] | np.ndarray
    obs_segments: tuple[tuple[str, int], ...]
    control_dt_s: float
    horizon: int = 0
    tau_s: float = 0.0
    extra: Mapping[str, Any] = dataclasses.field(default_factory=dict)
    obs_descriptions: Mapping[str, str] = dataclasses.field(default_factory=dict)
    history_block_names: tuple[str, ...] = ()
    estimate_segments: tuple[tuple[str, int], ...] = ()


def _per_joint(name: str, value: Any, size: int) -> np.ndarray:
    arr = np.asarray(value, np.float32)
    if arr.ndim == 0:
        arr = np.full((size,), arr, np.float32)
    if arr.shape != (size,):
        raise ExportError(f"ExportMetadata.{name} must be a scalar or [{size}], got {arr.shape}")
    if not np.all(np.isfinite(arr)):
        raise ExportError(f"ExportMetadata.{name} has non-finite values")
    return arr


# ----------------------------------------------------------------------------- reading


def _read_npz(path: Path) -> dict[str, np.ndarray]:
    from mjx_async.readers import read_npz

    return read_npz(path, error=ExportError, what="checkpoint")


def _leaf_layers(arrays: Mapping[str, np.ndarray], prefix: str, path: Path) -> Layers:
    """``[(w, b)]`` of the leaves ``<prefix>[i].w`` / ``<prefix>[i].b``."""
    layers: Layers = []
    while f"{prefix}[{len(layers)}].w" in arrays:
        i = len(layers)
        if f"{prefix}[{i}].b" not in arrays:
            raise ExportError(f"checkpoint {path}: leaf '{prefix}[{i}].b' is missing")
        layers.append((arrays[f"{prefix}[{i}].w"], arrays[f"{prefix}[{i}].b"]))
    return layers


def _leaf_rest(
    arrays: Mapping[str, np.ndarray], log_std_leaf: str, path: Path, what: str
) -> dict[str, np.ndarray]:
    rest = {}
    for leaf in (log_std_leaf, "normalizer.count", "normalizer.mean", "normalizer.m2"):
        if leaf not in arrays:
            raise ExportError(f"checkpoint {path}: leaf {leaf!r} is missing (not a {what}?)")
        rest[leaf.split(".")[-1]] = arrays[leaf]
    return rest


def _policy_from_checkpoint(path: Path) -> tuple[Layers, dict]:
    """Layers ``[(w, b)]``, ``log_std`` and normaliser arrays of a checkpoint file."""
    arrays = _read_npz(path)
    layers = _leaf_layers(arrays, "params.policy.mean", path)
    rest = _leaf_rest(arrays, "params.policy.log_std", path, "PPO TrainState checkpoint")
    if not layers:
        raise ExportError(f"checkpoint {path}: no 'params.policy.mean[i].w' leaves")
    return layers, rest


def _normalizer_rest(state: Any, log_std: Any) -> dict[str, np.ndarray]:
    norm = state.normalizer
    return {
        "log_std": np.asarray(log_std),
        "count": np.asarray(norm.count),
        "mean": np.asarray(norm.mean),
        "m2": np.asarray(norm.m2),
    }


def _dense(layers: Any) -> Layers:
    return [(np.asarray(d.w), np.asarray(d.b)) for d in layers]


def _policy_from_state(state: Any) -> tuple[Layers, dict]:
    try:
        policy = state.params.policy
        layers = _dense(policy.mean)
        rest = _normalizer_rest(state, policy.log_std)
    except AttributeError as e:
        raise ExportError(
            f"export_policy needs a checkpoint path or a state with .params.policy.mean, "
            f".params.policy.log_std and .normalizer; {type(state).__name__}: {e}"
        ) from e
    return layers, rest


#: The four networks of a student, by their leaf prefix below ``params.student``.
_STUDENT_PARTS: tuple[str, ...] = ("conv", "encoder", "estimator", "policy.mean")


def _student_from_checkpoint(path: Path) -> tuple[dict[str, Layers], dict]:
    return _student_layers(_read_npz(path), "params.student", path)


def _student_layers(
    arrays: Mapping[str, np.ndarray], prefix: str, path: Path
) -> tuple[dict[str, Layers], dict]:
    """The student networks below ``prefix`` (``params.student``) of a checkpoint's
    arrays, and its log-std and normaliser arrays."""
    parts = {p: _leaf_layers(arrays, f"{prefix}.{p}", path) for p in _STUDENT_PARTS}
    rest = _leaf_rest(
        arrays, f"{prefix}.policy.log_std", path, "distillation (DistillState) checkpoint"
    )
    for p in ("encoder", "policy.mean"):  # conv and estimator may be absent
        if not parts[p]:
            raise ExportError(f"checkpoint {path}: no '{prefix}.{p}[i].w' leaves")
    return parts, rest


def _student_from_state(state: Any) -> tuple[dict[str, Layers], dict]:
    try:
        s = state.params.student
        parts = {
            "conv": _dense(s.conv),
            "encoder": _dense(s.encoder),
            "estimator": _dense(s.estimator),
            "policy.mean": _dense(s.policy.mean),
        }
        rest = _normalizer_rest(state, s.policy.log_std)
    except AttributeError as e:
        raise ExportError(
            f"export_student_policy needs a checkpoint path or a state with .params.student "
            f"(conv, encoder, estimator, policy) and .normalizer; {type(state).__name__}: {e}"
        ) from e
    return parts, rest


# ----------------------------------------------------------------------------- writing


def _check_obs_segments(metadata: ExportMetadata, obs_size: int, what: str) -> None:
    sizes = [int(s) for _, s in metadata.obs_segments]
    if sum(sizes) != obs_size or any(s < 1 for s in sizes):
        raise ExportError(
            f"ExportMetadata.obs_segments sizes {sizes} must be >= 1 and sum to {what} {obs_size}"
        )


def _obs_layout_json(metadata: ExportMetadata, layout: ObsLayoutLike | None) -> str:
    """The ``obs_layout_json`` document: where every feature of the flat observation goes."""
    t = h0 = h1 = 0
    if layout is not None:
        t = int(layout.history_len)
        h0 = int(layout.head_size)
        h1 = h0 + t * sum(int(w) for w in layout.history_blocks)
    segments, start = [], 0
    for name, size in metadata.obs_segments:
        stop = start + int(size)
        if layout is None:
            part = "policy_input"
        elif stop <= h0:
            part = "current_head"
        elif start >= h1:
            part = "current_tail"
        else:
            part = "history"
        seg = {"name": str(name), "start": start, "stop": stop, "size": int(size), "part": part}
        if name in metadata.obs_descriptions:
            seg["description"] = str(metadata.obs_descriptions[name])
        segments.append(seg)
        start = stop
    doc: dict[str, Any] = {
        "observation": "one flat float32 vector: the segments concatenated in this order",
        "normalization": "done inside the policy (obs_mean / obs_std / obs_clip): pass the "
        "raw observation",
        "segments": segments,
    }
    if layout is not None:
        blocks, start = [], h0
        names = metadata.history_block_names or tuple(
            f"history_block_{i}" for i in range(len(layout.history_blocks))
        )
        for name, w in zip(names, layout.history_blocks, strict=True):
            stop = start + t * int(w)
            blocks.append({"name": str(name), "start": start, "stop": stop, "shape": [t, int(w)]})
            start = stop
        doc["history"] = {
            "length": t,
            "start": h0,
            "stop": h1,
            "order": "each block is [length, width] flattened row-major (step-major), the "
            "oldest step first; the blocks follow one another",
            "blocks": blocks,
        }
        doc["student"] = (
            "current = obs[:start] ++ obs[stop:] (head then tail); history [length, "
            "sum(width)] = the blocks side by side per step; the policy MLP sees "
            "[current, latent, estimate]"
        )
    return json.dumps(doc, sort_keys=True)


def _common_arrays(
    metadata: ExportMetadata,
    *,
    obs_size: int,
    action_size: int,
    kind: str,
    activation: str,
    normalize_obs: bool,
    obs_clip: float,
    policy: Layers,
    rest: Mapping[str, np.ndarray],
    layout: ObsLayoutLike | None,
) -> dict[str, np.ndarray]:
    if activation not in ACTIVATIONS:
        raise ExportError(f"cfg.activation {activation!r} is not one of {ACTIVATIONS}")
    if len(metadata.joint_names) != action_size:
        raise ExportError(
            f"ExportMetadata.joint_names has {len(metadata.joint_names)} names, the policy "
            f"has {action_size} actions"
        )
    for name in ("control_dt_s", "tau_s"):
        v = getattr(metadata, name)
        if not (isinstance(v, int | float) and math.isfinite(v) and v >= 0):
            raise ExportError(f"ExportMetadata.{name} must be a finite number >= 0, got {v!r}")
    if np.shape(rest["mean"]) != (obs_size,):
        raise ExportError(
            f"the normalizer mean has shape {np.shape(rest['mean'])}, the policy takes "
            f"({obs_size},) observations"
        )
    count = float(rest["count"])
    var = np.where(count > 0, rest["m2"] / max(count, 1.0), 1.0).astype(np.float32)
    arrays: dict[str, np.ndarray] = {
        "format_version": np.asarray(FORMAT_VERSION, np.int64),
        "policy_kind": np.asarray(kind),
        "activation": np.asarray(activation),
        "num_layers": np.asarray(len(policy), np.int64),
        "log_std": np.asarray(rest["log_std"], np.float32),
        "obs_normalize": np.asarray(bool(normalize_obs)),
        "obs_mean": np.asarray(rest["mean"], np.float32),
        "obs_var": var,
        "obs_std": np.sqrt(var + np.float32(NORMALIZER_EPS)).astype(np.float32),
        "obs_clip": np.asarray(obs_clip, np.float32),
        "obs_eps": np.asarray(NORMALIZER_EPS, np.float32),
        "action_scale": _per_joint("action_scale", metadata.action_scale, action_size),
        "default_pose": _per_joint("default_pose", metadata.default_pose, action_size),
        "joint_names": np.asarray([str(n) for n in metadata.joint_names]),
        "kp": _per_joint("kp", metadata.kp, action_size),
        "kd": _per_joint("kd", metadata.kd, action_size),
        "obs_segment_names": np.asarray([str(n) for n, _ in metadata.obs_segments]),
        "obs_segment_sizes": np.asarray([int(s) for _, s in metadata.obs_segments], np.int64),
        "obs_layout_json": np.asarray(_obs_layout_json(metadata, layout)),
        "control_dt_s": np.asarray(metadata.control_dt_s, np.float64),
        "horizon": np.asarray(int(metadata.horizon), np.int64),
        "tau_s": np.asarray(metadata.tau_s, np.float64),
        "metadata_json": np.asarray(json.dumps(dict(metadata.extra), sort_keys=True)),
    }
    _put_layers(arrays, "layer", policy)
    return arrays


def _put_layers(arrays: dict[str, np.ndarray], prefix: str, layers: Layers) -> None:
    for i, (w, b) in enumerate(layers):
        arrays[f"{prefix}_{i}_w"] = np.asarray(w, np.float32)
        arrays[f"{prefix}_{i}_b"] = np.asarray(b, np.float32)


def _finish(arrays: dict[str, np.ndarray], source: str) -> dict[str, np.ndarray]:
    for key, arr in arrays.items():
        if arr.dtype.kind == "f" and not np.all(np.isfinite(arr)):
            raise ExportError(f"exported array {key!r} has non-finite values")
    NumpyPolicy.from_arrays(arrays, source=source)  # the reader's checks
    return arrays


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
    if len(layers) != len(cfg.policy_hidden) + 1:
        raise ExportError(
            f"the policy has {len(layers)} layers, cfg.policy_hidden={cfg.policy_hidden} "
            f"implies {len(cfg.policy_hidden) + 1}"
        )
    obs_size, action_size = int(layers[0][0].shape[0]), int(layers[-1][0].shape[-1])
    _check_obs_segments(metadata, obs_size, "the policy's observation size")
    arrays = _common_arrays(
        metadata,
        obs_size=obs_size,
        action_size=action_size,
        kind="mlp",
        activation=cfg.activation,
        normalize_obs=cfg.normalize_obs,
        obs_clip=cfg.obs_clip,
        policy=layers,
        rest=rest,
        layout=None,
    )
    return _finish(arrays, "export_policy")


def export_policy(
    checkpoint_or_state: str | os.PathLike[str] | Any,
    cfg: PolicyConfigLike,
    out_path: str | os.PathLike[str],
    *,
    metadata: ExportMetadata,
) -> Path:
    """Write the deployable policy npz (no pickles) of a PPO run to ``out_path`` atomically.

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


def _expect_layers(name: str, layers: Layers, hidden: Sequence[int], out: int, field: str) -> None:
    if len(layers) != len(hidden) + 1:
        raise ExportError(
            f"the student's {name} has {len(layers)} layers, {field}={tuple(hidden)} implies "
            f"{len(hidden) + 1}"
        )
    got = int(np.shape(layers[-1][0])[-1])
    if got != out:
        raise ExportError(f"the student's {name} outputs {got} features, the config says {out}")


def student_policy_arrays(
    checkpoint_or_state: str | os.PathLike[str] | Any,
    cfg: DistillConfigLike,
    net: StudentNetworksLike,
    metadata: ExportMetadata,
) -> dict[str, np.ndarray]:
    """The npz arrays ``export_student_policy`` writes (validated by the reader)."""
    if isinstance(checkpoint_or_state, str | os.PathLike):
        parts, rest = _student_from_checkpoint(Path(checkpoint_or_state))
    else:
        parts, rest = _student_from_state(checkpoint_or_state)
    arrays = _student_arrays(parts, rest, cfg, net, metadata)
    return _finish(arrays, "export_student_policy")


def _student_arrays(
    parts: Mapping[str, Layers],
    rest: Mapping[str, np.ndarray],
    cfg: DistillConfigLike,
    net: StudentNetworksLike,
    metadata: ExportMetadata,
) -> dict[str, np.ndarray]:
    """The arrays of a student file (not yet validated) from its networks ``parts`` and
    its ``rest`` (log-std, normaliser count / mean / m2)."""
    s, layout = net.student, net.layout
    if s.encoder not in ("mlp", "conv"):
        raise ExportError(f"net.student.encoder {s.encoder!r} is not 'mlp' or 'conv'")
    conv = parts["conv"]
    want_conv = len(s.conv_channels) if s.encoder == "conv" else 0
    if len(conv) != want_conv:
        raise ExportError(
            f"the student has {len(conv)} conv layers, encoder={s.encoder!r} with "
            f"conv_channels={tuple(s.conv_channels)} implies {want_conv}"
        )
    in_ch = int(s.frame_size)
    for j, ((w, _), out_ch) in enumerate(zip(conv, s.conv_channels, strict=False)):
        want = (int(s.conv_kernel), in_ch, int(out_ch))
        if tuple(np.shape(w)) != want:
            raise ExportError(f"conv layer {j}: w has shape {np.shape(w)}, the config says {want}")
        in_ch = int(out_ch)
    _expect_layers("encoder", parts["encoder"], s.encoder_hidden, s.latent_size, "encoder_hidden")
    if s.estimate_size:
        _expect_layers(
            "estimator", parts["estimator"], s.estimator_hidden, s.estimate_size, "estimator_hidden"
        )
    elif parts["estimator"]:
        raise ExportError(
            f"the student has {len(parts['estimator'])} estimator layers, its config none"
        )
    _expect_layers("policy", parts["policy.mean"], s.policy_hidden, s.action_size, "policy_hidden")
    obs_size = int(layout.head_size) + int(layout.tail_size)
    obs_size += int(layout.history_len) * sum(int(w) for w in layout.history_blocks)
    _check_obs_segments(metadata, obs_size, "the student's observation layout size")
    block_names = metadata.history_block_names or tuple(
        f"history_block_{i}" for i in range(len(layout.history_blocks))
    )
    if len(block_names) != len(layout.history_blocks):
        raise ExportError(
            f"ExportMetadata.history_block_names {block_names} has {len(block_names)} names, "
            f"the layout has {len(layout.history_blocks)} history blocks"
        )
    est_segments = metadata.estimate_segments or (("estimate", int(s.estimate_size)),)
    if not s.estimate_size:
        est_segments = ()  # no estimator head
    if sum(int(n) for _, n in est_segments) != s.estimate_size:
        raise ExportError(
            f"ExportMetadata.estimate_segments {est_segments} must sum to the estimate size "
            f"{s.estimate_size}"
        )
    arrays = _common_arrays(
        metadata,
        obs_size=obs_size,
        action_size=int(s.action_size),
        kind="student",
        activation=s.activation,
        normalize_obs=cfg.ppo.normalize_obs,
        obs_clip=cfg.ppo.obs_clip,
        policy=parts["policy.mean"],
        rest=rest,
        layout=layout,
    )
    arrays.update(
        {
            "obs_head_size": np.asarray(int(layout.head_size), np.int64),
            "obs_history_len": np.asarray(int(layout.history_len), np.int64),
            "obs_history_block_sizes": np.asarray(
                [int(w) for w in layout.history_blocks], np.int64
            ),
            "obs_history_block_names": np.asarray([str(n) for n in block_names]),
            "obs_tail_size": np.asarray(int(layout.tail_size), np.int64),
            "encoder_kind": np.asarray(s.encoder),
            "conv_num_layers": np.asarray(len(conv), np.int64),
            "encoder_num_layers": np.asarray(len(parts["encoder"]), np.int64),
            "estimator_num_layers": np.asarray(len(parts["estimator"]), np.int64),
            "estimate_segment_names": np.asarray([str(n) for n, _ in est_segments]),
            "estimate_segment_sizes": np.asarray([int(n) for _, n in est_segments], np.int64),
            "estimate_diagnostics_only": np.asarray(True),
        }
    )
    if s.encoder == "conv":
        arrays["conv_stride"] = np.asarray(int(s.conv_stride), np.int64)
        _put_layers(arrays, "conv", conv)
    _put_layers(arrays, "encoder", parts["encoder"])
    _put_layers(arrays, "estimator", parts["estimator"])
    return arrays


def export_student_policy(
    checkpoint_or_state: str | os.PathLike[str] | Any,
    cfg: DistillConfigLike,
    net: StudentNetworksLike,
    out_path: str | os.PathLike[str],
    *,
    metadata: ExportMetadata,
) -> Path:
    """Write the deployable npz (no pickles) of a distilled student to ``out_path``
    atomically (``policy_kind = "student"``; see ``mjx_async.numpy_policy``).

    Args:
      checkpoint_or_state: a checkpoint file holding a ``distill.DistillState``, or a state
        with ``.params.student`` (``conv``, ``encoder``, ``estimator``, ``policy``) and
        ``.normalizer``.
      cfg: the run's ``DistillConfig`` (``ppo.normalize_obs``, ``ppo.obs_clip``).
      net: its ``distill.StudentNetworks`` (``distill.network_config(cfg, env)``): the
        observation split and the student's architecture.
      out_path: the npz to write.
      metadata: as for ``export_policy``; ``history_block_names`` and
        ``estimate_segments`` name the history blocks and the estimate's parts.

    Returns:
      ``out_path`` as a ``Path``.

    Raises:
      ExportError: unreadable checkpoint, missing leaves, networks that do not match
        ``net``, or metadata that does not match the sizes (the message names which).
    """
    return atomic_savez(out_path, student_policy_arrays(checkpoint_or_state, cfg, net, metadata))


# ----------------------------------------------------------------------------- decoupled


@dataclasses.dataclass(frozen=True)
class DecoupledPart:
    """One module of a Decoupled (two-module) student run, for ``decoupled_policy_arrays``.

    Attributes:
      name: the module's name (``lower``, ``upper``): the prefix of its keys in the file.
      net: its ``distill.StudentNetworks`` (its own observation layout and student).
      leaf_prefix: its student's leaves in the checkpoint (``params.lower.student``).
      obs_segments: ``((term, start, stop), ...)``: its observation is these slices of the
        flat observation, in this order.
      joint_index: indices into ``ExportMetadata.joint_names`` of its actions.
    """

    name: str
    net: StudentNetworksLike
    leaf_prefix: str
    obs_segments: tuple[tuple[str, int, int], ...]
    joint_index: tuple[int, ...]


def decoupled_policy_arrays(
    checkpoint: str | os.PathLike[str],
    cfg: DistillConfigLike,
    parts: Sequence[DecoupledPart],
    metadata: ExportMetadata,
) -> dict[str, np.ndarray]:
    """The npz arrays of a Decoupled policy (``policy_kind = "decoupled"``, one file with
    one sub-policy per module; the layout is documented in ``mjx_async.numpy_policy``).

    Each module is written as a complete student file (``student_policy_arrays``' keys)
    under the prefix ``<name>.``, over its own observation (its slices of the flat one;
    its normaliser is the run's at those features) and its own joints; the file's top level
    holds the whole robot's deployment keys (all joints, the flat observation and its
    normaliser, ``num_layers = 0``), ``part_names`` and each module's
    ``part_<name>_obs_index`` / ``part_<name>_joint_index``.

    Raises:
      ExportError: unreadable checkpoint, missing leaves, networks that do not match, or
        modules whose joints do not cover every joint exactly once.
    """
    path = Path(checkpoint)
    arrays = _read_npz(path)
    norm = {}
    for leaf in ("normalizer.count", "normalizer.mean", "normalizer.m2"):
        if leaf not in arrays:
            raise ExportError(f"checkpoint {path}: leaf {leaf!r} is missing")
        norm[leaf.split(".")[-1]] = np.asarray(arrays[leaf])
    obs_size = int(np.shape(norm["mean"])[0])
    _check_obs_segments(metadata, obs_size, "the run's observation size")
    action_size = len(metadata.joint_names)
    joints = np.concatenate([np.asarray(p.joint_index, np.int64) for p in parts])
    if sorted(joints.tolist()) != list(range(action_size)):
        raise ExportError(
            f"the modules' joint indices {sorted(joints.tolist())} do not cover the "
            f"{action_size} joints exactly once"
        )
    per_joint = {
        k: _per_joint(k, getattr(metadata, k), action_size)
        for k in ("default_pose", "action_scale", "kp", "kd")
    }
    out: dict[str, np.ndarray] = {}
    log_std = np.zeros((action_size,), np.float32)
    activations = set()
    doc_parts = []
    for part in parts:
        layers, rest = _student_layers(arrays, part.leaf_prefix, path)
        obs_index = np.concatenate([np.arange(a, b) for _, a, b in part.obs_segments])
        joint_index = np.asarray(part.joint_index, np.int64)
        sub_rest = {
            "log_std": rest["log_std"],
            "count": norm["count"],
            "mean": norm["mean"][obs_index],
            "m2": norm["m2"][obs_index],
        }
        names = tuple(n for n, _, _ in part.obs_segments)
        sub_meta = dataclasses.replace(
            metadata,
            joint_names=tuple(metadata.joint_names[i] for i in joint_index),
            **{k: v[joint_index] for k, v in per_joint.items()},
            obs_segments=tuple((n, b - a) for n, a, b in part.obs_segments),
            obs_descriptions={n: d for n, d in metadata.obs_descriptions.items() if n in names},
            extra={**dict(metadata.extra), "part": part.name},
        )
        sub = _student_arrays(layers, sub_rest, cfg, part.net, sub_meta)
        NumpyPolicy.from_arrays(sub, source=f"export_decoupled_policy part {part.name!r}")
        out.update({f"{part.name}.{k}": v for k, v in sub.items()})
        out[f"part_{part.name}_obs_index"] = obs_index.astype(np.int64)
        out[f"part_{part.name}_joint_index"] = joint_index
        log_std[joint_index] = np.asarray(rest["log_std"], np.float32)
        activations.add(str(part.net.student.activation))
        doc_parts.append(
            {
                "name": part.name,
                "observation": [
                    {"name": n, "start": int(a), "stop": int(b)} for n, a, b in part.obs_segments
                ],
                "joints": [str(metadata.joint_names[i]) for i in joint_index],
            }
        )
    if len(activations) != 1:
        raise ExportError(f"the modules use different activations {sorted(activations)}")
    top = _common_arrays(
        metadata,
        obs_size=obs_size,
        action_size=action_size,
        kind="decoupled",
        activation=activations.pop(),
        normalize_obs=cfg.ppo.normalize_obs,
        obs_clip=cfg.ppo.obs_clip,
        policy=[],
        rest={"log_std": log_std, **norm},
        layout=None,
    )
    doc = json.loads(str(top["obs_layout_json"]))
    doc["decoupled"] = {
        "parts": doc_parts,
        "action": "each part runs on its slices of the flat observation (the part_<name>_"
        "obs_index features, normalised by its own obs_mean / obs_std, equal to the top "
        "level's at those features) and its actions go to the part_<name>_joint_index "
        "joints; together they give every joint once",
    }
    top["obs_layout_json"] = np.asarray(json.dumps(doc, sort_keys=True))
    top["part_names"] = np.asarray([p.name for p in parts])
    return _finish({**top, **out}, "export_decoupled_policy")


def export_decoupled_policy(
    checkpoint: str | os.PathLike[str],
    cfg: DistillConfigLike,
    parts: Sequence[DecoupledPart],
    out_path: str | os.PathLike[str],
    *,
    metadata: ExportMetadata,
) -> Path:
    """Write the one npz of a Decoupled run (``decoupled_policy_arrays``) atomically.

    Args:
      checkpoint: a checkpoint file of the run (``params.<module>.student`` leaves and the
        normaliser).
      cfg: the run's ``DecoupledConfig`` (``ppo.normalize_obs``, ``ppo.obs_clip``).
      parts: one ``DecoupledPart`` per module (``train.decoupled.export_parts``).
      out_path: the npz to write.
      metadata: the whole robot's deployment facts (all joints, the flat observation).

    Returns:
      ``out_path`` as a ``Path``.
    """
    return atomic_savez(out_path, decoupled_policy_arrays(checkpoint, cfg, parts, metadata))
