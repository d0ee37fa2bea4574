"""Lower-body naturalness metrics by hand (eval/lower_body.py), the OOD selection and split
on precomputed metrics (eval/ood_select.py), and one tiny real `mjx-async select-ood` run
whose lists the `ood` suite then evaluates."""

from __future__ import annotations

import csv
import json
import math
from pathlib import Path

import numpy as np
import pytest

from mjx_async.errors import ConfigError
from mjx_async.eval import lower_body as lb
from mjx_async.eval import ood_select as ood

POLICIES = Path(__file__).parents[1] / "docs/results/policies"

# ----------------------------------------------------------------------------- lower body


def test_stance_is_within_contact_height_of_the_lowest_valid_sole() -> None:
    z = np.array([[[0.10, 0.0], [0.11, 0.015], [0.125, 0.05], [0.0, 0.0]]])  # [1, 4, 2]
    valid = np.array([[True, True, True, False]])  # the last (lowest) step is not valid
    s = lb.stance_mask(z, valid)
    np.testing.assert_array_equal(
        s[0], [[True, True], [True, True], [False, False], [False, False]]
    )


def test_foot_roll_by_hand() -> None:
    a = np.radians(10.0)
    lat = np.zeros((1, 3, 2, 3))
    lat[..., 1] = 1.0  # flat feet
    lat[0, 1, 0] = [0.0, np.cos(a), np.sin(a)]  # left foot rolled 10 deg at step 1
    lat[0, 2, 1] = [0.0, np.cos(a), -np.sin(a)]  # right foot rolled the other way, swing
    stance = np.array([[[True, True], [True, True], [True, False]]])
    # stance entries: 0, 0, 10, 0, 0 -> mean 2 deg
    assert lb.foot_roll_deg(lat, stance)[0] == pytest.approx(2.0)
    assert math.isnan(lb.foot_roll_deg(lat, np.zeros_like(stance))[0])


def test_knee_valgus_by_hand_sign_medial_positive() -> None:
    hip = np.array([[[[0.0, 0.1, 1.0], [0.0, -0.1, 1.0]]]])  # [1, 1, 2, 3]
    ankle = np.array([[[[0.0, 0.1, 0.0], [0.0, -0.1, 0.0]]]])
    # left knee 2 cm toward the midline (-y), right knee 1 cm outward (-y as well)
    knee = np.array([[[[0.0, 0.08, 0.5], [0.0, -0.11, 0.5]]]])
    lateral = np.array([[[0.0, 1.0, 0.0]]])
    stance = np.ones((1, 1, 2), bool)
    got = lb.knee_valgus_cm(hip, knee, ankle, lateral, np.array([1.0, -1.0]), stance)
    assert got[0] == pytest.approx((2.0 - 1.0) / 2)
    only_left = stance.copy()
    only_left[..., 1] = False
    got = lb.knee_valgus_cm(hip, knee, ankle, lateral, np.array([1.0, -1.0]), only_left)
    assert got[0] == pytest.approx(2.0)
    # the pelvis turned by 180 deg: its lateral axis is -y, the medial side swaps with it
    turned = lb.knee_valgus_cm(hip, knee, ankle, -lateral, np.array([-1.0, 1.0]), stance)
    assert turned[0] == pytest.approx(0.5)


def test_foot_slip_by_hand() -> None:
    p = np.zeros((1, 4, 2, 3))
    p[0, :, 0, 0] = [0.0, 0.001, 0.002, 0.1]  # 1 mm per step, then a swing
    stance = np.array([[[True, True], [True, True], [True, True], [False, True]]])
    # left pairs (0,1), (1,2): 0.05 m/s each; right pairs 3 x 0 -> mean 0.1 / 5 = 0.02
    assert lb.foot_slip_mps(p, stance, 0.02)[0] == pytest.approx(0.02)


def test_min_joint_margin_by_hand() -> None:
    q = np.array([[[0.9, 0.0], [1.1, 0.0], [5.0, 0.0]]])
    rng = np.array([[-1.0, 1.0], [-0.5, 0.5]])
    valid = np.array([[True, True, False]])
    assert lb.min_joint_margin_rad(q, rng, valid)[0] == pytest.approx(-0.1)


def test_lower_body_frames_at_the_default_pose_are_symmetric() -> None:
    from mjx_async.robot import load_g1

    g1 = load_g1()
    root = np.array([[[0.0, 0.0, 0.79, 1.0, 0.0, 0.0, 0.0]]], np.float32)
    q = np.asarray(g1.default_joint_pos_rad, np.float32)[None, None]
    fr = lb.lower_body_frames(root, q, tuple(g1.joint_names))
    hip, knee, ankle = fr["hip"][0, 0], fr["knee"][0, 0], fr["ankle"][0, 0]
    for a in (hip, knee, ankle):  # left / right mirror images in y
        np.testing.assert_allclose(a[0] * [1, -1, 1], a[1], atol=1e-5)
    assert hip[0, 2] > knee[0, 2] > ankle[0, 2]
    np.testing.assert_allclose(fr["pelvis_lateral"][0, 0], [0.0, 1.0, 0.0], atol=1e-6)
    valgus = lb.knee_valgus_cm(
        fr["hip"],
        fr["knee"],
        fr["ankle"],
        fr["pelvis_lateral"],
        np.array([1.0, -1.0]),
        np.ones((1, 1, 2), bool),
    )
    assert abs(valgus[0]) < 5.0  # a few cm at most when standing


# ----------------------------------------------------------------------------- selection


def _pool() -> list[dict]:
    nan = float("nan")
    rows = []
    for i in range(30):
        fails = i % 5 == 0
        rows.append(
            {"clip": f"clip_{i:02d}", "success": not fails, "pos_1s_cm": nan if fails else float(i)}
        )
    return rows


def test_selection_takes_failures_and_large_errors_and_splits_two_to_one() -> None:
    cfg = ood.SelectionConfig(pos_1s_cm=20.0)
    sel = ood.select_ood(_pool(), cfg)
    failed = {f"clip_{i:02d}" for i in range(0, 30, 5)}
    large = {f"clip_{i:02d}" for i in range(21, 30) if i % 5}
    assert set(sel.ood1) | set(sel.ood2) == failed | large
    assert not set(sel.ood1) & set(sel.ood2)
    assert len(failed | large) == 6 + 8  # -> ood2 round(14 / 3) = 5, ood1 9
    assert (len(sel.ood1), len(sel.ood2)) == (9, 5)
    by = {r["clip"]: r for r in sel.rows}
    assert by["clip_05"]["reason"] == "failed" and by["clip_22"]["reason"].startswith("pos_1s")
    assert by["clip_19"]["selected"] is False and by["clip_21"]["selected"] is True
    at = ood.select_ood([{"clip": "x", "success": True, "pos_1s_cm": 20.0}], cfg)
    assert at.rows[0]["selected"] is False  # at the threshold, not above it
    assert list(by) == sorted(by)


def test_split_is_seeded_and_independent_of_the_pool_order() -> None:
    cfg = ood.SelectionConfig(pos_1s_cm=0.0, seed=3)
    a = ood.select_ood(_pool(), cfg)
    b = ood.select_ood(list(reversed(_pool())), cfg)
    assert (a.ood1, a.ood2) == (b.ood1, b.ood2)
    c = ood.select_ood(_pool(), ood.SelectionConfig(pos_1s_cm=0.0, seed=4))
    assert set(c.ood1) | set(c.ood2) == set(a.ood1) | set(a.ood2)
    assert c.ood2 != a.ood2  # another seed, another split


@pytest.mark.parametrize(
    "kwargs, match",
    [
        ({"pos_1s_cm": -1.0}, "pos-1s-cm"),
        ({"ood2_fraction": 1.0}, "ood2-fraction"),
        ({"seed": -2}, "seed"),
    ],
)
def test_bad_selection_options_are_refused(kwargs: dict, match: str) -> None:
    with pytest.raises(ConfigError, match=match):
        ood.SelectionConfig(**kwargs)


def test_a_pool_clip_named_twice_is_refused() -> None:
    rows = [{"clip": "a", "success": True, "pos_1s_cm": 1.0}] * 2
    with pytest.raises(ConfigError, match="'a' is in the pool twice"):
        ood.select_ood(rows, ood.SelectionConfig())


# ----------------------------------------------------------------------------- end to end


@pytest.fixture(scope="module")
def pool(tmp_path_factory: pytest.TempPathFactory) -> Path:
    from mjx_async.motion.clip import save_clip
    from mjx_async.motion.procedural import generate_clip

    folder = tmp_path_factory.mktemp("ood_pool")
    for i, kind in enumerate(("reach", "wave", "reach")):
        save_clip(generate_clip(kind, i, 1.0), folder / f"{kind}_{i:03d}.npz")
    return folder


def test_select_ood_end_to_end_then_the_ood_suite_runs_on_the_lists(
    pool: Path, tmp_path: Path, capsys
) -> None:
    """A real zero-shot evaluation of the ASYNC-3PT export on 3 one-second clips; with a
    0 cm threshold every clip is selected (2 ood1, 1 ood2); the lists and folders are
    written; a second run into the same folder is refused; the ood suite evaluates them."""
    from mjx_async.cli import main

    out = tmp_path / "lists"
    student = str(POLICIES / "student.npz")
    argv = ["select-ood", "--policy", student, "--motions", str(pool), "--out", str(out)]
    argv += ["--pos-1s-cm", "0", "--num-envs", "3"]
    assert main(argv) == 0
    doc = json.loads((out / "selection.json").read_text())
    assert doc["env"] == "async3pt" and doc["config"]["pos_1s_cm"] == 0.0
    assert len(doc["ood1"]) == 2 and len(doc["ood2"]) == 1
    assert sorted(doc["ood1"] + doc["ood2"]) == sorted(r["clip"] for r in doc["pool"])
    with open(out / "ood1.csv", newline="") as f:
        rows = list(csv.DictReader(f))
    assert [r["clip"] for r in rows] == doc["ood1"] and all(r["set"] == "ood1" for r in rows)
    assert all(r["reason"] for r in rows)
    assert json.loads((out / "ood2.json").read_text())["clips"][0]["clip"] == doc["ood2"][0]
    assert sorted(p.stem for p in (out / "ood1").glob("*.npz")) == doc["ood1"]
    # never overwritten
    assert main(argv) == 2
    assert "exists" in capsys.readouterr().err

    report = tmp_path / "report"
    ev = ["eval", "--suite", "ood", "--policy", f"async3pt={student}", "--out", str(report)]
    ev += ["--motions", f"ood1={out / 'ood1'}", "--motions", f"ood2={out / 'ood2'}"]
    ev += ["--num-envs", "3"]
    assert main(ev) == 0
    with open(report / "aggregate.csv", newline="") as f:
        agg = list(csv.DictReader(f))
    mine = [r for r in agg if r["method"] == "ASYNC-3PT zero-shot"]
    assert sorted(r["motion_set"] for r in mine) == ["ood1", "ood2"]
    assert all(r["status"] == "ok" for r in mine)
    for r in mine:
        ok = float(r["num_success"]) > 0
        for key in lb.LOWER_BODY_KEYS:  # beside the tracking columns, finite with successes
            assert key in r and (math.isfinite(float(r[key])) or not ok)
        assert not ok or -0.5 < float(r["joint_margin_min_rad"]) < 3.0
