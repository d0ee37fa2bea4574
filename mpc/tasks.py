"""The two mink tasks the MPC adds: base height, and velocity damping on every DoF.

``BaseHeightTask`` is the paper's ``|h_b(s) - h_nom|^2_{q_h}`` (Appendix A). The MPC works
in ``b_{t_k}``, where the base starts at the identity, so the height is measured from the
planning-time base position along the "up" direction ``up_b`` (the world's +z expressed in
``b_{t_k}``, i.e. minus the projected gravity at ``t_k``; default the base z axis, a level
base):

    h_b(q) = up_b . p_base(q),      e(q) = h_b(q) - h_target,

with ``h_target = h_nom - h(t_k)``: 0 keeps the planning-time height (the default; the
robot's nominal height relative to its current one when both are known). The base
position moves with MuJoCo's free-joint linear velocity, which lives in the world frame,
so the Jacobian ``J = up_b^T Jp_base`` is read from ``mj_jacBody`` and is exact (the error
is linear in the base translation).

``TangentDampingTask`` is the control cost ``|nu|^2_R``: zero error, identity Jacobian,
per-DoF costs on all ``nv`` DoFs including the floating base (mink's ``DampingTask``
leaves the base undamped).
"""

from __future__ import annotations

import mink
import mujoco
import numpy as np
import numpy.typing as npt

from mjx_async.errors import ConfigError


class BaseHeightTask(mink.Task):
    """Keep a body's height along ``up`` at a target (1-D task).

    Args:
      model: the MuJoCo model.
      body: name of the base body (the free-joint body, ``pelvis``).
      cost: cost per metre of height error (>= 0).
    """

    k: int = 1

    def __init__(self, model: mujoco.MjModel, body: str, cost: float) -> None:
        if not np.isfinite(cost) or cost < 0.0:
            raise ConfigError(f"BaseHeightTask.cost: must be finite and >= 0, got {cost!r}")
        super().__init__(cost=np.array([float(cost)]), gain=1.0, lm_damping=0.0)
        self.body_id = mujoco.mj_name2id(model, mujoco.mjtObj.mjOBJ_BODY, body)
        if self.body_id < 0:
            raise ConfigError(f"BaseHeightTask.body: the model has no body named '{body}'")
        self.up = np.array([0.0, 0.0, 1.0])
        self.target_height_m = 0.0
        self._jacp = np.empty((3, model.nv))

    def set_target(self, height_m: float, up: npt.ArrayLike | None = None) -> None:
        """Target height (m) along ``up`` (a unit 3-vector in the world frame)."""
        if up is not None:
            up = np.asarray(up, dtype=np.float64).reshape(3)
            norm = float(np.linalg.norm(up))
            if not np.isfinite(norm) or norm < 1e-9:
                raise ConfigError(f"BaseHeightTask.up: must be a non-zero vector, got {up}")
            self.up = up / norm
        if not np.isfinite(height_m):
            raise ConfigError(f"BaseHeightTask.height_m: must be finite, got {height_m!r}")
        self.target_height_m = float(height_m)

    def height(self, configuration: mink.Configuration) -> float:
        """``h_b = up . p_base`` at the configuration (m)."""
        return float(self.up @ configuration.data.xpos[self.body_id])

    def compute_error(self, configuration: mink.Configuration) -> np.ndarray:
        """``[1]`` height error ``h_b(q) - h_target`` (m)."""
        return np.array([self.height(configuration) - self.target_height_m])

    def compute_jacobian(self, configuration: mink.Configuration) -> np.ndarray:
        """``[1, nv]`` derivative of the error along the tangent space."""
        mujoco.mj_jacBody(configuration.model, configuration.data, self._jacp, None, self.body_id)
        return (self.up @ self._jacp)[None, :]


class TangentDampingTask(mink.Task):
    """``|cost * dq|^2`` on every DoF, the floating base included (zero error).

    Args:
      cost: ``[nv]`` per-DoF costs (>= 0).
    """

    def __init__(self, cost: npt.ArrayLike) -> None:
        cost = np.asarray(cost, dtype=np.float64).reshape(-1)
        if not np.all(np.isfinite(cost)) or np.any(cost < 0.0):
            raise ConfigError(f"TangentDampingTask.cost: must be finite and >= 0, got {cost}")
        super().__init__(cost=cost, gain=0.0, lm_damping=0.0)
        self.k = cost.size
        self._jac = np.eye(cost.size)
        self._zero = np.zeros(cost.size)

    def compute_error(self, configuration: mink.Configuration) -> np.ndarray:
        """Zero: the damping task has no target, only a cost on the step."""
        return self._zero.copy()

    def compute_jacobian(self, configuration: mink.Configuration) -> np.ndarray:
        """The identity ``[nv, nv]``."""
        if configuration.nv != self.k:
            raise ConfigError(
                f"TangentDampingTask: {self.k} costs for a model with nv = {configuration.nv}"
            )
        return self._jac
