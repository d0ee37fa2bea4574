"""Paper metrics (eval/metrics.py) against hand-computed values."""

from __future__ import annotations

import numpy as np
import pytest

from mjx_async.eval import metrics as mt


def _batch(**kw: object) -> mt.RolloutBatch:
    """Two rollouts x 4 steps; rollout 1 falls and has huge errors."""
    n, t = 2, 4
    base: dict[str, object] = dict(
        fallen=np.array([[0, 0, 0, 0], [0, 0, 1, 1]], bool),
        # intervals of rollout 0: {0, 1, 2}, {3}
        steps_since_update=np.array([[0, 1, 2, 0], [0, 1, 2, 3]]),
        # rollout 0 errors (m): 0.01, 0.02, 0.03 | 0.10 -> intervals 0.02, 0.10 -> 6 cm
        planning_pos_err_m=np.array([[0.01, 0.02, 0.03, 0.10], [9.0, 9.0, 9.0, 9.0]]),
        planning_rot_err_rad=np.array([[0.0, np.pi / 2, np.pi / 4, np.pi], [5.0] * 4]),
        local_pos_err_m=np.array([[0.01, 0.02, 0.03, 0.10], [7.0] * 4]),
        local_rot_err_rad=np.array([[0.0, np.pi / 2, np.pi / 4, np.pi], [3.0] * 4]),
        joint_limit_margin=np.array([[0.1, 0.2, 0.3, 0.4], [-5.0] * 4]),
        clip_idx=np.array([0, 1]),
    )
    assert np.asarray(base["fallen"]).shape == (n, t)
    base.update(kw)
    return mt.RolloutBatch(**base)  # type: ignore[arg-type]


def test_success_and_padding():
    f = np.array([[0, 0, 1], [0, 0, 0]], bool)
    np.testing.assert_array_equal(mt.success(f), [False, True])
    v = np.array([[1, 1, 0], [1, 1, 1]], bool)
    np.testing.assert_array_equal(mt.success(f, v), [True, True])


def test_interval_ids_and_means():
    ids = mt.interval_ids(np.array([[0, 1, 2, 0, 1, 0]]), np.ones((1, 6), bool))
    np.testing.assert_array_equal(ids, [[0, 0, 0, 1, 1, 2]])
    # A stale (dropped-update) plan keeps counting: one interval.
    ids = mt.interval_ids(np.array([[3, 4, 5]]), np.ones((1, 3), bool))
    np.testing.assert_array_equal(ids, [[0, 0, 0]])
    err = np.array([[1.0, 3.0, 10.0]])
    ssu = np.array([[0, 1, 0]])
    v = np.ones((1, 3), bool)
    np.testing.assert_allclose(mt.interval_mean(err, ssu, v), [6.0])
    np.testing.assert_allclose(mt.step_mean(err, v), [14.0 / 3.0])
    # Per-keypoint input is averaged over keypoints first.
    err_k = np.array([[[0.0, 2.0], [2.0, 4.0], [10.0, 10.0]]])
    np.testing.assert_allclose(mt.interval_mean(err_k, ssu, v), [6.0])
    # Padding is ignored.
    np.testing.assert_allclose(mt.step_mean([[1.0, 3.0, 100.0]], [[1, 1, 0]]), [2.0])


def test_joint_limit_margin_by_hand():
    rng = np.array([[-1.0, 1.0], [-1.0, 1.0], [-1.0, 1.0]])
    # m = [0.5, 0.25, -0.1]; 5th pct (linear): -0.1 + 0.1 * 0.35 = -0.065
    q = np.array([0.0, 0.5, 1.2])
    np.testing.assert_allclose(mt.joint_limit_margin_frames(q, rng), -0.065)
    # Asymmetric ranges: limits [0, 2], [0, 4], [-1, 3]; q = [0.5, 1, 2.5]
    # m = [0.25, 0.25, 0.125] -> sorted [0.125, 0.25, 0.25] -> 0.125 + 0.1 * 0.125
    rng2 = np.array([[0.0, 2.0], [0.0, 4.0], [-1.0, 3.0]])
    np.testing.assert_allclose(
        mt.joint_limit_margin_frames(np.array([0.5, 1.0, 2.5]), rng2), 0.1375
    )
    # From joint positions: two frames averaged -> (-0.065 + 0.1375) / 2 ... with same ranges
    b = _batch(
        joint_limit_margin=None,
        joint_pos_rad=np.array(
            [[[0.0, 0.5, 1.2], [0.0, 0.5, 1.2], [0.0, 0.0, 0.0], [0.0, 0.0, 0.0]]] * 2
        ),
        joint_range_rad=rng,
    )
    r = mt.evaluate_rollouts(b)
    # frames: -0.065, -0.065, 0.5, 0.5 -> 0.2175
    np.testing.assert_allclose(r.joint_limit_margin, [0.2175, 0.2175])


def test_evaluate_by_hand():
    r = mt.evaluate_rollouts(_batch())
    np.testing.assert_array_equal(r.success, [True, False])
    np.testing.assert_allclose(r.pos_1s_cm[0], 6.0)
    # rot: interval 1 mean (0 + 90 + 45) / 3 = 45 deg, interval 2: 180 -> 112.5
    np.testing.assert_allclose(r.rot_1s_deg[0], 112.5)
    np.testing.assert_allclose(r.pos_loc_cm[0], 4.0)  # (1 + 2 + 3 + 10) / 4
    np.testing.assert_allclose(r.rot_loc_deg[0], (0 + 90 + 45 + 180) / 4)
    np.testing.assert_allclose(r.joint_limit_margin[0], 0.25)
    assert np.isnan(r.linvel_1s).all()  # velocity inputs not given
    agg = mt.aggregate(r)
    # The failed rollout's huge errors do not move the averages.
    assert agg["success_rate"] == 0.5
    assert agg["num_rollouts"] == 2 and agg["num_success"] == 1
    np.testing.assert_allclose(agg["pos_1s_cm"], 6.0)
    np.testing.assert_allclose(agg["rot_1s_deg"], 112.5)
    np.testing.assert_allclose(agg["pos_loc_cm"], 4.0)
    np.testing.assert_allclose(agg["joint_limit_margin"], 0.25)


def test_velocity_metrics():
    lin = np.array([[1.0, 1.0, 1.0, 4.0], [50.0] * 4])  # intervals 1, 4 -> 2.5; steps -> 1.75
    ang = np.array([[[0.0, 2.0]] * 3 + [[2.0, 2.0]], [[50.0, 50.0]] * 4])  # [N, T, K]
    r = mt.evaluate_rollouts(
        _batch(
            planning_linvel_err=lin,
            local_linvel_err=lin,
            planning_angvel_err=ang,
            local_angvel_err=ang,
        )
    )
    agg = mt.aggregate(r)
    np.testing.assert_allclose(agg["linvel_1s"], 2.5)
    np.testing.assert_allclose(agg["linvel_loc"], 1.75)
    np.testing.assert_allclose(agg["angvel_1s"], 1.5)  # intervals 1, 2
    np.testing.assert_allclose(agg["angvel_loc"], 1.25)


def test_all_failed_gives_nan_errors_and_zero_success():
    agg = mt.evaluate(_batch(fallen=np.ones((2, 4), bool)))
    assert agg["success_rate"] == 0.0
    assert np.isnan(agg["pos_1s_cm"])


def test_per_clip_table():
    r = mt.evaluate_rollouts(_batch(clip_idx=np.array([3, 3])))
    rows = mt.per_clip_table(r, {3: "walk"})
    assert len(rows) == 1 and rows[0]["clip"] == "walk" and rows[0]["success_rate"] == 0.5
    rows = mt.per_clip_table(mt.evaluate_rollouts(_batch()), ["a", "b"])
    assert [row["clip"] for row in rows] == ["a", "b"]
    assert rows[0]["success_rate"] == 1.0 and rows[1]["success_rate"] == 0.0
    np.testing.assert_allclose(rows[0]["pos_1s_cm"], 6.0)
    assert np.isnan(rows[1]["pos_1s_cm"])


def test_nan_on_padding_is_ignored_but_on_valid_steps_rejected():
    err = np.array([[0.01, 0.02, 0.03, np.nan], [9.0] * 4])
    valid = np.array([[1, 1, 1, 0], [1, 1, 1, 1]], bool)
    r = mt.evaluate_rollouts(_batch(planning_pos_err_m=err, valid=valid))
    np.testing.assert_allclose(r.pos_1s_cm[0], 2.0)
    with pytest.raises(mt.MetricsError, match="planning_pos_err_m: NaN"):
        _batch(planning_pos_err_m=err)


@pytest.mark.parametrize(
    "kw, match",
    [
        (dict(planning_pos_err_m=np.zeros((2, 3))), "planning_pos_err_m: expected shape"),
        (dict(steps_since_update=np.zeros((2, 5))), "steps_since_update"),
        (dict(fallen=np.zeros(4, bool)), "fallen"),
        (dict(valid=np.zeros((2, 4), bool)), "no valid step"),
        (dict(clip_idx=np.zeros(3)), "clip_idx"),
        (dict(joint_limit_margin=None), "joint_pos_rad or joint_limit_margin"),
        (
            dict(joint_limit_margin=None, joint_pos_rad=np.zeros((2, 4, 3))),
            "joint_range_rad: required",
        ),
        (
            dict(
                joint_limit_margin=None,
                joint_pos_rad=np.zeros((2, 4, 3)),
                joint_range_rad=np.zeros((2, 2)),
            ),
            "joint_range_rad: expected shape",
        ),
        (
            dict(
                joint_limit_margin=None,
                joint_pos_rad=np.zeros((2, 4, 3)),
                joint_range_rad=np.array([[1.0, -1.0]] * 3),
            ),
            "upper limit",
        ),
        (dict(local_rot_err_rad=np.full((2, 4), np.inf)), "local_rot_err_rad: NaN"),
    ],
)
def test_bad_input(kw, match):
    with pytest.raises(mt.MetricsError, match=match):
        _batch(**kw)


def test_wilson_interval_by_hand_and_at_the_edges() -> None:
    # 8 of 21, by hand: p = 0.381, z = 1.96
    p, n, z = 8 / 21, 21, 1.96
    centre = (p + z * z / (2 * n)) / (1 + z * z / n)
    half = z * np.sqrt(p * (1 - p) / n + z * z / (4 * n * n)) / (1 + z * z / n)
    lo, hi = mt.wilson_interval(8, 21)
    assert lo == pytest.approx(centre - half) and hi == pytest.approx(centre + half)
    assert lo == pytest.approx(0.2076, abs=1e-3) and hi == pytest.approx(0.5912, abs=1e-3)
    lo, hi = mt.wilson_interval(0, 11)
    assert lo == pytest.approx(0.0, abs=1e-12) and 0.25 < hi < 0.26
    lo, hi = mt.wilson_interval(120, 120)
    assert hi == pytest.approx(1.0, abs=1e-12) and 0.96 < lo < 0.97
    assert all(np.isnan(mt.wilson_interval(0, 0)))
    with pytest.raises(mt.MetricsError, match="3 of 2"):
        mt.wilson_interval(3, 2)
