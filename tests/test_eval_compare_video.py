"""``mjx-async eval-video`` (eval/compare_video.py): tiling synthetic frames side by side
under labels, streams of different lengths, the mp4 / gif writer, the argument checks
(before anything runs) and, in the slow tier where offscreen OpenGL works, one real
video of two rollouts."""

from __future__ import annotations

import os
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest
from eval_common import ENV_SETS, write_clips

from mjx_async.errors import ConfigError
from mjx_async.eval import compare_video as cv


def _frame(h: int, w: int, value: int) -> np.ndarray:
    return np.full((h, w, 3), value, np.uint8)


def test_tile_frames_places_panels_under_label_bars() -> None:
    a, b = _frame(20, 30, 200), _frame(14, 22, 100)
    out = cv.tile_frames([a, b], ["zero-shot", "with SG"], bar_px=10, gap_px=4)
    # height bar + max H = 30 -> 32, width 30 + 4 + 22 = 56 -> 56 (multiples of PAD_TO)
    assert out.shape == (32, 56, 3) and out.dtype == np.uint8
    assert (out[10:30, :30] == 200).all()  # panel a below its bar
    assert (out[:, 30:34] == 0).all()  # the gap
    assert (out[10:24, 34:56] == 100).all() and (out[24:30, 34:56] == 0).all()  # b, padded
    assert (out[30:] == 0).all()  # padding to the macro block
    for cols in (slice(0, 30), slice(34, 56)):
        bar = out[:10, cols]
        assert (bar == 30).any() and (bar > 200).any(), "a dark bar with white text"


def test_tile_frames_refuses_bad_input() -> None:
    with pytest.raises(ValueError, match="2 frames for 1 labels"):
        cv.tile_frames([_frame(8, 8, 0)] * 2, ["a"])
    with pytest.raises(ValueError, match=r"\[H, W, 3\]"):
        cv.tile_frames([np.zeros((8, 8), np.uint8)], ["a"])


def test_tiled_frames_hold_the_last_frame_of_a_stream_that_ends(monkeypatch) -> None:
    texts: list[str] = []
    real = cv.label_bar

    def spy(width: int, text: str, height: int = cv.LABEL_BAR_PX) -> np.ndarray:
        texts.append(text)
        return real(width, text, height)

    monkeypatch.setattr(cv, "label_bar", spy)
    long = [_frame(16, 16, v) for v in (10, 20, 30)]
    short = [_frame(16, 16, 99)]
    frames = list(cv.tiled_frames([long, short], ["a", "b"], ended=["", "fell at 0.0 s"]))
    assert len(frames) == 3
    bar = cv.LABEL_BAR_PX
    assert [int(f[bar + 1, 1, 0]) for f in frames] == [10, 20, 30]
    assert all(int(f[bar + 1, 16 + cv.GAP_PX + 1, 0]) == 99 for f in frames)  # held
    assert texts == ["a", "b", "a", "b - fell at 0.0 s", "a", "b - fell at 0.0 s"]
    assert list(cv.tiled_frames([[], []], ["a", "b"])) == []
    # a stream with no frame at all is black beside the others
    (only,) = cv.tiled_frames([[_frame(16, 16, 50)], []], ["a", "b"])
    assert int(only[bar + 1, 16 + cv.GAP_PX + 1, 0]) == 0


@pytest.mark.parametrize("suffix", [".gif", ".mp4"])
def test_write_frames_by_suffix(tmp_path: Path, suffix: str) -> None:
    import imageio.v2 as imageio

    frames = [
        cv.tile_frames([_frame(32, 32, v), _frame(32, 32, 255 - v)], ["x", "y"])
        for v in (0, 120, 240)
    ]
    path = cv.write_frames(iter(frames), tmp_path / f"v{suffix}", fps=10)
    assert path.is_file() and not list(tmp_path.glob("*.tmp*"))
    back = [f for f in imageio.get_reader(path)]  # not list(): its len() is inf
    assert len(back) == 3 and back[0].shape[:2] == frames[0].shape[:2]


def test_policy_labels() -> None:
    assert cv.parse_video_policies(["zero-shot=a.npz", "with SG=b.npz", "runs/c.npz"]) == [
        ("zero-shot", "a.npz"),
        ("with SG", "b.npz"),
        ("c", "runs/c.npz"),
    ]
    with pytest.raises(ConfigError, match="at most 3"):
        cv.parse_video_policies([f"p{i}=x" for i in range(4)])
    with pytest.raises(ConfigError, match="given twice"):
        cv.parse_video_policies(["a=x", "a=y"])


def test_eval_video_refuses_bad_arguments_before_running(tmp_path: Path, capsys) -> None:
    from mjx_async.cli import main

    clips = tmp_path / "m"
    clips.mkdir()
    base = ["eval-video", "--policy", "hold", "--env", "async3pt", "--motions", str(clips)]
    (tmp_path / "there.mp4").write_bytes(b"x")
    cases = [
        (["--out", str(tmp_path / "v.avi")], ".mp4 or .gif"),
        (["--out", str(tmp_path / "there.mp4")], "pass --overwrite"),
        (["--out", str(tmp_path / "v.mp4"), "--width", "4"], "--width must be >= 16"),
        (
            [
                "--out",
                str(tmp_path / "v.mp4"),
                "--policy",
                "a=hold",
                "--policy",
                "b=hold",
                "--policy",
                "c=hold",
            ],
            "at most 3",
        ),
        (["--out", str(tmp_path / "v.mp4")], "no .npz motion clips"),
        (["--out", str(tmp_path / "v.mp4"), "--set", "x=1"], "env.FIELD=VALUE"),
    ]
    for extra, needle in cases:
        assert main(base + extra) == 2, extra
        err = capsys.readouterr().err
        assert needle in err and err.count("\n") == 1, (extra, err)
    assert not (tmp_path / "v.mp4").exists()


@pytest.mark.slow
def test_eval_video_renders_two_rollouts_side_by_side(tmp_path: Path, egl) -> None:
    """The real command, MUJOCO_GL unset (it picks EGL itself): the scripted hold policy
    and the kinematic replay on one clip for 1 s at 64 x 48 pixels a panel."""
    clips = write_clips(tmp_path / "clips")
    out = tmp_path / "compare.mp4"
    cmd = [sys.executable, "-m", "mjx_async.cli", "eval-video", "--policy", "hold"]
    cmd += ["--policy", "kinematic=replay", "--env", "async3pt", "--motions", str(clips)]
    cmd += ["--clip", "reach_000", "--out", str(out), "--max-seconds", "1"]
    cmd += ["--width", "64", "--height", "48", "--fps", "10"]
    for s in ENV_SETS:
        cmd += ["--set", s]
    env = {k: v for k, v in egl.items() if k not in ("MUJOCO_GL", "DISPLAY")}
    res = subprocess.run(cmd, env=env, capture_output=True, text=True, timeout=900)
    assert res.returncode == 0, res.stderr[-2000:]
    assert "eval-video: kinematic: reach_000, no fall" in res.stdout
    import imageio.v2 as imageio

    frames = [f for f in imageio.get_reader(out)]  # not list(): its len() is inf
    assert len(frames) == 10
    pad = lambda n: -(-n // cv.PAD_TO) * cv.PAD_TO  # noqa: E731
    assert frames[0].shape == (pad(48 + cv.LABEL_BAR_PX), pad(2 * 64 + cv.GAP_PX), 3)
    assert os.path.getsize(out) > 1000


_PANELS_SCRIPT = """
import numpy as np
from mjx_async import render
from mjx_async.robot import load_render_model

q0 = load_render_model().qpos0.copy()
q0[2] = 0.8
long = np.tile(q0, (6, 1))
long[:, 0] = np.linspace(0.0, 0.5, 6)
short = np.tile(q0, (2, 1))
steps = list(render.render_qpos_panels([long, short], width=64, height=48))
assert len(steps) == 6
assert [f[1] is None for f in steps] == [False, False, True, True, True, True]
alone = list(render.render_qpos_frames(long, width=64, height=48))
assert all(np.array_equal(s[0], a) for s, a in zip(steps, alone, strict=True))
assert not np.array_equal(alone[0], alone[-1])  # the camera follows the moving pelvis
try:
    next(render.render_qpos_panels([long, short], markers_w=[None]))
    raise SystemExit("a marker list of the wrong length was accepted")
except ValueError as e:
    assert "marker sequences" in str(e)
print("panels ok")
"""


def test_panels_render_in_step_from_one_renderer_as_each_alone(egl) -> None:
    """Two pelvis tracks of different lengths rendered side by side: the longer one's frames
    after the shorter has ended are those it renders alone. (With one renderer per track,
    interleaved, closing the shorter one's broke the other's later frames under EGL.) In a
    subprocess: this process may have imported mujoco without EGL."""
    env = {**egl, "MUJOCO_GL": "egl", "JAX_PLATFORMS": "cpu"}
    res = subprocess.run(
        [sys.executable, "-c", _PANELS_SCRIPT], env=env, capture_output=True, text=True, timeout=300
    )
    assert res.returncode == 0 and "panels ok" in res.stdout, res.stderr[-2000:]


def test_tiled_steps_hold_ended_panels_and_refuse_a_wrong_count() -> None:
    a, b = _frame(16, 16, 10), _frame(16, 16, 99)
    frames = list(cv.tiled_steps([[a, b], [a, None], [a, None]], ["a", "b"], ended=["", "x"]))
    bar = cv.LABEL_BAR_PX
    assert len(frames) == 3
    assert all(int(f[bar + 1, 16 + cv.GAP_PX + 1, 0]) == 99 for f in frames)
    assert list(cv.tiled_steps([[None, None]], ["a", "b"])) == []
    with pytest.raises(ValueError, match="2 labels"):
        list(cv.tiled_steps([[a]], ["a", "b"]))
