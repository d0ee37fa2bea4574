"""C MuJoCo as the env's simulator: the physics substeps run on the host, the rest in JAX.

For sim-to-sim evaluation (``PhysicsConfig.simulator = "c_mujoco"``): the env's
observations, rewards, plans and metrics stay the traced JAX code, but each control
step's ``substeps`` physics steps are taken by C MuJoCo (float64, MuJoCo's own solver)
through ``jax.pure_callback``, on the compiled model of the same ``PhysicsConfig``.
With the ``faithful`` preset this is the scene as shipped with every contact pair, so a
policy trained in a fast MJX preset can be scored in full-contact C MuJoCo without a
second implementation of the env.

What crosses to the host per control step: ``qpos``, ``qvel``, ``ctrl`` of every env; what
comes back: ``qpos``, ``qvel`` after the substeps. Each batch position keeps its own
``MjData`` between calls, so MuJoCo's solver warm start carries over from step to step
as in a plain C MuJoCo loop (a reset env starts from the previous episode's warm start,
which only changes the solver's starting point). The derived quantities the env reads
(poses, com velocities, actuator forces) are then recomputed in JAX
(``TrackingEnv._reset_forward``).

Evaluation only: slow next to MJX on a GPU (a few thousand env steps per second per CPU
core), not differentiable, and domain randomization is refused (its per-env model fields
live in the MJX model).
"""

from __future__ import annotations

import threading
from typing import Any

import jax
import jax.numpy as jnp
import numpy as np


class CMujocoSubsteps:
    """``substeps`` C MuJoCo steps of a batch of states, callable from traced JAX code.

    Args:
      model: the compiled ``mujoco.MjModel`` (the env's physics model).
      substeps: physics steps per control step.
    """

    def __init__(self, model: Any, substeps: int) -> None:
        self.model = model
        self.substeps = int(substeps)
        self._datas: list[Any] = []
        self._lock = threading.Lock()

    def _data(self, i: int) -> Any:
        import mujoco

        while len(self._datas) <= i:
            self._datas.append(mujoco.MjData(self.model))
        return self._datas[i]

    def _host(self, qpos: np.ndarray, qvel: np.ndarray, ctrl: np.ndarray):
        import mujoco

        batch_shape = np.broadcast_shapes(qpos.shape[:-1], qvel.shape[:-1], ctrl.shape[:-1])
        qpos = np.broadcast_to(np.asarray(qpos, np.float64), (*batch_shape, qpos.shape[-1]))
        qvel = np.broadcast_to(np.asarray(qvel, np.float64), (*batch_shape, qvel.shape[-1]))
        ctrl = np.broadcast_to(np.asarray(ctrl, np.float64), (*batch_shape, ctrl.shape[-1]))
        qp = qpos.reshape(-1, qpos.shape[-1])
        qv = qvel.reshape(-1, qvel.shape[-1])
        u = ctrl.reshape(-1, ctrl.shape[-1])
        out_q, out_v = np.empty_like(qp), np.empty_like(qv)
        with self._lock:
            for i in range(qp.shape[0]):
                d = self._data(i)
                d.qpos[:] = qp[i]
                d.qvel[:] = qv[i]
                d.ctrl[:] = u[i]
                for _ in range(self.substeps):
                    mujoco.mj_step(self.model, d)
                out_q[i], out_v[i] = d.qpos, d.qvel
        return (
            out_q.reshape(*batch_shape, -1).astype(np.float32),
            out_v.reshape(*batch_shape, -1).astype(np.float32),
        )

    def __call__(self, qpos: jax.Array, qvel: jax.Array, ctrl: jax.Array):
        """``(qpos, qvel)`` after the substeps (float32, shapes of the inputs)."""
        shapes = (
            jax.ShapeDtypeStruct(qpos.shape, jnp.float32),
            jax.ShapeDtypeStruct(qvel.shape, jnp.float32),
        )
        return jax.pure_callback(self._host, shapes, qpos, qvel, ctrl, vmap_method="expand_dims")
