"""Physics configurations of the G1 for training and evaluation, and the models they build.

With MJX's JAX backend every contact pair and every solver iteration is paid on every
physics step of every env, whether or not the pair is touching, so the physics
configuration is where env throughput is won or lost (issue 8). A ``PhysicsConfig`` is a
complete, explicit choice of everything that changes the simulated model:

* ``contacts``: which of the scene's 49 hand-designed contact pairs exist (``CONTACT_SETS``):

  ==================  ===================================================================
  set                 pairs
  ==================  ===================================================================
  ``feet``            the 6 foot-sphere / floor pairs (3 spheres per sole)
  ``feet_hands``      + hand-hip and hand-thigh (4): arms swinging against the legs
  ``feet_hands_legs`` + foot-foot, foot-shin and shin-shin (4): legs crossing while walking
  ``floor``           every pair with the floor (23): falls land on the body, not through it
  ``full``            all 49 pairs, the scene as shipped
  ==================  ===================================================================

  A tracking episode ends when the robot falls (``TerminationConfig``), so body-floor
  contacts only matter after the episode is over; self-contacts matter only for motions
  whose limbs touch.
* ``solver_iterations`` / ``ls_iterations``: Newton solver and line-search iterations.
* ``timestep_s``: physics timestep; the env runs ``control_dt_s / timestep_s`` substeps.
* ``integrator``, ``cone``, ``jacobian``: MuJoCo's options of the same names.
* ``disable``: MuJoCo disable flags by name (``"eulerdamp"``, ``"filterparent"``, ...).
* ``simulator``: ``"mjx"`` (training and batched evaluation) or ``"c_mujoco"``: the
  physics substeps run in C MuJoCo on the host (``envs.c_physics``; sim-to-sim
  evaluation, e.g. a policy trained in ``fast`` scored in ``faithful`` C MuJoCo).
* ``impl``: MJX backend, ``"jax"`` (used and measured here) or ``"warp"`` (MJX's Warp
  backend; needs the ``warp-lang`` and ``mujoco-warp`` packages, which this project does
  not install and has not tested: selectable for users who have them).

``PHYSICS_PRESETS`` names complete choices: ``faithful`` is the Menagerie scene as shipped
(the reference for evaluation and the fidelity check), ``fast`` is the training default
chosen by the physics study (docs/log/benchmarks_2026-12.md, "Physics configuration study").
``physics_model(cfg)`` builds the compiled ``MjModel``; ``load_robot(cfg)`` the ``G1``
constants on it (cached per configuration).
"""

from __future__ import annotations

import dataclasses
import functools
import os
from typing import TYPE_CHECKING, Any

from mjx_async.errors import ConfigError

if TYPE_CHECKING:
    import mujoco

    from mjx_async.robot import G1

_FEET = tuple(f"{side}_foot{i}_floor" for side in ("left", "right") for i in (1, 2, 3))
_HANDS_LEGS = (
    "left_hand_left_hip",
    "right_hand_right_hip",
    "left_hand_left_thigh",
    "right_hand_right_thigh",
)
_LEG_LEG = (
    "left_foot_right_foot",
    "left_foot_right_shin",
    "right_foot_left_shin",
    "left_shin_right_shin",
)

#: Contact sets by name: a tuple of pair names, or ``None`` for "keep every pair", or the
#: string ``"floor"`` for "every pair whose name ends in _floor".
CONTACT_SETS: dict[str, tuple[str, ...] | str | None] = {
    "feet": _FEET,
    "feet_hands": _FEET + _HANDS_LEGS,
    "feet_hands_legs": _FEET + _HANDS_LEGS + _LEG_LEG,
    "floor": "floor",
    "full": None,
}

#: Option values by name; resolved against ``mujoco`` enums only when a model is built, so
#: that configs (and ``--help``) never import mujoco.
_INTEGRATORS = ("euler", "implicit", "implicitfast")
_CONES = ("pyramidal", "elliptic")
_JACOBIANS = ("auto", "dense", "sparse")
_DISABLE_FLAGS = (
    "actuation", "autoreset", "clampctrl", "contact", "damper", "equality", "eulerdamp",
    "filterparent", "frictionloss", "gravity", "island", "limit", "midphase", "multiccd",
    "nativeccd", "refsafe", "sensor", "spring", "warmstart",
)  # fmt: skip
IMPLS: tuple[str, ...] = ("jax", "warp")
SIMULATORS: tuple[str, ...] = ("mjx", "c_mujoco")


@dataclasses.dataclass(frozen=True)
class PhysicsConfig:
    """One complete physics configuration (see the module docstring for each field)."""

    contacts: str = "full"
    solver_iterations: int = 5
    ls_iterations: int = 8
    timestep_s: float = 0.004
    integrator: str = "implicitfast"
    cone: str = "pyramidal"
    jacobian: str = "auto"
    disable: tuple[str, ...] = ("eulerdamp",)
    impl: str = "jax"
    simulator: str = "mjx"

    def __post_init__(self) -> None:
        def choice(field: str, value: str, options) -> None:
            if value not in options:
                raise ConfigError(
                    f"PhysicsConfig.{field} must be one of {tuple(options)}, got {value!r}"
                )

        choice("contacts", self.contacts, CONTACT_SETS)
        choice("integrator", self.integrator, _INTEGRATORS)
        choice("cone", self.cone, _CONES)
        choice("jacobian", self.jacobian, _JACOBIANS)
        choice("impl", self.impl, IMPLS)
        choice("simulator", self.simulator, SIMULATORS)
        for field in ("solver_iterations", "ls_iterations"):
            value = getattr(self, field)
            if not isinstance(value, int) or isinstance(value, bool) or not 1 <= value <= 100:
                raise ConfigError(
                    f"PhysicsConfig.{field} must be an int in [1, 100], got {value!r}"
                )
        if not isinstance(self.timestep_s, int | float) or not 1e-4 <= self.timestep_s <= 0.02:
            raise ConfigError(
                f"PhysicsConfig.timestep_s must be in [0.0001, 0.02] s, got {self.timestep_s!r}"
            )
        if not isinstance(self.disable, tuple) or any(
            f not in _DISABLE_FLAGS for f in self.disable
        ):
            raise ConfigError(
                f"PhysicsConfig.disable must be a tuple of flag names from "
                f"{sorted(_DISABLE_FLAGS)}, got {self.disable!r}"
            )


#: Named physics presets. ``faithful``: the Menagerie G1 MJX scene exactly as shipped.
#: ``fast``: the training default from the physics study (docs/log/benchmarks_2026-12.md).
PHYSICS_PRESETS: dict[str, PhysicsConfig] = {
    "faithful": PhysicsConfig(),
    "fast": PhysicsConfig(
        contacts="feet_hands_legs", solver_iterations=2, ls_iterations=4, timestep_s=0.005
    ),
}


def physics_preset(name: str) -> PhysicsConfig:
    """The preset ``name`` (``faithful`` / ``fast``)."""
    if name not in PHYSICS_PRESETS:
        raise ConfigError(f"unknown physics preset {name!r}; choose from {tuple(PHYSICS_PRESETS)}")
    return PHYSICS_PRESETS[name]


def contact_pair_names(contacts: str, all_pairs: tuple[str, ...]) -> tuple[str, ...]:
    """The pair names of ``all_pairs`` kept by the contact set ``contacts``.

    Raises:
      ConfigError: the set names a pair that the scene does not have.
    """
    chosen = CONTACT_SETS[contacts]
    if chosen is None:
        return all_pairs
    if chosen == "floor":
        return tuple(p for p in all_pairs if p.endswith("_floor"))
    missing = sorted(set(chosen) - set(all_pairs))
    if missing:
        raise ConfigError(f"contact set {contacts!r} names pairs the scene lacks: {missing}")
    return tuple(p for p in all_pairs if p in chosen)


def configure_spec(spec: mujoco.MjSpec, cfg: PhysicsConfig) -> mujoco.MjSpec:
    """Apply ``cfg`` to an editable G1 scene (in place; returned for chaining)."""
    all_pairs = tuple(p.name for p in spec.pairs)
    keep = set(contact_pair_names(cfg.contacts, all_pairs))
    for pair in list(spec.pairs):
        if pair.name not in keep:
            spec.delete(pair)
    import mujoco

    opt = spec.option
    opt.iterations = cfg.solver_iterations
    opt.ls_iterations = cfg.ls_iterations
    opt.timestep = float(cfg.timestep_s)
    opt.integrator = getattr(mujoco.mjtIntegrator, f"mjINT_{cfg.integrator.upper()}")
    opt.cone = getattr(mujoco.mjtCone, f"mjCONE_{cfg.cone.upper()}")
    opt.jacobian = getattr(mujoco.mjtJacobian, f"mjJAC_{cfg.jacobian.upper()}")
    flags = 0
    for name in cfg.disable:
        flags |= int(getattr(mujoco.mjtDisableBit, f"mjDSBL_{name.upper()}"))
    opt.disableflags = flags
    return spec


@functools.lru_cache(maxsize=16)
def _physics_model(asset_dir: str, cfg: PhysicsConfig) -> mujoco.MjModel:
    from mjx_async.robot import load_spec

    spec = configure_spec(load_spec(asset_dir), cfg)
    try:
        return spec.compile()
    except Exception as exc:
        raise ConfigError(f"cannot compile the G1 with {cfg}: {exc}") from exc


def physics_model(
    cfg: PhysicsConfig, asset_dir: str | os.PathLike[str] | None = None
) -> mujoco.MjModel:
    """The compiled G1 physics model of ``cfg`` (shared, cached: copy before editing)."""
    from mjx_async.robot import resolve_asset_dir

    return _physics_model(str(resolve_asset_dir(asset_dir)), cfg)


@functools.lru_cache(maxsize=16)
def _load_robot(asset_dir: str, cfg: PhysicsConfig) -> G1:
    from mjx_async.robot import robot_from_model

    return robot_from_model(_physics_model(asset_dir, cfg))


def load_robot(cfg: PhysicsConfig, asset_dir: str | os.PathLike[str] | None = None) -> G1:
    """The ``G1`` constants on the model of ``cfg`` (cached per configuration)."""
    from mjx_async.robot import resolve_asset_dir

    return _load_robot(str(resolve_asset_dir(asset_dir)), cfg)


def whole_ratio(period_s: float, step_s: float) -> int | None:
    """``period_s / step_s`` when it is a whole number >= 1 (to 1e-6), else ``None``."""
    ratio = period_s / step_s
    n = round(ratio)
    return n if n >= 1 and abs(ratio - n) <= 1e-6 * max(1.0, ratio) else None


def substeps(cfg: PhysicsConfig, control_dt_s: float) -> int:
    """Physics steps per control step.

    Raises:
      ConfigError: ``control_dt_s`` is not a whole multiple of ``cfg.timestep_s``.
    """
    n = whole_ratio(control_dt_s, cfg.timestep_s)
    if n is None:
        raise ConfigError(
            f"control period {control_dt_s} s is not a whole multiple of "
            f"PhysicsConfig.timestep_s={cfg.timestep_s}"
        )
    return n


def put_model(model: mujoco.MjModel, cfg: PhysicsConfig) -> Any:
    """``mjx.put_model`` with the configured backend.

    Raises:
      ConfigError: ``impl='warp'`` on a machine without MJX's Warp backend, or
        ``cone='elliptic'`` with frictionless (condim 1) contacts, which MJX's JAX
        backend does not implement.
    """
    import mujoco

    from mjx_async.jax_compat import install_cpu_cholesky
    from mjx_async.versions import import_mjx

    mjx = import_mjx()

    if cfg.impl == "jax" and model.opt.cone == mujoco.mjtCone.mjCONE_ELLIPTIC:
        colliding = (model.geom_contype != 0) | (model.geom_conaffinity != 0)
        condim = [int(c) for c in model.pair_dim] + [int(c) for c in model.geom_condim[colliding]]
        if 1 in condim:
            raise ConfigError(
                f"PhysicsConfig(cone='elliptic', contacts={cfg.contacts!r}): MJX's JAX "
                "backend has no elliptic cone for condim-1 (frictionless) contacts, which "
                "this contact set has; use cone='pyramidal' or contacts='feet'"
            )

    install_cpu_cholesky()  # jaxlib 0.10.x's batched CPU Cholesky can deadlock MJX
    try:
        return mjx.put_model(model, impl=cfg.impl)
    except (ImportError, RuntimeError, ValueError) as exc:
        if cfg.impl == "warp":
            raise ConfigError(
                "PhysicsConfig.impl='warp' needs MJX's Warp backend (the warp-lang and "
                f"mujoco-warp packages, an NVIDIA GPU); it is not usable here: {exc}"
            ) from exc
        raise
