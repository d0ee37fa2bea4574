"""The MPC's model and its own mink tasks: errors and Jacobians against finite differences."""

from __future__ import annotations

import mink
import mujoco
import numpy as np
import pytest

from mjx_async import geometry_np as se3np
from mjx_async.errors import ConfigError
from mjx_async.mpc.model import (
    BASE_NV,
    collision_pairs,
    full_qpos,
    home_upper_body,
    mpc_model,
    upper_body_limits,
)
from mjx_async.mpc.tasks import BaseHeightTask, TangentDampingTask
from mjx_async.robot import KEYPOINT_SITE_NAMES, ROOT_BODY, UPPER_BODY_JOINT_NAMES

EPS = 1e-6


def _random_qpos(rng: np.random.Generator) -> np.ndarray:
    lim = upper_body_limits()
    base = np.concatenate(
        [rng.normal(0.0, 0.3, 3), se3np.quat_exp(rng.normal(0.0, 0.5, 3))], axis=-1
    )
    return np.concatenate([base, rng.uniform(lim[:, 0], lim[:, 1])])


def _fd_jacobian(model, task, qpos: np.ndarray) -> np.ndarray:
    """Central differences of ``task.compute_error`` along every tangent direction."""
    cfg = mink.Configuration(model, qpos)
    cols = []
    for i in range(model.nv):
        errs = []
        for sign in (1.0, -1.0):
            dq = np.zeros(model.nv)
            dq[i] = sign * EPS
            cfg.update(_integrate(model, qpos, dq))
            errs.append(task.compute_error(cfg))
        cols.append((errs[0] - errs[1]) / (2 * EPS))
    return np.stack(cols, axis=-1)


def _integrate(model, qpos: np.ndarray, dq: np.ndarray) -> np.ndarray:
    q = qpos.copy()
    mujoco.mj_integratePos(model, q, dq, 1.0)
    return q


def test_mpc_model_is_base_plus_upper_body():
    model = mpc_model()
    assert (model.nq, model.nv) == (7 + 17, 6 + 17)
    assert tuple(model.joint(j).name for j in range(1, model.njnt)) == UPPER_BODY_JOINT_NAMES
    assert not any(
        "hip" in model.body(b).name or "knee" in model.body(b).name for b in range(model.nbody)
    )


def test_mpc_model_keypoints_match_the_full_model(g1):
    """Removing the legs changes no keypoint: FK agrees with the full physics model."""
    rng = np.random.default_rng(0)
    model = mpc_model()
    data = mujoco.MjData(model)
    full = mujoco.MjData(g1.model)
    for _ in range(5):
        q = _random_qpos(rng)
        data.qpos[:] = q
        mujoco.mj_kinematics(model, data)
        legs = rng.uniform(-0.3, 0.3, 12)
        full.qpos[:] = full_qpos(q[:7], q[7:], legs)
        mujoco.mj_kinematics(g1.model, full)
        for site in KEYPOINT_SITE_NAMES:
            a = model.site(site).id
            b = g1.model.site(site).id
            np.testing.assert_allclose(data.site_xpos[a], full.site_xpos[b], atol=1e-12)
            np.testing.assert_allclose(data.site_xmat[a], full.site_xmat[b], atol=1e-12)


def test_collision_pairs_are_the_named_forty():
    pairs = collision_pairs()
    assert len(pairs) == 40
    names = {g for pair in pairs for g in pair}
    assert {"torso_collision", "head_collision", "pelvis_collision"} <= names
    assert {"left_hand_collision", "right_hand_collision"} <= names
    assert not any("thigh" in g or "hip" in g for g in names)
    limit = mink.CollisionAvoidanceLimit(
        mpc_model(), [([a], [b]) for a, b in pairs], minimum_distance_from_collisions=0.01
    )
    assert len(limit.geom_id_pairs) == 40  # none dropped by mink's filters


@pytest.mark.parametrize("seed", range(4))
def test_base_height_task_error_and_jacobian_match_finite_differences(seed):
    rng = np.random.default_rng(seed)
    model = mpc_model()
    task = BaseHeightTask(model, ROOT_BODY, cost=2.0)
    up = rng.normal(size=3)
    task.set_target(float(rng.normal(0.0, 0.1)), up)
    q = _random_qpos(rng)
    cfg = mink.Configuration(model, q)
    expected = up / np.linalg.norm(up) @ q[:3] - task.target_height_m
    np.testing.assert_allclose(task.compute_error(cfg), [expected], atol=1e-12)
    jac = task.compute_jacobian(cfg)
    assert jac.shape == (1, model.nv)
    np.testing.assert_allclose(jac, _fd_jacobian(model, task, q), atol=1e-7)
    assert np.all(jac[0, BASE_NV:] == 0.0)  # joints do not move the base


def test_base_height_task_rejects_bad_values():
    model = mpc_model()
    with pytest.raises(ConfigError, match="cost"):
        BaseHeightTask(model, ROOT_BODY, cost=-1.0)
    with pytest.raises(ConfigError, match="body"):
        BaseHeightTask(model, "no_such_body", cost=1.0)
    task = BaseHeightTask(model, ROOT_BODY, cost=1.0)
    with pytest.raises(ConfigError, match="up"):
        task.set_target(0.0, np.zeros(3))
    with pytest.raises(ConfigError, match="height_m"):
        task.set_target(float("nan"))


def test_tangent_damping_task_is_a_diagonal_cost_on_every_dof():
    model = mpc_model()
    cost = np.linspace(0.1, 2.0, model.nv)
    task = TangentDampingTask(cost)
    cfg = mink.Configuration(model, _random_qpos(np.random.default_rng(1)))
    assert np.all(task.compute_error(cfg) == 0.0)
    H, c = task.compute_qp_objective(cfg)
    np.testing.assert_allclose(H, np.diag(cost**2))
    np.testing.assert_allclose(c, 0.0)
    # Unlike mink's DampingTask, the floating base is damped too.
    assert np.all(np.diag(H)[:BASE_NV] > 0.0)
    with pytest.raises(ConfigError, match="cost"):
        TangentDampingTask(-cost)


@pytest.mark.parametrize("site", KEYPOINT_SITE_NAMES)
def test_keypoint_frame_task_jacobian_matches_finite_differences(site):
    """mink's FrameTask on the reduced model's keypoint sites (free-joint conventions)."""
    rng = np.random.default_rng(7)
    model = mpc_model()
    q = _random_qpos(rng)
    task = mink.FrameTask(site, "site", 1.0, 1.0)
    target = np.concatenate([se3np.quat_exp(rng.normal(0, 0.2, 3)), rng.normal(0, 0.2, 3)])
    task.set_target(mink.SE3(wxyz_xyz=target))
    cfg = mink.Configuration(model, q)
    np.testing.assert_allclose(task.compute_jacobian(cfg), _fd_jacobian(model, task, q), atol=1e-5)


def test_home_upper_body_is_within_limits():
    lim = upper_body_limits()
    q = home_upper_body()
    assert q.shape == (17,)
    assert np.all(q >= lim[:, 0]) and np.all(q <= lim[:, 1])
