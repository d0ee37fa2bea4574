"""``TrackingEnv``: the MJX G1 tracking env of the teacher and the ASYNC-3PT student.

The env object holds constants only (the MJX model, the motion bank, index arrays looked up
by name, the config). ``reset(key)`` and ``step(state, action)`` are pure functions of
``EnvState`` pytrees for one env; ``jax.vmap`` them for a batch and ``jax.jit`` the result::

    env = TrackingEnv(bank, student_config())
    reset = jax.jit(jax.vmap(env.reset))
    step = jax.jit(jax.vmap(env.step))
    state = reset(jax.random.split(key, num_envs))
    state = step(state, actions)          # auto-resets finished envs

One control step (``control_dt_s``, 5 physics steps of 4 ms by default):

1. split the state's key once (next key, planner interval, planner drop, reset);
2. PD targets ``ctrl = default_pose + action_scale * clip(action)`` through the model's
   position actuators, ``substeps`` MJX steps in a ``lax.fori_loop``;
3. the reference advances one frame (the bank is at the control rate);
4. the plan cache advances one step (``n_t += 1``); rewards, terminations and metrics are
   evaluated against this cache (the plan the action was chosen against);
5. if an update is due and not dropped, the cache is rebuilt from the reference and the
   robot's keypoints (eqs. 1-3); a dropped update keeps the stale plan;
6. history buffers, observations (configured set + teacher) and estimator targets.

``step`` then replaces finished envs (terminated or truncated) with a fresh ``reset``,
keeping the finished step's ``reward``, ``reward_terms`` (and ``reward_groups``),
``terminated``, ``truncated``, ``metrics`` and its observation in ``final_obs``.
``step_no_reset`` skips the auto-reset.

Training steps the whole batch with ``batch_step(sampler, states, actions)`` instead
(``envs.batched``): the same step, but the restart (clip, frame) of finished envs comes
from a batch-level sampler (``init_sampler()``; ``config.reset_sampling``): uniform (then
``batch_step`` is ``vmap(step)`` bit for bit) or failure-weighted over (clip, time bin)
pairs (``envs.sampling``).

An env whose observation or reward reads the ASYNC-CA guidance (``observation_set =
"async_ca"``, or a ``track_base`` / ``guidance_joints`` reward term) keeps the guidance of
its cached plan in ``state.guide`` (``envs.guidance.GuidanceRef``), looked up from the
plan's clip and planning frame at every step: from the ``GuidanceBank`` given to the env
(MPC completions), or else from the motion itself; ``env.guidance_source`` says which
(``"mpc"`` / ``"reference (no MPC guidance given)"``; ``None`` without guidance).

With ``EnvConfig.domain_rand.enabled`` each reset samples ``DomainParams`` into
``state.domain`` (``mjx_async.envs.randomization``); the step builds that env's MJX model
from them, delays the action, kicks the pelvis and adds observation noise. Off (the
default), ``state.domain`` is ``None`` and the step is the unrandomized one.

With ``EnvConfig.pace.enabled`` each reset draws a pace ``s`` into ``state.pace``
(``PaceState``): the reference plays ``s`` seconds per control step (interpolated between
frames, velocities scaled by ``s``; ``frame_idx`` is the frame at or before it), plans are sampled
from the clip's clock and carry ``s`` as their ``index_rate``, so the time index, the
sliding-window rewards and the metrics all progress at ``s``. Off (the default),
``state.pace`` is ``None`` and the env is the unpaced one.
"""

from __future__ import annotations

import copy
from typing import Any, TypeVar

import jax
import jax.numpy as jnp
import mujoco
import numpy as np
from jax import Array

from mjx_async import geometry as geo
from mjx_async.envs import batched, sampling
from mjx_async.envs import guidance as guide_lib
from mjx_async.envs import observations as obs_lib
from mjx_async.envs import physics as physics_lib
from mjx_async.envs import terminations as term_lib
from mjx_async.envs.c_physics import CMujocoSubsteps
from mjx_async.envs.config import EnvConfig, GroupedRewardConfig
from mjx_async.envs.guidance import GuidanceBank
from mjx_async.envs.physics import load_robot
from mjx_async.envs.plan_cache import (
    PlanCache,
    advance_cache,
    frame_drift,
    interval_steps,
    planner_tick,
    reference_keypoints_at,
    update_cache,
)
from mjx_async.envs.randomization import DomainRandomizer
from mjx_async.envs.rewards import (
    GUIDANCE_TERMS,
    REWARD_TERMS,
    grouped_reward,
    joint_limit_margin,
    local_keypoint_error,
    local_velocity_error,
    planning_frame_pos_rot_error,
    planning_frame_velocity_error,
)
from mjx_async.envs.sampling import SamplerState, SamplerSummary
from mjx_async.envs.state import (
    EnvConstants,
    EnvState,
    EstimatorTarget,
    Metrics,
    PaceState,
    RobotState,
)
from mjx_async.errors import ConfigError
from mjx_async.motion.bank import (
    FRAME_SNAP,
    MotionBank,
    MotionFrame,
    bank_frame,
    bank_frame_at_time,
)
from mjx_async.robot import G1
from mjx_async.versions import check_versions, import_mjx

mjx = import_mjx()

T = TypeVar("T")


def _strong(tree: T) -> T:
    """Drop weak types so reset outputs match step outputs leaf for leaf (no retrace)."""
    return jax.tree.map(lambda x: jax.lax.convert_element_type(x, jnp.asarray(x).dtype), tree)


def clock_frame(clip_time_s: Array, control_dt_s: float) -> Array:
    """The frame at or before clip time ``clip_time_s`` (within ``FRAME_SNAP`` of a whole
    frame: that frame), at least 0: ``[]`` int32."""
    frames = jnp.floor(jnp.asarray(clip_time_s) / control_dt_s + FRAME_SNAP)
    return jnp.maximum(frames, 0).astype(jnp.int32)


class TrackingEnv:
    """Whole-body (teacher) or sparse 3-keypoint (student) tracking of a ``MotionBank``.

    Args:
      bank: reference clips at the control rate (``bank.fps == 1 / control_dt_s``).
      config: the ``EnvConfig`` (``teacher_config()`` / ``student_config()``).
      robot: the G1 constants (default ``envs.physics.load_robot(config.physics)``: the
        model of the configured physics preset).
      guidance: MPC guidance of the bank's clips (``guidance.load_guidance_bank``), for an
        env that uses guidance; ``None``: the motion's own base and joints stand in.

    Raises:
      ConfigError: the bank's frame rate or body count does not match the env / model, or
        guidance given to an env without guidance terms or built for another bank / planner.
    """

    def __init__(
        self,
        bank: MotionBank,
        config: EnvConfig,
        robot: G1 | None = None,
        guidance: GuidanceBank | None = None,
    ) -> None:
        check_versions()
        robot = load_robot(config.physics) if robot is None else robot
        model = robot.model
        if abs(bank.fps * config.control_dt_s - 1.0) > 1e-6:
            raise ConfigError(
                f"MotionBank.fps={bank.fps} does not match EnvConfig.control_dt_s="
                f"{config.control_dt_s} (the bank must be at the control rate)"
            )
        if bank.body_pos_w.shape[2] != model.nbody - 1:
            raise ConfigError(
                f"MotionBank has {bank.body_pos_w.shape[2]} bodies, the model "
                f"{model.nbody - 1} (without the world)"
            )
        self.config = config
        self.bank = bank
        self.robot = robot
        self.mjx_model = physics_lib.put_model(model, config.physics)
        self.substeps = config.substeps(robot.physics_dt_s)
        self._c_physics: CMujocoSubsteps | None = None
        if config.physics.simulator == "c_mujoco":
            if config.domain_rand.enabled:
                raise ConfigError(
                    "PhysicsConfig.simulator='c_mujoco' (evaluation in C MuJoCo) does not "
                    "support domain randomization; set EnvConfig.domain_rand.enabled=False"
                )
            self._c_physics = CMujocoSubsteps(model, self.substeps)

        root_jnt = int(model.body_jntadr[robot.root_body_id])
        if root_jnt < 0 or model.jnt_type[root_jnt] != mujoco.mjtJoint.mjJNT_FREE:
            raise ConfigError(f"root body '{robot.body_names[robot.root_body_id - 1]}' is not free")
        self._root_qpos = int(model.jnt_qposadr[root_jnt])
        self._root_dof = int(model.jnt_dofadr[root_jnt])
        self._root_body = int(robot.root_body_id)
        self._joint_qpos = np.asarray(robot.joint_qpos_adr)
        self._joint_dof = np.asarray(robot.joint_dof_adr)
        self._actuators = np.asarray(robot.actuator_ids)
        self._kp_sites = np.asarray(robot.keypoint_site_ids)
        self._kp_bodies = np.asarray(robot.keypoint_body_ids)
        self._kp_site_quat = jnp.asarray(model.site_quat[self._kp_sites], jnp.float32)
        self._foot_sites = np.asarray(robot.foot_site_ids)
        self._bodies = np.arange(1, model.nbody)
        self._body_rootid = np.asarray(model.body_rootid[1:])
        self._default_joint = jnp.asarray(robot.default_joint_pos_rad, jnp.float32)

        p = config.planner
        self.consts = EnvConstants(
            joint_range_rad=jnp.asarray(robot.joint_range_rad, jnp.float32),
            torque_limit_nm=jnp.asarray(robot.torque_limit_nm, jnp.float32),
            default_joint_pos_rad=self._default_joint,
            control_dt_s=config.control_dt_s,
            waypoint_rate_hz=p.waypoint_rate_hz,
            horizon=p.horizon,
            upper_body_joints=tuple(int(i) for i in robot.upper_body_joint_idx),
        )
        self._period_steps = p.update_period_steps(config.control_dt_s)
        self._fixed_pace: Array | float | None = None
        self._jitter_steps = p.update_jitter_s / config.control_dt_s
        self._reward_terms = tuple(
            (t.name, float(t.weight), t.typed_params()) for t in config.reward.terms
        )
        #: ``((group, (term, ...)), ...)`` of a grouped reward, else ``()``.
        self.reward_groups: tuple[tuple[str, tuple[str, ...]], ...] = (
            config.reward.groups if isinstance(config.reward, GroupedRewardConfig) else ()
        )
        self.obs_terms = obs_lib.observation_terms(config.observation_set, config.use_time_index)
        self.teacher_obs_terms = obs_lib.observation_terms("teacher")
        self.uses_guidance = bool(
            set(self.obs_terms) & obs_lib.GUIDANCE_TERMS or set(self.reward_names) & GUIDANCE_TERMS
        )
        self.guidance = self._check_guidance(guidance)
        #: Where the guidance comes from: ``"mpc"``, ``guidance.SOURCE_REFERENCE`` or
        #: ``None`` (this env uses none), for eval and training logs to print.
        self.guidance_source: str | None = None
        if self.uses_guidance:
            self.guidance_source = (
                guide_lib.SOURCE_REFERENCE if guidance is None else guide_lib.SOURCE_MPC
            )
            if guidance is None:
                guide_lib.warn_reference_guidance(type(self).__name__)
        self.domain: DomainRandomizer | None = None
        if config.domain_rand.enabled:
            segments = tuple((n, obs_lib.OBS_TERMS[n].size(self)) for n in self.obs_terms)
            self.domain = DomainRandomizer(
                model, self.mjx_model, config.domain_rand, self.action_size, segments
            )

    def _check_guidance(self, guidance: GuidanceBank | None) -> GuidanceBank | None:
        if guidance is None:
            return None
        p = self.config.planner
        if not self.uses_guidance:
            raise ConfigError(
                "guidance was given to an env without guidance terms (observation_set="
                f"{self.config.observation_set!r}, rewards {self.reward_names})"
            )
        if tuple(guidance.names) != tuple(self.bank.names):
            raise ConfigError(
                f"guidance clips {list(guidance.names)[:5]} do not match the MotionBank's "
                f"{list(self.bank.names)[:5]} (same clips, same order)"
            )
        if p.synchronous:
            raise ConfigError("guidance needs an asynchronous planner (synchronous=True)")
        if not guide_lib.grid_serves_rate(guidance.update_rate_hz, p.update_rate_hz):
            raise ConfigError(
                f"guidance was completed at {guidance.update_rate_hz:g} Hz, not a whole multiple "
                f"of the env's PlannerConfig.update_rate_hz={p.update_rate_hz:g}"
            )
        for field, got, want in (
            ("tau_s", guidance.tau_s, p.tau_s),
            ("horizon", guidance.horizon, p.horizon),
        ):
            if abs(float(got) - float(want)) > 1e-6 * max(1.0, abs(float(want))):
                raise ConfigError(
                    f"guidance was computed with {field}={got:g}, the env's planner has "
                    f"PlannerConfig.{field}={want:g}"
                )
        return guidance

    # ------------------------------------------------------------------ sizes

    @property
    def num_joints(self) -> int:
        return len(self._joint_qpos)

    @property
    def num_keypoints(self) -> int:
        return len(self._kp_sites)

    @property
    def num_bodies(self) -> int:
        return len(self._bodies)

    @property
    def action_size(self) -> int:
        return self.num_joints

    @property
    def observation_size(self) -> int:
        """Size of ``state.obs`` (the configured set)."""
        return obs_lib.observation_size(self, self.obs_terms)

    @property
    def teacher_observation_size(self) -> int:
        """Size of ``state.teacher_obs``."""
        return obs_lib.observation_size(self, self.teacher_obs_terms)

    @property
    def reward_names(self) -> tuple[str, ...]:
        return tuple(n for n, _, _ in self._reward_terms)

    # ------------------------------------------------------------------ pieces

    def robot_state(self, data: mjx.Data) -> RobotState:
        """``RobotState`` from MJX data (after ``forward`` / ``step``)."""
        qpos, qvel = data.qpos, data.qvel
        r = self._root_qpos
        root_quat = geo.quat_normalize(qpos[r + 3 : r + 7])
        kp_quat = geo.quat_mul(data.xquat[self._kp_bodies], self._kp_site_quat)
        cvel = data.cvel[self._bodies]  # (angular, linear) at the subtree com, world axes
        com = data.subtree_com[self._body_rootid]
        xpos = data.xpos[self._bodies]
        linvel = cvel[:, 3:] + jnp.cross(cvel[:, :3], xpos - com)
        return RobotState(
            root_pose_w=geo.se3(qpos[r : r + 3], root_quat),
            root_linvel_w=qvel[self._root_dof : self._root_dof + 3],
            root_angvel_b=qvel[self._root_dof + 3 : self._root_dof + 6],
            projected_gravity_b=geo.projected_gravity(root_quat),
            joint_pos=qpos[self._joint_qpos],
            joint_vel=qvel[self._joint_dof],
            joint_torque=data.actuator_force[self._actuators],
            keypoint_pose_w=geo.se3(data.site_xpos[self._kp_sites], kp_quat),
            body_pos_w=xpos,
            body_quat_w=data.xquat[self._bodies],
            body_linvel_w=linvel,
            body_angvel_w=cvel[:, :3],
            foot_pos_w=data.site_xpos[self._foot_sites],
        )

    def with_update_period(self, period_steps: Array | int) -> TrackingEnv:
        """This env with the planner updating every ``period_steps`` control steps.

        A shallow copy: only the nominal update period differs (``update_jitter_s`` and
        ``drop_prob`` still apply). ``period_steps`` may be a traced int32 scalar, so
        that one compiled evaluation serves every plan update rate (the ``replan``
        suite); nothing else in the env depends on the rate.

        Raises:
          ConfigError: a synchronous planner (it refreshes every step), or precomputed
            MPC guidance (its plans were completed for the config's own rate).
        """
        if self.config.planner.synchronous:
            raise ConfigError("with_update_period: the planner is synchronous (synchronous=True)")
        if self.guidance is not None:
            raise ConfigError(
                "with_update_period: the env's MPC guidance was completed for "
                f"update_rate_hz={self.config.planner.update_rate_hz:g}; build the env with "
                "guidance for the other rate instead"
            )
        if isinstance(period_steps, int) and period_steps < 1:
            raise ConfigError(f"with_update_period: period_steps must be >= 1, got {period_steps}")
        env = copy.copy(self)
        env._period_steps = period_steps
        return env

    def new_cache(
        self,
        key: Array,
        clip_idx: Array,
        frame_idx: Array,
        robot: RobotState,
        pace: PaceState | None = None,
    ) -> PlanCache:
        """A planner update at ``frame_idx`` (eqs. 1-3), ``latency_steps`` old.

        With a ``pace`` the plan is made at the clip's own clock ``pace.clip_time_s`` (the
        latency is ``pace.pace * latency_steps`` frames of the clip) and carries the pace as
        its ``index_rate``.
        """
        p = self.config.planner
        dt = self.config.control_dt_s
        if pace is None:
            frame_k = jnp.maximum(frame_idx - p.latency_steps, 0)
            t_k = frame_k.astype(jnp.float32) * dt
            ref_k = bank_frame(self.bank, clip_idx, frame_k)
            index_rate = None
        else:
            t_k = jnp.maximum(pace.clip_time_s - pace.pace * (p.latency_steps * dt), 0.0)
            ref_k = bank_frame_at_time(self.bank, clip_idx, t_k)
            index_rate = pace.pace
        times = t_k + p.tau_s * jnp.arange(p.horizon, dtype=jnp.float32)
        ref_future = reference_keypoints_at(self.bank, clip_idx, times)
        steps_to_next = interval_steps(
            key, self._period_steps, self._jitter_steps, synchronous=p.synchronous
        )
        return update_cache(
            ref_future,
            ref_k.keypoint_pose_w,
            geo.se3(ref_k.root_pos_w, ref_k.root_quat_w),
            robot.root_pose_w,
            robot.keypoint_pose_w,
            steps_to_next,
            steps_since_update=jnp.asarray(p.latency_steps, jnp.int32),
            index_rate=index_rate,
        )

    def guidance_ref(
        self, clip_idx: Array, frame_idx: Array, cache: PlanCache, pace: PaceState | None = None
    ) -> Any:
        """``GuidanceRef`` of ``cache``'s plan (``None`` in an env without guidance); with a
        ``pace``, the plan's frame is the nearest to its clip time."""
        if not self.uses_guidance:
            return None
        dt = self.config.control_dt_s
        if pace is None:
            frame_k = guide_lib.planning_frame_index(frame_idx, cache.steps_since_update)
        else:
            elapsed = cache.steps_since_update.astype(jnp.float32) * pace.pace
            frame_k = clock_frame(pace.clip_time_s - elapsed * dt, dt)
        if self.guidance is not None:
            return guide_lib.mpc_guidance_at(self.guidance, clip_idx, frame_k, dt)
        p = self.config.planner
        return guide_lib.reference_guidance_at(
            self.bank,
            clip_idx,
            frame_k,
            control_dt_s=dt,
            tau_s=p.tau_s,
            horizon=p.horizon,
            upper_body_joint_idx=self.robot.upper_body_joint_idx,
        )

    def metrics(self, state: EnvState, prev: EnvState | None = None) -> Metrics:
        """Per-step metrics of ``state`` (its ``cache`` is the plan being tracked).

        ``prev`` is the state before the step (velocity errors by finite differences over
        it; without it, as in a reset state, they are 0).
        """
        robot, ref = state.robot, state.ref
        dt = self.config.control_dt_s
        pos, rot = planning_frame_pos_rot_error(
            state.cache, robot.keypoint_pose_w, dt, self.config.planner.tau_s
        )
        lpos, lrot = local_keypoint_error(
            geo.se3(ref.root_pos_w, ref.root_quat_w),
            ref.keypoint_pose_w,
            robot.root_pose_w,
            robot.keypoint_pose_w,
        )
        if prev is None:
            zero = jnp.zeros_like(pos)
            vel = (zero, zero, zero, zero)
        else:
            plin, pang = planning_frame_velocity_error(
                state.cache,
                prev.robot.keypoint_pose_w,
                robot.keypoint_pose_w,
                dt,
                self.config.planner.waypoint_rate_hz,
            )
            llin, lang = local_velocity_error(
                geo.se3(prev.ref.root_pos_w, prev.ref.root_quat_w),
                prev.ref.keypoint_pose_w,
                geo.se3(ref.root_pos_w, ref.root_quat_w),
                ref.keypoint_pose_w,
                prev.robot.root_pose_w,
                prev.robot.keypoint_pose_w,
                robot.root_pose_w,
                robot.keypoint_pose_w,
                dt,
            )
            vel = (plin, pang, llin, lang)
        return Metrics(
            planning_pos_err_m=pos,
            planning_rot_err_rad=rot,
            local_pos_err_m=lpos,
            local_rot_err_rad=lrot,
            joint_limit_margin=joint_limit_margin(robot.joint_pos, self.consts.joint_range_rad),
            fallen=geo.se3_pos(robot.root_pose_w)[2] < self.config.termination.fall_height_m,
            planning_linvel_err=vel[0],
            planning_angvel_err=vel[1],
            local_linvel_err=vel[2],
            local_angvel_err=vel[3],
        )

    def estimator_target(self, cache: PlanCache, robot: RobotState) -> EstimatorTarget:
        """Frame drift ``b_{t_k} -> b_t`` (pos + 6-D rot) and base height."""
        drift = frame_drift(cache, robot.root_pose_w)
        return EstimatorTarget(
            drift_pos=geo.se3_pos(drift),
            drift_rot6d=geo.rot6d_from_quat(geo.se3_quat(drift)),
            base_height_m=geo.se3_pos(robot.root_pose_w)[2],
        )

    def _with_observations(self, state: EnvState) -> EnvState:
        obs = obs_lib.observation(self, state, self.obs_terms)
        teacher = (
            obs
            if self.obs_terms == self.teacher_obs_terms
            else obs_lib.observation(self, state, self.teacher_obs_terms)
        )
        return state.replace(obs=obs, teacher_obs=teacher, final_obs=obs)

    def _with_noise(self, state: EnvState, key: Array | None) -> EnvState:
        """Observation noise of the domain randomization (identity when it is off)."""
        if self.domain is None or key is None:
            return state
        obs = self.domain.noisy(key, state.obs)
        return state.replace(obs=obs, final_obs=obs)

    # ------------------------------------------------------------------ reset

    def reset(self, key: Array) -> EnvState:
        """Reference state initialization at a random clip and frame.

        Args:
          key: PRNG key (``jax.random.PRNGKey``), ``[2]`` uint32.
        """
        k_clip, k_frame, k_rest = jax.random.split(key, 3)
        clip, frame = self.uniform_start(k_clip, k_frame)
        return self.reset_at(k_rest, clip, frame)

    def uniform_start(self, k_clip: Array, k_frame: Array) -> tuple[Array, Array]:
        """``reset``'s draw: a uniform clip, then a uniform frame in ``[0, last_start]``
        (``last_start = length - 1 - min_steps_left``); ``([] int32, [] int32)``."""
        clip = jax.random.randint(k_clip, (), 0, self.bank.num_clips, dtype=jnp.int32)
        last_start = jnp.maximum(self.bank.lengths[clip] - 1 - self.config.min_steps_left, 0)
        frame = jax.random.randint(k_frame, (), 0, last_start + 1, dtype=jnp.int32)
        return clip, frame

    def reset_at(self, key: Array, clip_idx: Array, frame_idx: Array) -> EnvState:
        """Start on the reference of clip ``clip_idx`` at frame ``frame_idx`` (scalars)."""
        model, domain, k_noise = self.mjx_model, None, None
        if self.domain is None:
            k_plan, k_next = jax.random.split(key)
        else:
            k_plan, k_next, k_dr, k_noise = jax.random.split(key, 4)
            domain = self.domain.sample(k_dr)
            model = self.domain.model(domain)
        clip_idx = jnp.asarray(clip_idx, jnp.int32)
        frame_idx = jnp.asarray(frame_idx, jnp.int32)
        pace = None
        if self.config.pace.enabled:
            k_next, k_pace = jax.random.split(k_next)
            pace = self.draw_pace(k_pace, frame_idx)
            ref = self.paced_reference(clip_idx, pace)
        else:
            ref = bank_frame(self.bank, clip_idx, frame_idx)
        data = mjx.make_data(self.mjx_model)
        r, v = self._root_qpos, self._root_dof
        qpos = (
            data.qpos.at[r : r + 3]
            .set(ref.root_pos_w)
            .at[r + 3 : r + 7]
            .set(ref.root_quat_w)
            .at[self._joint_qpos]
            .set(ref.joint_pos)
        )
        ang_b = geo.quat_rotate_inv(ref.root_quat_w, ref.root_angvel_w)
        qvel = (
            data.qvel.at[v : v + 3]
            .set(ref.root_linvel_w)
            .at[v + 3 : v + 6]
            .set(ang_b)
            .at[self._joint_dof]
            .set(ref.joint_vel)
        )
        ctrl = data.ctrl.at[self._actuators].set(self._default_joint)
        data = self._reset_forward(model, data.replace(qpos=qpos, qvel=qvel, ctrl=ctrl))
        robot = self.robot_state(data)
        cache = self.new_cache(k_plan, clip_idx, frame_idx, robot, pace)
        prop = obs_lib.proprioception(robot)
        L = self.config.history_len
        zero = jnp.zeros((), jnp.float32)
        state = EnvState(
            data=data,
            robot=robot,
            ref=ref,
            clip_idx=clip_idx,
            frame_idx=frame_idx,
            step_count=jnp.zeros((), jnp.int32),
            cache=cache,
            prop_history=jnp.tile(prop[None], (L, 1)),
            action_history=jnp.zeros((L, self.action_size), jnp.float32),
            last_action=jnp.zeros((self.action_size,), jnp.float32),
            key=k_next,
            obs=jnp.zeros((self.observation_size,), jnp.float32),
            teacher_obs=jnp.zeros((self.teacher_observation_size,), jnp.float32),
            final_obs=jnp.zeros((self.observation_size,), jnp.float32),
            estimator=self.estimator_target(cache, robot),
            reward=zero,
            reward_terms={n: zero for n in self.reward_names},
            terminated=jnp.zeros((), bool),
            truncated=jnp.zeros((), bool),
            termination_terms={n: jnp.zeros((), bool) for n in self.config.termination.terms},
            metrics=None,  # type: ignore[arg-type]
            domain=domain,
            guide=self.guidance_ref(clip_idx, frame_idx, cache, pace),
            reward_groups={g: zero for g, _ in self.reward_groups} if self.reward_groups else None,
            pace=pace,
        )
        state = state.replace(metrics=self.metrics(state))
        return _strong(self._with_noise(self._with_observations(state), k_noise))

    def with_data(self, bank: MotionBank, guidance: GuidanceBank | None) -> TrackingEnv:
        """This env reading ``bank`` and ``guidance`` (a shallow copy; nothing else changes).

        For a jitted function that takes the clips as an argument instead of closing over
        them: traced arrays of the same shapes (``env.bank``, ``env.guidance`` passed
        through ``jax.jit``) keep the clips out of the compiled program's constants, which
        otherwise hold every clip (GBs for long real clips, compiled slowly). The bank's
        ``lengths`` stay this env's own (concrete: host code reads them).

        Raises:
          ConfigError: a bank or guidance of other clips (names) than this env's, or
            guidance given to an env built without it (or the reverse).
        """
        if tuple(bank.names) != tuple(self.bank.names):
            raise ConfigError("with_data: the bank's clips are not this env's (names differ)")
        if (guidance is None) != (self.guidance is None):
            raise ConfigError(
                "with_data: guidance must be given exactly when the env was built with it"
            )
        env = copy.copy(self)
        # the clip lengths stay concrete: host code sizes things by them (the reset
        # sampler's bins); they are N integers
        env.bank = bank.replace(lengths=self.bank.lengths)
        env.guidance = guidance
        return env

    def with_fixed_pace(self, pace: Array | float) -> TrackingEnv:
        """This env with every episode at ``pace`` (a shallow copy; ``pace`` may be a traced
        float32 scalar, so that one compiled evaluation serves every pace: the ``speed``
        suite).

        Raises:
          ConfigError: the env has no pace (``EnvConfig.pace.enabled`` is off: its state
            has no ``PaceState``), or a constant ``pace`` outside (0, 2].
        """
        if not self.config.pace.enabled:
            raise ConfigError(
                "with_fixed_pace: the env has no pace; set EnvConfig.pace (e.g. "
                "env.pace.low=0.5, env.pace.high=1.5)"
            )
        if isinstance(pace, int | float) and not 0.0 < pace <= 2.0:
            raise ConfigError(f"with_fixed_pace: pace must be in (0, 2], got {pace!r}")
        env = copy.copy(self)
        env._fixed_pace = pace
        return env

    def draw_pace(self, key: Array, frame_idx: Array) -> PaceState:
        """An episode's pace (``EnvConfig.pace``) and its clip clock at ``frame_idx``: with
        probability ``prob`` ``U(low, high)``, else 1 (``with_fixed_pace``: that pace)."""
        c = self.config.pace
        k_on, k_value = jax.random.split(key)
        value = jax.random.uniform(k_value, (), jnp.float32, c.low, c.high)
        on = jax.random.uniform(k_on, ()) < c.prob
        pace = jnp.where(on, value, 1.0)
        if self._fixed_pace is not None:
            pace = jnp.broadcast_to(jnp.asarray(self._fixed_pace, jnp.float32), ())
        return PaceState(
            pace=pace.astype(jnp.float32),
            clip_time_s=jnp.asarray(frame_idx, jnp.float32) * self.config.control_dt_s,
        )

    def paced_reference(self, clip_idx: Array, pace: PaceState) -> MotionFrame:
        """The reference at the clip time of ``pace``, as played at its pace: interpolated
        between frames, every velocity scaled by the pace."""
        ref = bank_frame_at_time(self.bank, clip_idx, pace.clip_time_s)
        s = pace.pace
        return ref.replace(
            joint_vel=ref.joint_vel * s,
            root_linvel_w=ref.root_linvel_w * s,
            root_angvel_w=ref.root_angvel_w * s,
            body_linvel_w=ref.body_linvel_w * s,
            body_angvel_w=ref.body_angvel_w * s,
        )

    def _reset_forward(self, model: mjx.Model, data: mjx.Data) -> mjx.Data:
        """What a reset state needs of ``mjx.forward``: poses, com velocities, PD torques.

        Collision detection and the constraint solve are skipped (they are most of the
        cost of ``forward``, and a reset is computed for every env on every step): the
        next ``mjx.step`` runs the full ``forward`` before integrating, so the simulated
        trajectory is unchanged; only the reset state's contact and constraint fields stay
        empty. ``actuator_force`` is the position actuators' PD law
        ``kp (ctrl - q) - kd qdot``, clipped to the force range, from the (possibly
        randomized) model's gains.
        """
        data = mjx.kinematics(model, data)
        data = mjx.com_pos(model, data)
        data = mjx.com_vel(model, data)
        a = self._actuators
        kp = model.actuator_gainprm[a, 0]
        kd = -model.actuator_biasprm[a, 2]
        q = data.qpos[self._joint_qpos]
        qd = data.qvel[self._joint_dof]
        force = kp * (data.ctrl[a] - q) - kd * qd
        lim = model.actuator_forcerange[a]
        force = jnp.where(
            model.actuator_forcelimited[a], jnp.clip(force, lim[:, 0], lim[:, 1]), force
        )
        return data.replace(actuator_force=data.actuator_force.at[a].set(force))

    # ------------------------------------------------------------------ step

    def _advance(
        self,
        state: EnvState,
        action: Array,
        key: Array,
        k_plan: Array,
        k_drop: Array,
        k_dr: Array | None = None,
    ) -> EnvState:
        cfg = self.config
        action = jnp.clip(jnp.asarray(action, jnp.float32), -cfg.action_clip, cfg.action_clip)
        model, domain, applied, k_noise = self.mjx_model, state.domain, action, None
        if self.domain is not None:
            k_push, k_noise = jax.random.split(k_dr)
            model = self.domain.model(domain)
            applied, domain = self.domain.delay(domain, action)
        target = self._default_joint + cfg.action_scale * applied
        data = state.data.replace(ctrl=state.data.ctrl.at[self._actuators].set(target))
        if self.domain is not None:
            qvel, domain = self.domain.push(k_push, domain, data.qvel, self._root_dof)
            data = data.replace(qvel=qvel)
        if self._c_physics is None:
            data = jax.lax.fori_loop(0, self.substeps, lambda _, d: mjx.step(model, d), data)
        else:
            qpos, qvel = self._c_physics(data.qpos, data.qvel, data.ctrl)
            time = data.time + self.substeps * self.robot.physics_dt_s
            data = self._reset_forward(model, data.replace(qpos=qpos, qvel=qvel, time=time))
        robot = self.robot_state(data)
        pace = state.pace
        if pace is None:
            frame = state.frame_idx + 1
            ref = bank_frame(self.bank, state.clip_idx, frame)
        else:
            pace = pace.replace(clip_time_s=pace.clip_time_s + pace.pace * cfg.control_dt_s)
            frame = clock_frame(pace.clip_time_s, cfg.control_dt_s)
            ref = self.paced_reference(state.clip_idx, pace)
        step_count = state.step_count + 1
        tracked_cache = advance_cache(state.cache)
        prev_prop = obs_lib.proprioception(state.robot)
        after = state.replace(
            data=data,
            robot=robot,
            ref=ref,
            frame_idx=frame,
            step_count=step_count,
            cache=tracked_cache,
            prop_history=jnp.concatenate([state.prop_history[1:], prev_prop[None]]),
            action_history=jnp.concatenate([state.action_history[1:], action[None]]),
            last_action=action,
            key=key,
            domain=domain,
            pace=pace,
        )
        term_flags = term_lib.term_flags(after, cfg.termination)
        terminated = term_lib.any_flag(term_flags)
        # A step into a blown-up state pays nothing, whether or not ``nan_state`` ends the
        # episode: its penalties (1e4 and more) would swamp the whole PPO batch. The term's
        # flag is reused when it is active (it nearly always is).
        blown_up = term_flags.get("nan_state")
        if blown_up is None:
            blown_up = term_lib.nan_state(after, cfg.termination)
        terms = {}
        for name, weight, params in self._reward_terms:
            value = weight * REWARD_TERMS[name](self.consts, state, after, params)
            paid = jnp.isfinite(value) & ~blown_up
            terms[name] = jnp.where(paid, value, 0.0).astype(jnp.float32)
        groups = None
        if self.reward_groups:  # one reward per group; the scalar reward is their sum
            reward, groups = grouped_reward(terms, self.reward_groups)
        else:
            reward = sum(terms.values(), jnp.zeros((), jnp.float32))
        clip_end = frame >= self.bank.lengths[state.clip_idx] - 1
        truncated = (clip_end | (step_count >= cfg.max_episode_steps)) & ~terminated
        metrics = self.metrics(after, state)

        dropped = jax.random.uniform(k_drop, ()) < cfg.planner.drop_prob
        fresh = self.new_cache(k_plan, state.clip_idx, frame, robot, pace)
        cache = planner_tick(tracked_cache, fresh, dropped)
        after = after.replace(
            cache=cache,
            guide=self.guidance_ref(state.clip_idx, frame, cache, pace),
            estimator=self.estimator_target(cache, robot),
            reward=reward,
            reward_terms=terms,
            reward_groups=groups,
            terminated=terminated,
            truncated=truncated,
            termination_terms=term_flags,
            metrics=metrics,
        )
        return self._with_noise(self._with_observations(after), k_noise)

    def _split_step_key(self, key: Array) -> tuple[Array, Array, Array, Array, Array | None]:
        """(next, plan, drop, reset, domain) keys; 4-way split (no domain key) when DR is off."""
        if self.domain is None:
            key, k_plan, k_drop, k_reset = jax.random.split(key, 4)
            return key, k_plan, k_drop, k_reset, None
        key, k_plan, k_drop, k_reset, k_dr = jax.random.split(key, 5)
        return key, k_plan, k_drop, k_reset, k_dr

    def step_no_reset(self, state: EnvState, action: Array) -> EnvState:
        """One control step without auto-reset.

        Args:
          state: the current ``EnvState``.
          action: ``[29]`` normalized joint targets.
        """
        key, k_plan, k_drop, _, k_dr = self._split_step_key(state.key)
        return self._advance(state, action, key, k_plan, k_drop, k_dr)

    def step(self, state: EnvState, action: Array) -> EnvState:
        """One control step; a finished env (terminated or truncated) is reset.

        The returned state of a finished env is the fresh reset state, except ``reward``,
        ``reward_terms``, ``terminated``, ``truncated``, ``metrics`` and ``final_obs``, which
        describe the finished step.

        Args:
          state: the current ``EnvState``.
          action: ``[29]`` normalized joint targets.
        """
        nxt, k_reset = self.step_pending_reset(state, action)
        return self.merge_reset(nxt, self.reset(k_reset))

    def step_pending_reset(self, state: EnvState, action: Array) -> tuple[EnvState, Array]:
        """``(step_no_reset(state, action), the key step would reset with)``: the first
        half of ``step``, for a batch-level auto-reset (``envs.batched``)."""
        key, k_plan, k_drop, k_reset, k_dr = self._split_step_key(state.key)
        return self._advance(state, action, key, k_plan, k_drop, k_dr), k_reset

    def merge_reset(self, nxt: EnvState, fresh: EnvState) -> EnvState:
        """The second half of ``step``: ``fresh`` where ``nxt`` finished (terminated or
        truncated), keeping ``nxt``'s ``key`` and the fields that describe the finished
        step (``reward``, ``reward_terms``, ``reward_groups``, ``terminated``, ``truncated``,
        ``termination_terms``, ``metrics``, ``final_obs = nxt.obs``); ``nxt`` itself elsewhere."""
        done = nxt.terminated | nxt.truncated
        out = jax.tree.map(lambda a, b: jnp.where(done, a, b), fresh, nxt)
        return out.replace(
            key=nxt.key,
            reward=nxt.reward,
            reward_terms=nxt.reward_terms,
            reward_groups=nxt.reward_groups,
            terminated=nxt.terminated,
            truncated=nxt.truncated,
            termination_terms=nxt.termination_terms,
            metrics=nxt.metrics,
            final_obs=nxt.obs,
        )

    # ------------------------------------------------------------------ batched training step

    def init_sampler(self) -> SamplerState | None:
        """The reset sampler of ``config.reset_sampling`` (``None`` for ``"uniform"``)."""
        return batched.init_sampler(self)

    def batch_step(
        self, sampler: SamplerState | None, state: EnvState, action: Array
    ) -> tuple[SamplerState | None, EnvState]:
        """One step of a batch ``[N]`` with batch-level auto-reset (``envs.batched``);
        equal to ``jax.vmap(step)`` for ``sampler=None``."""
        return batched.batch_step(self, sampler, state, action)

    def sampler_stats(self, sampler: SamplerState | None) -> SamplerSummary | None:
        """Logged scalars of the reset sampler (``None`` without one)."""
        return None if sampler is None else sampling.summary(sampler)


def reward_log(state: EnvState) -> dict[str, Array]:
    """``{"reward/<name>": value}`` of every term plus ``"reward/total"``."""
    out = {f"reward/{k}": v for k, v in state.reward_terms.items()}
    out["reward/total"] = state.reward
    return out
