"""End-to-end motion commands: import, info, generate, plot, render."""

from __future__ import annotations

import subprocess
import sys

import numpy as np

from mjx_async.cli import main
from mjx_async.motion.clip import load_clip


def test_import_and_info_of_the_real_hands_up_clip(shared_motions, tmp_path, capsys):
    src = shared_motions / "g1_moves" / "B_HandsUp.csv"
    assert main(["motions", "import", str(src), "--fps", "60", "--out", str(tmp_path)]) == 0
    clip = load_clip(tmp_path / "B_HandsUp.npz")
    assert clip.fps == 60.0 and clip.num_frames > 100
    capsys.readouterr()
    assert main(["motions", "info", str(tmp_path / "B_HandsUp.npz")]) == 0
    out = capsys.readouterr().out
    assert "lowest foot" in out and "joint limits: ok" in out
    from mjx_async.motion.quality import clip_quality

    q = clip_quality(clip)
    # SOURCES.md: the lowest foot stays within about 2 cm of the floor.
    assert q.lowest_foot_height_min_m > -0.02 and q.lowest_foot_height_max_m < 0.02


def test_import_with_one_bad_file_writes_nothing(tmp_path, capsys):
    good = tmp_path / "good.csv"
    bad = tmp_path / "bad.csv"
    from mjx_async.robot import load_g1

    g1 = load_g1()
    row = np.concatenate([[0, 0, 0.79, 0, 0, 0, 1], g1.default_joint_pos_rad])
    np.savetxt(good, np.stack([row, row, row]), delimiter=",")
    bad.write_text(",".join(["0.1"] * 35) + "\n")
    out = tmp_path / "out"
    code = main(["motions", "import", str(good), str(bad), "--fps", "30", "--out", str(out)])
    assert code == 2
    assert "bad.csv" in capsys.readouterr().err
    assert not out.exists() or not any(out.iterdir())


def test_generate_plot_and_info_of_a_small_set(tmp_path, capsys):
    out = tmp_path / "set"
    assert main(["motions", "generate", "--out", str(out), "--num", "2", "--workers", "1"]) == 0
    text = capsys.readouterr().out
    assert "2 clips" in text
    clips = sorted(out.glob("*.npz"))
    assert len(clips) == 2 and (out / "manifest.json").is_file()
    png = tmp_path / "clip.png"
    assert main(["motions", "plot", str(clips[0]), "--out", str(png)]) == 0
    assert png.stat().st_size > 20_000
    assert main(["motions", "info", str(out)]) == 0
    assert "2 clips" in capsys.readouterr().out


def test_render_a_short_video(tmp_path, egl):
    from mjx_async.motion.clip import save_clip
    from mjx_async.motion.procedural import generate_clip

    clip_path = save_clip(generate_clip("wave", seed=1, duration_s=2.0), tmp_path / "w.npz")
    video = tmp_path / "w.mp4"
    cmd = [sys.executable, "-m", "mjx_async.cli", "motions", "render", str(clip_path)]
    cmd += ["--out", str(video), "--seconds", "0.5", "--width", "160", "--height", "120"]
    subprocess.run(cmd, check=True, timeout=300, env=egl)
    import imageio.v2 as imageio

    frames = [f for f in imageio.get_reader(video)]  # list() fails: len() is inf
    assert len(frames) == 16 and frames[0].shape == (120, 160, 3)
    assert np.std(frames[0]) > 5.0  # a picture, not a blank frame
