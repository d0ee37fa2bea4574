"""The runner's pace: the planner simulator's clip clock at its pace (plans sampled from
it, published on the robot clock's schedule), the plan's ``index_rate`` in messages and
MCAP logs (1 for recordings without it), ``--pace`` and sim2sim at a pace.

The runner's observation at a pace against the env's: ``tests/test_deploy_parity.py``.
"""

from __future__ import annotations

import dataclasses
import json

import numpy as np
import pytest
from deploy_helpers import STUDENT, identity_plan

from mjx_async import geometry_np as gnp
from mjx_async.deploy.clock import SimClock
from mjx_async.deploy.kinematics import KeypointKinematics
from mjx_async.deploy.log import DeployLog
from mjx_async.deploy.messages import RobotState, check_plan, plan_from_json, plan_to_json
from mjx_async.deploy.planner_sim import ClipReference, make_plan
from mjx_async.deploy.policy import load_checked_policy
from mjx_async.deploy.robots import load_sim_robot_model
from mjx_async.deploy.runner import RunnerConfig
from mjx_async.deploy.sim2sim import SimSettings, run_clip, run_steps, sim2sim_report
from mjx_async.deploy.sources import McapPlanReplay, PlannerSimulator
from mjx_async.errors import DeployError
from mjx_async.mcap_io import read_mcap
from mjx_async.motion.clip import save_clip
from mjx_async.motion.procedural import generate_clip

DT = 0.02


@pytest.fixture(scope="module")
def g1():
    return load_sim_robot_model("faithful")


@pytest.fixture(scope="module")
def student(g1):
    return load_checked_policy(STUDENT, g1.joint_names)


@pytest.fixture(scope="module")
def wave():
    return generate_clip("wave", 0, 4.0)


def _standing(g1, t: float) -> RobotState:
    J = len(g1.joint_names)
    return RobotState(
        time_s=t,
        joint_pos_rad=np.asarray(g1.default_joint_pos_rad, np.float64),
        joint_vel_radps=np.zeros(J),
        base_quat_w=np.array([1.0, 0.0, 0.0, 0.0]),
        base_angvel_b_radps=np.zeros(3),
        joint_torque_nm=np.zeros(J),
        base_pos_w=np.array([0.0, 0.0, 0.78]),
    )


def _published(sim: PlannerSimulator, g1, seconds: float) -> list[tuple[float, object]]:
    """Drive ``sim`` as the runner does (state, advance, settle, poll) for ``seconds``:
    ``[(robot time of delivery, plan)]``."""
    clock = SimClock(start_s=-1.0)
    sim.start(clock)
    out = []
    try:
        for j in range(round(seconds / DT) + 1):
            t = j * DT
            sim.on_state(_standing(g1, t))
            clock.advance(t)
            clock.settle()
            out += [(t, item) for item, _ in sim.poll()]
    finally:
        clock.stop()
        sim.stop()
    return out


def _clip_keypoints(ref: ClipReference, t_s: np.ndarray) -> np.ndarray:
    """The clip's keypoints at times ``t_s [N]`` (lerp + slerp between its frames, the
    times clamped into the clip)."""
    u = np.clip(np.asarray(t_s) * ref.fps, 0.0, ref.num_frames - 1.0)
    i0 = np.floor(u + 1e-6).astype(int)
    a = np.clip(u - i0, 0.0, 1.0)
    i1 = np.minimum(i0 + 1, ref.num_frames - 1)
    kp0, kp1 = ref.keypoint_pose_w[i0], ref.keypoint_pose_w[i1]
    return gnp.se3_interpolate(kp0, kp1, np.broadcast_to(a[:, None], kp0.shape[:-1]))


def test_planner_simulator_at_half_pace_samples_the_clip_clock(g1, wave) -> None:
    """Pace 0.5, plans at 2 Hz with 100 ms latency from clip time 0.3 s: the plan made at
    ``t_k`` (robot clock) holds the clip at ``c_k + i tau``, ``c_k = 0.3 + 0.5 t_k``
    (0.5 clip seconds per robot second, between frames interpolated), carries index rate
    0.5 and arrives on the robot clock's schedule (every 0.5 s, ``latency`` after t_k)."""
    ref = ClipReference(wave, g1)
    H, tau, lat, start = 20, 0.05, 0.1, 0.3
    sim = PlannerSimulator(
        ref, g1, horizon=H, tau_s=tau, update_rate_hz=2.0, control_dt_s=DT, latency_s=lat,
        clip_start_s=start, pace=0.5,
    )  # fmt: skip
    got = _published(sim, g1, 3.0)
    arrivals = [t for t, _ in got]
    np.testing.assert_allclose(arrivals, np.arange(7) * 0.5, atol=1e-9)  # the wall schedule
    robot_kp_b = KeypointKinematics(g1).keypoints_b(_standing(g1, 0.0).joint_pos_rad)
    between = 0
    for t, plan in got:
        assert check_plan(plan, horizon=H, now_s=t, last_t_k_s=None) is None
        assert plan.index_rate == 0.5
        assert plan.t_k_s == pytest.approx(t - lat)
        c_k = max(start + 0.5 * plan.t_k_s, 0.0)
        times = c_k + tau * np.arange(H)
        between += int(np.any(np.abs(times * 50.0 - np.round(times * 50.0)) > 1e-3))
        kp = _clip_keypoints(ref, times)  # [H, 3, 7]
        want = gnp.se3_relative(kp[:1], kp)  # ee_{c_k} -> ee_{c_k + i tau}
        rel = gnp.se3_relative(robot_kp_b[None], plan.plan_bk)
        np.testing.assert_allclose(rel[..., :3], want[..., :3], atol=1e-6)
        dots = np.abs(np.sum(rel[..., 3:] * want[..., 3:], axis=-1))
        np.testing.assert_allclose(dots, 1.0, atol=1e-9)
        if plan.t_k_s > 1.0:  # not the clip at the robot's clock (the unpaced planner)
            kp1 = _clip_keypoints(ref, start + plan.t_k_s + tau * np.arange(H))
            off = gnp.se3_relative(kp1[:1], kp1)[..., :3] - want[..., :3]
            assert np.max(np.abs(off)) > 0.01
    assert between >= 3  # waypoints between frames were compared


def test_planner_simulator_at_pace_one_is_unchanged(g1, wave) -> None:
    """The default pace is the unpaced planner: plans at the clip's frame of ``t_k``
    (``make_plan``), index rate 1."""
    ref = ClipReference(wave, g1)
    sim = PlannerSimulator(
        ref, g1, horizon=20, tau_s=0.05, update_rate_hz=2.0, latency_s=0.04, clip_start_s=0.1
    )
    got = _published(sim, g1, 1.5)
    assert len(got) == 4
    kp_b = KeypointKinematics(g1).keypoints_b(_standing(g1, 0.0).joint_pos_rad)
    for _, p in got:
        want = make_plan(
            ref, ref.frame_at(p.t_k_s + 0.1), kp_b, horizon=20, tau_s=0.05, t_k_s=p.t_k_s
        )
        np.testing.assert_array_equal(p.plan_bk, want.plan_bk)
        np.testing.assert_array_equal(p.plan_error, want.plan_error)
        assert p.index_rate == 1.0


def test_the_paced_planner_stops_at_the_clip_end(g1) -> None:
    """At pace 2 a 1 s clip is over after 0.5 s of robot time: no plans after that."""
    ref = ClipReference(generate_clip("wave", 0, 1.0), g1)
    sim = PlannerSimulator(ref, g1, horizon=20, tau_s=0.05, update_rate_hz=10.0, pace=2.0)
    got = _published(sim, g1, 1.0)
    assert max(p.t_k_s for _, p in got) == pytest.approx(0.5)


def test_index_rate_in_messages_and_old_recordings(tmp_path, g1) -> None:
    p = identity_plan(20, 1.25)
    assert p.index_rate == 1.0
    msg = json.loads(json.dumps(plan_to_json(dataclasses.replace(p, index_rate=0.5))))
    q = plan_from_json(msg)
    assert not isinstance(q, str) and q.index_rate == 0.5
    old = plan_to_json(p)
    del old["index_rate"]  # a message of a planner or recording without it
    assert plan_from_json(old).index_rate == 1.0
    assert plan_from_json({**old, "index_rate": None}).index_rate == 1.0
    for bad in (3.0, 0.0, float("nan"), -1.0):
        reason = check_plan(plan_from_json({**old, "index_rate": bad}), horizon=20, now_s=2.0,
                            last_t_k_s=None)  # fmt: skip
        assert reason is not None and "index_rate" in reason
    # an MCAP recording whose plans lack the field replays at index rate 1; a new one keeps it
    for rate, path in ((None, tmp_path / "old.mcap"), (0.5, tmp_path / "new.mcap")):
        log = DeployLog(path, g1.joint_names)
        for k in range(3):
            msg = plan_to_json(identity_plan(20, 0.5 * k, seq=k))
            if rate is None:
                del msg["index_rate"]
            else:
                msg["index_rate"] = rate
            log.plan(0.5 * k, msg, True, "")
        log.close()
        src = McapPlanReplay(path)
        assert [pl.index_rate for _, pl in src.items] == [rate or 1.0] * 3


def test_pace_settings_are_checked() -> None:
    with pytest.raises(DeployError, match=r"RunnerConfig\.pace .*\[0.25, 2\].*3"):
        RunnerConfig(pace=3.0)
    with pytest.raises(DeployError, match=r"SimSettings\.pace"):
        SimSettings(pace=0.1)
    assert RunnerConfig().pace is None and SimSettings().pace == 1.0
    assert run_steps(51) == 50 and run_steps(51, 0.5) == 100 and run_steps(51, 1.5) == 34


@pytest.mark.parametrize("command", [["sim2sim"], ["robot", "--robot", "sim"]])
@pytest.mark.parametrize("value", ["3", "0.1", "fast"])
def test_cli_pace_out_of_range_names_the_option(capsys, command, value) -> None:
    from mjx_async.cli import main

    with pytest.raises(SystemExit) as exc:
        main(["deploy", *command, "--pace", value])
    assert exc.value.code == 2
    err = capsys.readouterr().err
    assert "--pace" in err and "[0.25, 2]" in err and repr(value) in err


def test_runner_follows_the_paced_planner(g1, student, tmp_path) -> None:
    """sim2sim at pace 0.5 on a 1 s clip: the run lasts ceil(50 / 0.5) = 100 steps (the
    clip to its end), every plan carries index rate 0.5 and the runner's index follows."""
    policy, spec = student
    clip = generate_clip("wave", 0, 1.0)
    log = tmp_path / "paced.mcap"
    run = run_clip(policy, spec, clip, SimSettings(update_rate_hz=2.0, pace=0.5), log_path=log)
    res = run.result
    assert res.steps == 101 and not res.fell and not res.rejected  # ticks 0 .. 100
    assert res.accepted == 5  # t = 0, 0.5, ..., 2.0 s: clip times 0, 0.25, ..., 1.0 s
    plans = [m["plan"] for _, m in read_mcap(log).messages["/deploy/plan"]]
    assert [p["index_rate"] for p in plans] == [0.5] * 5
    # the planning-frame error is measured at the paced index: finite at every step
    assert np.all(np.isfinite(res.records.planning_pos_err_m[1:]))
    assert np.all(np.isfinite(res.records.local_pos_err_m[1:]))


def test_sim2sim_report_at_a_pace(tmp_path) -> None:
    """The report at pace 0.5, runner and the JAX env (over C MuJoCo) on one 1 s clip:
    both sides play the clip to its end at the pace."""
    path = save_clip(generate_clip("wave", 0, 1.0), tmp_path / "wave.npz")
    res = sim2sim_report(
        STUDENT, [str(path)], [2.0], [0.0], tmp_path / "out", mjx=("c_mujoco",), pace=0.5,
        progress=lambda _: None,
    )  # fmt: skip
    assert res["pace"] == 0.5
    assert [r["method"] for r in res["rows"]] == [
        "runner (C MuJoCo faithful)",
        "eval, C MuJoCo faithful",
    ]
    assert [r["update_rate_hz"] for r in res["rows"]] == [2.0, 2.0]
    runner, env = (r["aggregate"] for r in res["rows"])
    for a in (runner, env):
        assert a["success_rate"] == 1.0 and np.isfinite(a["rot_1s_deg"])
    # both compare the robot with the clip at the paced clock: close (5.1 cm each here)
    assert abs(runner["pos_loc_cm"] - env["pos_loc_cm"]) < 1.0
    assert abs(runner["pos_1s_cm"] - env["pos_1s_cm"]) < 1.0
    md = (tmp_path / "out" / "report.md").read_text()
    assert "pace 0.5" in md
    assert json.loads((tmp_path / "out" / "results.json").read_text())["pace"] == 0.5
