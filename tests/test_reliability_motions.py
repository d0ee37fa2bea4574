"""Motion clips: physical ranges and real dtypes at validation, a bank checked before any
compile, and ``motions import`` all or nothing over its output folder (issue 55)."""

from __future__ import annotations

import os
from pathlib import Path

import numpy as np
import pytest
from reliability_common import tree_digest, unwritable

from mjx_async.cli import main
from mjx_async.errors import MotionError, MotionFormatError, OutputError
from mjx_async.motion import clip as clip_mod
from mjx_async.motion.bank import MotionBank
from mjx_async.motion.clip import MotionClip, load_clip, save_clip
from mjx_async.motion.io import import_motions, load_gmr_pickle

T = 20


@pytest.fixture(scope="module")
def clip(g1) -> MotionClip:
    t = np.arange(T) / 50.0
    root = np.stack([0.3 * t, 0 * t, 0.79 + 0 * t], axis=1)
    quat = np.tile([1.0, 0, 0, 0], (T, 1))
    joints = np.tile(g1.default_joint_pos_rad, (T, 1))
    return MotionClip("walk", 50.0, root, quat, joints, source="test")


# --------------------------------------------------------------------------- validation


@pytest.mark.parametrize(
    ("change", "field"),
    [
        ({"fps": 1e-300}, "fps"),
        ({"fps": 1e9}, "fps"),
        ({"fps": 0.2}, "fps"),  # 20 frames at 0.2 Hz: 95 s, a plausible length, but 0.2 Hz
        ({"root_pos_w": "1e300"}, r"root_pos_w\[3, 0\] = 1e\+300 m"),
        ({"root_pos_w": "z"}, r"root_pos_w\[3, 2\] = 790 m .*\(z;"),
    ],
)
def test_absurd_values_are_refused_naming_the_field(clip, change, field):
    changes = dict(change)
    if changes.get("root_pos_w") == "1e300":
        root = clip.root_pos_w.copy()
        root[3, 0] = 1e300
        changes["root_pos_w"] = root
    elif changes.get("root_pos_w") == "z":  # millimetres for metres
        root = clip.root_pos_w.copy()
        root[3:, 2] *= 1000.0
        changes["root_pos_w"] = root
    with pytest.raises(MotionError, match=field) as e:
        clip.replace(**changes)
    assert "test:" in str(e.value)  # the clip's source


def test_duration_is_bounded(clip):
    n = int(clip_mod.MAX_DURATION_S * 1.0) + 2  # one frame too many at 1 Hz
    root = np.tile(clip.root_pos_w[:1], (n, 1))
    with pytest.raises(MotionError, match=r"test: .* more than the 3600 s"):
        clip.replace(
            fps=1.0,
            root_pos_w=root,
            root_quat_w=np.tile(clip.root_quat_w[:1], (n, 1)),
            joint_pos=np.tile(clip.joint_pos[:1], (n, 1)),
        )


@pytest.mark.parametrize("dtype", [np.complex128, np.bool_, np.str_, object, np.int64])
@pytest.mark.parametrize("field", ["joint_pos", "root_pos_w", "root_quat_w"])
def test_arrays_must_be_real_numbers(clip, dtype, field):
    value = getattr(clip, field).astype(dtype)
    with pytest.raises(MotionError, match=rf"test: {field} must hold real floating-point"):
        clip.replace(**{field: value})


def test_fps_must_be_a_real_number(clip):
    with pytest.raises(MotionError, match="fps must hold real"):
        clip.replace(fps=True)
    with pytest.raises(MotionError, match="fps must hold real"):
        clip.replace(fps=50 + 0j)


def test_loaders_refuse_non_real_dtypes(tmp_path, clip):
    import pickle

    from mjx_async.motion.io import quat_wxyz_to_xyzw

    data = {
        "fps": 50.0,
        "root_pos": clip.root_pos_w,
        "root_rot": quat_wxyz_to_xyzw(clip.root_quat_w),
        "dof_pos": clip.joint_pos.astype(np.complex64),
    }
    path = tmp_path / "complex.pkl"
    path.write_bytes(pickle.dumps(data, protocol=2))
    with pytest.raises(
        MotionFormatError, match=r"complex\.pkl: dof_pos must hold real .*complex64"
    ):
        load_gmr_pickle(path)
    bad = tmp_path / "bool.npz"
    np.savez(
        bad,
        format=np.array(clip_mod.NPZ_FORMAT),
        name=np.array("b"),
        fps=np.array(50.0),
        root_pos_w=clip.root_pos_w,
        root_quat_w=clip.root_quat_w,
        joint_pos=clip.joint_pos.astype(bool),
    )
    with pytest.raises(MotionError, match="joint_pos must hold real floating-point numbers"):
        load_clip(bad)


def test_bank_refuses_values_not_finite_in_float32_before_compiling(clip, monkeypatch):
    """A clip that got round validation (here: its root set afterwards, and the bank's
    resampling, which validates again, skipped) holding a value that overflows float32
    is named by the bank, before any env exists."""
    import mjx_async.motion.bank as bank_mod

    root = clip.root_pos_w.copy()
    root[5, 1] = 1e39
    bad = clip.replace(name="overflow")
    object.__setattr__(bad, "root_pos_w", root)
    monkeypatch.setattr(bank_mod, "resample", lambda c, fps: c)
    with pytest.raises(MotionError, match=r"clip 'overflow' \(test\): root_pos_w at frame 5"):
        MotionBank.from_clips([clip, bad])


# --------------------------------------------------------------------------- import


def _sources(folder: Path, clip: MotionClip, names=("a", "b", "c")) -> list[Path]:
    return [save_clip(clip.replace(name=n, source=n), folder / f"{n}.npz") for n in names]


def _import(sources, out: Path, *extra: str) -> int:
    return main(["motions", "import", *map(str, sources), "--out", str(out), *extra])


def test_import_refuses_to_replace_clips_without_overwrite(tmp_path, clip, capsys):
    out = tmp_path / "out"
    save_clip(clip.replace(name="b", source="precious"), out / "b.npz")
    save_clip(clip.replace(name="other", source="other"), out / "other.npz")
    sources = _sources(tmp_path / "src", clip)
    before = tree_digest(tmp_path)
    assert _import(sources, out) == 2
    err = capsys.readouterr().err
    assert f"{out} already holds 1 of the files to write (b.npz)" in err
    assert "--overwrite" in err
    assert tree_digest(tmp_path) == before


def test_import_with_overwrite_says_what_it_replaces(tmp_path, clip, capsys):
    out = tmp_path / "out"
    save_clip(clip.replace(name="b", source="precious"), out / "b.npz")
    save_clip(clip.replace(name="other", source="other"), out / "other.npz")
    other = tree_digest(out)["other.npz"]
    sources = _sources(tmp_path / "src", clip)
    assert _import(sources, out, "--overwrite") == 0
    printed = capsys.readouterr().out
    assert f"replaced {out / 'b.npz'}" in printed and "replaced" not in printed.split("b.npz")[1]
    assert load_clip(out / "b.npz").source == "b"
    assert tree_digest(out)["other.npz"] == other
    assert sorted(p.name for p in out.iterdir()) == ["a.npz", "b.npz", "c.npz", "other.npz"]


def test_import_failing_while_renaming_leaves_the_folder_as_it_was(tmp_path, clip, monkeypatch):
    """The last rename fails (after two clips, one of them replacing an existing clip,
    are in place): both are undone and the replaced clip comes back."""
    out = tmp_path / "out"
    save_clip(clip.replace(name="a", source="precious"), out / "a.npz")
    sources = _sources(tmp_path / "src", clip)
    before = tree_digest(tmp_path)
    real_replace = os.replace
    calls = []

    def flaky(src, dst):
        calls.append(Path(dst).name)
        if Path(dst).name == "c.npz" and Path(dst).parent == out:
            raise OSError(28, "No space left on device")
        return real_replace(src, dst)

    import mjx_async.staged_write as staged

    monkeypatch.setattr(staged.os, "replace", flaky)
    with pytest.raises(OSError, match="No space left"):
        import_motions(sources, out, overwrite=True)
    monkeypatch.undo()
    assert "a.npz" in calls and "b.npz" in calls  # the failure came after real renames
    assert tree_digest(tmp_path) == before
    assert load_clip(out / "a.npz").source == "precious"


def test_import_failing_while_writing_creates_no_folder(tmp_path, clip, monkeypatch):
    out = tmp_path / "new" / "out"
    sources = _sources(tmp_path / "src", clip)
    before = tree_digest(tmp_path)
    import mjx_async.motion.io as mio

    real_save = mio.save_clip

    def failing(c, path):
        if c.name == "c":
            raise OSError(28, "No space left on device")
        return real_save(c, path)

    monkeypatch.setattr(mio, "save_clip", failing)
    with pytest.raises(OSError):
        import_motions(sources, out)
    assert tree_digest(tmp_path) == before
    assert not (tmp_path / "new").exists()


def test_import_never_replaces_its_own_source(tmp_path, clip):
    sources = _sources(tmp_path / "src", clip)
    before = tree_digest(tmp_path)
    with pytest.raises(OutputError, match=r"a\.npz: importing it into .* would replace the source"):
        import_motions(sources, tmp_path / "src", overwrite=True, max_joint_speed_radps=5.0)
    assert tree_digest(tmp_path) == before


def test_import_into_an_unwritable_folder_is_refused_before_reading(tmp_path, clip, capsys):
    sources = _sources(tmp_path / "src", clip)
    with unwritable(tmp_path / "locked") as locked:
        before = tree_digest(tmp_path)
        assert _import(sources, locked) == 2
        err = capsys.readouterr().err
        assert f"--out {locked} is not writable" in err and "Traceback" not in err
        # checked before the sources are read: a missing source is not what is reported
        assert _import([tmp_path / "missing.csv"], locked / "sub") == 2
        assert f"--out {locked / 'sub'} cannot be created" in capsys.readouterr().err
        assert tree_digest(tmp_path) == before


def test_import_refuses_an_out_that_is_a_file(tmp_path, clip):
    sources = _sources(tmp_path / "src", clip)
    (tmp_path / "file").write_text("mine")
    with pytest.raises(OutputError, match=r"--out .*file is a file, not a folder"):
        import_motions(sources, tmp_path / "file")
