"""``motion.segment`` and ``motions import --segment-seconds``: consecutive fixed-length
segments of a clip, the tail dropped, all-or-nothing writes, bad lengths refused."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

from mjx_async.cli import main
from mjx_async.errors import MotionError
from mjx_async.motion.clip import MotionClip, load_clip, save_clip
from mjx_async.motion.io import import_motions
from mjx_async.motion.segment import check_segment_seconds, segment_clip


def _clip(num_frames: int, fps: float = 10.0, name: str = "walk") -> MotionClip:
    """A clip whose frame index can be read back from every field (x = frame / 100 m)."""
    from mjx_async.robot import load_g1

    frames = np.arange(num_frames, dtype=np.float64)
    root = np.stack([frames / 100.0, np.zeros(num_frames), np.full(num_frames, 0.79)], axis=1)
    quat = np.tile([1.0, 0.0, 0.0, 0.0], (num_frames, 1))
    q = np.tile(load_g1().default_joint_pos_rad, (num_frames, 1))
    q[:, 0] = frames / 1000.0
    return MotionClip(name, fps, root, quat, q, source=f"{name}.csv", metadata={"licence": "x"})


def test_segments_span_consecutive_windows_sharing_their_boundary_frame() -> None:
    clip = _clip(26)  # 2.5 s at 10 Hz: two whole 1 s segments and a 0.5 s tail
    segs = segment_clip(clip, 1.0)
    assert [s.name for s in segs] == ["walk__s0", "walk__s1"]
    # segment k holds frames 10 k .. 10 k + 10 (11 frames): hand-computed from x = frame / 100
    np.testing.assert_allclose(segs[0].root_pos_w[:, 0], np.arange(0, 11) / 100.0)
    np.testing.assert_allclose(segs[1].root_pos_w[:, 0], np.arange(10, 21) / 100.0)
    np.testing.assert_allclose(segs[1].joint_pos[:, 0], np.arange(10, 21) / 1000.0)
    assert all(s.duration_s == pytest.approx(1.0) and s.fps == 10.0 for s in segs)
    assert segs[1].metadata == {
        "licence": "x",
        "segment_of": "walk",
        "segment_start_s": "1",
        "segment_seconds": "1",
    }
    assert segs[0].source == clip.source
    assert segment_clip(_clip(21), 1.0)[-1].root_pos_w[-1, 0] == pytest.approx(0.20)  # exact fit
    assert segment_clip(_clip(10), 1.0) == []  # 0.9 s: shorter than one segment


@pytest.mark.parametrize("bad", [0.0, -1.0, float("nan"), float("inf"), "ten"])
def test_a_segment_length_that_is_not_a_positive_time_is_refused(bad: object) -> None:
    with pytest.raises(MotionError, match="segment length must be"):
        check_segment_seconds(bad)  # type: ignore[arg-type]
    with pytest.raises(MotionError, match="segment length must be"):
        segment_clip(_clip(30), bad)  # type: ignore[arg-type]


def test_a_segment_under_one_frame_step_is_refused() -> None:
    with pytest.raises(MotionError, match=r"walk.csv: a 0.01 s segment is under one frame step"):
        segment_clip(_clip(30), 0.01)


def test_import_writes_the_segments_and_names_the_clips_too_short(tmp_path: Path) -> None:
    src = tmp_path / "src"
    src.mkdir()
    save_clip(_clip(26, name="long"), src / "long.npz")
    save_clip(_clip(8, name="short"), src / "short.npz")
    short: list[str] = []
    out = tmp_path / "seg"
    paths = import_motions(
        [src], out, segment_seconds=1.0, on_too_short=lambda c: short.append(c.name)
    )
    assert [p.name for p in paths] == ["long__s0.npz", "long__s1.npz"] and short == ["short"]
    back = load_clip(out / "long__s1.npz")
    np.testing.assert_allclose(back.root_pos_w[:, 0], np.arange(10, 21) / 100.0)
    assert back.metadata["segment_of"] == "long"


def test_import_with_no_whole_segment_writes_nothing_and_keeps_what_is_there(
    tmp_path: Path,
) -> None:
    src = tmp_path / "short.npz"
    save_clip(_clip(8, name="short"), src)
    out = tmp_path / "seg"
    out.mkdir()
    kept = out / "earlier.npz"
    save_clip(_clip(12, name="earlier"), kept)
    before = kept.read_bytes()
    with pytest.raises(MotionError, match=r"lasts one segment of 1 s \(nothing written\)"):
        import_motions([src], out, segment_seconds=1.0)
    assert sorted(p.name for p in out.iterdir()) == ["earlier.npz"]
    assert kept.read_bytes() == before


def test_motions_import_segment_seconds_on_the_command_line(tmp_path: Path, capsys) -> None:
    src = tmp_path / "long.npz"
    save_clip(_clip(26, name="long"), src)
    out = tmp_path / "seg"
    argv = ["motions", "import", str(src), "--out", str(out), "--segment-seconds", "1"]
    assert main(argv) == 0
    text = capsys.readouterr().out
    assert "imported 2 segment(s) of 1 s into" in text
    assert sorted(p.name for p in out.glob("*.npz")) == ["long__s0.npz", "long__s1.npz"]
    # the same again is refused by name (no --overwrite), and nothing changes
    stamp = (out / "long__s0.npz").read_bytes()
    assert main(argv) == 2
    assert "long__s0.npz" in capsys.readouterr().err
    assert (out / "long__s0.npz").read_bytes() == stamp
    assert main([*argv[:-1], "0"]) == 2
    assert "segment length must be a finite number of seconds > 0, got 0.0" in (
        capsys.readouterr().err
    )
