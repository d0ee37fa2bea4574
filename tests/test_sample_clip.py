"""The real clip shipped for the examples (mjx_async/data/samples): present, attributed,
installed with the package, and imported by the real importer as the README does."""

from __future__ import annotations

import fnmatch
import hashlib
import re
import shlex
import tomllib
from pathlib import Path

from mjx_async.cli import main
from mjx_async.motion.clip import load_clip
from mjx_async.motion.quality import clip_quality

REPO = Path(__file__).resolve().parents[1]
SAMPLES = REPO / "mjx_async" / "data" / "samples"
CLIP = SAMPLES / "B_HandsUp.csv"


def test_sample_clip_is_small_attributed_and_package_data():
    assert CLIP.is_file() and CLIP.stat().st_size <= 200_000
    card = (SAMPLES / "README.md").read_text()
    assert "CC BY 4.0" in card and "creativecommons.org/licenses/by/4.0" in card
    assert "experientialtech/g1-moves" in card
    assert hashlib.sha256(CLIP.read_bytes()).hexdigest() in card  # unmodified, as said
    config = tomllib.loads((REPO / "pyproject.toml").read_text())
    setuptools = config["tool"]["setuptools"]
    assert "mjx_async.data.samples" in setuptools["packages"]
    patterns = setuptools["package-data"]["mjx_async.data.samples"]
    for f in (CLIP, SAMPLES / "README.md"):
        assert any(fnmatch.fnmatch(f.name, p) for p in patterns), f"{f} is not package data"


def _readme_import_command() -> list[str]:
    """The README's `motions import` example of the sample clip, as an argv for main()."""
    text = (REPO / "README.md").read_text()
    lines = re.findall(r"^\.venv/bin/mjx-async (motions import \S*samples\S*\.csv.*)$", text, re.M)
    assert lines, "the README has no `motions import` example of the shipped clip"
    return shlex.split(lines[0].split("#")[0])


def test_readme_import_example_imports_the_sample(tmp_path, monkeypatch, capsys):
    argv = _readme_import_command()
    out = argv[argv.index("--out") + 1]
    monkeypatch.chdir(tmp_path)
    (tmp_path / "mjx_async").symlink_to(REPO / "mjx_async")  # the clone's relative path
    assert main(argv) == 0
    clip = load_clip(tmp_path / out / "B_HandsUp.npz")
    assert clip.fps == 60.0 and clip.num_frames == 442
    q = clip_quality(clip)
    assert abs(q.lowest_foot_height_min_m) < 0.02 and abs(q.lowest_foot_height_max_m) < 0.02
    capsys.readouterr()
    assert main(["motions", "info", str(tmp_path / out / "B_HandsUp.npz")]) == 0
    assert "joint limits: ok" in capsys.readouterr().out
