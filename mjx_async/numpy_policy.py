"""A NumPy-only runner for exported policies (no JAX: safe on a robot or CPU sim2sim host).

Reads the npz that ``mjx_async.export.export_policy`` writes (format ``FORMAT_VERSION``)
and computes the deterministic action (the Gaussian policy's mean)::

    policy = NumpyPolicy.load("policy.npz")
    action = policy.action(obs)            # obs [..., obs_size] -> [..., action_size]
    q_target_rad = policy.joint_targets(action)   # default_pose + action_scale * action
    tau = policy.pd_torque(q_target_rad, q_rad, qd_radps)  # kp (target - q) - kd qd

The file is a plain npz (loaded with ``allow_pickle=False``). Keys (``L`` layers, ``A``
actions, ``O`` observation features, ``S`` observation segments):

* ``format_version`` int ``[]``; ``activation`` str ``[]`` (``elu`` / ``tanh`` / ``relu``,
  hidden layers only; the output layer is linear); ``num_layers`` int ``[]``;
* ``layer_<i>_w [in, out]`` float32, ``layer_<i>_b [out]`` float32 for ``i < L``;
* ``log_std [A]`` (not used for the deterministic action);
* ``obs_normalize`` bool ``[]``, ``obs_mean [O]``, ``obs_var [O]``, ``obs_std [O]``
  (``sqrt(var + eps)``), ``obs_clip []``, ``obs_eps []``;
* ``action_scale [A]``, ``default_pose [A]`` (rad), ``joint_names [A]`` str,
  ``kp [A]``, ``kd [A]`` (PD gains, per joint);
* ``obs_segment_names [S]`` str, ``obs_segment_sizes [S]`` int (sum = ``O``);
* ``control_dt_s []``, ``planner_horizon []`` int, ``waypoint_dt_s []``;
* ``metadata_json`` str ``[]``: free-form extra metadata (JSON object).

This module imports only NumPy and ``mjx_async.errors``.
"""

from __future__ import annotations

import dataclasses
import json
import os
import zipfile
from pathlib import Path
from typing import Any

import numpy as np

from mjx_async.errors import MjxAsyncError

FORMAT_VERSION = 1
ACTIVATIONS: tuple[str, ...] = ("elu", "tanh", "relu")
SCALAR_KEYS: tuple[str, ...] = (
    "format_version",
    "activation",
    "num_layers",
    "obs_normalize",
    "obs_clip",
    "obs_eps",
    "control_dt_s",
    "planner_horizon",
    "waypoint_dt_s",
    "metadata_json",
)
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


class PolicyFormatError(MjxAsyncError, ValueError):
    """An exported policy file that is missing keys, has a wrong version or bad shapes."""


def _activation(name: str, x: np.ndarray) -> np.ndarray:
    if name == "elu":
        return np.where(x > 0, x, np.expm1(np.minimum(x, 0.0)))
    if name == "tanh":
        return np.tanh(x)
    return np.maximum(x, 0.0)


@dataclasses.dataclass(frozen=True)
class NumpyPolicy:
    """An exported policy (see the module docstring for the fields' meaning and shapes).

    Attributes:
      weights: ``w [in, out]`` of each layer, float32.
      biases: ``b [out]`` of each layer, float32.
      activation: hidden activation name.
      log_std: ``[A]``.
      obs_normalize: whether observations are normalised before the MLP.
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
      planner_horizon: waypoints per plan ``H``.
      waypoint_dt_s: waypoint spacing ``tau``.
      metadata: free-form extra metadata.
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
    planner_horizon: int
    waypoint_dt_s: float
    metadata: dict[str, Any]

    @property
    def obs_size(self) -> int:
        """Observation features ``O``."""
        return int(self.weights[0].shape[0])

    @property
    def action_size(self) -> int:
        """Action dimensions ``A``."""
        return int(self.weights[-1].shape[1])

    @classmethod
    def load(cls, path: str | os.PathLike[str]) -> NumpyPolicy:
        """Load and validate an exported npz (raises ``PolicyFormatError`` naming the key)."""
        path = Path(path)
        try:
            with np.load(path, allow_pickle=False) as data:
                arrays = {k: data[k] for k in data.files}
        except FileNotFoundError as e:
            raise PolicyFormatError(f"policy file {path} does not exist") from e
        except (zipfile.BadZipFile, EOFError, OSError, ValueError) as e:
            raise PolicyFormatError(f"policy file {path} is not a readable npz ({e})") from e
        return cls.from_arrays(arrays, source=str(path))

    @classmethod
    def from_arrays(cls, arrays: dict[str, np.ndarray], source: str = "<arrays>") -> NumpyPolicy:
        """Build from the npz's ``{key: array}`` (validated like ``load``)."""

        def fail(msg: str) -> PolicyFormatError:
            return PolicyFormatError(f"policy {source}: {msg}")

        for key in SCALAR_KEYS + VECTOR_KEYS:
            if key not in arrays:
                raise fail(f"missing key {key!r}")
        version = arrays["format_version"]
        if version.shape != () or int(version) != FORMAT_VERSION:
            raise fail(f"format_version {version.tolist()!r}, this runner reads {FORMAT_VERSION}")
        for key in SCALAR_KEYS:
            if arrays[key].shape != ():
                raise fail(f"{key!r} must be a scalar, got shape {arrays[key].shape}")
        activation = str(arrays["activation"])
        if activation not in ACTIVATIONS:
            raise fail(f"activation {activation!r} is not one of {ACTIVATIONS}")
        num_layers = int(arrays["num_layers"])
        if num_layers < 1:
            raise fail(f"num_layers must be >= 1, got {num_layers}")
        weights, biases = [], []
        prev_out: int | None = None
        for i in range(num_layers):
            for part in ("w", "b"):
                if f"layer_{i}_{part}" not in arrays:
                    raise fail(f"missing key 'layer_{i}_{part}' (num_layers={num_layers})")
            w = np.asarray(arrays[f"layer_{i}_w"], np.float32)
            b = np.asarray(arrays[f"layer_{i}_b"], np.float32)
            if w.ndim != 2 or b.shape != (w.shape[-1],):
                raise fail(f"layer {i}: w {w.shape} and b {b.shape} are not [in, out] and [out]")
            if prev_out is not None and w.shape[0] != prev_out:
                raise fail(
                    f"layer {i}: w has {w.shape[0]} inputs, layer {i - 1} has {prev_out} outputs"
                )
            prev_out = w.shape[1]
            weights.append(w)
            biases.append(b)
        obs_size, action_size = weights[0].shape[0], weights[-1].shape[1]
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
        names, sizes = arrays["obs_segment_names"], arrays["obs_segment_sizes"]
        if names.ndim != 1 or sizes.shape != names.shape:
            raise fail(f"obs_segment_names {names.shape} and obs_segment_sizes {sizes.shape}")
        if int(np.sum(sizes)) != obs_size:
            raise fail(f"obs segment sizes sum to {int(np.sum(sizes))}, the MLP takes {obs_size}")
        try:
            metadata = json.loads(str(arrays["metadata_json"]))
        except json.JSONDecodeError as e:
            raise fail(f"metadata_json is not JSON ({e})") from e
        return cls(
            weights=tuple(weights),
            biases=tuple(biases),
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
            obs_segments=tuple((str(n), int(s)) for n, s in zip(names, sizes, strict=True)),
            control_dt_s=float(arrays["control_dt_s"]),
            planner_horizon=int(arrays["planner_horizon"]),
            waypoint_dt_s=float(arrays["waypoint_dt_s"]),
            metadata=metadata,
        )

    def normalize(self, obs: np.ndarray) -> np.ndarray:
        """``obs [..., O]`` -> the MLP input: ``clip((obs - mean) / sqrt(var + eps))``
        (float32), or ``obs`` unchanged when the policy does not normalise."""
        x = np.asarray(obs, np.float32)
        if x.shape[-1:] != (self.obs_size,):
            raise PolicyFormatError(
                f"observation has shape {x.shape}, the policy expects [..., {self.obs_size}]"
            )
        if not self.obs_normalize:
            return x
        z = (x - self.obs_mean) / np.sqrt(self.obs_var + np.float32(self.obs_eps))
        return np.clip(z, -self.obs_clip, self.obs_clip).astype(np.float32)

    def action(self, obs: np.ndarray) -> np.ndarray:
        """Deterministic action (the policy mean) ``[..., A]`` of raw ``obs [..., O]``."""
        x = self.normalize(obs)
        last = len(self.weights) - 1
        for i, (w, b) in enumerate(zip(self.weights, self.biases, strict=True)):
            x = x @ w + b
            if i < last:
                x = _activation(self.activation, x)
        return x

    __call__ = action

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
