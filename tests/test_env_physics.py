"""Physics presets: the models they build, their validation, and the light reset."""

from __future__ import annotations

import dataclasses

import jax
import jax.numpy as jnp
import mujoco
import numpy as np
import pytest

from mjx_async.envs import physics as phys
from mjx_async.envs.config import EnvConfig, student_config
from mjx_async.errors import ConfigError


@pytest.mark.parametrize(
    ("contacts", "npair"),
    [("feet", 6), ("feet_hands", 10), ("feet_hands_legs", 14), ("floor", 23), ("full", 49)],
)
def test_contact_sets_keep_the_named_pairs(contacts: str, npair: int) -> None:
    model = phys.physics_model(phys.PhysicsConfig(contacts=contacts))
    assert model.npair == npair
    names = {model.pair(i).name for i in range(model.npair)}
    assert {"left_foot1_floor", "right_foot3_floor"} <= names
    if contacts == "feet_hands_legs":
        assert {"left_hand_left_thigh", "left_shin_right_shin"} <= names
        assert "head_floor" not in names


def test_faithful_is_the_scene_as_shipped() -> None:
    from mjx_async.robot import load_physics_model

    shipped = load_physics_model()
    model = phys.physics_model(phys.physics_preset("faithful"))
    assert model.npair == shipped.npair == 49
    for field in ("timestep", "iterations", "ls_iterations", "integrator", "cone", "jacobian"):
        assert getattr(model.opt, field) == getattr(shipped.opt, field), field
    assert model.opt.disableflags == shipped.opt.disableflags
    np.testing.assert_array_equal(model.pair_friction, shipped.pair_friction)


def test_fast_preset_options_reach_the_model() -> None:
    cfg = phys.physics_preset("fast")
    model = phys.physics_model(cfg)
    assert model.opt.iterations == cfg.solver_iterations
    assert model.opt.ls_iterations == cfg.ls_iterations
    assert model.opt.timestep == pytest.approx(cfg.timestep_s)
    assert phys.substeps(cfg, 0.02) == round(0.02 / cfg.timestep_s)
    dense = phys.physics_model(dataclasses.replace(cfg, jacobian="dense", cone="elliptic"))
    assert dense.opt.jacobian == mujoco.mjtJacobian.mjJAC_DENSE
    assert dense.opt.cone == mujoco.mjtCone.mjCONE_ELLIPTIC
    flags = phys.physics_model(dataclasses.replace(cfg, disable=("eulerdamp", "filterparent")))
    want = mujoco.mjtDisableBit.mjDSBL_EULERDAMP | mujoco.mjtDisableBit.mjDSBL_FILTERPARENT
    assert flags.opt.disableflags == int(want)


def test_robot_constants_follow_the_preset() -> None:
    g1 = phys.load_robot(phys.physics_preset("fast"))
    assert g1.physics_dt_s == pytest.approx(phys.physics_preset("fast").timestep_s)
    assert g1.num_joints == 29
    assert g1 is phys.load_robot(phys.physics_preset("fast"))  # cached


@pytest.mark.parametrize(
    ("field", "value", "words"),
    [
        ("contacts", "hands", "contacts"),
        ("solver_iterations", 0, "solver_iterations"),
        ("ls_iterations", 2.5, "ls_iterations"),
        ("timestep_s", 0.5, "timestep_s"),
        ("integrator", "rk5", "integrator"),
        ("cone", "round", "cone"),
        ("jacobian", "banded", "jacobian"),
        ("disable", ("gravityy",), "disable"),
        ("impl", "cuda", "impl"),
    ],
)
def test_bad_values_name_the_field(field: str, value: object, words: str) -> None:
    with pytest.raises(ConfigError, match=f"PhysicsConfig.{words}"):
        phys.PhysicsConfig(**{field: value})


def test_unknown_preset_and_bad_substeps() -> None:
    with pytest.raises(ConfigError, match="unknown physics preset 'quick'"):
        phys.physics_preset("quick")
    with pytest.raises(ConfigError, match="whole multiple"):
        phys.substeps(phys.PhysicsConfig(timestep_s=0.003), 0.02)
    with pytest.raises(ConfigError, match=r"EnvConfig\.physics"):
        EnvConfig(physics="fast")  # type: ignore[arg-type]


def test_env_default_physics_is_the_fast_preset() -> None:
    assert student_config().physics == phys.physics_preset("fast")


def test_warp_backend_is_refused_clearly_when_missing() -> None:
    pytest.importorskip("mujoco.mjx")
    try:
        import warp  # noqa: F401

        pytest.skip("warp is installed here")
    except ImportError:
        pass
    cfg = phys.PhysicsConfig(impl="warp")
    with pytest.raises(ConfigError, match="impl='warp'"):
        phys.put_model(phys.physics_model(cfg), cfg)


@pytest.mark.parametrize("contacts", ["feet_hands_legs", "full"])
def test_elliptic_cone_with_frictionless_pairs_is_refused_clearly(contacts: str) -> None:
    """MJX's JAX backend raises a bare NotImplementedError deep in make_data for these;
    put_model names the option and the way out instead. Feet-only contacts work."""
    cfg = phys.PhysicsConfig(contacts=contacts, cone="elliptic")
    with pytest.raises(ConfigError, match=r"cone='elliptic'.*condim-1.*contacts='feet'"):
        phys.put_model(phys.physics_model(cfg), cfg)
    ok = phys.PhysicsConfig(contacts="feet", cone="elliptic")
    from mujoco import mjx

    mjx.make_data(phys.put_model(phys.physics_model(ok), ok))


def test_light_reset_matches_a_full_forward() -> None:
    """The reset skips collision + constraint solve: everything the env reads is equal."""
    from mujoco import mjx

    from mjx_async.envs.tracking import TrackingEnv
    from mjx_async.motion.bank import MotionBank
    from mjx_async.motion.procedural import generate_clip

    bank = MotionBank.from_clips([generate_clip("reach", 0, 1.5)])
    env = TrackingEnv(bank, student_config())
    light = jax.jit(lambda k: env.reset(k).data)(jax.random.PRNGKey(0))
    full = jax.jit(lambda d: mjx.forward(env.mjx_model, d))(light)
    a, b = env.robot_state(light), env.robot_state(full)
    for f in ("keypoint_pose_w", "body_pos_w", "body_linvel_w", "body_angvel_w", "foot_pos_w"):
        np.testing.assert_allclose(getattr(a, f), getattr(b, f), atol=1e-5, err_msg=f)
    np.testing.assert_allclose(a.joint_torque, b.joint_torque, atol=1e-3)
    assert jnp.all(jnp.isfinite(light.qpos))
