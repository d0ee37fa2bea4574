"""Data parallelism over local (or all) devices: a 1-D mesh ``data``, one set of parameters.

The training step stays ONE ``jax.jit`` program over the global batch; only the placement
of its arrays changes (``jax.sharding.NamedSharding`` over a mesh with one axis
``DATA_AXIS``):

* the env-batched fields of a train state (``ENV_BATCHED_FIELDS``: the env states and the
  per-env episode counters, leading axis ``num_envs``) are split along that axis, so every
  device steps ``num_envs / num_devices`` envs;
* everything else (parameters, Adam state, normaliser, learning rate, iteration, PRNG key,
  a distillation teacher) is replicated;
* inside the update, each minibatch ``[num_minibatches, minibatch_size, ...]`` is
  constrained to be split along its sample axis (``constrain_minibatches``).

Because the program is the same global computation, gradients, losses and normaliser
statistics are means over the GLOBAL batch (XLA inserts the cross-device sums), the PRNG
draws (actions, resets, the minibatch permutation of all ``num_envs * num_steps``
samples) do not depend on the placement, and a sharded run gives the single-device result
up to the order of float reductions. Checkpoints hold host NumPy arrays (``to_host``) and
are placed again with ``put_state``, so a run resumes on any number of devices.

``num_devices = 1`` never builds a mesh: callers keep the plain single-device path, bit
for bit.
"""

from __future__ import annotations

import dataclasses
from collections.abc import Callable, Sequence
from typing import Any

import jax
import numpy as np
from jax.sharding import Mesh, NamedSharding, PartitionSpec

from mjx_async.errors import ConfigError

#: The name of the mesh's one axis.
DATA_AXIS = "data"
#: Train-state fields (``ppo.TrainState``, ``distill.DistillState``) whose leaves all have
#: the env batch ``num_envs`` as leading axis; they are split across devices.
ENV_BATCHED_FIELDS: tuple[str, ...] = ("env_state", "episode_return", "episode_length")

DeviceSpec = int | str | Sequence[Any] | None


def resolve_devices(devices: DeviceSpec = 1) -> tuple[Any, ...]:
    """The devices a run uses.

    Args:
      devices: ``1`` / ``None`` (the default device), ``"all"`` (every device of the job:
        ``jax.devices()``, i.e. ``jax.local_devices()`` in a one-process job, all hosts'
        devices after ``jax.distributed.initialize``), an integer ``N`` (the first ``N``
        local devices; in a multi-process job ``N`` must be the global device count) or
        an explicit sequence of ``jax.Device``.

    Raises:
      ConfigError: a bad value, or more devices than there are.
    """
    if devices is None:
        devices = 1
    if isinstance(devices, str):
        text = devices.strip().lower()
        if text == "all":
            return tuple(jax.devices())
        try:
            devices = int(text)
        except ValueError:
            raise ConfigError(
                f"devices must be a positive integer or 'all', got {devices!r}"
            ) from None
    if isinstance(devices, bool):
        raise ConfigError(f"devices must be a positive integer or 'all', got {devices!r}")
    if isinstance(devices, int):
        if devices < 1:
            raise ConfigError(f"devices must be a positive integer or 'all', got {devices}")
        if devices == 1:
            return (jax.local_devices()[0],)
        if jax.process_count() > 1:
            if devices != jax.device_count():
                raise ConfigError(
                    f"devices={devices} in a {jax.process_count()}-process job: use 'all' "
                    f"(the job has {jax.device_count()} devices)"
                )
            return tuple(jax.devices())
        local = jax.local_devices()
        if devices > len(local):
            raise ConfigError(
                f"devices={devices} but this process has only {len(local)} "
                f"{local[0].platform} device(s)"
            )
        return tuple(local[:devices])
    found = tuple(devices)
    if not found:
        raise ConfigError("devices must not be an empty sequence")
    return found


def data_mesh(devices: DeviceSpec = "all") -> Mesh:
    """A 1-D mesh with axis ``DATA_AXIS`` over ``resolve_devices(devices)``."""
    return Mesh(np.asarray(resolve_devices(devices), dtype=object), (DATA_AXIS,))


def mesh_for(devices: DeviceSpec) -> Mesh | None:
    """``data_mesh(devices)``, or ``None`` when that is a single device (the plain path)."""
    found = resolve_devices(devices)
    return None if len(found) == 1 else data_mesh(found)


def num_devices(mesh: Mesh | None) -> int:
    """Devices of ``mesh`` (1 for ``None``)."""
    return 1 if mesh is None else int(mesh.devices.size)


def check_env_batch(num_envs: int, mesh: Mesh | None, field: str = "num_envs") -> None:
    """Raise ``ConfigError`` unless ``num_envs`` splits evenly across ``mesh``'s devices."""
    n = num_devices(mesh)
    if num_envs % n:
        raise ConfigError(
            f"{field}={num_envs} must be divisible by the device count {n} (each device "
            f"steps {field} / {n} envs); choose a multiple of {n} or fewer devices"
        )


def replicated(mesh: Mesh) -> NamedSharding:
    """The sharding of an array copied on every device of ``mesh``."""
    return NamedSharding(mesh, PartitionSpec())


def env_batched(mesh: Mesh) -> NamedSharding:
    """The sharding of an array split along its leading (env) axis."""
    return NamedSharding(mesh, PartitionSpec(DATA_AXIS))


def state_shardings(mesh: Mesh, state: Any) -> Any:
    """A pytree like ``state`` (a ``TrainState`` / ``DistillState``, arrays or
    ``ShapeDtypeStruct``s) of ``NamedSharding``: ``ENV_BATCHED_FIELDS`` split along
    their leading axis, everything else replicated."""
    if not dataclasses.is_dataclass(state):
        raise ConfigError(f"state_shardings needs a train-state dataclass, got {type(state)}")
    rep, split = replicated(mesh), env_batched(mesh)
    parts = {}
    for f in dataclasses.fields(state):
        sharding = split if f.name in ENV_BATCHED_FIELDS else rep
        parts[f.name] = jax.tree_util.tree_map(lambda _, s=sharding: s, getattr(state, f.name))
    return dataclasses.replace(state, **parts)


def constrain_minibatches(tree: Any, mesh: Mesh | None) -> Any:
    """Split a stack of minibatches ``[num_minibatches, minibatch_size, ...]`` along its
    sample axis (a no-op without a mesh or when ``minibatch_size`` does not divide)."""
    if mesh is None:
        return tree
    n = num_devices(mesh)
    sharding = NamedSharding(mesh, PartitionSpec(None, DATA_AXIS))

    def one(x: jax.Array) -> jax.Array:
        if x.ndim < 2 or x.shape[1] % n:
            return x
        return jax.lax.with_sharding_constraint(x, sharding)

    return jax.tree_util.tree_map(one, tree)


def _is_prng_key(x: Any) -> bool:
    dtype = getattr(x, "dtype", None)
    return dtype is not None and jax.dtypes.issubdtype(dtype, jax.dtypes.prng_key)


def _place(x: Any, sharding: NamedSharding) -> jax.Array:
    if _is_prng_key(x):
        impl = jax.random.key_impl(x)
        return jax.random.wrap_key_data(_place(jax.random.key_data(x), sharding), impl=impl)
    if isinstance(x, jax.Array) and x.is_fully_addressable:
        return jax.device_put(x, sharding)
    host = np.asarray(x)
    return jax.make_array_from_callback(host.shape, sharding, lambda index: host[index])


def put_state(state: Any, mesh: Mesh) -> Any:
    """``state`` (host or device arrays) placed by ``state_shardings`` (works in a
    multi-process job too: each process passes the same full host values)."""
    return jax.tree_util.tree_map(_place, state, state_shardings(mesh, state))


def put_replicated(tree: Any, mesh: Mesh) -> Any:
    """Every array leaf of ``tree`` copied onto every device of ``mesh``."""
    rep = replicated(mesh)
    return jax.tree_util.tree_map(lambda x: _place(x, rep), tree)


def _leaf_to_host(x: Any) -> Any:
    if not isinstance(x, jax.Array):
        return x
    if _is_prng_key(x):
        impl = jax.random.key_impl(x)
        return jax.random.wrap_key_data(
            np.asarray(_leaf_to_host(jax.random.key_data(x))), impl=impl
        )
    if x.is_fully_addressable:
        return np.asarray(jax.device_get(x))
    if x.is_fully_replicated:
        return np.asarray(x.addressable_data(0))
    from jax.experimental import multihost_utils

    return np.asarray(multihost_utils.process_allgather(x, tiled=True))


def to_host(tree: Any) -> Any:
    """Host NumPy copies of every array leaf (typed PRNG keys stay keys, on the default
    device). In a multi-process job, arrays split across processes are gathered: every
    process must call this together."""
    return jax.tree_util.tree_map(_leaf_to_host, tree)


def shard_jit(
    fn: Callable[..., tuple[Any, Any]],
    mesh: Mesh,
    state_like: Any,
    *,
    leading: int = 0,
    donate: bool = True,
) -> Callable[..., tuple[Any, Any]]:
    """``jax.jit(fn)`` for ``fn(*replicated_args, state) -> (state, metrics)``.

    ``leading`` replicated arguments (e.g. a frozen teacher) come before the state; the
    state goes in and out with ``state_shardings(mesh, state_like)`` (donated if
    ``donate``), the metrics come out replicated.
    """
    shardings = state_shardings(mesh, state_like)
    rep = replicated(mesh)
    return jax.jit(
        fn,
        in_shardings=(*([rep] * leading), shardings),
        out_shardings=(shardings, rep),
        donate_argnums=(leading,) if donate else (),
    )
