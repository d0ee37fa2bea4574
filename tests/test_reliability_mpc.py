"""``mpc complete`` never replaces or deletes a file it did not write, checks its output
folder before any work, recomputes its own unreadable files and never writes non-finite
guidance (issue 55)."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest
from reliability_common import tree_digest, unwritable

from mjx_async.cli import main
from mjx_async.errors import OutputError
from mjx_async.motion.clip import MotionClip, save_clip
from mjx_async.mpc.batches import BatchSettings, complete_jobs, load_guidance, write_clip
from mjx_async.mpc.config import MpcConfig, MpcError
from mjx_async.mpc.guidance_dir import MANIFEST_NAME
from mjx_async.mpc.synthetic import synthetic_clip_job

RATE_HZ = 1.0


@pytest.fixture(scope="module")
def settings() -> BatchSettings:
    return BatchSettings(MpcConfig(), RATE_HZ)


def _motions(folder: Path, names=("clip_a",)) -> Path:
    for seed, name in enumerate(names):
        job = synthetic_clip_job(seed, 1.0, Path("unused.npz"))
        clip = MotionClip(name, 50.0, job.root_pos_w, job.root_quat_w, job.joint_pos)
        save_clip(clip, folder / f"{name}.npz")
    return folder


def _complete(motions: Path, out: Path, *extra: str) -> int:
    argv = ["mpc", "complete", "--motions", str(motions), "--update-rate", str(RATE_HZ)]
    return main([*argv, "--out", str(out), "--workers", "1", *extra])


def test_out_equal_to_the_motion_folder_is_refused(tmp_path, capsys):
    motions = _motions(tmp_path / "m", ("clip_a", "clip_b"))
    before = tree_digest(tmp_path)
    assert _complete(motions, motions) == 2
    err = capsys.readouterr().err
    assert "OutputError" not in err and f"--out {motions}" in err and "clip_a.npz" in err
    assert tree_digest(tmp_path) == before


def test_out_holding_a_motion_clip_is_refused(tmp_path, capsys):
    motions = _motions(tmp_path / "m")
    out = _motions(tmp_path / "out", ("someone_elses",))
    before = tree_digest(tmp_path)
    assert _complete(motions, out) == 2
    err = capsys.readouterr().err
    assert "someone_elses.npz" in err and "did not write" in err
    assert tree_digest(tmp_path) == before
    with pytest.raises(OutputError, match=r"someone_elses\.npz"):  # the library refuses too
        job = synthetic_clip_job(0, 1.0, out / "clip_a.npz")
        complete_jobs([job], BatchSettings(MpcConfig(), RATE_HZ), workers=1, progress=False)
    assert tree_digest(tmp_path) == before


def test_foreign_npz_at_the_target_name_is_never_replaced(tmp_path, settings):
    """A file of the guidance file's name that mpc complete did not write (here: bytes
    that are no npz) is refused, even with overwrite."""
    out = tmp_path / "out"
    out.mkdir()
    (out / "synthetic_000.npz").write_bytes(b"my own data, not a guidance file")
    before = tree_digest(tmp_path)
    job = synthetic_clip_job(0, 1.0, out / "synthetic_000.npz")
    for overwrite in (False, True):
        with pytest.raises(OutputError, match=r"synthetic_000\.npz"):
            complete_jobs([job], settings, workers=1, progress=False, overwrite=overwrite)
        assert tree_digest(tmp_path) == before


def test_a_folder_in_the_way_is_refused(tmp_path, settings):
    out = tmp_path / "out"
    (out / "synthetic_000.npz").mkdir(parents=True)
    (out / "synthetic_000.npz" / "keep.txt").write_text("mine")
    before = tree_digest(tmp_path)
    job = synthetic_clip_job(0, 1.0, out / "synthetic_000.npz")
    with pytest.raises(OutputError, match="in the way"):
        complete_jobs([job], settings, workers=1, progress=False, overwrite=True)
    assert tree_digest(tmp_path) == before


@pytest.mark.parametrize("overwrite", [False, True])
def test_own_half_written_file_is_recomputed(tmp_path, settings, overwrite):
    """A guidance file this command wrote, cut short afterwards, is recomputed; the other
    files of the folder (a note, a plot) are left as they are."""
    out = tmp_path / "out"
    jobs = [synthetic_clip_job(s, 1.0, out / f"synthetic_{s:03d}.npz") for s in range(2)]
    assert len(complete_jobs(jobs, settings, workers=1, progress=False)) == 2
    assert (out / MANIFEST_NAME).is_file()
    good = load_guidance(jobs[1].out_path)
    (out / "notes.txt").write_text("mine")
    (out / "plot.png").write_bytes(b"\x89PNG mine")
    data = jobs[0].out_path.read_bytes()
    jobs[0].out_path.write_bytes(data[: len(data) // 3])  # a crash mid-write, a full disk
    kept = {k: v for k, v in tree_digest(out).items() if not k.startswith("synthetic_000")}
    done = complete_jobs(jobs, settings, workers=1, progress=False, overwrite=overwrite)
    assert [d["clip"] for d in done] == ["synthetic_000"]
    assert load_guidance(jobs[0].out_path)["clip_name"] == "synthetic_000"
    after = tree_digest(out)
    assert {k: after[k] for k in kept} == kept  # the untouched clip, notes, plot, manifest
    np.testing.assert_array_equal(load_guidance(jobs[1].out_path)["q_up"], good["q_up"])


def test_own_unreadable_file_without_format_tag_needs_the_manifest(tmp_path, settings):
    """Bytes that are no npz at all count as this command's own only through the
    manifest: with it they are recomputed, without it refused."""
    out = tmp_path / "out"
    job = synthetic_clip_job(0, 1.0, out / "synthetic_000.npz")
    complete_jobs([job], settings, workers=1, progress=False)
    job.out_path.write_bytes(b"")
    assert len(complete_jobs([job], settings, workers=1, progress=False)) == 1
    job.out_path.write_bytes(b"")
    (out / MANIFEST_NAME).unlink()
    before = tree_digest(tmp_path)
    with pytest.raises(OutputError, match=r"synthetic_000\.npz"):
        complete_jobs([job], settings, workers=1, progress=False)
    assert tree_digest(tmp_path) == before


def test_missing_motions_path_is_named(tmp_path, capsys):
    missing = tmp_path / "nonexistent"
    assert _complete(missing, tmp_path / "out") == 2
    err = capsys.readouterr().err
    assert f"--motions {missing}: no such file or folder" in err
    assert "extension" not in err
    assert not (tmp_path / "out").exists()


def test_unwritable_out_is_refused_before_any_work(tmp_path, capsys):
    motions = _motions(tmp_path / "m")
    with unwritable(tmp_path / "locked") as locked:
        out = locked / "guidance"
        before = tree_digest(tmp_path)
        assert _complete(motions, out) == 2
        err = capsys.readouterr().err
        assert f"--out {out} cannot be created: {locked} is not writable" in err
        assert "Traceback" not in err and "PermissionError" not in err
        assert tree_digest(tmp_path) == before


def test_non_finite_guidance_is_never_written(tmp_path, settings):
    from mjx_async.mpc.batches import complete_clip

    job = synthetic_clip_job(0, 1.0, tmp_path / "out" / "synthetic_000.npz")
    arrays = complete_clip(job, settings)
    arrays["q_up"][1, 3, 2] = np.nan
    with pytest.raises(MpcError, match=r"synthetic_000 .*q_up of plan 1 is not finite"):
        write_clip(job, settings, arrays)
    assert not job.out_path.exists()


def test_a_clip_put_under_a_name_the_manifest_lists_is_not_ours(tmp_path, settings):
    """The manifest vouches only for files that are no readable npz: a motion clip saved
    since under a guidance file's name is refused, not replaced."""
    out = tmp_path / "out"
    job = synthetic_clip_job(0, 1.0, out / "synthetic_000.npz")
    complete_jobs([job], settings, workers=1, progress=False)
    clip = MotionClip("synthetic_000", 50.0, job.root_pos_w, job.root_quat_w, job.joint_pos)
    save_clip(clip, job.out_path)
    before = tree_digest(tmp_path)
    with pytest.raises(OutputError, match=r"synthetic_000\.npz, an npz file of format"):
        complete_jobs([job], settings, workers=1, progress=False, overwrite=True)
    assert tree_digest(tmp_path) == before
