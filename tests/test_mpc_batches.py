"""Offline guidance batches: the plans they complete, the file layout, resume, parallel
runs, accuracy against the clip's own base, pictures and the CLI."""

from __future__ import annotations

import os
from pathlib import Path

import numpy as np
import pytest

from mjx_async.cli import main
from mjx_async.motion.clip import MotionClip, save_clip
from mjx_async.mpc.accuracy import accuracy_rows, markdown_table
from mjx_async.mpc.batches import (
    FORMAT,
    BatchSettings,
    clip_plans,
    complete_jobs,
    load_guidance,
    make_job,
)
from mjx_async.mpc.config import MpcConfig, MpcError
from mjx_async.mpc.synthetic import synthetic_clip_job

RATE_HZ = 2.0
SECONDS = 3.0


def _jobs(folder: Path, n: int = 2):
    return [synthetic_clip_job(s, SECONDS, folder / f"synthetic_{s:03d}.npz") for s in range(n)]


@pytest.fixture(scope="module")
def settings() -> BatchSettings:
    return BatchSettings(MpcConfig(), RATE_HZ)


@pytest.fixture(scope="module")
def serial_dir(tmp_path_factory, settings) -> Path:
    out = tmp_path_factory.mktemp("guidance")
    done = complete_jobs(_jobs(out), settings, workers=1, progress=False)
    assert len(done) == 2
    return out


def test_plans_are_the_reference_plans_of_the_planner(settings):
    """plan_bk[k, i] = reference keypoints at t_{k,i} in the reference base at t_k (eq. 2)."""
    from mjx_async.motion.kinematics import clip_kinematics
    from mjx_async.planner import reference_plan

    job = synthetic_clip_job(4, SECONDS, Path("unused.npz"))
    clip = MotionClip("s", 50.0, job.root_pos_w, job.root_quat_w, job.joint_pos)
    kp_w = np.asarray(clip_kinematics(clip).keypoint_pose_w, dtype=np.float64)
    inputs = clip_plans(job, settings)
    for k, t_k in enumerate(inputs["plan_time_s"]):
        frame_k = round(t_k * 50)
        # even waypoints fall on 50 Hz frames (2 * 0.05 s = 5 frames); clamp at the end
        idx = np.minimum(frame_k + 5 * np.arange(10), job.num_frames - 1)
        root = np.concatenate([job.root_pos_w[frame_k], job.root_quat_w[frame_k]])
        expected = np.asarray(reference_plan(kp_w[idx], root))
        got = inputs["plan_bk"][k, ::2]
        np.testing.assert_allclose(got[..., :3], expected[..., :3], atol=2e-5)
        dots = np.abs(np.sum(got[..., 3:] * expected[..., 3:], axis=-1))
        np.testing.assert_allclose(dots, 1.0, atol=1e-5)
    # the initial state is the reference's own: waypoint 0 of the plan is its FK
    np.testing.assert_allclose(inputs["ref_base_pose_bk"][:, 0, :3], 0.0, atol=1e-12)
    assert inputs["waypoint_valid"][0].all() and not inputs["waypoint_valid"][-1].all()


def test_guidance_file_layout(serial_dir, settings):
    data = load_guidance(serial_dir / "synthetic_000.npz")
    k = int(SECONDS * RATE_HZ) + 1
    h = settings.horizon
    assert str(data["format"]) == FORMAT
    assert str(data["clip_name"]) == "synthetic_000"
    shapes = {
        "plan_time_s": (k,),
        "plan_frame": (k,),
        "waypoint_time_s": (k, h),
        "waypoint_valid": (k, h),
        "root_pose_w_tk": (k, 7),
        "up_bk": (k, 3),
        "plan_bk": (k, h, 3, 7),
        "base_pose_bk": (k, h, 7),
        "q_up": (k, h, 17),
        "keypoint_pose_bk": (k, h, 3, 7),
        "residual_pos_m": (k, h, 3),
        "residual_rot_rad": (k, h, 3),
        "tracked": (k, h, 3),
        "reachable": (k,),
        "qp_failures": (k,),
        "collision_backtracks": (k,),
        "initial_clip_rad": (k,),
        "solve_time_s": (k,),
        "ref_base_pose_bk": (k, h, 7),
        "ref_q_up": (k, h, 17),
        "joint_names": (17,),
        "keypoint_names": (3,),
    }
    for key, shape in shapes.items():
        assert data[key].shape == shape, key
    assert data["base_pose_bk"].dtype == np.float32
    assert data["plan_time_s"].dtype == np.float64
    assert data["tracked"].dtype == bool
    np.testing.assert_allclose(data["plan_time_s"], np.arange(k) / RATE_HZ)
    np.testing.assert_array_equal(data["plan_frame"], np.arange(k) * 25)
    assert float(data["update_rate_hz"]) == RATE_HZ and int(data["horizon"]) == h
    assert MpcConfig.from_json(str(data["config_json"])) == settings.config
    valid = data["waypoint_valid"]
    assert np.mean(data["residual_pos_m"][valid]) < 0.005
    assert np.mean(data["reachable"]) >= 0.5
    assert np.all(np.isfinite(data["base_pose_bk"]))


def test_resume_skips_finished_clips(serial_dir, settings):
    files = sorted(serial_dir.glob("*.npz"))
    stamps = [f.stat().st_mtime_ns for f in files]
    (serial_dir / "synthetic_000.npz.tmp").write_bytes(b"partial")
    assert complete_jobs(_jobs(serial_dir), settings, workers=1, progress=False) == []
    assert [f.stat().st_mtime_ns for f in files] == stamps
    assert not (serial_dir / "synthetic_000.npz.tmp").exists()


def test_other_settings_are_refused_unless_overwrite(tmp_path, settings):
    jobs = _jobs(tmp_path, 1)
    complete_jobs(jobs, settings, workers=1, progress=False)
    other = BatchSettings(MpcConfig(substeps=2), RATE_HZ)
    with pytest.raises(MpcError, match="other settings"):
        complete_jobs(jobs, other, workers=1, progress=False)
    assert len(complete_jobs(jobs, other, workers=1, progress=False, overwrite=True)) == 1
    data = load_guidance(jobs[0].out_path)
    assert MpcConfig.from_json(str(data["config_json"])).substeps == 2


def test_parallel_chunked_run_matches_serial(serial_dir, tmp_path, settings):
    """Two processes, clips cut into chunks of 3 plans: the same files as one serial run."""
    done = complete_jobs(_jobs(tmp_path), settings, workers=2, progress=False, chunk_plans=3)
    assert sorted(d["clip"] for d in done) == ["synthetic_000", "synthetic_001"]
    for name in ("synthetic_000.npz", "synthetic_001.npz"):
        a, b = load_guidance(serial_dir / name), load_guidance(tmp_path / name)
        for key in ("base_pose_bk", "q_up", "residual_pos_m", "plan_bk", "ref_base_pose_bk"):
            np.testing.assert_array_equal(a[key], b[key])


def test_accuracy_of_the_completed_base(serial_dir):
    rows = dict(accuracy_rows([serial_dir]))
    assert set(rows) == {"synthetic_000", "synthetic_001", "all"}
    assert rows["all"]["plans"] == 2 * (int(SECONDS * RATE_HZ) + 1)
    assert rows["all"]["base_pos_cm"] < 2.0
    assert rows["all"]["base_pos_cm"] < rows["all"]["hold_pos_cm"]
    assert 0.0 <= rows["all"]["joints_deg"] < rows["all"]["hold_joints_deg"]
    table = markdown_table(list(rows.items()))
    assert table.count("\n") == 4 and "**all**" in table


def test_accuracy_joint_errors_by_hand():
    """|q_up - ref_q_up| and the hold baseline |ref_q_up[k, 0] - ref_q_up[k, i]|, in deg,
    pooled over the valid waypoints only."""
    from mjx_async.mpc.accuracy import error_arrays, summarize

    k, h, j = 1, 3, 17
    ident = np.tile(np.array([0.0, 0.0, 0.0, 1.0, 0.0, 0.0, 0.0]), (k, h, 1))
    ref_q = np.zeros((k, h, j))
    ref_q[0, 1] = np.radians(4.0)  # the clip moves 4 deg at waypoint 1
    ref_q[0, 2] = np.radians(90.0)  # and far at waypoint 2, which is outside the clip
    q_up = ref_q.copy()
    q_up[0, 0, :2] = np.radians(17.0)  # 2 of 17 joints off by 17 deg: mean 2 deg
    q_up[0, 1] = np.radians(1.0)  # 3 deg short of the clip on every joint
    data = {
        "base_pose_bk": ident,
        "ref_base_pose_bk": ident,
        "root_pose_w_tk": ident[:, 0],
        "waypoint_valid": np.array([[True, True, False]]),
        "q_up": q_up,
        "ref_q_up": ref_q,
        "residual_pos_m": np.zeros((k, h, 3)),
        "residual_rot_rad": np.zeros((k, h, 3)),
    }
    err = error_arrays(data)
    np.testing.assert_allclose(np.degrees(err["joints_rad"][0, :2]), [2.0, 3.0])
    np.testing.assert_allclose(np.degrees(err["hold_joints_rad"][0, :2]), [0.0, 4.0])
    row = summarize([err])
    assert row["joints_deg"] == pytest.approx(2.5)
    assert row["hold_joints_deg"] == pytest.approx(2.0)


def test_plot_of_a_completed_plan(serial_dir, tmp_path):
    from mjx_async.mpc.plot import plot_guidance_file

    png = plot_guidance_file(serial_dir / "synthetic_000.npz", 2, tmp_path / "plan.png")
    assert png.stat().st_size > 20_000
    with pytest.raises(MpcError, match="out of range"):
        plot_guidance_file(serial_dir / "synthetic_000.npz", 99, tmp_path / "x.png")


def test_video_of_a_completed_plan(serial_dir, tmp_path, egl):
    import subprocess
    import sys

    import imageio.v2 as imageio

    video = tmp_path / "plan.mp4"
    cmd = [
        sys.executable,
        "-m",
        "mjx_async.cli",
        "mpc",
        "plot",
        str(serial_dir / "synthetic_000.npz"),
    ]
    cmd += ["--plan", "1", "--out", str(tmp_path / "p.png"), "--video", str(video)]
    subprocess.run(cmd, check=True, timeout=300, env=egl)
    frames = [f for f in imageio.get_reader(video)]  # list() fails: len() is inf
    assert len(frames) >= 20 and np.std(frames[0]) > 5.0


def test_load_guidance_rejects_other_files(tmp_path):
    bad = tmp_path / "x.npz"
    np.savez(bad, a=np.zeros(3))
    with pytest.raises(MpcError, match="not an MPC guidance file"):
        load_guidance(bad)
    with pytest.raises(MpcError, match="not a readable"):
        load_guidance(tmp_path / "missing.npz")


def test_cli_complete_accuracy_plot(tmp_path, capsys):
    job = synthetic_clip_job(9, 2.0, Path("unused.npz"))
    clip = MotionClip("cli_clip", 50.0, job.root_pos_w, job.root_quat_w, job.joint_pos)
    save_clip(clip, tmp_path / "motions" / "cli_clip.npz")
    out = tmp_path / "guidance"
    args = ["mpc", "complete", "--motions", str(tmp_path / "motions"), "--update-rate", "1"]
    assert main([*args, "--out", str(out), "--workers", "1"]) == 0
    assert "1 clip(s) completed" in capsys.readouterr().out
    assert main([*args, "--out", str(out), "--workers", "1"]) == 0
    assert "0 clip(s) completed, 1 already done" in capsys.readouterr().out
    assert main(["mpc", "accuracy", str(out)]) == 0
    assert "| cli_clip |" in capsys.readouterr().out
    png = tmp_path / "p.png"
    assert main(["mpc", "plot", str(out / "cli_clip.npz"), "--plan", "1", "--out", str(png)]) == 0
    assert png.is_file()
    assert main([*args, "--out", str(out), "--update-rate", "-1"]) == 2
    assert "update_rate_hz" in capsys.readouterr().err


@pytest.mark.real_data
def test_real_clips_base_matches_the_clip(shared_motions, tmp_path):
    """Two real clips at 1 Hz: the completed base follows the clip's own base."""
    from mjx_async.motion.io import load_motion

    clips = [
        load_motion(shared_motions / "twist2_walk" / "walk_002.pkl"),
        load_motion(shared_motions / "g1_moves" / "B_HandsUp.csv", fps=60.0),
    ]
    settings = BatchSettings(MpcConfig(), 1.0)
    jobs = [make_job(c, tmp_path) for c in clips]
    complete_jobs(jobs, settings, workers=1, progress=False)
    rows = dict(accuracy_rows([tmp_path]))
    for name in ("walk_002", "B_HandsUp"):
        row = rows[name]
        assert row["base_pos_cm"] < 2.0, row
        assert row["base_pos_cm"] < 0.5 * row["hold_pos_cm"] or row["hold_pos_cm"] < 2.0
        assert row["heading_deg"] < 10.0, row
        assert row["kp_pos_cm"] < 0.5 and row["kp_rot_deg"] < 1.0, row
        assert row["reachable"] >= 0.8, row
    assert os.path.getsize(jobs[0].out_path) > 0


def test_chunk_of_a_sliced_clip_equals_the_whole_clip():
    """Plans 3..6 from just the frames they read equal those of the whole clip (3 Hz grid:
    planning times between frames)."""
    from mjx_async.mpc.batches import _frames_needed

    settings = BatchSettings(MpcConfig(), 3.0)
    job = synthetic_clip_job(5, SECONDS, Path("unused.npz"))
    whole = clip_plans(job, settings)
    lo, hi = _frames_needed(job, settings, 3, 7)
    assert lo > 0 and hi < job.num_frames - 1
    part = clip_plans(job.slice_frames(lo, hi), settings, 3, 7)
    for key, value in part.items():
        np.testing.assert_allclose(value, whole[key][3:7], atol=1e-12, err_msg=key)
    with pytest.raises(MpcError, match="not in this job"):
        job.slice_frames(lo, hi).slice_frames(0, hi)
