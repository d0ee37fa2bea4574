"""A NumPy-only runner for exported policies (no JAX: safe on a robot or CPU sim2sim host).

Reads the npz that ``mjx_async.export`` writes (``export_policy`` for a teacher / PPO run,
``export_student_policy`` for a distilled student) and computes the deterministic action
(the Gaussian policy's mean) from the flat observation exactly as the env builds it::

    policy = NumpyPolicy.load("policy.npz")
    action = policy.action(obs)            # obs [..., obs_size] -> [..., action_size]
    out = policy.forward(obs)              # + latent / estimate of a student (diagnostics)
    q_target_rad = policy.joint_targets(action)   # default_pose + action_scale * action
    tau = policy.pd_torque(q_target_rad, q_rad, qd_radps)  # kp (target - q) - kd qd
    obs = policy.assemble_obs({"proprio": ..., "history": ..., ...})  # segment order

Versions: ``FORMAT_VERSION`` (3) is written; files of every version in
``READABLE_VERSIONS`` load (version 1 files are the teacher MLP format without the
``policy_kind`` and ``obs_layout_json`` keys; version 2 files name the planner's horizon
and waypoint spacing ``planner_horizon`` and ``waypoint_dt_s``, version 3 ``horizon`` and
``tau_s``, so a reader that knows only version 2 refuses a version 3 file by its version).

The file is a plain npz (loaded with ``allow_pickle=False``). Keys of every file (``L``
policy layers, ``A`` actions, ``O`` observation features, ``S`` observation segments):

* ``format_version`` int ``[]``; ``policy_kind`` str ``[]`` (version >= 2): ``mlp`` (a
  Gaussian MLP over the normalised flat observation) or ``student`` (below);
* ``activation`` str ``[]`` (``elu`` / ``tanh`` / ``relu``, hidden layers of every network;
  output layers are linear); ``num_layers`` int ``[]``;
* ``layer_<i>_w [in, out]`` float32, ``layer_<i>_b [out]`` float32 for ``i < L``: the
  policy mean MLP (``in = O`` for ``mlp``; see ``student``);
* ``log_std [A]`` (not used for the deterministic action);
* ``obs_normalize`` bool ``[]``, ``obs_mean [O]``, ``obs_var [O]``, ``obs_std [O]``
  (``sqrt(var + eps)``), ``obs_clip []``, ``obs_eps []``: the flat observation is
  normalised as ``clip((obs - mean) / sqrt(var + eps), -clip, clip)`` before anything else;
* ``action_scale [A]``, ``default_pose [A]`` (rad), ``joint_names [A]`` str,
  ``kp [A]``, ``kd [A]`` (PD gains, per joint);
* ``obs_segment_names [S]`` str, ``obs_segment_sizes [S]`` int (sum = ``O``): the flat
  observation is these segments concatenated in this order (float32);
* ``obs_layout_json`` str ``[]`` (version >= 2): a JSON object documenting the flat
  observation for a robot-side program (``segments`` with ``start`` / ``stop`` / ``size``
  / ``part`` / ``description``, and for a student the ``history`` blocks and their order);
* ``control_dt_s []``; ``horizon []`` int and ``tau_s []``: the planner's waypoints per
  plan and waypoint spacing (s) (``mjx_async.planner_timing``; 0 without a planner);
* ``metadata_json`` str ``[]``: free-form extra metadata (JSON object).

Further keys of a ``student`` file (``policy_kind == "student"``); the network is
``nets.student_apply`` of ``mjx_async.train.networks`` on ``split_obs`` of the normalised
flat observation (``mjx_async.train.distill.student_forward``):

* observation split (``distill.ObsLayout``): ``obs_head_size []``, ``obs_history_len []``
  (``T``), ``obs_history_block_sizes [n]`` / ``obs_history_block_names [n]`` str,
  ``obs_tail_size []`` (all int but the names). The flat observation is
  ``[head, block_0 [T, w_0] row-major, ..., block_{n-1}, tail]``; ``current = [head, tail]``
  (``head_size + tail_size`` features) and ``history [T, F]`` (``F = sum(w)``, oldest step
  first) is the blocks concatenated along the feature axis;
* ``encoder_kind`` str ``[]``: ``mlp`` (over the flattened ``[T * F]`` history) or
  ``conv`` (1-D 'valid' convolutions over time, then an MLP over ``[T' * C]``);
* ``conv_num_layers []`` int (0 for ``mlp``), ``conv_stride []`` int (``conv`` only),
  ``conv_<j>_w [K, C_in, C_out]`` / ``conv_<j>_b [C_out]``: cross-correlation
  ``y[t, o] = b[o] + sum_{k, c} x[t * stride + k, c] w[k, c, o]``, each followed by the
  activation;
* ``encoder_num_layers []``, ``encoder_<i>_w`` / ``encoder_<i>_b``: the encoder MLP to the
  latent ``[Z]``;
* ``estimator_num_layers []``, ``estimator_<i>_w`` / ``estimator_<i>_b``: the estimator
  head latent ``[Z]`` -> estimate ``[E]`` (frame drift + base height; 0 layers and
  ``E = 0`` for a student trained without the head);
  ``estimate_segment_names [k]`` str, ``estimate_segment_sizes [k]`` int (sum = ``E``);
  ``estimate_diagnostics_only`` bool ``[]``: the estimate is an INPUT of the policy MLP
  (the head is needed to compute actions), but its value is a training signal only: it
  must not be used to transform the plan or anything else (log it, at most);
* the policy MLP (``layer_<i>``) takes ``[current, latent, estimate]``
  (``head + tail + Z + E`` features).

A ``decoupled`` file (``policy_kind == "decoupled"``, the Decoupled baseline's two control
modules, ``mjx_async.export.decoupled_policy_arrays``) is ONE file with one sub-policy per
part. Its top level has the keys of every file for the whole robot (all ``A`` joints, the
flat observation ``O`` and its normaliser, ``log_std`` of all joints) with
``num_layers = 0`` and no ``layer_<i>`` keys, plus:

* ``part_names [P]`` str (e.g. ``lower``, ``upper``; no ``.`` in a name);
* ``part_<name>_obs_index [O_p]`` int: the part's observation is
  ``obs[..., part_<name>_obs_index]`` of the raw flat observation;
* ``part_<name>_joint_index [A_p]`` int: the part's actions are those joints' (every
  joint is driven by exactly one part);
* ``<name>.<key>``: the part's own complete file (a ``student`` file over its ``O_p``
  features and ``A_p`` joints: its ``obs_mean`` / ``obs_var`` / ``obs_std`` and
  ``log_std`` / ``default_pose`` / ``action_scale`` / ``kp`` / ``kd`` are the top level's at
  its indices, which the reader checks).

The action is each part's mean action on its features, put at its joints.

Files written before a key was renamed carry its old name (``RENAMED_KEYS``: ``horizon``
was ``planner_horizon``, ``tau_s`` was ``waypoint_dt_s``, also in a ``decoupled`` part);
they read under the current names (``from_arrays`` and ``load``), and a file holding both
names of a key with different values is refused.

This module imports only NumPy and ``mjx_async.errors`` (and, to read, ``mjx_async.readers``,
itself NumPy-only).
"""

from __future__ import annotations

import dataclasses
import json
import os
from collections.abc import Mapping
from pathlib import Path
from types import MappingProxyType
from typing import Any

import numpy as np

from mjx_async.errors import MjxAsyncError

FORMAT_VERSION = 3
READABLE_VERSIONS: tuple[int, ...] = (1, 2, 3)
ACTIVATIONS: tuple[str, ...] = ("elu", "tanh", "relu")
POLICY_KINDS: tuple[str, ...] = ("mlp", "student", "decoupled")
ENCODER_KINDS: tuple[str, ...] = ("mlp", "conv")
#: ``eps`` of the observation normaliser ``clip((obs - mean) / sqrt(var + eps))``: the
#: default of ``mjx_async.train.normalizer.normalize`` (training) and the ``obs_eps`` that
#: export writes (deployment). Defined here, in the core, so both layers share one value.
NORMALIZER_EPS = 1e-8
SCALAR_KEYS: tuple[str, ...] = (
    "format_version",
    "activation",
    "num_layers",
    "obs_normalize",
    "obs_clip",
    "obs_eps",
    "control_dt_s",
    "horizon",
    "tau_s",
    "metadata_json",
)
#: Keys that files of this format carried under an older name, ``{old: current}``: the
#: planner's horizon and waypoint spacing before they had one name each
#: (``mjx_async.planner_timing``). Read under the current name; never written.
RENAMED_KEYS: Mapping[str, str] = MappingProxyType(
    {"planner_horizon": "horizon", "waypoint_dt_s": "tau_s"}
)
#: Scalar keys added in version 2 (every kind).
SCALAR_KEYS_V2: tuple[str, ...] = ("policy_kind", "obs_layout_json")
VECTOR_KEYS: tuple[str, ...] = (
    "log_std",
    "obs_mean",
    "obs_var",
    "obs_std",
    "action_scale",
    "default_pose",
    "joint_names",
    "kp",
    "kd",
    "obs_segment_names",
    "obs_segment_sizes",
)
#: Keys of a ``student`` file (besides the numbered layers).
STUDENT_SCALAR_KEYS: tuple[str, ...] = (
    "obs_head_size",
    "obs_history_len",
    "obs_tail_size",
    "encoder_kind",
    "conv_num_layers",
    "encoder_num_layers",
    "estimator_num_layers",
    "estimate_diagnostics_only",
)
STUDENT_VECTOR_KEYS: tuple[str, ...] = (
    "obs_history_block_sizes",
    "obs_history_block_names",
    "estimate_segment_names",
    "estimate_segment_sizes",
)


class PolicyFormatError(MjxAsyncError, ValueError):
    """An exported policy file that is missing keys, has a wrong version or bad shapes."""


def _activation(name: str, x: np.ndarray, xp: Any = np) -> np.ndarray:
    if name == "elu":
        return xp.where(x > 0, x, xp.expm1(xp.minimum(x, 0.0)))
    if name == "tanh":
        return xp.tanh(x)
    return xp.maximum(x, 0.0)


def _mlp(
    weights: tuple[np.ndarray, ...],
    biases: tuple[np.ndarray, ...],
    act: str,
    x: np.ndarray,
    xp: Any = np,
) -> np.ndarray:
    last = len(weights) - 1
    for i, (w, b) in enumerate(zip(weights, biases, strict=True)):
        x = x @ w + b
        if i < last:
            x = _activation(act, x, xp)
    return x


def conv1d_valid(
    x: np.ndarray, w: np.ndarray, b: np.ndarray, stride: int, xp: Any = np
) -> np.ndarray:
    """'Valid' 1-D cross-correlation over time (``lax.conv_general_dilated`` with
    ``NWC`` / ``WIO``): ``x [..., T, C_in]``, ``w [K, C_in, C_out]``, ``b [C_out]`` ->
    ``[..., (T - K) // stride + 1, C_out]``. ``xp`` is the array module (NumPy, or
    ``jax.numpy`` to trace it)."""
    k = w.shape[0]
    steps = (x.shape[-2] - k) // stride + 1
    idx = stride * np.arange(steps)[:, None] + np.arange(k)[None, :]  # [T', K]
    windows = x[..., idx, :]  # [..., T', K, C_in]
    return (xp.einsum("...tkc,kco->...to", windows, w) + b).astype(xp.float32)


@dataclasses.dataclass(frozen=True)
class StudentObsLayout:
    """Where the history sits in the flat student observation (``distill.ObsLayout``).

    Attributes:
      head_size: features before the history.
      history_len: history steps ``T``.
      block_names: name of each history block.
      block_sizes: per-step width of each block (flattened ``[T, w]`` row-major).
      tail_size: features after the history.
    """

    head_size: int
    history_len: int
    block_names: tuple[str, ...]
    block_sizes: tuple[int, ...]
    tail_size: int

    @property
    def frame_size(self) -> int:
        """Features per history step ``F``."""
        return sum(self.block_sizes)

    @property
    def current_size(self) -> int:
        """Features of the current (non-history) part, ``head + tail``."""
        return self.head_size + self.tail_size

    @property
    def history_size(self) -> int:
        """Features of the history part ``T * F``."""
        return self.history_len * self.frame_size

    @property
    def size(self) -> int:
        """Flat observation size ``O``."""
        return self.current_size + self.history_size

    def split(self, obs: np.ndarray, xp: Any = np) -> tuple[np.ndarray, np.ndarray]:
        """``obs [..., O] -> (current [..., head + tail], history [..., T, F])``."""
        lead, t = obs.shape[:-1], self.history_len
        start = self.head_size
        blocks = []
        for w in self.block_sizes:
            blocks.append(obs[..., start : start + t * w].reshape((*lead, t, w)))
            start += t * w
        current = xp.concatenate([obs[..., : self.head_size], obs[..., start:]], axis=-1)
        return current, xp.concatenate(blocks, axis=-1)


@dataclasses.dataclass(frozen=True)
class StudentNetwork:
    """The student's history encoder and estimator head (the policy MLP is
    ``NumpyPolicy.weights`` / ``biases``).

    Attributes:
      layout: the observation split.
      encoder_kind: ``mlp`` or ``conv``.
      conv_weights: ``w [K, C_in, C_out]`` of each conv layer (empty for ``mlp``).
      conv_biases: ``b [C_out]`` of each conv layer.
      conv_stride: stride of every conv layer.
      encoder_weights / encoder_biases: the encoder MLP (to the latent ``[Z]``).
      estimator_weights / estimator_biases: the estimator head (latent -> ``[E]``).
      estimate_segments: ``((name, size), ...)`` of the estimate.
      estimate_diagnostics_only: the estimate's value is a training signal (it feeds the
        policy MLP, but must not be used outside the network).
    """

    layout: StudentObsLayout
    encoder_kind: str
    conv_weights: tuple[np.ndarray, ...]
    conv_biases: tuple[np.ndarray, ...]
    conv_stride: int
    encoder_weights: tuple[np.ndarray, ...]
    encoder_biases: tuple[np.ndarray, ...]
    estimator_weights: tuple[np.ndarray, ...]
    estimator_biases: tuple[np.ndarray, ...]
    estimate_segments: tuple[tuple[str, int], ...]
    estimate_diagnostics_only: bool

    @property
    def latent_size(self) -> int:
        """Latent features ``Z``."""
        return int(self.encoder_weights[-1].shape[1])

    @property
    def estimate_size(self) -> int:
        """Estimate features ``E`` (0 without an estimator head)."""
        return int(self.estimator_weights[-1].shape[1]) if self.estimator_weights else 0

    def encode(self, history: np.ndarray, activation: str, xp: Any = np) -> np.ndarray:
        """``history [..., T, F] -> latent [..., Z]``."""
        h = history
        for w, b in zip(self.conv_weights, self.conv_biases, strict=True):
            h = _activation(activation, conv1d_valid(h, w, b, self.conv_stride, xp), xp)
        flat = h.reshape((*h.shape[:-2], h.shape[-2] * h.shape[-1]))
        return _mlp(self.encoder_weights, self.encoder_biases, activation, flat, xp)


@dataclasses.dataclass(frozen=True)
class PolicyPart:
    """One sub-policy of a ``decoupled`` file.

    Attributes:
      name: its name (the prefix of its keys).
      policy: the sub-policy (a complete ``student`` / ``mlp`` file of its own).
      obs_index: ``[O_p]`` int: its observation is ``obs[..., obs_index]`` of the flat one.
      joint_index: ``[A_p]`` int: its actions go to these joints.
    """

    name: str
    policy: NumpyPolicy
    obs_index: np.ndarray
    joint_index: np.ndarray


@dataclasses.dataclass(frozen=True)
class PolicyOutput:
    """``NumpyPolicy.forward``: ``action [..., A]`` (the mean); for a student also
    ``latent [..., Z]`` and ``estimate [..., E]`` (diagnostics only), else ``None``."""

    action: np.ndarray
    latent: np.ndarray | None = None
    estimate: np.ndarray | None = None


def _scalar_int(arrays: Mapping[str, np.ndarray], key: str, lo: int, fail: Any) -> int:
    arr = arrays[key]
    if arr.shape != () or arr.dtype.kind not in "iu":
        raise fail(f"{key!r} must be an integer scalar, got {arr.dtype} {arr.shape}")
    value = int(arr)
    if value < lo:
        raise fail(f"{key!r} must be >= {lo}, got {value}")
    return value


def _read_mlp(
    arrays: Mapping[str, np.ndarray],
    prefix: str,
    count_key: str,
    label: str,
    in_size: int | None,
    fail: Any,
) -> tuple[tuple[np.ndarray, ...], tuple[np.ndarray, ...]]:
    """Layers ``<prefix>_<i>_w [in, out]`` / ``_b [out]``, checked to chain (and to take
    ``in_size`` inputs when given)."""
    count = _scalar_int(arrays, count_key, 1, fail)
    weights, biases = [], []
    prev_out = in_size
    for i in range(count):
        for part in ("w", "b"):
            if f"{prefix}_{i}_{part}" not in arrays:
                raise fail(f"missing key '{prefix}_{i}_{part}' ({count_key}={count})")
        w = np.asarray(arrays[f"{prefix}_{i}_w"], np.float32)
        b = np.asarray(arrays[f"{prefix}_{i}_b"], np.float32)
        if w.ndim != 2 or b.shape != (w.shape[-1],):
            raise fail(f"{label} {i}: w {w.shape} and b {b.shape} are not [in, out] and [out]")
        if prev_out is not None and w.shape[0] != prev_out:
            what = f"{label} {i - 1} has {prev_out} outputs" if i > 0 else f"expected {prev_out}"
            raise fail(f"{label} {i}: w has {w.shape[0]} inputs, {what}")
        prev_out = w.shape[1]
        weights.append(w)
        biases.append(b)
    return tuple(weights), tuple(biases)


def _names_sizes(
    arrays: Mapping[str, np.ndarray], names_key: str, sizes_key: str, fail: Any
) -> tuple[tuple[str, int], ...]:
    names, sizes = arrays[names_key], arrays[sizes_key]
    if names.ndim != 1 or sizes.shape != names.shape:
        raise fail(f"{names_key} {names.shape} and {sizes_key} {sizes.shape} must be [n] each")
    if sizes.dtype.kind not in "iu" or np.any(sizes < 1):
        raise fail(f"{sizes_key} must be integers >= 1, got {sizes.tolist()}")
    return tuple((str(n), int(s)) for n, s in zip(names, sizes, strict=True))


def _read_student(
    arrays: Mapping[str, np.ndarray], fail: Any
) -> tuple[StudentNetwork, tuple[tuple[np.ndarray, ...], tuple[np.ndarray, ...]]]:
    """The student parts and the policy MLP (checked against each other)."""
    for key in STUDENT_SCALAR_KEYS + STUDENT_VECTOR_KEYS:
        if key not in arrays:
            raise fail(f"missing key {key!r} (policy_kind 'student')")
    for key in STUDENT_SCALAR_KEYS:
        if arrays[key].shape != ():
            raise fail(f"{key!r} must be a scalar, got shape {arrays[key].shape}")
    blocks = _names_sizes(arrays, "obs_history_block_names", "obs_history_block_sizes", fail)
    if not blocks:
        raise fail("obs_history_block_sizes is empty (a student needs a history)")
    layout = StudentObsLayout(
        head_size=_scalar_int(arrays, "obs_head_size", 0, fail),
        history_len=_scalar_int(arrays, "obs_history_len", 1, fail),
        block_names=tuple(n for n, _ in blocks),
        block_sizes=tuple(s for _, s in blocks),
        tail_size=_scalar_int(arrays, "obs_tail_size", 0, fail),
    )
    if layout.current_size < 1:
        raise fail("obs_head_size + obs_tail_size must be >= 1")
    kind = str(arrays["encoder_kind"])
    if kind not in ENCODER_KINDS:
        raise fail(f"encoder_kind {kind!r} is not one of {ENCODER_KINDS}")
    num_conv = _scalar_int(arrays, "conv_num_layers", 0, fail)
    if (kind == "conv") != (num_conv > 0):
        raise fail(f"encoder_kind {kind!r} with conv_num_layers={num_conv}")
    conv_w, conv_b, stride = [], [], 1
    steps, channels = layout.history_len, layout.frame_size
    if kind == "conv":
        if "conv_stride" not in arrays:
            raise fail("missing key 'conv_stride' (encoder_kind 'conv')")
        stride = _scalar_int(arrays, "conv_stride", 1, fail)
        for j in range(num_conv):
            for part in ("w", "b"):
                if f"conv_{j}_{part}" not in arrays:
                    raise fail(f"missing key 'conv_{j}_{part}' (conv_num_layers={num_conv})")
            w = np.asarray(arrays[f"conv_{j}_w"], np.float32)
            b = np.asarray(arrays[f"conv_{j}_b"], np.float32)
            if w.ndim != 3 or b.shape != (w.shape[-1],):
                raise fail(
                    f"conv {j}: w {w.shape} and b {b.shape} are not [kernel, in, out] and [out]"
                )
            if w.shape[1] != channels:
                raise fail(f"conv {j}: w has {w.shape[1]} input channels, expected {channels}")
            steps = (steps - w.shape[0]) // stride + 1
            if steps < 1:
                raise fail(f"conv {j}: kernel {w.shape[0]} leaves no time steps")
            channels = int(w.shape[2])
            conv_w.append(w)
            conv_b.append(b)
    enc_w, enc_b = _read_mlp(
        arrays, "encoder", "encoder_num_layers", "encoder layer", steps * channels, fail
    )
    latent = int(enc_w[-1].shape[1])
    if _scalar_int(arrays, "estimator_num_layers", 0, fail) == 0:
        est_w, est_b = (), ()  # a student without the estimator head
    else:
        est_w, est_b = _read_mlp(
            arrays, "estimator", "estimator_num_layers", "estimator layer", latent, fail
        )
    estimate = int(est_w[-1].shape[1]) if est_w else 0
    est_segments = _names_sizes(arrays, "estimate_segment_names", "estimate_segment_sizes", fail)
    if sum(s for _, s in est_segments) != estimate:
        raise fail(
            f"estimate segment sizes sum to {sum(s for _, s in est_segments)}, the estimator "
            f"head outputs {estimate}"
        )
    policy_in = layout.current_size + latent + estimate
    policy = _read_mlp(arrays, "layer", "num_layers", "layer", policy_in, fail)
    student = StudentNetwork(
        layout=layout,
        encoder_kind=kind,
        conv_weights=tuple(conv_w),
        conv_biases=tuple(conv_b),
        conv_stride=stride,
        encoder_weights=enc_w,
        encoder_biases=enc_b,
        estimator_weights=est_w,
        estimator_biases=est_b,
        estimate_segments=est_segments,
        estimate_diagnostics_only=bool(arrays["estimate_diagnostics_only"]),
    )
    return student, policy


def _index_vector(arrays: Mapping[str, np.ndarray], key: str, size: int, fail: Any) -> np.ndarray:
    if key not in arrays:
        raise fail(f"missing key {key!r} (policy_kind 'decoupled')")
    a = arrays[key]
    if a.ndim != 1 or a.size == 0 or a.dtype.kind not in "iu":
        raise fail(f"{key!r} must be a non-empty integer vector, got {a.dtype} {a.shape}")
    if np.any(a < 0) or np.any(a >= size) or len(np.unique(a)) != a.size:
        raise fail(f"{key!r} must hold distinct indices in [0, {size}), got {a.tolist()}")
    return np.asarray(a, np.int64)


#: Top-level arrays a ``decoupled`` part must repeat at its indices (obs or joint).
_PART_OBS_KEYS = ("obs_mean", "obs_var", "obs_std")
_PART_JOINT_KEYS = ("log_std", "action_scale", "default_pose", "kp", "kd")


def _read_parts(arrays: Mapping[str, np.ndarray], fail: Any, source: str) -> tuple[PolicyPart, ...]:
    """The sub-policies of a ``decoupled`` file, checked against its top level."""
    if "part_names" not in arrays:
        raise fail("missing key 'part_names' (policy_kind 'decoupled')")
    names = arrays["part_names"]
    if names.ndim != 1 or names.size == 0 or names.dtype.kind not in "US":
        raise fail(f"'part_names' must be a non-empty string vector, got {names.shape}")
    names = [str(n) for n in names]
    if len(set(names)) != len(names) or any(not n or "." in n for n in names):
        raise fail(f"'part_names' must be distinct names without '.', got {names}")
    if _scalar_int(arrays, "num_layers", 0, fail) != 0:
        raise fail("a 'decoupled' file has no top-level layers (num_layers must be 0)")
    obs_size = int(np.shape(arrays["obs_mean"])[0])
    joint_names = [str(n) for n in arrays["joint_names"]]
    driven = np.zeros((len(joint_names),), bool)
    parts = []
    for name in names:
        obs_index = _index_vector(arrays, f"part_{name}_obs_index", obs_size, fail)
        joint_index = _index_vector(arrays, f"part_{name}_joint_index", len(joint_names), fail)
        if np.any(driven[joint_index]):
            raise fail(f"part {name!r} drives joints another part drives too")
        driven[joint_index] = True
        prefix = f"{name}."
        sub = {k[len(prefix) :]: v for k, v in arrays.items() if k.startswith(prefix)}
        if not sub:
            raise fail(f"part {name!r} has no '{prefix}*' keys")
        policy = NumpyPolicy.from_arrays(sub, source=f"{source} part {name!r}")
        if policy.kind == "decoupled":
            raise fail(f"part {name!r} is itself a 'decoupled' policy")
        if policy.obs_size != obs_index.size or policy.action_size != joint_index.size:
            raise fail(
                f"part {name!r} takes {policy.obs_size} observations and gives "
                f"{policy.action_size} actions; its indices select {obs_index.size} and "
                f"{joint_index.size}"
            )
        if list(policy.joint_names) != [joint_names[i] for i in joint_index]:
            raise fail(f"part {name!r}'s joint_names are not the top level's at its indices")
        for keys, index in ((_PART_OBS_KEYS, obs_index), (_PART_JOINT_KEYS, joint_index)):
            for key in keys:
                if not np.array_equal(sub[key], np.asarray(arrays[key])[index]):
                    raise fail(f"part {name!r}'s {key!r} is not the top level's at its indices")
        for key in ("obs_normalize", "obs_clip", "obs_eps", "activation", "control_dt_s"):
            if not np.array_equal(sub[key], arrays[key]):
                raise fail(f"part {name!r}'s {key!r} differs from the top level's")
        parts.append(PolicyPart(name, policy, obs_index, joint_index))
    if not np.all(driven):
        free = [joint_names[i] for i in np.flatnonzero(~driven)]
        raise fail(f"joint(s) {free} are driven by no part")
    return tuple(parts)


def _json_object(arrays: Mapping[str, np.ndarray], key: str, fail: Any) -> dict[str, Any]:
    try:
        value = json.loads(str(arrays[key]))
    except json.JSONDecodeError as e:
        raise fail(f"{key} is not JSON ({e})") from e
    if not isinstance(value, dict):
        raise fail(f"{key} must be a JSON object, got {type(value).__name__}")
    return value


def _check_values(arrays: Mapping[str, np.ndarray], fail: Any) -> None:
    """Refuse values that load but cannot give a working policy: NaN / Inf in any float
    array (weights, biases, normaliser, gains, ...), a negative observation variance, a
    non-positive normaliser clip or control period, negative PD gains or timings."""
    for key in sorted(arrays):
        a = arrays[key]
        if a.dtype.kind in "fc" and not np.all(np.isfinite(a)):
            idx = np.argwhere(~np.isfinite(np.atleast_1d(a)))[0]
            at = "" if a.ndim == 0 else f" at {tuple(int(i) for i in idx)}"
            bad = np.atleast_1d(a)[tuple(idx)]
            raise fail(f"{key!r} holds {bad}{at} ({int(np.sum(~np.isfinite(a)))} non-finite)")

    def below(key: str, lo: float, strict: bool) -> None:
        a = np.atleast_1d(np.asarray(arrays[key], np.float64))
        bad = a <= lo if strict else a < lo
        if np.any(bad):
            i = int(np.argmax(bad))
            where = "" if np.ndim(arrays[key]) == 0 else f"[{i}]"
            need = f"> {lo:g}" if strict else f">= {lo:g}"
            raise fail(f"{key}{where} is {a[i]:g}; it must be {need}")

    below("obs_var", 0.0, strict=False)
    below("obs_std", 0.0, strict=True)
    below("obs_eps", 0.0, strict=False)
    if bool(arrays["obs_normalize"]):
        below("obs_clip", 0.0, strict=True)
    below("control_dt_s", 0.0, strict=True)
    below("tau_s", 0.0, strict=False)  # 0: no planner
    below("horizon", 0.0, strict=False)
    below("kp", 0.0, strict=False)
    below("kd", 0.0, strict=False)


@dataclasses.dataclass(frozen=True)
class NumpyPolicy:
    """An exported policy (see the module docstring for the fields' meaning and shapes).

    Attributes:
      weights: ``w [in, out]`` of each policy-mean layer, float32.
      biases: ``b [out]`` of each policy-mean layer, float32.
      activation: hidden activation name.
      log_std: ``[A]``.
      obs_normalize: whether observations are normalised before the network.
      obs_mean: ``[O]``.
      obs_var: ``[O]``.
      obs_clip: clip of normalised observations.
      obs_eps: added to the variance.
      action_scale: ``[A]``.
      default_pose: ``[A]`` (rad).
      joint_names: ``[A]``.
      kp: ``[A]``.
      kd: ``[A]``.
      obs_segments: ``((name, size), ...)`` in observation order.
      control_dt_s: control period.
      horizon: the planner's waypoints per plan ``H``.
      tau_s: the planner's waypoint spacing ``tau`` (s).
      metadata: free-form extra metadata.
      kind: ``mlp``, ``student`` or ``decoupled``.
      student: the history encoder and estimator of a ``student`` (else ``None``).
      obs_layout: the parsed ``obs_layout_json`` (empty for a version 1 file).
      format_version: the file's format version.
      parts: the sub-policies of a ``decoupled`` file (``weights`` / ``biases`` are then
        empty), else ``()``.
    """

    weights: tuple[np.ndarray, ...]
    biases: tuple[np.ndarray, ...]
    activation: str
    log_std: np.ndarray
    obs_normalize: bool
    obs_mean: np.ndarray
    obs_var: np.ndarray
    obs_clip: float
    obs_eps: float
    action_scale: np.ndarray
    default_pose: np.ndarray
    joint_names: tuple[str, ...]
    kp: np.ndarray
    kd: np.ndarray
    obs_segments: tuple[tuple[str, int], ...]
    control_dt_s: float
    horizon: int
    tau_s: float
    metadata: dict[str, Any]
    kind: str = "mlp"
    student: StudentNetwork | None = None
    obs_layout: dict[str, Any] = dataclasses.field(default_factory=dict)
    format_version: int = FORMAT_VERSION
    parts: tuple[PolicyPart, ...] = ()

    @property
    def obs_size(self) -> int:
        """Flat observation features ``O``."""
        if self.parts:
            return int(np.shape(self.obs_mean)[0])
        if self.student is not None:
            return self.student.layout.size
        return int(self.weights[0].shape[0])

    @property
    def action_size(self) -> int:
        """Action dimensions ``A``."""
        if self.parts:
            return len(self.joint_names)
        return int(self.weights[-1].shape[1])

    @classmethod
    def load(cls, path: str | os.PathLike[str]) -> NumpyPolicy:
        """Load and validate an exported npz (raises ``PolicyFormatError`` naming the key)."""
        from mjx_async.readers import read_npz

        path = Path(path)
        arrays = read_npz(path, error=PolicyFormatError, what="policy file")
        return cls.from_arrays(arrays, source=str(path))

    @classmethod
    def from_arrays(cls, arrays: dict[str, np.ndarray], source: str = "<arrays>") -> NumpyPolicy:
        """Build from the npz's ``{key: array}`` (validated like ``load``; old key names of
        ``RENAMED_KEYS`` read under the current ones)."""
        from mjx_async.readers import current_keys

        def fail(msg: str) -> PolicyFormatError:
            return PolicyFormatError(f"policy {source}: {msg}")

        arrays = current_keys(
            arrays, RENAMED_KEYS, error=PolicyFormatError, where=f"policy {source}"
        )
        if "format_version" not in arrays:
            raise fail("missing key 'format_version'")
        version_arr = np.asarray(arrays["format_version"])
        if (
            version_arr.shape != ()
            or version_arr.dtype.kind not in "iu"
            or int(version_arr) not in READABLE_VERSIONS
        ):
            raise fail(
                f"format_version {version_arr.tolist()!r}, this runner reads "
                f"{', '.join(map(str, READABLE_VERSIONS))}"
            )
        version = int(version_arr)
        required = SCALAR_KEYS + VECTOR_KEYS + (SCALAR_KEYS_V2 if version >= 2 else ())
        for key in required:
            if key not in arrays:
                raise fail(f"missing key {key!r} (format_version {version})")
        scalars = SCALAR_KEYS + (SCALAR_KEYS_V2 if version >= 2 else ())
        for key in scalars:
            if arrays[key].shape != ():
                raise fail(f"{key!r} must be a scalar, got shape {arrays[key].shape}")
        if version < 2 and "encoder_kind" in arrays:
            raise fail(
                "format_version 1 holds MLP policies only, but this file has student keys "
                "('encoder_kind'); a student file is format_version 2 or later"
            )
        kind = str(arrays["policy_kind"]) if version >= 2 else "mlp"
        if kind not in POLICY_KINDS:
            raise fail(f"policy_kind {kind!r} is not one of {POLICY_KINDS}")
        activation = str(arrays["activation"])
        if activation not in ACTIVATIONS:
            raise fail(f"activation {activation!r} is not one of {ACTIVATIONS}")
        student: StudentNetwork | None = None
        parts: tuple[PolicyPart, ...] = ()
        if kind == "student":
            student, (weights, biases) = _read_student(arrays, fail)
            obs_size, action_size = student.layout.size, int(weights[-1].shape[1])
        elif kind == "decoupled":
            for key in ("obs_mean", "joint_names"):
                if arrays[key].ndim != 1:
                    raise fail(f"{key!r} must be a vector, got shape {arrays[key].shape}")
            weights, biases = (), ()
            obs_size, action_size = arrays["obs_mean"].shape[0], arrays["joint_names"].shape[0]
        else:
            weights, biases = _read_mlp(arrays, "layer", "num_layers", "layer", None, fail)
            obs_size, action_size = int(weights[0].shape[0]), int(weights[-1].shape[1])
        for key, size in (
            ("log_std", action_size),
            ("obs_mean", obs_size),
            ("obs_var", obs_size),
            ("obs_std", obs_size),
            ("action_scale", action_size),
            ("default_pose", action_size),
            ("joint_names", action_size),
            ("kp", action_size),
            ("kd", action_size),
        ):
            if arrays[key].shape != (size,):
                raise fail(f"{key!r} has shape {arrays[key].shape}, expected ({size},)")
        segments = _names_sizes(arrays, "obs_segment_names", "obs_segment_sizes", fail)
        total = sum(s for _, s in segments)
        if total != obs_size:
            what = "the student's observation layout has" if student else "the MLP takes"
            if kind == "decoupled":
                what = "obs_mean has"
            raise fail(f"obs segment sizes sum to {total}, {what} {obs_size}")
        if student is not None:
            bounds = set(np.cumsum([0] + [s for _, s in segments]).tolist())
            lay = student.layout
            for edge in (lay.head_size, lay.head_size + lay.history_size):
                if edge not in bounds:
                    raise fail(
                        f"the history [{lay.head_size}, {lay.head_size + lay.history_size}) "
                        f"does not start and end on obs segment boundaries {sorted(bounds)}"
                    )
        metadata = _json_object(arrays, "metadata_json", fail)
        obs_layout = _json_object(arrays, "obs_layout_json", fail) if version >= 2 else {}
        _check_values(arrays, fail)
        if kind == "decoupled":
            parts = _read_parts(arrays, fail, source)
        return cls(
            weights=weights,
            biases=biases,
            activation=activation,
            log_std=np.asarray(arrays["log_std"], np.float32),
            obs_normalize=bool(arrays["obs_normalize"]),
            obs_mean=np.asarray(arrays["obs_mean"], np.float32),
            obs_var=np.asarray(arrays["obs_var"], np.float32),
            obs_clip=float(arrays["obs_clip"]),
            obs_eps=float(arrays["obs_eps"]),
            action_scale=np.asarray(arrays["action_scale"], np.float32),
            default_pose=np.asarray(arrays["default_pose"], np.float32),
            joint_names=tuple(str(n) for n in arrays["joint_names"]),
            kp=np.asarray(arrays["kp"], np.float32),
            kd=np.asarray(arrays["kd"], np.float32),
            obs_segments=segments,
            control_dt_s=float(arrays["control_dt_s"]),
            horizon=int(arrays["horizon"]),
            tau_s=float(arrays["tau_s"]),
            metadata=metadata,
            kind=kind,
            student=student,
            obs_layout=obs_layout,
            format_version=version,
            parts=parts,
        )

    def normalize(self, obs: np.ndarray, xp: Any = np) -> np.ndarray:
        """``obs [..., O]`` -> the network input: ``clip((obs - mean) / sqrt(var + eps))``
        (float32), or ``obs`` unchanged when the policy does not normalise."""
        x = xp.asarray(obs, xp.float32)
        if tuple(x.shape[-1:]) != (self.obs_size,):
            raise PolicyFormatError(
                f"observation has shape {x.shape}, the policy expects [..., {self.obs_size}]"
            )
        if not self.obs_normalize:
            return x
        z = (x - self.obs_mean) / xp.sqrt(self.obs_var + np.float32(self.obs_eps))
        return xp.clip(z, -self.obs_clip, self.obs_clip).astype(xp.float32)

    def forward(self, obs: np.ndarray, xp: Any = np) -> PolicyOutput:
        """The network on the raw flat ``obs [..., O]`` (as the env builds it): the mean
        action ``[..., A]``, and for a student its latent and estimate (diagnostics).

        ``xp`` is the array module: NumPy (the deployment path), or ``jax.numpy`` to trace
        the same arithmetic into a jitted program (``mjx-async eval --npz-forward jax``);
        the weights then enter it as constants.

        A ``decoupled`` policy runs each part on ``obs[..., part.obs_index]`` (each part
        normalises its own features) and puts its actions at ``part.joint_index``; its
        output has no latent or estimate (each part's ``policy.forward`` has them)."""
        if self.parts:
            x = xp.asarray(obs, xp.float32)
            if tuple(x.shape[-1:]) != (self.obs_size,):
                raise PolicyFormatError(
                    f"observation has shape {x.shape}, the policy expects [..., {self.obs_size}]"
                )
            outs = [p.policy.forward(x[..., p.obs_index], xp).action for p in self.parts]
            order = np.argsort(np.concatenate([p.joint_index for p in self.parts]))
            return PolicyOutput(action=xp.concatenate(outs, axis=-1)[..., order])
        x = self.normalize(obs, xp)
        if self.student is None:
            return PolicyOutput(action=_mlp(self.weights, self.biases, self.activation, x, xp))
        current, history = self.student.layout.split(x, xp)
        latent = self.student.encode(history, self.activation, xp)
        est = self.student
        if est.estimator_weights:
            estimate = _mlp(
                est.estimator_weights, est.estimator_biases, self.activation, latent, xp
            )
        else:  # no estimator head: the policy sees [current, latent]
            estimate = xp.zeros((*latent.shape[:-1], 0), latent.dtype)
        policy_in = xp.concatenate([current, latent, estimate], axis=-1)
        action = _mlp(self.weights, self.biases, self.activation, policy_in, xp)
        return PolicyOutput(action=action, latent=latent, estimate=estimate)

    def action(self, obs: np.ndarray) -> np.ndarray:
        """Deterministic action (the policy mean) ``[..., A]`` of raw ``obs [..., O]``."""
        return self.forward(obs).action

    __call__ = action

    def assemble_obs(self, parts: Mapping[str, np.ndarray]) -> np.ndarray:
        """The flat observation ``[..., O]`` (float32) from ``{segment name: [..., size]}``,
        concatenated in ``obs_segments`` order (every segment is required; a history
        segment is its blocks ``[T, w]`` flattened row-major, one after the other)."""
        missing = [n for n, _ in self.obs_segments if n not in parts]
        extra = sorted(set(parts) - {n for n, _ in self.obs_segments})
        if missing or extra:
            raise PolicyFormatError(
                f"assemble_obs: missing segments {missing}, unknown segments {extra} "
                f"(expected {[n for n, _ in self.obs_segments]})"
            )
        out = []
        for name, size in self.obs_segments:
            x = np.asarray(parts[name], np.float32)
            if x.shape[-1:] != (size,):
                raise PolicyFormatError(
                    f"assemble_obs: segment {name!r} has shape {x.shape}, expected [..., {size}]"
                )
            out.append(x)
        return np.concatenate(out, axis=-1)

    def joint_targets(self, action: np.ndarray) -> np.ndarray:
        """PD joint targets ``default_pose + action_scale * action``, ``[..., A]`` (rad)."""
        a = np.asarray(action, np.float32)
        if a.shape[-1:] != (self.action_size,):
            raise PolicyFormatError(
                f"action has shape {a.shape}, the policy expects [..., {self.action_size}]"
            )
        return self.default_pose + self.action_scale * a

    def pd_torque(
        self, target_rad: np.ndarray, q_rad: np.ndarray, qd_radps: np.ndarray
    ) -> np.ndarray:
        """PD torques ``kp * (target - q) - kd * qd``, all ``[..., A]`` (N m)."""
        return self.kp * (np.asarray(target_rad) - np.asarray(q_rad)) - self.kd * np.asarray(
            qd_radps
        )


def load_policy(path: str | os.PathLike[str]) -> NumpyPolicy:
    """``NumpyPolicy.load(path)``."""
    return NumpyPolicy.load(path)
