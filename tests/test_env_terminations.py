"""Termination terms against hand-computed states, and which env configs use them."""

from __future__ import annotations

from types import SimpleNamespace
from typing import NamedTuple

import jax.numpy as jnp
import numpy as np
import pytest

from mjx_async import geometry as geo
from mjx_async.envs import terminations
from mjx_async.envs.config import TerminationConfig, tracking_termination
from mjx_async.envs.registry import ENVS, get_config
from mjx_async.errors import ConfigError


def _state(robot_pos: list[float], ref_pos: list[float]) -> SimpleNamespace:
    robot = SimpleNamespace(root_pose_w=geo.se3(jnp.asarray(robot_pos), geo.quat_from_yaw(0.3)))
    ref = SimpleNamespace(root_pos_w=jnp.asarray(ref_pos))
    return SimpleNamespace(robot=robot, ref=ref)


@pytest.mark.parametrize(
    ("robot_pos", "ref_pos", "expected"),
    [
        ([0.0, 0.0, 0.78], [0.3, 0.39, 0.78], False),  # 0.492 m: inside
        ([0.0, 0.0, 0.78], [0.3, 0.41, 0.78], True),  # 0.508 m
        ([1.0, -2.0, 0.78], [1.0, -2.0, 0.20], False),  # height is anchor_height's business
        ([0.0, 0.0, 0.78], [-0.6, 0.0, 0.78], True),  # behind by 0.6 m (a robot that stood)
    ],
)
def test_anchor_xy_is_the_horizontal_pelvis_distance(
    robot_pos: list[float], ref_pos: list[float], expected: bool
) -> None:
    cfg = TerminationConfig()
    assert cfg.anchor_xy_error_m == 0.5
    assert bool(terminations.anchor_xy(_state(robot_pos, ref_pos), cfg)) is expected


def test_anchor_xy_threshold_is_configurable_and_checked() -> None:
    state = _state([0.0, 0.0, 0.78], [0.3, 0.4, 0.78])
    assert bool(terminations.anchor_xy(state, TerminationConfig(anchor_xy_error_m=0.49)))
    assert not bool(terminations.anchor_xy(state, TerminationConfig(anchor_xy_error_m=0.51)))
    with pytest.raises(ConfigError, match="anchor_xy_error_m"):
        TerminationConfig(anchor_xy_error_m=0.0)


@pytest.mark.parametrize("name", sorted(ENVS))
def test_every_training_env_ends_on_lag(name: str) -> None:
    """The teacher and every student env end an episode at 0.5 m of world lag: a student
    cannot see the lag (plans re-anchor on it), the teacher labelling it can."""
    assert get_config(name).termination == tracking_termination()
    assert tracking_termination().terms == (*TerminationConfig().terms, "anchor_xy")
    assert "anchor_xy" not in TerminationConfig().terms


def test_anchor_xy_is_or_ed_with_the_other_terms() -> None:
    # the OR of the active terms: only anchor_xy fires here
    state = _state([0.0, 0.0, 0.78], [1.0, 0.0, 0.78])
    full = SimpleNamespace(
        robot=SimpleNamespace(
            root_pose_w=state.robot.root_pose_w,
            projected_gravity_b=geo.projected_gravity(geo.quat_from_yaw(0.3)),
        ),
        ref=SimpleNamespace(root_pos_w=state.ref.root_pos_w, root_quat_w=geo.quat_from_yaw(0.3)),
    )
    only = TerminationConfig(terms=("anchor_height", "anchor_orientation"))
    assert not bool(terminations.terminated(full, only))
    both = TerminationConfig(terms=("anchor_height", "anchor_orientation", "anchor_xy"))
    assert bool(terminations.terminated(full, both))
    flags = terminations.term_flags(full, both)
    assert list(flags) == list(both.terms)  # each active term, in order
    assert [bool(v) for v in flags.values()] == [False, False, True]
    assert bool(terminations.any_flag(flags)) and not bool(terminations.any_flag({}))
    np.testing.assert_allclose(
        float(jnp.linalg.norm(full.ref.root_pos_w[:2] - full.robot.root_pose_w[:2])), 1.0
    )


def _upright_state(height_m: float, tilt_rad: float) -> SimpleNamespace:
    """A robot whose pelvis is at ``height_m``, rolled by ``tilt_rad`` (the reference is
    irrelevant to both terms, so it stands somewhere else entirely)."""
    quat = geo.quat_mul(
        geo.quat_from_yaw(1.1), geo.quat_from_axis_angle(jnp.asarray([1.0, 0.0, 0.0]), tilt_rad)
    )
    robot = SimpleNamespace(
        root_pose_w=geo.se3(jnp.asarray([3.0, -1.0, height_m]), quat),
        projected_gravity_b=geo.projected_gravity(quat),
    )
    ref = SimpleNamespace(
        root_pos_w=jnp.asarray([0.0, 0.0, 0.2]), root_quat_w=geo.quat_from_yaw(0.0)
    )
    return SimpleNamespace(robot=robot, ref=ref)


@pytest.mark.parametrize(
    ("height_m", "expected"), [(0.78, False), (0.351, False), (0.349, True), (0.05, True)]
)
def test_fallen_is_the_evaluation_failure(height_m: float, expected: bool) -> None:
    cfg = TerminationConfig()
    assert cfg.fall_height_m == 0.35
    assert bool(terminations.fallen(_upright_state(height_m, 0.0), cfg)) is expected


@pytest.mark.parametrize(
    ("tilt_deg", "expected"),
    [(0.0, False), (59.0, False), (73.0, False), (75.0, True), (90.0, True)],
)
def test_tilt_is_measured_from_upright_not_from_the_reference(
    tilt_deg: float, expected: bool
) -> None:
    """|g - (0, 0, -1)| = 2 sin(theta / 2): 1.2 at 73.7 deg; the reference's own lean
    (here 0) and the yaw (1.1 rad) play no part."""
    cfg = TerminationConfig()
    state = _upright_state(0.78, np.radians(tilt_deg))
    got = float(jnp.linalg.norm(state.robot.projected_gravity_b - jnp.asarray([0.0, 0.0, -1.0])))
    np.testing.assert_allclose(got, 2.0 * np.sin(np.radians(tilt_deg) / 2.0), atol=1e-6)
    assert bool(terminations.tilt(state, cfg)) is expected
    assert bool(terminations.tilt(state, TerminationConfig(tilt_error=0.1))) is (tilt_deg > 5.8)
    with pytest.raises(ConfigError, match="tilt_error"):
        TerminationConfig(tilt_error=0.0)


def test_fallen_and_tilt_are_named_terms() -> None:
    cfg = TerminationConfig(terms=("fallen", "tilt"))
    flags = terminations.term_flags(_upright_state(0.78, 0.0), cfg)
    assert list(flags) == ["fallen", "tilt"]
    assert not bool(terminations.terminated(_upright_state(0.78, 0.0), cfg))
    assert bool(terminations.terminated(_upright_state(0.78, np.radians(80.0)), cfg))
    assert bool(terminations.terminated(_upright_state(0.2, 0.0), cfg))


class _Robot(NamedTuple):  # a pytree, as RobotState is
    root_pose_w: jnp.ndarray
    joint_vel: jnp.ndarray


def _robot_with(joint_vel: np.ndarray, height_m: float = 0.78) -> SimpleNamespace:
    root = geo.se3(jnp.asarray([0.0, 0.0, height_m]), geo.quat_from_yaw(0.0))
    return SimpleNamespace(robot=_Robot(root, jnp.asarray(joint_vel, jnp.float32)))


@pytest.mark.parametrize(
    ("speed_rad_s", "expected"),
    [(0.0, False), (-35.0, False), (99.0, False), (101.0, True), (-4.0e3, True)],
)
def test_nan_state_catches_a_finite_blow_up(speed_rad_s: float, expected: bool) -> None:
    """One joint (the 12th) at the given speed, the other 28 at rest: beyond
    ``max_joint_speed_rad_s`` (100) either way the state counts as blown up."""
    cfg = TerminationConfig()
    assert cfg.max_joint_speed_rad_s == 100.0
    qd = np.zeros(29)
    qd[11] = speed_rad_s
    assert bool(terminations.nan_state(_robot_with(qd), cfg)) is expected
    assert (
        bool(terminations.nan_state(_robot_with(qd), TerminationConfig(max_joint_speed_rad_s=2e4)))
        is False
    )


def test_nan_state_catches_non_finite_values_and_checks_its_threshold() -> None:
    cfg = TerminationConfig()
    assert not bool(terminations.nan_state(_robot_with(np.zeros(29)), cfg))
    assert bool(terminations.nan_state(_robot_with(np.zeros(29), height_m=np.nan), cfg))
    qd = np.zeros(29)
    qd[0] = np.inf
    assert bool(terminations.nan_state(_robot_with(qd), cfg))
    for bad in (0.0, -5.0, float("nan")):
        with pytest.raises(ConfigError, match="max_joint_speed_rad_s"):
            TerminationConfig(max_joint_speed_rad_s=bad)
