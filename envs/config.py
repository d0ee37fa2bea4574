"""Frozen configuration dataclasses of the tracking envs, and their factory functions.

Every config validates itself in ``__post_init__`` and raises ``ConfigError`` naming the
field and the bad value. Factories (``teacher_config``, ``student_config``, ...) return
fresh objects; derive variants with ``dataclasses.replace``.

Reward terms are data: ``RewardConfig.terms`` is a tuple of ``RewardTerm(name, weight,
params)``; the names are keys of ``mjx_async.envs.rewards.REWARD_SPECS`` and the params
are ``(key, value)`` pairs, checked against the term's declared params when the term is
built and handed to the term function typed (``rewards.term_params``). The defaults live
in ``REWARD_SPECS`` only; ``reward_term`` writes them out into a term's params. A
``GroupedRewardConfig`` also splits the terms into named groups, one reward per control
module (the Decoupled baseline, ``decoupled_config``).
"""

from __future__ import annotations

import dataclasses
import math
from typing import Any, Literal

from mjx_async.envs.physics import PhysicsConfig, physics_preset, whole_ratio
from mjx_async.errors import ConfigError
from mjx_async.planner_timing import (
    HORIZON,
    UPDATE_RATE_HZ,
    WAYPOINT_RATE_HZ,
    tau_s_from_waypoint_rate,
)

ObservationSet = Literal["teacher", "student", "async_ca"]
OBSERVATION_SETS: tuple[str, ...] = ("teacher", "student", "async_ca")
ResetSamplingMode = Literal["uniform", "adaptive"]
RESET_SAMPLING_MODES: tuple[str, ...] = ("uniform", "adaptive")


def _check_range(owner: str, field: str, value: float, lo: float, hi: float) -> None:
    if not (isinstance(value, int | float) and math.isfinite(value) and lo <= value <= hi):
        raise ConfigError(f"{owner}.{field} must be in [{lo}, {hi}], got {value!r}")


def _check_int(owner: str, field: str, value: int, lo: int) -> None:
    if not isinstance(value, int) or isinstance(value, bool) or value < lo:
        raise ConfigError(f"{owner}.{field} must be an integer >= {lo}, got {value!r}")


@dataclasses.dataclass(frozen=True)
class PlannerConfig:
    """The simulated asynchronous planner (paper Sec. IV-A).

    The timing fields' defaults are ``mjx_async.planner_timing``'s.

    Attributes:
      update_rate_hz: plan updates per second, in [0.5, 10] (ignored if ``synchronous``).
      synchronous: refresh the plan every control step (the synchronous baseline).
      horizon: waypoints per plan ``H``.
      waypoint_rate_hz: waypoint rate ``nu = 1 / tau`` (Hz).
      update_jitter_s: each update interval is drawn from ``1 / rate +- U(jitter)`` (s).
      latency_steps: control steps between planning time ``t_k`` and the plan's arrival:
        the plan is built from the reference at ``t - latency`` and its step counter starts
        at ``latency`` (the robot keypoints used are those at arrival).
      drop_prob: probability that a scheduled update is lost (the stale plan is kept).
    """

    update_rate_hz: float = UPDATE_RATE_HZ
    synchronous: bool = False
    horizon: int = HORIZON
    waypoint_rate_hz: float = WAYPOINT_RATE_HZ
    update_jitter_s: float = 0.0
    latency_steps: int = 0
    drop_prob: float = 0.0

    def __post_init__(self) -> None:
        name = "PlannerConfig"
        if not self.synchronous:
            _check_range(name, "update_rate_hz", self.update_rate_hz, 0.5, 10.0)
        _check_int(name, "horizon", self.horizon, 1)
        _check_range(name, "waypoint_rate_hz", self.waypoint_rate_hz, 1e-3, 1e3)
        _check_range(name, "update_jitter_s", self.update_jitter_s, 0.0, 1.0)
        _check_int(name, "latency_steps", self.latency_steps, 0)
        _check_range(name, "drop_prob", self.drop_prob, 0.0, 1.0)

    @property
    def tau_s(self) -> float:
        """Waypoint spacing ``tau = 1 / nu`` (s)."""
        return tau_s_from_waypoint_rate(self.waypoint_rate_hz)

    def update_period_steps(self, control_dt_s: float) -> int:
        """Nominal control steps between updates (1 when synchronous)."""
        if self.synchronous:
            return 1
        return max(1, round(1.0 / (self.update_rate_hz * control_dt_s)))


@dataclasses.dataclass(frozen=True)
class PaceConfig:
    """The reference's pace against the wall clock, drawn per episode.

    With pace ``s`` the reference clip plays ``s`` seconds per control second: the planner
    samples its plans from the clip's own clock (waypoints still ``tau`` apart in clip
    time) while plans keep arriving on the wall clock, and the time index progresses at
    ``s`` (``i_hat = floor(s n_t dt / tau)``), so the plan is consumed in ``H tau / s``
    seconds. Trained with ``s`` varied, only the index tells the policy the pace: the
    lever of inference-time speed modulation (paper Sec. VI, Fig. 6a). The default
    (``low = high = 1``) is off and leaves the env exactly as without it.

    Attributes:
      low, high: an episode's pace is drawn from ``U(low, high)``, in [0.25, 2].
      prob: the fraction of episodes that draw a pace; the others run at 1.
    """

    low: float = 1.0
    high: float = 1.0
    prob: float = 1.0

    def __post_init__(self) -> None:
        name = "PaceConfig"
        _check_range(name, "low", self.low, 0.25, 2.0)
        _check_range(name, "high", self.high, 0.25, 2.0)
        _check_range(name, "prob", self.prob, 0.0, 1.0)
        if self.low > self.high:
            raise ConfigError(f"PaceConfig.low={self.low} must be <= high={self.high}")

    @property
    def enabled(self) -> bool:
        """Whether any episode can run at a pace other than 1."""
        return self.prob > 0.0 and not (self.low == 1.0 and self.high == 1.0)


@dataclasses.dataclass(frozen=True)
class RewardTerm:
    """One weighted reward term: ``weight * REWARD_TERMS[name](..., typed_params())``.

    Attributes:
      name: key of ``mjx_async.envs.rewards.REWARD_SPECS``.
      weight: multiplier (negative for penalties).
      params: ``(key, value)`` pairs overriding the term's defaults; each key must be one
        of the term's params and each value a finite number (``ConfigError`` naming the
        term and the key otherwise).
    """

    name: str
    weight: float
    params: tuple[tuple[str, float], ...] = ()

    def __post_init__(self) -> None:
        if not isinstance(self.name, str) or not self.name:
            raise ConfigError(f"RewardTerm.name must be a non-empty string, got {self.name!r}")
        if not (isinstance(self.weight, int | float) and math.isfinite(self.weight)):
            raise ConfigError(f"RewardTerm({self.name}).weight must be finite, got {self.weight}")
        for item in self.params:
            if not (isinstance(item, tuple) and len(item) == 2 and isinstance(item[0], str)):
                raise ConfigError(
                    f"RewardTerm({self.name}).params must be (str, value) pairs, got {item!r}"
                )
        from mjx_async.envs.rewards import REWARD_SPECS

        if self.name in REWARD_SPECS:  # an unknown name is RewardConfig's error
            self.typed_params()

    def param_dict(self) -> dict[str, float]:
        return dict(self.params)

    def typed_params(self) -> Any:
        """The params the term function takes (``rewards.term_params``: defaults + these)."""
        from mjx_async.envs.rewards import term_params

        return term_params(self.name, self.params)


def reward_term(name: str, weight: float, **overrides: float) -> RewardTerm:
    """A ``RewardTerm`` whose params are the term's defaults (``rewards.REWARD_SPECS``),
    written out in full, with ``overrides`` in their place."""
    from mjx_async.envs.rewards import default_params

    params = tuple((k, overrides.pop(k, v)) for k, v in default_params(name))
    if overrides:
        raise ConfigError(f"RewardTerm({name}).params: unknown key(s) {sorted(overrides)}")
    return RewardTerm(name, weight, params)


@dataclasses.dataclass(frozen=True)
class RewardConfig:
    """The reward: a tuple of ``RewardTerm`` s, summed. Each is logged as ``reward/<name>``."""

    terms: tuple[RewardTerm, ...] = ()

    def __post_init__(self) -> None:
        from mjx_async.envs.rewards import REWARD_TERMS

        if not isinstance(self.terms, tuple):
            raise ConfigError(f"RewardConfig.terms must be a tuple, got {type(self.terms)}")
        names = [t.name for t in self.terms]
        unknown = [n for n in names if n not in REWARD_TERMS]
        if unknown:
            raise ConfigError(
                f"RewardConfig.terms has unknown term(s) {unknown}; known: {sorted(REWARD_TERMS)}"
            )
        dup = sorted({n for n in names if names.count(n) > 1})
        if dup:
            raise ConfigError(f"RewardConfig.terms lists {dup} more than once")


@dataclasses.dataclass(frozen=True)
class GroupedRewardConfig(RewardConfig):
    """A ``RewardConfig`` whose terms are split into named groups (one reward per control
    module: the Decoupled baseline). The env then also returns each group's reward
    (``EnvState.reward_groups``, the sum of its weighted terms); the scalar reward is the
    sum of the groups.

    Attributes:
      groups: ``((group name, (term name, ...)), ...)``; every term is in exactly one group.
    """

    groups: tuple[tuple[str, tuple[str, ...]], ...] = ()

    def __post_init__(self) -> None:
        super().__post_init__()
        where = "GroupedRewardConfig.groups"
        if not isinstance(self.groups, tuple) or not self.groups:
            raise ConfigError(
                f"{where} must be a non-empty tuple of (name, terms), got {self.groups!r}"
            )
        seen: dict[str, str] = {}
        names: list[str] = []
        for item in self.groups:
            if not (
                isinstance(item, tuple)
                and len(item) == 2
                and isinstance(item[0], str)
                and item[0]
                and isinstance(item[1], tuple)
                and item[1]
                and all(isinstance(t, str) for t in item[1])
            ):
                raise ConfigError(
                    f"{where} entries must be (name, (term, ...)) with a non-empty name and "
                    f"terms, got {item!r}"
                )
            if item[0] in names:
                raise ConfigError(f"{where} names group {item[0]!r} twice")
            names.append(item[0])
            for t in item[1]:
                if t in seen:
                    raise ConfigError(
                        f"{where}: term {t!r} is in groups {seen[t]!r} and {item[0]!r}"
                    )
                seen[t] = item[0]
        terms = [t.name for t in self.terms]
        unknown = sorted(set(seen) - set(terms))
        if unknown:
            raise ConfigError(f"{where} lists {unknown}, which are not terms of the reward")
        missing = [t for t in terms if t not in seen]
        if missing:
            raise ConfigError(f"{where}: term(s) {missing} are in no group")

    @property
    def group_names(self) -> tuple[str, ...]:
        return tuple(name for name, _ in self.groups)


@dataclasses.dataclass(frozen=True)
class TerminationConfig:
    """Early termination thresholds (a clip ending is a truncation, not listed here).

    Attributes:
      terms: names in ``mjx_async.envs.terminations.TERMINATION_TERMS`` that are active.
      anchor_height_error_m: |z_ref - z| of the pelvis.
      anchor_xy_error_m: horizontal distance of the pelvis from the reference's (world;
        term ``anchor_xy``, active in every training env: ``tracking_termination``).
      orientation_error: |g_ref - g| of the projected gravity (unitless, in [0, 2]).
      end_effector_height_error_m: |z_ref - z| of either hand keypoint or foot site.
      fall_height_m: pelvis height under which the ``fallen`` metric is set (and the
        ``fallen`` term ends an episode).
      tilt_error: |g - (0, 0, -1)| of the projected gravity (unitless, in [0, 2]; 1.2 is
        about 74 deg, 1.0 is 60) beyond which the ``tilt`` term ends an episode. The real
        G1 Moves clips tilt their own pelvis up to 60 deg (karate, stretches).
      max_joint_speed_rad_s: a joint speed (rad/s) that only a physics blow-up reaches
        (several times what the G1's motors can drive): beyond it the state counts as
        blown up (term ``nan_state``, and the env pays no reward for that step).
    """

    terms: tuple[str, ...] = ("anchor_height", "anchor_orientation", "ee_height", "nan_state")
    anchor_height_error_m: float = 0.25
    anchor_xy_error_m: float = 0.5
    orientation_error: float = 0.8
    end_effector_height_error_m: float = 0.25
    fall_height_m: float = 0.35
    tilt_error: float = 1.2
    max_joint_speed_rad_s: float = 100.0

    def __post_init__(self) -> None:
        from mjx_async.envs.terminations import TERMINATION_TERMS

        unknown = [n for n in self.terms if n not in TERMINATION_TERMS]
        if unknown:
            raise ConfigError(
                f"TerminationConfig.terms has unknown term(s) {unknown}; "
                f"known: {sorted(TERMINATION_TERMS)}"
            )
        name = "TerminationConfig"
        _check_range(name, "anchor_height_error_m", self.anchor_height_error_m, 1e-3, 10.0)
        _check_range(name, "anchor_xy_error_m", self.anchor_xy_error_m, 1e-3, 10.0)
        _check_range(name, "orientation_error", self.orientation_error, 1e-3, 2.0)
        _check_range(
            name, "end_effector_height_error_m", self.end_effector_height_error_m, 1e-3, 10.0
        )
        _check_range(name, "fall_height_m", self.fall_height_m, 0.0, 2.0)
        _check_range(name, "tilt_error", self.tilt_error, 1e-3, 2.0)
        _check_range(name, "max_joint_speed_rad_s", self.max_joint_speed_rad_s, 1.0, 1e6)


def _check_interval(owner: str, field: str, value: tuple, lo: float, hi: float) -> None:
    if not (isinstance(value, tuple) and len(value) == 2):
        raise ConfigError(f"{owner}.{field} must be a (low, high) tuple, got {value!r}")
    for v in value:
        _check_range(owner, field, v, lo, hi)
    if value[0] > value[1]:
        raise ConfigError(f"{owner}.{field} must have low <= high, got {value!r}")


@dataclasses.dataclass(frozen=True)
class DomainRandConfig:
    """Per-env physics randomization, sampled at every reset (off by default).

    Scales are drawn uniformly from ``(low, high)``; ``(1.0, 1.0)`` disables one. Bodies and
    geoms are named, looked up in the model once (``mjx_async.envs.randomization``).

    Attributes:
      enabled: master switch; off, the env is exactly the unrandomized one.
      friction_scale: one scale per env of the sliding friction of ``friction_geoms``.
      friction_geoms: geom names whose friction is scaled (floor and foot contacts).
      mass_scale: per-body scale of mass and inertia of ``mass_bodies``.
      mass_bodies: body names (torso and wrists by default).
      com_body: body whose centre of mass is offset.
      com_offset_m: per-axis offset ``U(-x, x)`` (m) of ``com_body``'s centre of mass.
      kp_scale: per-actuator scale of the position gain (``gainprm[0]``, ``-biasprm[1]``).
      kd_scale: per-actuator scale of the damping (``-biasprm[2]``).
      action_delay_steps: ``(min, max)`` control steps an action waits before it is applied.
      push_interval_steps: ``(min, max)`` control steps between pushes.
      push_linvel_mps: each push adds ``U(-x, x)`` to the pelvis x and y velocity (0: off).
      obs_noise: ``(term, std)`` pairs: Gaussian noise on those segments of ``obs``
        (names of ``mjx_async.envs.observations.OBS_TERMS``; the teacher obs stays clean).
    """

    enabled: bool = False
    friction_scale: tuple[float, float] = (0.5, 1.25)
    friction_geoms: tuple[str, ...] = (
        "floor",
        "left_foot1_collision",
        "left_foot2_collision",
        "left_foot3_collision",
        "left_foot_box_collision",
        "right_foot1_collision",
        "right_foot2_collision",
        "right_foot3_collision",
        "right_foot_box_collision",
    )
    mass_scale: tuple[float, float] = (0.9, 1.1)
    mass_bodies: tuple[str, ...] = ("torso_link", "left_wrist_yaw_link", "right_wrist_yaw_link")
    com_body: str = "torso_link"
    com_offset_m: float = 0.03
    kp_scale: tuple[float, float] = (0.9, 1.1)
    kd_scale: tuple[float, float] = (0.9, 1.1)
    action_delay_steps: tuple[int, int] = (0, 3)
    push_interval_steps: tuple[int, int] = (100, 250)
    push_linvel_mps: float = 0.5
    obs_noise: tuple[tuple[str, float], ...] = (("proprio", 0.01),)

    def __post_init__(self) -> None:
        from mjx_async.envs.observations import OBS_TERMS

        name = "DomainRandConfig"
        if not isinstance(self.enabled, bool):
            raise ConfigError(f"{name}.enabled must be a bool, got {self.enabled!r}")
        _check_interval(name, "friction_scale", self.friction_scale, 0.0, 10.0)
        _check_interval(name, "mass_scale", self.mass_scale, 0.01, 10.0)
        _check_interval(name, "kp_scale", self.kp_scale, 0.0, 10.0)
        _check_interval(name, "kd_scale", self.kd_scale, 0.0, 10.0)
        _check_range(name, "com_offset_m", self.com_offset_m, 0.0, 1.0)
        _check_range(name, "push_linvel_mps", self.push_linvel_mps, 0.0, 10.0)
        for field in ("action_delay_steps", "push_interval_steps"):
            lo_hi = getattr(self, field)
            if not (isinstance(lo_hi, tuple) and len(lo_hi) == 2):
                raise ConfigError(f"{name}.{field} must be a (min, max) tuple, got {lo_hi!r}")
            for v in lo_hi:
                _check_int(name, field, v, 0 if field == "action_delay_steps" else 1)
            if lo_hi[0] > lo_hi[1]:
                raise ConfigError(f"{name}.{field} must have min <= max, got {lo_hi!r}")
        for field in ("friction_geoms", "mass_bodies"):
            names = getattr(self, field)
            if not isinstance(names, tuple) or not all(isinstance(n, str) for n in names):
                raise ConfigError(f"{name}.{field} must be a tuple of names, got {names!r}")
        for item in self.obs_noise:
            if not (isinstance(item, tuple) and len(item) == 2 and item[0] in OBS_TERMS):
                raise ConfigError(
                    f"{name}.obs_noise entries must be (term, std) with term in "
                    f"{sorted(OBS_TERMS)}, got {item!r}"
                )
            _check_range(name, f"obs_noise[{item[0]}]", item[1], 0.0, 10.0)


@dataclasses.dataclass(frozen=True)
class ResetSamplingConfig:
    """Where finished envs restart during training (reference state initialization).

    ``"uniform"``: a uniform clip, then a uniform valid start frame (``TrackingEnv.reset``;
    training is exactly the plain ``vmap(env.step)``). ``"adaptive"``: failure-weighted
    sampling of (clip, time bin) pairs over the whole env batch (``envs.sampling``, driven
    by ``envs.batched.batch_step``): a bin where episodes *terminate* is drawn more often.
    Only the batched training step reads this; ``env.reset`` / ``env.step`` (eval) stay
    uniform.

    Attributes:
      mode: ``"uniform"`` or ``"adaptive"``.
      bin_steps: control steps per time bin (25 = 0.5 s at 50 Hz).
      uniform_ratio: weight of the uniform part of the adaptive mixture, in [0, 1].
      decay: multiplier of the failure counts at every batched step, in [0, 1]
        (0.999: a memory of about 1000 control steps, 20 s, which with thousands of envs
        averages tens of thousands of episode ends).
      max_clip_share: the most of the failure-weighted part one clip may take, in (0, 1]
        (1: no cap); the excess goes to the other failing clips (``envs.sampling``).
    """

    mode: ResetSamplingMode = "uniform"
    bin_steps: int = 25
    uniform_ratio: float = 0.1
    decay: float = 0.999
    max_clip_share: float = 1.0

    def __post_init__(self) -> None:
        name = "ResetSamplingConfig"
        if self.mode not in RESET_SAMPLING_MODES:
            raise ConfigError(
                f"{name}.mode must be one of {RESET_SAMPLING_MODES}, got {self.mode!r}"
            )
        _check_int(name, "bin_steps", self.bin_steps, 1)
        _check_range(name, "uniform_ratio", self.uniform_ratio, 0.0, 1.0)
        _check_range(name, "decay", self.decay, 0.0, 1.0)
        _check_range(name, "max_clip_share", self.max_clip_share, 1e-6, 1.0)


@dataclasses.dataclass(frozen=True)
class EnvConfig:
    """One tracking env.

    Attributes:
      observation_set: ``"teacher"`` (privileged whole-body), ``"student"`` (eq. 4) or
        ``"async_ca"`` (eq. 4 + the base and upper-body joint guidance, Sec. V-A).
      control_dt_s: policy period (s); must be a whole multiple of the physics timestep.
      action_scale: ``ctrl = default_pose + action_scale * action`` (rad).
      action_clip: actions are clipped to ``[-action_clip, action_clip]`` first.
      history_len: ``L_h``, steps of proprioception + action history.
      max_episode_steps: episode length cap (a truncation).
      teacher_future_frames: future reference frames (in control steps) in the teacher obs.
      use_time_index: put ``i_hat`` in the student observation (off: the ablation).
      min_steps_left: reset times leave at least this many steps before the clip end.
      reset_sampling: how training picks the restart (clip, frame) of finished envs
        (``ResetSamplingConfig``; ``"uniform"`` here, ``"adaptive"`` in the factories).
      planner, reward, termination, domain_rand: component configs.
      pace: the reference's pace per episode (``PaceConfig``; off by default).
      physics: the physics configuration (``envs.physics``; default the ``fast`` training
        preset; ``physics_preset("faithful")`` is the scene as shipped).
    """

    observation_set: ObservationSet = "student"
    control_dt_s: float = 0.02
    action_scale: float = 0.25
    action_clip: float = 10.0
    history_len: int = 25
    max_episode_steps: int = 1000
    teacher_future_frames: tuple[int, ...] = (1, 5, 10, 20)
    use_time_index: bool = True
    min_steps_left: int = 1
    reset_sampling: ResetSamplingConfig = dataclasses.field(default_factory=ResetSamplingConfig)
    planner: PlannerConfig = dataclasses.field(default_factory=PlannerConfig)
    reward: RewardConfig = dataclasses.field(default_factory=RewardConfig)
    termination: TerminationConfig = dataclasses.field(default_factory=TerminationConfig)
    domain_rand: DomainRandConfig = dataclasses.field(default_factory=DomainRandConfig)
    physics: PhysicsConfig = dataclasses.field(default_factory=lambda: physics_preset("fast"))
    pace: PaceConfig = dataclasses.field(default_factory=PaceConfig)

    def __post_init__(self) -> None:
        name = "EnvConfig"
        if self.observation_set not in OBSERVATION_SETS:
            raise ConfigError(
                f"EnvConfig.observation_set must be one of {OBSERVATION_SETS}, "
                f"got {self.observation_set!r}"
            )
        _check_range(name, "control_dt_s", self.control_dt_s, 1e-4, 1.0)
        _check_range(name, "action_scale", self.action_scale, 0.0, 10.0)
        _check_range(name, "action_clip", self.action_clip, 1e-3, 1e3)
        _check_int(name, "history_len", self.history_len, 1)
        _check_int(name, "max_episode_steps", self.max_episode_steps, 1)
        _check_int(name, "min_steps_left", self.min_steps_left, 1)
        if not self.teacher_future_frames or any(
            not isinstance(f, int) or f < 0 for f in self.teacher_future_frames
        ):
            raise ConfigError(
                "EnvConfig.teacher_future_frames must be a non-empty tuple of ints >= 0, "
                f"got {self.teacher_future_frames!r}"
            )
        for field, cls in (
            ("reset_sampling", ResetSamplingConfig),
            ("planner", PlannerConfig),
            ("reward", RewardConfig),
            ("termination", TerminationConfig),
            ("domain_rand", DomainRandConfig),
            ("physics", PhysicsConfig),
            ("pace", PaceConfig),
        ):
            if not isinstance(getattr(self, field), cls):
                raise ConfigError(f"EnvConfig.{field} must be a {cls.__name__}")

    def substeps(self, physics_dt_s: float) -> int:
        """Physics steps per control step (0.02 s / 0.004 s -> 5).

        Raises:
          ConfigError: ``control_dt_s`` is not a whole multiple of ``physics_dt_s``.
        """
        n = whole_ratio(self.control_dt_s, physics_dt_s)
        if n is None:
            raise ConfigError(
                f"EnvConfig.control_dt_s={self.control_dt_s} is not a whole multiple of the "
                f"model timestep {physics_dt_s}"
            )
        return n


def pace_outruns_plans(cfg: EnvConfig) -> str | None:
    """Why the fastest pace of ``cfg.pace`` runs out of plan, or ``None`` when it does not.

    A plan spans ``H tau`` of clip time, so at pace ``s`` it is consumed in ``H tau / s``
    wall seconds; when that is shorter than the update period ``1 / update_rate_hz``, the
    index saturates at the last waypoint until the next plan comes. A student trained so
    sees no plan for the rest of each period at high pace and cannot learn to go faster
    (a pace fine-tune with plans at 1 Hz walked no faster at 1.5x than at 1x).
    """
    if not cfg.pace.enabled or cfg.planner.synchronous:
        return None
    span_s = cfg.planner.horizon * cfg.planner.tau_s
    consumed_s = span_s / cfg.pace.high
    period_s = 1.0 / cfg.planner.update_rate_hz
    if consumed_s >= period_s - 1e-9:
        return None
    need_hz = cfg.pace.high / span_s
    return (
        f"EnvConfig.pace.high={cfg.pace.high:g} outruns the planner: a plan spans "
        f"{span_s:g} s of clip, {consumed_s:.2f} s of wall time at that pace, but plans come "
        f"every {period_s:.2f} s (planner.update_rate_hz={cfg.planner.update_rate_hz:g}); "
        f"set env.planner.update_rate_hz >= {need_hz:g} or lower env.pace.high"
    )


# --------------------------------------------------------------------------- factories


def adaptive_reset_sampling() -> ResetSamplingConfig:
    """Failure-weighted reset sampling, the training default of the registered envs.

    No clip gets more than 10 % of the failure-weighted part (``max_clip_share``):
    uncapped, the teacher's sampler gave one g1_moves clip (M_Move8, never lower than
    2.3 cm to the floor and at a joint limit 70 % of the time) half of all resets, and
    three clips 74 %.
    """
    return ResetSamplingConfig(mode="adaptive", max_clip_share=0.1)


def regularization_terms() -> tuple[RewardTerm, ...]:
    """Action-rate, joint-limit and torque penalties shared by teacher and student."""
    return (
        reward_term("action_rate", -0.1),
        reward_term("joint_limit", -10.0, soft_fraction=0.95),
        reward_term("torque", -1e-2),
    )


def teacher_reward() -> RewardConfig:
    """Whole-body tracking reward of the privileged teacher (exp kernels, mjlab-style).

    ``feet_pos`` (0.1 m) is ours: with mjlab's terms alone a teacher turned by sliding
    its feet, and fell after about 100 degrees of a turn-in-place clip.
    """
    return RewardConfig(
        terms=(
            reward_term("anchor_pos", 0.5),
            reward_term("anchor_ori", 0.5),
            reward_term("body_pos", 1.0),
            reward_term("body_ori", 1.0),
            reward_term("body_linvel", 1.0),
            reward_term("body_angvel", 1.0),
            reward_term("feet_pos", 1.0),
            *regularization_terms(),
        )
    )


def track_3pt_term() -> RewardTerm:
    """Appendix B sliding-window reward with the paper's constants."""
    return reward_term("track_3pt", 1.0)


def student_reward() -> RewardConfig:
    """ASYNC-3PT student PPO reward: sliding-window 3-keypoint reward + regularization."""
    return RewardConfig(terms=(track_3pt_term(), *regularization_terms()))


def tracking_termination() -> TerminationConfig:
    """The default terms plus ``anchor_xy`` (0.5 m): a robot that stays behind a walk ends
    its episode, as falling would.

    The teacher needs it (a teacher once learnt to stand still on walks). The students
    need it for another reason: each plan re-anchors the reference's motion on the robot
    (``planner.plan_in_base_frame``), so a student cannot see how far it lags the
    reference in the world, but the teacher labelling its states does, and the teacher
    never trained beyond 0.5 m of lag. Ending the episode there keeps every labelled state
    inside the teacher's training distribution. Evaluation ignores it (a rollout fails only
    when the robot falls, ``eval.rollout``).
    """
    base = TerminationConfig()
    return dataclasses.replace(base, terms=(*base.terms, "anchor_xy"))


def teacher_config() -> EnvConfig:
    """The privileged whole-body teacher env (plans still cached, for the shared state)."""
    return EnvConfig(
        observation_set="teacher",
        reward=teacher_reward(),
        termination=tracking_termination(),
        reset_sampling=adaptive_reset_sampling(),
    )


def student_config() -> EnvConfig:
    """The ASYNC-3PT student env (1 Hz plans, H = 20 at 20 Hz, 25-step history)."""
    return EnvConfig(
        observation_set="student",
        reward=student_reward(),
        termination=tracking_termination(),
        reset_sampling=adaptive_reset_sampling(),
    )


def student_no_time_index_config() -> EnvConfig:
    """The ablation without ``i_hat`` in the observation."""
    return dataclasses.replace(student_config(), use_time_index=False)


# --------------------------------------------------------------------------- baselines


def sync_reward(current_frame: bool = False) -> RewardConfig:
    """Synchronous tracker reward: 3-keypoint tracking toward the instantaneous target.

    ``current_frame``: the Sync W.ASC reading of the cached plan (``track_3pt_current_frame``,
    ``envs.baselines``) instead of the planner's own cache (``track_3pt``, equal to it under
    a synchronous planner).
    """
    term = track_3pt_term()
    if current_frame:
        term = dataclasses.replace(term, name="track_3pt_current_frame")
    return RewardConfig(terms=(term, *regularization_terms()))


def sync_wsc_config() -> EnvConfig:
    """Sync W.SC: plans refreshed every control step in the current base frame (same H = 20
    at 20 Hz), no time index (it would always be 0); Table I reference row."""
    return EnvConfig(
        observation_set="student",
        use_time_index=False,
        planner=PlannerConfig(synchronous=True),
        reward=sync_reward(),
        termination=tracking_termination(),
        reset_sampling=adaptive_reset_sampling(),
    )


def sync_wasc_config() -> EnvConfig:
    """Sync W.ASC: the Sync W.SC observation (a W.SC policy runs on it) under the default
    1 Hz asynchronous planner; the cached plan is re-fed unchanged at every step, i.e. read as
    fresh in the current base (``envs.baselines``). Metrics stay in ``b_{t_k}``."""
    return EnvConfig(
        observation_set="student",
        use_time_index=False,
        planner=PlannerConfig(),
        reward=sync_reward(current_frame=True),
        termination=tracking_termination(),
        reset_sampling=adaptive_reset_sampling(),
    )


# --------------------------------------------------------------------------- ASYNC-CA


def async_ca_reward() -> RewardConfig:
    """ASYNC-CA: the ASYNC-3PT reward plus the upper-body joint guidance term (exp kernel)
    and the sliding-window base tracking term (Appendix B's form for the pelvis)."""
    return RewardConfig(
        terms=(
            track_3pt_term(),
            reward_term("track_base", 1.0),
            reward_term("guidance_joints", 0.5),
            *regularization_terms(),
        )
    )


def async_ca_config() -> EnvConfig:
    """The ASYNC-CA env: ASYNC-3PT plus base / upper-body guidance in observation and reward
    (MPC guidance given to the env, else the motion's own; ``envs.guidance``)."""
    return EnvConfig(
        observation_set="async_ca",
        reward=async_ca_reward(),
        termination=tracking_termination(),
        reset_sampling=adaptive_reset_sampling(),
    )


# --------------------------------------------------------------------------- Decoupled


#: Reward group of the Decoupled baseline's lower-body (legs) module.
LOWER_BODY_GROUP = "lower_body"
#: Reward group of the Decoupled baseline's upper-body (waist + arms) module.
UPPER_BODY_GROUP = "upper_body"


def _group_penalties(group: str) -> tuple[RewardTerm, ...]:
    """``regularization_terms`` (same weights and params) over one joint group's joints."""
    return tuple(dataclasses.replace(t, name=f"{t.name}_{group}") for t in regularization_terms())


def decoupled_reward() -> GroupedRewardConfig:
    """The Decoupled baseline's two rewards (paper Sec. V-C), the ASYNC-CA terms split:

    * ``lower_body`` (the legs' module): ``track_base`` + the regularization terms over
      the 12 leg joints;
    * ``upper_body`` (waist + arms): ``track_3pt`` + ``guidance_joints`` + the
      regularization terms over the 17 upper-body joints.

    Weights and params are ASYNC-CA's (``async_ca_reward``); the two groups' penalties sum
    to the whole-body ones, so the scalar reward is ASYNC-CA's up to float rounding.
    """
    ca = {t.name: t for t in async_ca_reward().terms}
    lower = (ca["track_base"], *_group_penalties(LOWER_BODY_GROUP))
    upper = (ca["track_3pt"], ca["guidance_joints"], *_group_penalties(UPPER_BODY_GROUP))
    return GroupedRewardConfig(
        terms=(*lower, *upper),
        groups=(
            (LOWER_BODY_GROUP, tuple(t.name for t in lower)),
            (UPPER_BODY_GROUP, tuple(t.name for t in upper)),
        ),
    )


def decoupled_config() -> EnvConfig:
    """The Decoupled baseline env: the ASYNC-CA env (same observation, planner, guidance,
    terminations) with its reward split per module (``decoupled_reward``)."""
    return dataclasses.replace(async_ca_config(), reward=decoupled_reward())
