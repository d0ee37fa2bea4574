"""The runner in fast mode on the C MuJoCo G1: a few seconds of a built-in clip, bad
plans, the watchdog, policy refusal, the MCAP log and its replay, no JAX at run time."""

from __future__ import annotations

import dataclasses
import subprocess
import sys

import numpy as np
import pytest
from deploy_helpers import STUDENT, TEACHER, ManualSource, identity_plan

from mjx_async.deploy.messages import Plan, check_plan
from mjx_async.deploy.planner_sim import ClipReference, initial_state
from mjx_async.deploy.policy import check_policy, load_checked_policy
from mjx_async.deploy.robots import FaultyRobot, SimRobot, StateFault, load_sim_robot_model
from mjx_async.deploy.runner import Runner, RunnerConfig
from mjx_async.deploy.safety import SafetyConfig
from mjx_async.deploy.sim2sim import SimSettings, run_clip, score
from mjx_async.deploy.sources import McapPlanReplay, PlannerSimulator
from mjx_async.errors import DeployError
from mjx_async.mcap_io import read_mcap
from mjx_async.motion.clip import save_clip
from mjx_async.motion.procedural import generate_clip
from mjx_async.numpy_policy import NumpyPolicy


@pytest.fixture(scope="module")
def g1():
    return load_sim_robot_model("faithful")


@pytest.fixture(scope="module")
def student(g1):
    return load_checked_policy(STUDENT, g1.joint_names)


@pytest.fixture(scope="module")
def clip():
    return generate_clip("wave", 0, 3.0)


def _runner(g1, student, source, *, duration, safety=None, robot=None, log=None, qpos=None):
    policy, spec = student
    robot = robot or SimRobot(g1, policy.kp, policy.kd, qpos=qpos)
    cfg = RunnerConfig(duration_s=duration, safety=safety or SafetyConfig(ramp_s=0.5))
    return Runner(
        policy, spec, robot, source, cfg, g1.joint_range_rad, g1.torque_limit_nm, log=log,
        keypoints_w=getattr(robot, "keypoints_w", None),
    )  # fmt: skip


def test_runs_a_clip_for_seconds_in_fast_mode(g1, student, clip, tmp_path) -> None:
    policy, spec = student
    log = tmp_path / "run.mcap"
    run = run_clip(policy, spec, clip, SimSettings(update_rate_hz=2.0), log_path=log)
    res = run.result
    assert clip.num_frames == 151
    assert res.steps == 151 and not res.fell and not res.rejected  # ticks 0 .. 150
    assert res.accepted == 7  # t = 0 (as at an env reset), 0.5, 1.0, ..., 3.0 s
    assert set(res.records.mode) == {"policy"}
    assert np.all(np.isfinite(np.stack(res.records.target_rad)))
    agg, _ = score([run], g1.joint_range_rad)
    assert agg["success_rate"] == 1.0 and agg["pos_1s_cm"] < 15.0
    # the log opens with the project's reader and holds every channel
    m = read_mcap(log)
    counts = {k: v["count"] for k, v in m.summary.channels.items()}
    assert counts["/deploy/action"] == 151 and counts["/deploy/observation"] == 151
    assert counts["/deploy/plan"] == 7 and counts["/plan"] == 7 and counts["/tf"] == 151
    obs = m.messages["/deploy/observation"][10][1]["data"]
    assert len(obs) == policy.obs_size
    # and its plans replay through McapPlanReplay: same plans at the same times
    src = McapPlanReplay(log)
    assert [round(a, 6) for a, _ in src.items] == [0.0, 0.5, 1.0, 1.5, 2.0, 2.5, 3.0]
    assert src.items[3][1].t_k_s == pytest.approx(1.5)


def test_recorded_qpos_follows_the_run(g1, student, clip) -> None:
    """``record_qpos`` keeps the robot's qpos at every control step (for ``--video``): one
    row per state read, the joints equal to the runner's own joint record."""
    policy, spec = student
    run = run_clip(policy, spec, clip, SimSettings(), max_seconds=0.5, record_qpos=True)
    rec = run.result.records
    joints = np.stack(rec.joint_pos_rad)
    assert run.qpos is not None and run.qpos.shape[1] == g1.model.nq
    assert run.qpos.shape[0] in (len(joints), len(joints) + 1)  # + the final state read
    np.testing.assert_array_equal(run.qpos[: len(joints), g1.joint_qpos_adr], joints)
    assert run_clip(policy, spec, clip, SimSettings(), max_seconds=0.1).qpos is None


def test_deterministic_in_fast_mode(g1, student, clip) -> None:
    policy, spec = student
    st = SimSettings(update_rate_hz=5.0, latency_s=0.1, jitter_s=0.05, drop_prob=0.3, seed=3)
    a = run_clip(policy, spec, clip, st, max_seconds=1.0).result
    b = run_clip(policy, spec, clip, st, max_seconds=1.0).result
    assert a.accepted == b.accepted
    np.testing.assert_array_equal(np.stack(a.records.target_rad), np.stack(b.records.target_rad))
    ssu = a.records.steps_since_update
    assert min(s for s in ssu[1:] if s >= 0) >= 5  # 100 ms latency: plans arrive 5 steps old


def test_startup_ramp_then_wait_then_policy(g1, student) -> None:
    policy, _ = student
    src = ManualSource()
    q0 = g1.default_qpos.copy()
    q0[7:] += 0.2 * np.sin(np.arange(29))
    r = _runner(g1, student, src, duration=1.0, qpos=q0)
    src_plan_at = 0.8
    r.source.start(r.clock)
    try:
        for j in range(51):
            t = j * 0.02
            if abs(t - src_plan_at) < 1e-9:
                src.send(identity_plan(20, t))
            r.robot.advance_to(t)
            r.step(j, t)
    finally:
        r.clock.stop()
    modes = r.result.records.mode
    assert modes[0] == "ramp" and modes[24] == "ramp" and modes[26] == "wait"
    assert modes[41] == "policy"  # the plan at 0.8 s
    tg = np.stack(r.result.records.target_rad)
    np.testing.assert_allclose(
        tg[0], np.clip(q0[7:], g1.joint_range_rad[:, 0] + 0.02, None), atol=0.3
    )
    np.testing.assert_allclose(tg[30], policy.default_pose, atol=1e-6)


def _bad_plans(h: int, t: float) -> list[tuple[str, object]]:
    good = identity_plan(h, t)
    nan = good.plan_bk.copy()
    nan[3, 1, 0] = np.nan
    quat = good.plan_bk.copy()
    quat[5, 2, 3:] = [0.9, 0.1, 0.0, 0.0]
    return [
        ("NaN", dataclasses.replace(good, plan_bk=nan)),
        ("not unit", dataclasses.replace(good, plan_bk=quat)),
        ("shape", dataclasses.replace(good, plan_bk=good.plan_bk[:10])),
        ("plan_error", dataclasses.replace(good, plan_error=np.zeros((3, 5)))),
        ("in the future", dataclasses.replace(good, t_k_s=t + 0.5)),
        ("out of order", dataclasses.replace(good, t_k_s=t - 0.5)),
        ("not a Plan", "garbage"),
    ]


def test_check_plan_reasons() -> None:
    h, t = 20, 2.0
    assert check_plan(identity_plan(h, t), horizon=h, now_s=t, last_t_k_s=1.0) is None
    for word, plan in _bad_plans(h, t):
        reason = check_plan(plan, horizon=h, now_s=t, last_t_k_s=1.6)
        assert reason is not None and (word in reason or word == "not a Plan"), (word, reason)
    ca = check_plan(identity_plan(h, t), horizon=h, now_s=t, last_t_k_s=None, needs_guidance=True)
    assert ca is not None and "guidance" in ca


def test_bad_plans_are_rejected_and_the_last_good_plan_kept(g1, student) -> None:
    src = ManualSource()
    r = _runner(g1, student, src, duration=None, safety=SafetyConfig(ramp_s=0.0))
    r.source.start(r.clock)
    try:
        for j in range(40):
            t = j * 0.02
            if j == 0:
                src.send(identity_plan(20, 0.0, seq=1))
            if j == 20:
                for _, plan in _bad_plans(20, t):
                    src.send(plan)
            r.robot.advance_to(t)
            r.step(j, t)
    finally:
        r.clock.stop()
    assert r.result.accepted == 1 and len(r.result.rejected) == 7
    assert r.cache is not None and r.cache.plan.seq == 1
    assert set(r.result.records.mode) == {"policy"}
    assert np.all(np.isfinite(np.stack(r.result.records.target_rad)))
    assert any("rejected" in m for _, m in r.result.events)


def test_watchdog_holds_when_plans_stop(g1, student, clip) -> None:
    policy, spec = student
    short = generate_clip("wave", 0, 1.0)  # the planner stops sending after 1 s
    ref = ClipReference(short, g1)
    qpos, qvel = initial_state(ref, 0)
    robot = SimRobot(g1, policy.kp, policy.kd, qpos, qvel)
    src = PlannerSimulator(ref, g1, horizon=spec.horizon, tau_s=spec.tau_s, update_rate_hz=2.0)
    safety = SafetyConfig(ramp_s=0.0, plan_timeout_s=0.6, hold_ramp_s=0.5)
    r = _runner(g1, student, src, duration=3.0, safety=safety, robot=robot)
    res = r.run()
    modes = res.records.mode
    t_hold = res.records.time_s[modes.index("hold")]
    assert abs(t_hold - (1.0 + 0.6)) < 0.05  # last plan at 1.0 s, timeout 0.6 s
    assert modes[-1] == "hold"
    np.testing.assert_allclose(res.records.target_rad[-1], policy.default_pose, atol=1e-6)


@pytest.mark.parametrize("fault", ["freeze", "nan"])
def test_watchdog_holds_on_stale_or_nan_state(g1, student, fault) -> None:
    policy, _ = student
    src = ManualSource()
    f = StateFault(freeze_after_s=0.5) if fault == "freeze" else StateFault(nan_after_s=0.5)
    robot = FaultyRobot(SimRobot(g1, policy.kp, policy.kd), f)
    r = _runner(g1, student, src, duration=None, safety=SafetyConfig(ramp_s=0.0), robot=robot)
    r.source.start(r.clock)
    try:
        for j in range(50):
            t = j * 0.02
            if j == 0:
                src.send(identity_plan(20, 0.0))
            robot.advance_to(t)
            r.step(j, t)
    finally:
        r.clock.stop()
    modes = r.result.records.mode
    first = modes.index("hold")
    limit = 0.5 + (0.1 if fault == "freeze" else 0.0) + 0.021
    assert r.result.records.time_s[first] <= limit
    assert all(m == "hold" for m in modes[first:])
    tg = np.stack(r.result.records.target_rad)
    assert np.all(np.isfinite(tg))
    np.testing.assert_allclose(tg[-1], tg[first], atol=1e-9)  # the last target is kept


def test_policy_of_another_robot_or_layout_is_refused(g1, student) -> None:
    policy, _ = student
    with pytest.raises(DeployError, match="teacher"):
        load_checked_policy(TEACHER, g1.joint_names)
    names = list(policy.joint_names)
    names[0], names[1] = names[1], names[0]
    other = dataclasses.replace(policy, joint_names=tuple(names))
    with pytest.raises(DeployError, match="another robot"):
        check_policy(other, g1.joint_names)
    with pytest.raises(DeployError, match="robot="):
        check_policy(dataclasses.replace(policy, metadata={"robot": "h1"}), g1.joint_names)
    with pytest.raises(DeployError, match="control_dt_s"):
        check_policy(dataclasses.replace(policy, control_dt_s=0.01), g1.joint_names)
    with pytest.raises(DeployError, match=r"not a readable npz|does not exist"):
        load_checked_policy(STUDENT.with_name("nope.npz"), g1.joint_names)
    assert isinstance(policy, NumpyPolicy)


def test_no_jax_at_run_time(clip, tmp_path) -> None:
    path = save_clip(clip, tmp_path / "wave.npz")
    code = f"""
import sys
from mjx_async.deploy.sim2sim import SimSettings, load_clip_spec, run_clip
from mjx_async.deploy.policy import load_checked_policy
from mjx_async.deploy.robots import load_sim_robot_model
g1 = load_sim_robot_model('faithful')
policy, spec = load_checked_policy({str(STUDENT)!r}, g1.joint_names)
run = run_clip(policy, spec, load_clip_spec({str(path)!r}), SimSettings(), max_seconds=0.5)
assert run.result.steps == 26, run.result.steps
bad = sorted(m for m in sys.modules if m == 'jax' or m.startswith(('jax.', 'jaxlib')))
print('JAX:', bad)
sys.exit(1 if bad else 0)
"""
    done = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True)
    assert done.returncode == 0, done.stdout + done.stderr


def test_policy_files_roundtrip_is_checked(student) -> None:
    _, spec = student
    assert spec.horizon == 20 and spec.history_len == 25 and spec.uses_time_index
    assert not spec.uses_guidance and spec.action_clip == 10.0
    assert isinstance(Plan(0.0, np.zeros((20, 3, 7)), np.zeros((3, 6))).frame_s, float)


def test_plan_points_are_the_cached_plan_in_the_world(g1, student, clip) -> None:
    """``Runner.plan_points_w``: empty before the first plan, then the H x 3 waypoints of
    the cached plan composed with the base frame the robot had at ``t_k``; the first
    waypoint of each keypoint is where that keypoint was at ``t_k`` (eq. 2), so near
    the robot."""
    from mjx_async import geometry_np as gnp

    policy, spec = student
    seen: list[tuple[int, np.ndarray, np.ndarray]] = []

    def hook(runner, t) -> None:
        pts = runner.plan_points_w()
        if runner.cache is None:
            assert pts.shape == (0, 3)
            return
        plan = np.asarray(runner.cache.plan.plan_bk, np.float64)
        want = gnp.se3_compose(np.broadcast_to(runner.cache_base_w, plan.shape), plan)[..., :3]
        seen.append((round(t / spec.control_dt_s), pts, want.reshape(-1, 3)))

    run = run_clip(policy, spec, clip, SimSettings(), max_seconds=1.2, on_step=hook)
    assert seen and run.plan_points_w is None  # recorded only with record_qpos
    for _, pts, want in seen:
        assert pts.shape == (spec.horizon * 3, 3)
        np.testing.assert_allclose(pts, want, atol=1e-12)
    rec = run_clip(policy, spec, clip, SimSettings(), max_seconds=0.3, record_qpos=True)
    assert rec.plan_points_w is not None and len(rec.plan_points_w) == rec.result.steps
    first = rec.plan_points_w[-1].reshape(spec.horizon, 3, 3)[0]  # waypoint 1, 3 keypoints
    pelvis = rec.qpos[-1, :3]
    assert np.all(np.linalg.norm(first - pelvis, axis=-1) < 1.0)


def test_viewer_refuses_without_a_display(monkeypatch) -> None:
    from mjx_async.deploy.view import PassiveViewer

    monkeypatch.delenv("DISPLAY", raising=False)
    monkeypatch.delenv("WAYLAND_DISPLAY", raising=False)
    with pytest.raises(DeployError, match=r"needs a display.*--video"):
        PassiveViewer()


def test_sim2sim_video_draws_the_plan(tmp_path, egl) -> None:
    """``deploy sim2sim --video``: an mp4 of the run at about 30 frames/s, with the plan's
    red spheres in it (frames differ from a render without them)."""
    import imageio.v2 as imageio

    video = tmp_path / "run.mp4"
    cmd = [sys.executable, "-m", "mjx_async.cli", "deploy", "sim2sim", "--clip", "wave:0:1"]
    cmd += ["--video", str(video), "--policy", str(STUDENT)]
    done = subprocess.run(cmd, capture_output=True, text=True, timeout=600, env=egl)
    assert done.returncode == 0, done.stderr
    frames = [f for f in imageio.get_reader(video)]
    assert len(frames) >= 20 and frames[0].shape == (360, 480, 3)
    mid = np.asarray(frames[len(frames) // 2]).astype(int)
    redness = mid[..., 0] - np.maximum(mid[..., 1], mid[..., 2])
    assert (redness > 60).sum() > 20  # the plan's markers (the robot is grey, the floor blue)
