"""The procedural motion generator: plausibility of every kind, determinism, walking and
squatting behave as planned, the checker catches planted violations, and the default set
writes, resumes and describes itself."""

from __future__ import annotations

import itertools
import json

import mujoco
import numpy as np
import pytest

from mjx_async.errors import ConfigError
from mjx_async.motion.clip import MotionClip, load_clip
from mjx_async.motion.procedural import (
    DEFAULT_DURATION_RANGE_S,
    MOTION_KINDS,
    check_clip_plausibility,
    default_plan,
    generate_clip,
    generate_default_set,
    plausibility_stats,
)
from mjx_async.robot import FOOT_SITE_NAMES, JOINT_NAMES

SHORT_S = 4.0


@pytest.fixture(scope="module")
def short_clips() -> dict[str, MotionClip]:
    return {kind: generate_clip(kind, seed=3, duration_s=SHORT_S) for kind in MOTION_KINDS}


def _feet_w(g1, clip: MotionClip) -> np.ndarray:
    """[T, 2, 3] foot sole site positions by C forward kinematics."""
    m = g1.model
    d = mujoco.MjData(m)
    ids = [m.site(s).id for s in FOOT_SITE_NAMES]
    out = np.empty((clip.num_frames, 2, 3))
    for k, q in enumerate(clip.qpos):
        d.qpos[:] = q
        mujoco.mj_kinematics(m, d)
        out[k] = d.site_xpos[ids]
    return out


def _yaw(quat_wxyz: np.ndarray) -> np.ndarray:
    w, x, y, z = np.moveaxis(quat_wxyz, -1, 0)
    return np.arctan2(2 * (w * z + x * y), 1 - 2 * (y * y + z * z))


def _swing_sides(feet_w: np.ndarray, lift_m: float = 0.01) -> list[int]:
    """Feet (0 left, 1 right) in the order their swings start (height above ``lift_m``)."""
    starts = []
    for side in range(2):
        up = feet_w[:, side, 2] > lift_m
        rising = np.nonzero(up[1:] & ~up[:-1])[0] + 1
        starts += [(int(k), side) for k in rising]
    return [side for _, side in sorted(starts)]


# ----------------------------------------------------------------------------------------
# Every kind
# ----------------------------------------------------------------------------------------


@pytest.mark.parametrize("kind", MOTION_KINDS)
def test_every_kind_gives_a_plausible_clip(kind: str, short_clips: dict[str, MotionClip]) -> None:
    clip = short_clips[kind]
    assert check_clip_plausibility(clip) == []
    assert clip.fps == 50.0
    assert clip.num_frames == round(SHORT_S * 50) + 1
    assert clip.joint_pos.shape == (clip.num_frames, len(JOINT_NAMES))
    assert clip.source == f"procedural:{kind}"
    assert clip.name == f"{kind}_003"
    assert clip.metadata["kind"] == kind
    assert clip.metadata["seed"] == "3"
    assert isinstance(json.loads(clip.metadata["params"]), dict)
    # It actually moves: some joint travels, and the start is at rest (no first-frame jump).
    assert np.ptp(clip.joint_pos, axis=0).max() > 0.2
    speed0 = np.abs(clip.joint_pos[1] - clip.joint_pos[0]) * clip.fps
    assert speed0.max() < 1.0


def test_stats_are_tight_on_a_walk(short_clips: dict[str, MotionClip]) -> None:
    stats = plausibility_stats(short_clips["walk_straight"])
    assert stats.max_slip_m < 0.003
    assert stats.max_floor_penetration_m < 0.002
    assert stats.max_self_penetration_m == 0.0
    assert stats.max_joint_excess_rad == 0.0
    assert stats.max_joint_speed_rad_s < 10.0


def test_same_seed_same_clip_and_different_seed_different_clip() -> None:
    a = generate_clip("reach", seed=11, duration_s=2.0)
    generate_clip("carry", seed=5, duration_s=2.0)  # the shared IK must not carry state over
    b = generate_clip("reach", seed=11, duration_s=2.0)
    c = generate_clip("reach", seed=12, duration_s=2.0)
    np.testing.assert_array_equal(a.qpos, b.qpos)
    assert a.metadata == b.metadata
    assert np.abs(a.qpos - c.qpos).max() > 0.05
    # duration_s=None draws the duration from the seed.
    d = generate_clip("wave", seed=1)
    lo, hi = DEFAULT_DURATION_RANGE_S
    assert lo <= d.duration_s <= hi
    assert generate_clip("wave", seed=1).duration_s == d.duration_s


def test_bad_arguments_are_rejected() -> None:
    with pytest.raises(ConfigError, match="unknown procedural motion kind"):
        generate_clip("moonwalk", 0, 2.0)
    with pytest.raises(ConfigError, match="duration_s"):
        generate_clip("walk_straight", 0, 1.5)
    with pytest.raises(ConfigError, match="duration_s"):
        generate_clip("reach", 0, 0.5)


# ----------------------------------------------------------------------------------------
# Walking, turning, squatting
# ----------------------------------------------------------------------------------------


@pytest.fixture(scope="module")
def walks() -> dict[str, MotionClip]:
    kinds = ("walk_straight", "walk_backward", "walk_sideways", "walk_curved", "turn_in_place")
    return {k: generate_clip(k, seed=21, duration_s=6.0) for k in kinds}


@pytest.mark.parametrize(
    "kind", ["walk_straight", "walk_backward", "walk_sideways", "walk_curved", "turn_in_place"]
)
def test_walk_follows_its_footstep_plan(g1, kind: str, walks: dict[str, MotionClip]) -> None:
    clip = walks[kind]
    gait = json.loads(clip.metadata["params"])["gait"]
    steps = gait["footsteps"]
    assert len(steps) >= 4
    feet = _feet_w(g1, clip)
    # Every foot lands where the plan puts it (within 1 cm), at the planned time.
    for side, x, y, _yaw_rad, _t_lift, t_land in steps:
        k = min(round(t_land * clip.fps) + 1, clip.num_frames - 1)
        assert np.linalg.norm(feet[k, side, :2] - [x, y]) < 0.01
        assert abs(feet[k, side, 2]) < 0.005
    # The feet alternate, one swing per planned step, in the planned order.
    sides = _swing_sides(feet)
    assert sides == [s[0] for s in steps]
    assert all(a != b for a, b in itertools.pairwise(sides))
    # The pelvis ends over the final feet.
    final_mid = np.asarray(gait["final_mid_feet_xy"])
    assert np.linalg.norm(clip.root_pos_w[-1, :2] - final_mid) < 0.05
    travel = clip.root_pos_w[-1, :2] - clip.root_pos_w[0, :2]
    vy = gait["command"][1]
    if kind == "walk_straight":
        assert travel[0] > 0.3
    elif kind == "walk_backward":
        assert travel[0] < -0.15
    elif kind == "walk_sideways":
        assert np.sign(travel[1]) == np.sign(vy)
        assert abs(travel[1]) > 0.1
    elif kind == "walk_curved":
        assert np.linalg.norm(travel) > 0.3
        assert abs(gait["final_yaw_rad"]) > 0.1
    else:  # turning in place: the heading changes, the pelvis stays put
        assert np.linalg.norm(travel) < 0.1
        assert abs(gait["final_yaw_rad"]) > 0.5
    # The pelvis ends facing the way the final feet do.
    dyaw = np.angle(np.exp(1j * (_yaw(clip.root_quat_w[-1]) - gait["final_yaw_rad"])))
    assert abs(dyaw) < 0.1


def test_squat_changes_pelvis_height() -> None:
    clip = generate_clip("squat", seed=4, duration_s=5.0)
    z = clip.root_pos_w[:, 2]
    depths = json.loads(clip.metadata["params"])["depths_m"]
    assert z[0] > 0.72
    assert z.max() - z.min() > 0.08
    assert z.min() < max(depths) + 0.03
    assert check_clip_plausibility(clip) == []


# ----------------------------------------------------------------------------------------
# The checker catches planted violations
# ----------------------------------------------------------------------------------------


@pytest.fixture(scope="module")
def standing(short_clips: dict[str, MotionClip]) -> MotionClip:
    return short_clips["wave"]


def _replace(clip: MotionClip, **arrays: np.ndarray) -> MotionClip:
    return clip.replace(name="planted", **arrays)


def test_checker_passes_the_untouched_clip(standing: MotionClip) -> None:
    assert check_clip_plausibility(standing) == []


def test_checker_catches_a_sliding_foot(standing: MotionClip) -> None:
    root = standing.root_pos_w.copy()
    root[:, 0] += 0.05 * np.arange(standing.num_frames) / standing.fps  # 5 cm/s drift
    problems = check_clip_plausibility(_replace(standing, root_pos_w=root))
    assert any(p.startswith("foot slip") for p in problems), problems
    assert len(problems) == 1


def test_checker_catches_one_foot_sliding(g1, standing: MotionClip) -> None:
    joints = standing.joint_pos.copy()
    hip_yaw = JOINT_NAMES.index("left_hip_yaw_joint")
    joints[:, hip_yaw] += np.linspace(0.0, 0.4, standing.num_frames)  # the left toe swivels
    problems = check_clip_plausibility(_replace(standing, joint_pos=joints))
    assert any("foot slip: left_foot" in p for p in problems), problems


def test_checker_catches_floor_penetration(standing: MotionClip) -> None:
    root = standing.root_pos_w.copy()
    root[:, 2] -= 0.03
    problems = check_clip_plausibility(_replace(standing, root_pos_w=root))
    assert any(p.startswith("floor penetration") for p in problems), problems


def test_checker_catches_joint_limits(g1, standing: MotionClip) -> None:
    joints = standing.joint_pos.copy()
    knee = JOINT_NAMES.index("right_knee_joint")
    joints[100:110, knee] = g1.joint_range_rad[knee, 0] - 0.1
    problems = check_clip_plausibility(_replace(standing, joint_pos=joints))
    assert any(p.startswith("joint limits: right_knee_joint") for p in problems), problems


def test_checker_catches_self_collision(standing: MotionClip) -> None:
    joints = standing.joint_pos.copy()
    joints[50:60, JOINT_NAMES.index("left_shoulder_roll_joint")] = -0.3  # arm into the pelvis
    problems = check_clip_plausibility(_replace(standing, joint_pos=joints))
    assert any(p.startswith("self-collision") for p in problems), problems


def test_checker_catches_pelvis_height(standing: MotionClip) -> None:
    root = standing.root_pos_w.copy()
    root[:, 2] += 0.2  # floating
    problems = check_clip_plausibility(_replace(standing, root_pos_w=root))
    assert any(p.startswith("pelvis height") for p in problems), problems


# ----------------------------------------------------------------------------------------
# Plans and the default set
# ----------------------------------------------------------------------------------------


def test_default_plan_mixes_every_kind_and_fits_the_budget() -> None:
    plan = default_plan(120, seed=0)
    assert len(plan) == 120
    assert {k for k, _, _ in plan} == set(MOTION_KINDS)
    assert sum(d for _, _, d in plan) >= 20 * 60
    lo, hi = DEFAULT_DURATION_RANGE_S
    assert all(lo <= d <= hi for _, _, d in plan)
    assert default_plan(120, seed=0) == plan
    assert default_plan(40, seed=0) == plan[:40]  # a longer plan extends a shorter one
    assert default_plan(120, seed=1) != plan
    assert len({s for _, s, _ in plan}) == 120


def test_generate_default_set_writes_resumes_and_describes(tmp_path) -> None:
    plan = [("wave", 3, 1.5), ("walk_sideways", 4, 3.0), ("wave", 5, 1.2)]
    paths = generate_default_set(tmp_path, workers=2, progress=False, plan=plan)
    assert [p.name for p in paths] == ["wave_000.npz", "walk_sideways_000.npz", "wave_001.npz"]
    assert all(p.is_file() for p in paths)
    clip = load_clip(paths[1])
    assert clip.name == "walk_sideways_000"
    assert clip.metadata["kind"] == "walk_sideways"
    assert check_clip_plausibility(clip) == []
    manifest = json.loads((tmp_path / "manifest.json").read_text())
    assert [c["name"] for c in manifest["clips"]] == [p.stem for p in paths]
    assert [c["kind"] for c in manifest["clips"]] == [k for k, _, _ in plan]
    assert [c["duration_s"] for c in manifest["clips"]] == pytest.approx([1.5, 3.0, 1.2])
    assert manifest["num_clips"] == 3
    assert manifest["total_duration_s"] == pytest.approx(5.7)
    assert manifest["last_run_generated"] == 3

    mtimes = {p.name: p.stat().st_mtime_ns for p in paths}
    again = generate_default_set(tmp_path, workers=2, progress=False, plan=plan)
    assert again == paths
    assert {p.name: p.stat().st_mtime_ns for p in paths} == mtimes
    manifest = json.loads((tmp_path / "manifest.json").read_text())
    assert manifest["last_run_generated"] == 0
    assert [c["name"] for c in manifest["clips"]] == [p.stem for p in paths]

    # An interrupted run (a clip missing) regenerates only what is missing.
    paths[0].unlink()
    generate_default_set(tmp_path, workers=1, progress=False, plan=plan)
    assert paths[0].is_file()
    assert paths[1].stat().st_mtime_ns == mtimes[paths[1].name]
    assert paths[2].stat().st_mtime_ns == mtimes[paths[2].name]
    manifest = json.loads((tmp_path / "manifest.json").read_text())
    assert manifest["last_run_generated"] == 1
    # A changed plan entry under the same name is not mistaken for a finished clip.
    mtimes = {p.name: p.stat().st_mtime_ns for p in paths}
    changed = [plan[0], plan[1], ("wave", 6, 1.2)]
    generate_default_set(tmp_path, workers=1, progress=False, plan=changed)
    assert paths[2].stat().st_mtime_ns != mtimes[paths[2].name]
    assert load_clip(paths[2]).metadata["plan_seed"] == "6"
    assert paths[0].stat().st_mtime_ns == mtimes[paths[0].name]
    assert json.loads((tmp_path / "manifest.json").read_text())["last_run_generated"] == 1
    # Same clip as in this process (loading renormalizes the quaternions: 1 ulp).
    regenerated = generate_clip("wave", 3, 1.5).qpos
    np.testing.assert_allclose(load_clip(paths[0]).qpos, regenerated, rtol=0, atol=1e-12)
