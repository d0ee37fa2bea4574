"""The asynchronous plan cache: frames (eqs. 1-3), time index, u_t interpolation, drops."""

from __future__ import annotations

import math

import jax.numpy as jnp
import numpy as np
import pytest

from mjx_async import geometry as geo
from mjx_async import planner
from mjx_async.envs import plan_cache as pc

H = 20
DT = 0.02
NU = 20.0


def _pose(pos, yaw=0.0):
    return np.asarray(geo.se3(jnp.asarray(pos, jnp.float32), geo.quat_from_yaw(yaw)))


@pytest.fixture()
def scene():
    """Reference at the origin; robot base 1 m ahead in x, turned 90 deg about z.

    Reference keypoints move +0.1 m in world x per waypoint; the robot's left hand sits
    0.05 m further out (y) in its base frame than the reference's.
    """
    kp_local = np.stack([_pose([0.0, 0.0, 0.5]), _pose([0.3, 0.2, 0.1]), _pose([0.3, -0.2, 0.1])])
    ref_root = _pose([0.0, 0.0, 0.8])
    ref_kp_tk = np.asarray(geo.se3_compose(ref_root[None], kp_local))
    ref_future = np.stack([ref_kp_tk + np.r_[0.1 * i, 0, 0, 0, 0, 0, 0] for i in range(H)])
    robot_root = _pose([1.0, 0.0, 0.75], math.pi / 2)
    robot_kp_b = kp_local.copy()
    robot_kp_b[1, 1] += 0.05
    robot_kp_w = geo.se3_compose(jnp.asarray(robot_root)[None], robot_kp_b)
    cache = pc.update_cache(ref_future, ref_kp_tk, ref_root, robot_root, robot_kp_w, 50)
    return cache, robot_root, robot_kp_b


def test_update_cache_frames(scene) -> None:
    cache, robot_root, robot_kp_b = scene
    assert cache.plan_bk.shape == (H, 3, 7)
    assert cache.plan_error.shape == (3, 6)
    assert bool(cache.valid)
    assert int(cache.steps_since_update) == 0 and int(cache.steps_to_next_update) == 50
    # waypoint 0 = the robot's own keypoints in b_tk (eq. 1)
    np.testing.assert_allclose(np.asarray(cache.plan_bk[0]), robot_kp_b, atol=1e-6)
    # waypoint i = robot keypoint + the reference's relative motion (identity rotations)
    for i in (1, 7, H - 1):
        expect = robot_kp_b[:, :3] + np.array([0.1 * i, 0.0, 0.0])
        np.testing.assert_allclose(np.asarray(cache.plan_bk[i, :, :3]), expect, atol=1e-5)
    # Delta T_k: only the left hand differs, by 0.05 m in y, in its own frame
    expect_err = np.zeros((3, 6))
    expect_err[1, 1] = 0.05
    np.testing.assert_allclose(np.asarray(cache.plan_error), expect_err, atol=1e-6)
    np.testing.assert_allclose(np.asarray(cache.base_pose_w), robot_root, atol=1e-7)
    # pseudo-global frame: root position and heading only
    np.testing.assert_allclose(np.asarray(cache.frame_pg_w[:3]), [1.0, 0.0, 0.75], atol=1e-7)
    assert float(geo.yaw_from_quat(cache.frame_pg_w[3:])) == pytest.approx(math.pi / 2, abs=1e-6)


def test_advance_index_and_interpolation_at_u_t(scene) -> None:
    cache, _, robot_kp_b = scene
    for _ in range(3):
        cache = pc.advance_cache(cache)
    assert int(cache.steps_since_update) == 3 and int(cache.steps_to_next_update) == 47
    # i_hat = floor(3 * 0.02 / 0.05) = 1; u_t = 3 * 0.02 * 20 = 1.2
    assert int(planner.time_index(cache.steps_since_update, DT, 1 / NU, H)) == 1
    ref = pc.cached_reference(cache, DT, NU)
    expect = robot_kp_b[:, :3] + np.array([0.12, 0.0, 0.0])
    np.testing.assert_allclose(np.asarray(ref[:, :3]), expect, atol=1e-5)


def test_due_update_replaces_the_plan(scene) -> None:
    cache, _, _ = scene
    fresh = cache.replace(plan_bk=cache.plan_bk + 1.0, steps_to_next_update=jnp.asarray(50))
    not_due = pc.advance_cache(cache)
    out = pc.planner_tick(not_due, fresh, dropped=False)
    np.testing.assert_array_equal(np.asarray(out.plan_bk), np.asarray(cache.plan_bk))
    due = cache.replace(steps_to_next_update=jnp.asarray(1, jnp.int32))
    out = pc.planner_tick(pc.advance_cache(due), fresh, dropped=False)
    np.testing.assert_array_equal(np.asarray(out.plan_bk), np.asarray(fresh.plan_bk))
    assert int(out.steps_since_update) == 0


def test_dropped_update_keeps_the_stale_plan_and_saturates(scene) -> None:
    cache, _, _ = scene
    fresh = cache.replace(plan_bk=cache.plan_bk + 1.0, steps_to_next_update=jnp.asarray(50))
    c = cache.replace(steps_to_next_update=jnp.asarray(1, jnp.int32))
    c = pc.planner_tick(pc.advance_cache(c), fresh, dropped=True)
    np.testing.assert_array_equal(np.asarray(c.plan_bk), np.asarray(cache.plan_bk))
    assert int(c.steps_since_update) == 1  # keeps counting from the old t_k
    assert int(c.steps_to_next_update) == 50  # the next update is rescheduled
    for _ in range(99):
        c = pc.advance_cache(c)
    assert int(c.steps_since_update) == 100
    assert int(planner.time_index(c.steps_since_update, DT, 1 / NU, H)) == H - 1
    ref = pc.cached_reference(c, DT, NU)  # u_t clipped at H - 1: the last waypoint
    np.testing.assert_allclose(np.asarray(ref), np.asarray(cache.plan_bk[H - 1]), atol=1e-6)


def test_frame_drift_and_empty_cache(scene) -> None:
    cache, robot_root, _ = scene
    drift = pc.frame_drift(cache, robot_root)
    np.testing.assert_allclose(np.asarray(drift), np.asarray(geo.se3_identity()), atol=1e-6)
    moved = geo.se3_compose(robot_root, _pose([0.2, 0.0, 0.0], 0.1))
    np.testing.assert_allclose(
        np.asarray(pc.frame_drift(cache, moved)), _pose([0.2, 0.0, 0.0], 0.1), atol=1e-6
    )
    empty = pc.empty_cache(H)
    assert not bool(empty.valid) and empty.plan_bk.shape == (H, 3, 7)


def test_interval_steps_jitter() -> None:
    import jax

    keys = jax.random.split(jax.random.PRNGKey(0), 200)
    n = np.array([int(pc.interval_steps(k, 50, 5.0, synchronous=False)) for k in keys[:50]])
    assert n.min() >= 45 and n.max() <= 55 and len(set(n.tolist())) > 3
    assert int(pc.interval_steps(keys[0], 50, 5.0, synchronous=True)) == 50
    assert int(pc.interval_steps(keys[0], 1, 5.0, synchronous=False)) >= 1
