"""Domain randomization of the tracking env: per-env physics parameters as a pytree.

``DomainRandomizer`` holds constants only (ids looked up by name once, nominal model
values); ``sample(key)`` draws a ``DomainParams`` per env at reset, and ``model(params)``
builds that env's MJX model inside the (vmapped) step with ``mjx.Model.tree_replace``, so
no Python-side model copies exist: under ``jax.vmap`` the replaced fields are batched.

Randomized: sliding friction of the named floor / foot geoms (and of the explicit contact
pairs that involve them), mass + inertia of the named
bodies, the centre of mass of one body, per-actuator PD gains, an action delay of
``k`` control steps (a ring of the last actions, newest first), pelvis velocity kicks at
random intervals, and Gaussian noise on named segments of the observation.
"""

from __future__ import annotations

from typing import Any

import jax
import jax.numpy as jnp
import mujoco
import numpy as np
from jax import Array

from mjx_async.envs.config import DomainRandConfig
from mjx_async.errors import ConfigError
from mjx_async.pytree import pytree_dataclass
from mjx_async.versions import import_mjx

mjx = import_mjx()


@pytree_dataclass
class DomainParams:
    """The randomized parameters of one env (leading batch dims under vmap).

    Attributes:
      friction_scale: [] scale of the sliding friction of the randomized geoms.
      mass_scale: [M] scale of mass and inertia of the randomized bodies.
      com_offset_m: [3] offset of the centre of mass of ``com_body`` (body frame, m).
      kp_scale: [U] per-actuator position-gain scale. kd_scale: [U] damping scale.
      delay_steps: [] int32 control steps of action delay.
      action_buffer: [D + 1, A] the last ``D + 1`` policy actions, newest first
        (``D`` the configured maximum delay); zeros at reset.
      steps_to_push: [] int32 control steps until the next push.
    """

    friction_scale: Array
    mass_scale: Array
    com_offset_m: Array
    kp_scale: Array
    kd_scale: Array
    delay_steps: Array
    action_buffer: Array
    steps_to_push: Array


def _ids(model: mujoco.MjModel, kind: Any, names: tuple[str, ...], field: str) -> np.ndarray:
    out = []
    for n in names:
        i = mujoco.mj_name2id(model, kind, n)
        if i < 0:
            raise ConfigError(f"DomainRandConfig.{field}: no such name {n!r} in the model")
        out.append(i)
    return np.asarray(out, np.int32)


class DomainRandomizer:
    """Constants and pure functions of the domain randomization.

    Args:
      model: the MuJoCo model (ids are looked up here by name).
      mjx_model: the nominal MJX model (the values randomized around).
      config: the ``DomainRandConfig``.
      action_size: policy action dimension.
      obs_segments: ``(term name, size)`` of the observation, in order (for the noise).

    Raises:
      ConfigError: a configured geom / body / observation term is unknown.
    """

    def __init__(
        self,
        model: mujoco.MjModel,
        mjx_model: mjx.Model,
        config: DomainRandConfig,
        action_size: int,
        obs_segments: tuple[tuple[str, int], ...],
    ) -> None:
        self.config = config
        self.action_size = action_size
        self._geoms = _ids(model, mujoco.mjtObj.mjOBJ_GEOM, config.friction_geoms, "friction_geoms")
        # Explicit <pair> contacts carry their own friction (the G1 scene's foot-floor pairs
        # do): scale the sliding friction of every pair that involves a randomized geom.
        geoms = set(int(g) for g in np.asarray(self._geoms).ravel())
        self._pairs = np.array(
            [
                i
                for i in range(model.npair)
                if int(model.pair_geom1[i]) in geoms or int(model.pair_geom2[i]) in geoms
            ],
            dtype=np.int64,
        )
        self._mass_bodies = _ids(model, mujoco.mjtObj.mjOBJ_BODY, config.mass_bodies, "mass_bodies")
        self._com_body = int(
            _ids(model, mujoco.mjtObj.mjOBJ_BODY, (config.com_body,), "com_body")[0]
        )
        self._nominal = mjx_model
        self.num_actuators = int(model.nu)
        names = [n for n, _ in obs_segments]
        std = []
        noise = dict(config.obs_noise)
        unknown = sorted(set(noise) - set(names))
        if unknown:
            raise ConfigError(
                f"DomainRandConfig.obs_noise names {unknown}, not in this observation {names}"
            )
        for n, size in obs_segments:
            std.append(np.full((size,), noise.get(n, 0.0), np.float32))
        self.obs_noise_std = jnp.asarray(np.concatenate(std) if std else np.zeros(0, np.float32))

    @property
    def max_delay(self) -> int:
        return int(self.config.action_delay_steps[1])

    def sample(self, key: Array) -> DomainParams:
        """Draw one env's parameters (``key`` a PRNG key)."""
        c = self.config
        k = jax.random.split(key, 7)
        u = self.num_actuators

        def uni(k: Array, lo_hi: tuple[float, float], shape: tuple[int, ...] = ()) -> Array:
            return jax.random.uniform(k, shape, jnp.float32, lo_hi[0], lo_hi[1])

        d_lo, d_hi = c.action_delay_steps
        p_lo, p_hi = c.push_interval_steps
        return DomainParams(
            friction_scale=uni(k[0], c.friction_scale),
            mass_scale=uni(k[1], c.mass_scale, (len(self._mass_bodies),)),
            com_offset_m=uni(k[2], (-c.com_offset_m, c.com_offset_m), (3,)),
            kp_scale=uni(k[3], c.kp_scale, (u,)),
            kd_scale=uni(k[4], c.kd_scale, (u,)),
            delay_steps=jax.random.randint(k[5], (), d_lo, d_hi + 1, jnp.int32),
            action_buffer=jnp.zeros((self.max_delay + 1, self.action_size), jnp.float32),
            steps_to_push=jax.random.randint(k[6], (), p_lo, p_hi + 1, jnp.int32),
        )

    def model(self, params: DomainParams) -> mjx.Model:
        """The MJX model of one env with ``params`` applied (call inside the traced step)."""
        m = self._nominal
        friction = m.geom_friction.at[self._geoms, 0].multiply(params.friction_scale)
        pair_friction = m.pair_friction.at[self._pairs, :2].multiply(params.friction_scale)
        mass = m.body_mass.at[self._mass_bodies].multiply(params.mass_scale)
        inertia = m.body_inertia.at[self._mass_bodies].multiply(params.mass_scale[:, None])
        ipos = m.body_ipos.at[self._com_body].add(params.com_offset_m)
        gain = m.actuator_gainprm.at[:, 0].multiply(params.kp_scale)
        bias = (
            m.actuator_biasprm.at[:, 1].multiply(params.kp_scale).at[:, 2].multiply(params.kd_scale)
        )
        return m.tree_replace(
            {
                "geom_friction": friction,
                "pair_friction": pair_friction,
                "body_mass": mass,
                "body_inertia": inertia,
                "body_ipos": ipos,
                "actuator_gainprm": gain,
                "actuator_biasprm": bias,
            }
        )

    def delay(self, params: DomainParams, action: Array) -> tuple[Array, DomainParams]:
        """Push ``action`` [A] into the buffer; return the action ``delay_steps`` old."""
        buf = jnp.concatenate([action[None], params.action_buffer[:-1]], axis=0)
        return buf[params.delay_steps], params.replace(action_buffer=buf)

    def push(
        self, key: Array, params: DomainParams, qvel: Array, root_dof: int
    ) -> tuple[Array, DomainParams]:
        """Count down to the next push; when due, kick the pelvis x/y velocity."""
        c = self.config
        k_vel, k_next = jax.random.split(key)
        due = params.steps_to_push <= 1
        kick = jax.random.uniform(k_vel, (2,), jnp.float32, -c.push_linvel_mps, c.push_linvel_mps)
        qvel = qvel.at[root_dof : root_dof + 2].add(jnp.where(due, kick, 0.0))
        nxt = jax.random.randint(
            k_next, (), c.push_interval_steps[0], c.push_interval_steps[1] + 1, jnp.int32
        )
        steps = jnp.where(due, nxt, params.steps_to_push - 1)
        return qvel, params.replace(steps_to_push=steps)

    def noisy(self, key: Array, obs: Array) -> Array:
        """``obs`` [O] plus per-segment Gaussian noise."""
        return obs + self.obs_noise_std * jax.random.normal(key, obs.shape, obs.dtype)
