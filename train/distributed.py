"""Multi-process (multi-host) start-up: ``jax.distributed.initialize`` from the environment.

One process per host (each driving all of its local GPUs) joins a job when its
environment says so; a one-process run needs none of this. ``initialize_from_env`` looks,
in order, for

* ``JAX_COORDINATOR_ADDRESS`` (``host:port`` of process 0), ``JAX_NUM_PROCESSES`` and
  ``JAX_PROCESS_ID`` (set by hand or by a launcher script; all three are needed);
* a SLURM job step with more than one task (``SLURM_NTASKS`` > 1, e.g. ``srun``) or an
  Open MPI launch with more than one rank (``OMPI_COMM_WORLD_SIZE`` > 1, ``mpirun``): JAX
  detects the coordinator, process count and id itself.

Then the training mesh (``train.sharding``, ``devices="all"``) spans every host's devices;
process 0 alone writes checkpoints and logs (``is_main_process``), the others compute and
take part in the collectives. Collectives between GPUs go through NCCL.

NVLink multicast (NCCL's NVLS, NVLink SHARP) is an option, off by default in multi-device
runs (``NVLINK_MULTICAST_OFF``, set by ``nvlink_multicast_off`` where unset): it needs
multicast support from the driver and the NVSwitch fabric, which partitioned or
virtualised GPU hosts may not offer, and a program using it where that support is
faulty can leave the GPUs unusable until the host is reset; the all-reduces of this
trainer (a few MB of gradients per minibatch) gain little from it. To turn it on, export
``NCCL_NVLS_ENABLE=1`` (and the two other variables of ``NVLINK_MULTICAST_OFF`` as you
need them) before the command: a variable already set is left as it is.

Nothing here runs at import: call ``initialize_from_env`` first thing in a command, before
any JAX computation.
"""

from __future__ import annotations

import os
import sys
import warnings
from collections.abc import Mapping, MutableMapping

import jax
import numpy as np

from mjx_async.errors import ConfigError

#: Environment variables that keep NCCL (and PyTorch / NVSHMEM, should they be loaded in
#: the same process) off NVLink multicast (NVLS).
NVLINK_MULTICAST_OFF: dict[str, str] = {
    "NCCL_NVLS_ENABLE": "0",
    "TORCH_SYMM_MEM_DISABLE_MULTICAST": "1",
    "NVSHMEM_DISABLE_NVLS": "1",
}
#: The explicit variables ``initialize_from_env`` reads.
COORDINATOR_VARS: tuple[str, ...] = (
    "JAX_COORDINATOR_ADDRESS",
    "JAX_NUM_PROCESSES",
    "JAX_PROCESS_ID",
)

_initialized = False


def nvlink_multicast_off(environ: MutableMapping[str, str] | None = None) -> dict[str, str]:
    """Set ``NVLINK_MULTICAST_OFF`` in ``environ`` (default ``os.environ``) where unset.

    A variable already set to another value is left alone, with a warning: it is the
    user's choice (the module docstring says when multicast is worth turning on).
    Call it before the GPU backend starts (NCCL reads it when it builds communicators).

    Returns:
      the variables this call set.
    """
    environ = os.environ if environ is None else environ
    changed: dict[str, str] = {}
    for name, value in NVLINK_MULTICAST_OFF.items():
        current = environ.get(name)
        if current is None:
            environ[name] = value
            changed[name] = value
        elif current != value:
            warnings.warn(
                f"{name}={current!r} is set and kept; the default is NVLink multicast off "
                f"({name}={value})",
                stacklevel=2,
            )
    return changed


def _int_var(environ: Mapping[str, str], name: str) -> int:
    text = environ[name]
    try:
        return int(text)
    except ValueError:
        raise ConfigError(f"environment variable {name}={text!r} must be an integer") from None


def launch_kind(environ: Mapping[str, str] | None = None) -> str | None:
    """``"explicit"`` (``COORDINATOR_VARS``), ``"slurm"``, ``"mpi"`` or ``None`` (a
    one-process run) for ``environ`` (default ``os.environ``).

    Raises:
      ConfigError: only some of ``COORDINATOR_VARS`` are set, or one is not an integer.
    """
    environ = os.environ if environ is None else environ
    given = [v for v in COORDINATOR_VARS if environ.get(v)]
    if given and len(given) < len(COORDINATOR_VARS):
        missing = [v for v in COORDINATOR_VARS if v not in given]
        raise ConfigError(
            f"multi-process run: {', '.join(given)} set but {', '.join(missing)} missing"
        )
    if given:
        n = _int_var(environ, "JAX_NUM_PROCESSES")
        i = _int_var(environ, "JAX_PROCESS_ID")
        if n < 1 or not 0 <= i < n:
            raise ConfigError(
                f"JAX_PROCESS_ID={i} must be in [0, JAX_NUM_PROCESSES={n}) and "
                "JAX_NUM_PROCESSES >= 1"
            )
        return "explicit"
    if "SLURM_JOB_ID" in environ and int(environ.get("SLURM_NTASKS", "1") or 1) > 1:
        return "slurm"
    if int(environ.get("OMPI_COMM_WORLD_SIZE", "1") or 1) > 1:
        return "mpi"
    return None


def initialize_from_env(environ: Mapping[str, str] | None = None, verbose: bool = True) -> bool:
    """``jax.distributed.initialize`` when ``environ`` describes a multi-process job.

    Idempotent (a second call does nothing). Returns whether this process is part of a
    multi-process job initialised by this or an earlier call.
    """
    global _initialized
    if _initialized:
        return True
    environ = os.environ if environ is None else environ
    kind = launch_kind(environ)
    if kind is None:
        return False
    if kind == "explicit":
        jax.distributed.initialize(
            coordinator_address=environ["JAX_COORDINATOR_ADDRESS"],
            num_processes=_int_var(environ, "JAX_NUM_PROCESSES"),
            process_id=_int_var(environ, "JAX_PROCESS_ID"),
        )
    else:
        jax.distributed.initialize()
    _initialized = True
    if verbose:
        print(
            f"distributed ({kind}): process {jax.process_index()} of {jax.process_count()}, "
            f"{jax.local_device_count()} local / {jax.device_count()} devices",
            file=sys.stderr,
        )
    return True


def is_main_process() -> bool:
    """Whether this process writes files (process 0; always true in a one-process run)."""
    return jax.process_index() == 0


def agree(flag: bool) -> bool:
    """Process 0's ``flag`` on every process (host-side decisions such as a time limit must
    not differ between processes, or the next collective hangs); ``flag`` itself in a
    one-process run."""
    if jax.process_count() == 1:
        return bool(flag)
    from jax.experimental import multihost_utils

    return bool(multihost_utils.broadcast_one_to_all(np.asarray(flag, np.int32)))
