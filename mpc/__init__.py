"""mink receding-horizon completion of sparse plans (installed as ``mjx_async.mpc``).

CPU-side NumPy + mink (daqp); nothing here runs inside ``jit``. Modules:

* ``config``: ``MpcConfig`` (weights, limits, step counts), ``MpcError``;
* ``model``: the reduced G1 model (floating base + 17 upper-body joints, legs removed)
  and the named self-collision pairs;
* ``tasks``: ``BaseHeightTask`` and ``TangentDampingTask`` (mink tasks added here);
* ``completion``: ``PlanCompleter.complete(plan_bk, q_up_tk)`` -> ``Completion`` (G_k);
* ``batches``: offline guidance npz files over whole clips (``complete_clips``);
* ``accuracy``: completed vs the clip's own base, from guidance files;
* ``plot``: pictures / video of a completed plan; ``synthetic``: reachable synthetic
  plans (the timing benchmark is ``mjx_async.bench.mpc``).

Import the submodules you need (``from mjx_async.mpc.completion import PlanCompleter``);
the names below are re-exported lazily so that ``import mjx_async.mpc`` stays light.
"""

from __future__ import annotations

import importlib
from typing import Any

_EXPORTS = {
    "MpcConfig": "config",
    "MpcError": "config",
    "default_mpc_config": "config",
    "Completion": "completion",
    "PlanCompleter": "completion",
    "complete_plan": "completion",
    "plan_completer": "completion",
    "validate_plan": "completion",
    "BaseHeightTask": "tasks",
    "TangentDampingTask": "tasks",
    "collision_pairs": "model",
    "mpc_model": "model",
    "BatchSettings": "batches",
    "complete_clips": "batches",
    "load_guidance": "batches",
    "plot_completion": "plot",
}

__all__ = sorted(_EXPORTS)


def __getattr__(name: str) -> Any:
    module = _EXPORTS.get(name)
    if module is None:
        raise AttributeError(f"module 'mjx_async.mpc' has no attribute {name!r}")
    return getattr(importlib.import_module(f"{__name__}.{module}"), name)
