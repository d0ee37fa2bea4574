"""``mjx-async eval-video``: one clip tracked by a few policies, side by side in one video.

``mjx-async eval-video --policy zero-shot=student.npz --policy "with SG=post_sg.npz"
--policy "without SG=post_nosg.npz" --motions DIR --clip NAME --out compare.mp4`` evaluates
each policy on the clip exactly as ``mjx-async eval`` does (one deterministic rollout from
frame 0, domain randomization off, the policy's own env unless ``--env`` names one, MPC
guidance from ``--guidance`` for the envs that read it), renders each rollout offscreen with
MuJoCo's renderer (``mjx_async.render``: EGL or OSMesa; the camera follows each robot's
pelvis, the reference keypoints are red spheres) and tiles the renderings left to right,
each under a bar with its label. A rollout that falls ends early: its panel then holds its
last frame and its bar says when it fell. ``.mp4`` (H.264) or ``.gif``, by the suffix of
``--out``.

``tile_frames`` (one tiled frame) and ``tiled_frames`` (the streams in step) do the
tiling and need no OpenGL.
"""

from __future__ import annotations

import argparse
import dataclasses
import os
from collections.abc import Iterable, Iterator, Sequence
from pathlib import Path
from typing import Any

import numpy as np

from mjx_async.errors import ConfigError

#: Policies one video compares at most (three 480-pixel panels are 1440 pixels wide).
MAX_POLICIES = 3
#: Height of the label bar above each panel (pixels).
LABEL_BAR_PX = 24
#: Pixels between two panels.
GAP_PX = 4
#: Tiled frames are padded to a multiple of this many pixels (``render.write_video``'s
#: H.264 macro block).
PAD_TO = 8
VIDEO_SUFFIXES = (".mp4", ".gif")
#: The motion set name of the clip inside the evaluation (it appears nowhere in the video).
_SET = "clip"


def parse_video_policies(specs: Sequence[str]) -> list[tuple[str, str]]:
    """``--policy [LABEL=]P`` values -> ``[(label, spec)]`` in order; a bare ``P`` is
    labelled by its file name without suffix. 1 to ``MAX_POLICIES`` policies, labels
    distinct."""
    out: list[tuple[str, str]] = []
    for spec in specs:
        label, sep, rest = spec.partition("=")
        if sep and label and os.sep not in label:
            item = (label.strip(), rest)
        else:
            item = (Path(spec).stem or spec, spec)
        if not item[0]:
            raise ConfigError(f"--policy {spec!r}: an empty label")
        if item[0] in {lab for lab, _ in out}:
            raise ConfigError(f"--policy: label {item[0]!r} is given twice")
        out.append(item)
    if not out:
        raise ConfigError("eval-video needs at least one --policy")
    if len(out) > MAX_POLICIES:
        raise ConfigError(
            f"eval-video compares at most {MAX_POLICIES} policies side by side, got {len(out)}"
        )
    return out


def label_bar(width: int, text: str, height: int = LABEL_BAR_PX) -> np.ndarray:
    """A dark ``[height, width, 3]`` uint8 bar with ``text`` in white (cut to fit)."""
    from PIL import Image, ImageDraw, ImageFont

    img = Image.new("RGB", (max(int(width), 1), max(int(height), 1)), (30, 30, 30))
    draw = ImageDraw.Draw(img)
    try:
        font: Any = ImageFont.load_default(size=max(8, int(height * 0.6)))
    except TypeError:  # Pillow < 10.1: the fixed bitmap font
        font = ImageFont.load_default()
    shown = text
    while shown and draw.textlength(shown, font=font) > width - 6:
        shown = shown[:-1]
    if shown != text and len(shown) > 1:
        shown = shown[:-1] + "~"
    box = draw.textbbox((0, 0), shown or " ", font=font)
    y = max(0, (height - (box[3] - box[1])) // 2 - box[1])
    draw.text((4, y), shown, fill=(255, 255, 255), font=font)
    return np.asarray(img, np.uint8)


def tile_frames(
    frames: Sequence[np.ndarray],
    labels: Sequence[str],
    *,
    bar_px: int = LABEL_BAR_PX,
    gap_px: int = GAP_PX,
) -> np.ndarray:
    """One video frame: ``frames`` (RGB ``[H_i, W_i, 3]`` uint8) left to right, each under
    a label bar, ``gap_px`` black pixels between them, shorter ones padded at the bottom
    with black. Height ``bar_px + max H_i``, width ``sum W_i + gap_px (n - 1)``, both
    padded with black up to a multiple of ``PAD_TO`` (the encoder's macro block: it would
    otherwise rescale the frame)."""
    if not frames or len(frames) != len(labels):
        raise ValueError(f"{len(frames)} frames for {len(labels)} labels (need >= 1, equal)")
    panels = []
    for f in frames:
        a = np.asarray(f)
        if a.ndim != 3 or a.shape[2] != 3:
            raise ValueError(f"a frame must be [H, W, 3] RGB, got shape {list(a.shape)}")
        panels.append(a.astype(np.uint8, copy=False))
    h = max(p.shape[0] for p in panels)
    cols: list[np.ndarray] = []
    for k, (p, label) in enumerate(zip(panels, labels, strict=True)):
        if k:
            cols.append(np.zeros((bar_px + h, gap_px, 3), np.uint8))
        body = np.zeros((h, p.shape[1], 3), np.uint8)
        body[: p.shape[0]] = p
        cols.append(np.concatenate([label_bar(p.shape[1], label, bar_px), body], axis=0))
    out = np.concatenate(cols, axis=1)
    pad_h, pad_w = (-out.shape[0]) % PAD_TO, (-out.shape[1]) % PAD_TO
    if pad_h or pad_w:
        out = np.pad(out, ((0, pad_h), (0, pad_w), (0, 0)))
    return out


def tiled_frames(
    streams: Sequence[Iterable[np.ndarray]],
    labels: Sequence[str],
    *,
    ended: Sequence[str] | None = None,
    bar_px: int = LABEL_BAR_PX,
    gap_px: int = GAP_PX,
) -> Iterator[np.ndarray]:
    """The streams of frames tiled in step (``tiled_steps`` of their frames, ``None`` for a
    stream once it has ended), as long as the longest."""
    if len(streams) != len(labels):
        raise ValueError(f"{len(streams)} streams for {len(labels)} labels")

    def steps() -> Iterator[list[np.ndarray | None]]:
        iters = [iter(s) for s in streams]
        done = [False] * len(iters)
        while True:
            frames: list[np.ndarray | None] = []
            for k, it in enumerate(iters):
                frame = None if done[k] else next(it, None)
                done[k] = frame is None
                frames.append(frame)
            if all(done):
                return
            yield frames

    return tiled_steps(steps(), labels, ended=ended, bar_px=bar_px, gap_px=gap_px)


def tiled_steps(
    steps: Iterable[Sequence[np.ndarray | None]],
    labels: Sequence[str],
    *,
    ended: Sequence[str] | None = None,
    bar_px: int = LABEL_BAR_PX,
    gap_px: int = GAP_PX,
) -> Iterator[np.ndarray]:
    """Each step's frames tiled (``tile_frames``), one per panel; a panel whose frame is
    ``None`` has ended (for good): it holds its last frame, and its label then gets `` - ``
    and its ``ended`` text (e.g. ``"fell at 3.2 s"``; none: ``"ended"``). A panel with no
    frame at all is black, the size of the first frame of another panel."""
    notes = list(ended) if ended is not None else ["ended"] * len(labels)
    last: list[np.ndarray | None] = [None] * len(labels)
    done = [False] * len(labels)
    for frames in steps:
        if len(frames) != len(labels):
            raise ValueError(f"{len(frames)} frames in a step for {len(labels)} labels")
        for k, f in enumerate(frames):
            if f is None:
                done[k] = True
            elif not done[k]:
                last[k] = np.asarray(f)
        if all(done):
            return
        shape = next(f.shape for f in last if f is not None)
        tiles = [f if f is not None else np.zeros(shape, np.uint8) for f in last]
        shown = [
            f"{lab} - {note}" if d and note else lab
            for lab, note, d in zip(labels, notes, done, strict=True)
        ]
        yield tile_frames(tiles, shown, bar_px=bar_px, gap_px=gap_px)


def write_frames(frames: Iterable[np.ndarray], path: str | os.PathLike[str], fps: float) -> Path:
    """An mp4 (``render.write_video``) or a GIF (by ``path``'s suffix), atomically."""
    path = Path(path)
    if path.suffix.lower() == ".gif":
        import imageio.v2 as imageio

        path.parent.mkdir(parents=True, exist_ok=True)
        tmp = path.with_name(path.stem + ".tmp" + path.suffix)
        try:
            with imageio.get_writer(tmp, mode="I", duration=1000.0 / fps, loop=0) as w:
                for frame in frames:
                    w.append_data(frame)
        except BaseException:
            tmp.unlink(missing_ok=True)
            raise
        os.replace(tmp, path)
        return path
    from mjx_async.render import write_video

    return write_video(frames, path, fps=fps)


# --------------------------------------------------------------------------- rollouts


@dataclasses.dataclass(frozen=True)
class Rollout:
    """One policy's rollout of the clip: its label, the record and its fail step (-1:
    none)."""

    label: str
    record: Any
    fail_step: int


def evaluate_on_clip(
    policies: Sequence[tuple[str, str]],
    clip_file: Path,
    clip_name: str,
    *,
    env_name: str | None,
    guidance: Sequence[str | os.PathLike[str]],
    settings: Any,
    env_sets: Sequence[str] = (),
    npz_forward: str = "numpy",
    progress: Any = print,
) -> list[Rollout]:
    """Evaluate each ``(label, spec)`` on the one clip as a suite row does
    (``suites._run_row``); ``ConfigError`` with the reason for a policy that cannot run
    (no env known for a scripted policy, guidance missing, a size mismatch)."""
    from mjx_async.eval.policies import load_policy_spec
    from mjx_async.eval.suites import (
        MotionList,
        Suite,
        SuiteRow,
        _JointSets,
        _run_row,
        release_compiled,
    )

    listed = MotionList(clip_file, (clip_name,), (clip_file,), (clip_file.parent,))
    joint = _JointSets.load({_SET: listed}, None)
    suite = Suite("video", "side-by-side video", (), ())
    guide = {_SET: [str(g) for g in guidance]} if guidance else {}
    envs: dict[Any, Any] = {}
    evaluator: dict[str, Any] = {}  # one compiled evaluation at a time (``_run_row``)
    out = []
    for label, spec in policies:
        policy = load_policy_spec(spec, npz_forward)
        env = env_name or policy.env_name
        if env is None:
            raise ConfigError(
                f"--policy {label}={spec}: its env is not known (a scripted policy or one "
                "without metadata): name it with --env"
            )
        row = SuiteRow(label, "video", env)
        (res,) = _run_row(
            suite,
            row,
            joint,
            {"video": policy},
            None,
            settings,
            env_sets,
            envs,
            evaluator,
            progress or (lambda _: None),
            guide,
        )
        if not res.available:
            raise ConfigError(f"--policy {label}={spec}: cannot run on env '{env}': {res.reason}")
        out.append(Rollout(label, res.record, int(res.record.fail_step[0])))
    if evaluator:
        evaluator.clear()
        release_compiled()
    return out


def render_side_by_side(
    rollouts: Sequence[Rollout],
    path: str | os.PathLike[str],
    *,
    fps: float = 25.0,
    width: int = 480,
    height: int = 360,
) -> Path:
    """Render the rollouts (``report.episode_qpos``) in step with one renderer
    (``render.render_qpos_panels``) and write them tiled (``tiled_steps``) to ``path``.
    Raises ``render.RenderUnavailableError`` where no offscreen OpenGL works."""
    from mjx_async.eval.report import episode_qpos
    from mjx_async.render import render_qpos_panels

    qposes, markers, ended, rates = [], [], [], []
    for r in rollouts:
        qpos, marks, rate = episode_qpos(r.record, 0, fps)
        qposes.append(qpos)
        markers.append(marks)
        rates.append(rate)
        t = r.fail_step * r.record.control_dt_s
        ended.append(f"fell at {t:.1f} s" if r.fail_step >= 0 else "")
    steps = render_qpos_panels(qposes, width=width, height=height, markers_w=markers)
    return write_frames(
        tiled_steps(steps, [r.label for r in rollouts], ended=ended), path, rates[0]
    )


# --------------------------------------------------------------------------- CLI


def add_arguments(p: argparse.ArgumentParser) -> None:
    """The ``eval-video`` sub-command's arguments (no heavy imports)."""
    p.add_argument(
        "--policy",
        action="append",
        default=[],
        required=True,
        metavar="[LABEL=]P",
        help=f"a policy as for `mjx-async eval` (run folder, checkpoint, exported .npz, "
        f"'hold', 'replay'), under the panel label LABEL (default: the file name); 1 to "
        f"{MAX_POLICIES}, left to right",
    )
    p.add_argument(
        "--motions", type=Path, required=True, help="folder of internal npz clips holding the clip"
    )
    p.add_argument(
        "--clip", default=None, help="the clip's name (default: the folder's first clip)"
    )
    p.add_argument("--out", type=Path, required=True, help="the video: FILE.mp4 or FILE.gif")
    p.add_argument(
        "--env",
        default=None,
        help="registry env of every rollout (default: each policy's own, from its run or "
        "export metadata; required for 'hold' / 'replay')",
    )
    p.add_argument(
        "--guidance",
        action="append",
        default=[],
        metavar="DIR",
        help="MPC guidance of the clip (`mjx-async mpc complete`) for the envs that read it "
        "(ASYNC-CA); repeatable",
    )
    p.add_argument("--max-seconds", type=float, default=None, help="at most this long")
    p.add_argument("--seed", type=int, default=0, help="evaluation PRNG seed")
    p.add_argument("--fps", type=float, default=25.0, help="video frame rate")
    p.add_argument("--width", type=int, default=480, help="width of one panel in pixels")
    p.add_argument("--height", type=int, default=360, help="height of one panel in pixels")
    p.add_argument(
        "--set",
        action="append",
        default=[],
        metavar="env.FIELD=VALUE",
        help="override an env config field of every rollout (repeatable)",
    )
    p.add_argument(
        "--overwrite", action="store_true", help="replace --out if it exists (else refused)"
    )
    from mjx_async.eval.command import add_run_arguments

    add_run_arguments(p)


def _find_clip(folder: Path, name: str | None) -> tuple[Path, str]:
    """``(file, clip name)`` of clip ``name`` in ``folder`` (``None``: its first clip)."""
    from mjx_async.errors import MotionError
    from mjx_async.motion.clip import load_clip
    from mjx_async.motion.io import clip_file_name

    if not folder.is_dir():
        raise MotionError(f"--motions {folder}: not a folder")
    files = sorted(folder.glob("*.npz"))
    if not files:
        raise MotionError(f"--motions {folder}: no .npz motion clips in this folder")
    if name is None:
        return files[0], load_clip(files[0]).name
    for stem in dict.fromkeys((clip_file_name(name), f"{name}.npz")):
        if (folder / stem).is_file():
            return folder / stem, name
    for f in files:  # a file named otherwise that holds the clip
        if load_clip(f).name == name:
            return f, name
    raise MotionError(f"--clip {name!r}: not in {folder} ({len(files)} clips)")


def run(args: argparse.Namespace) -> int:
    """Handle ``mjx-async eval-video``."""
    from mjx_async.eval.command import enable_gpu_determinism, max_steps_of
    from mjx_async.outputs import check_output_file
    from mjx_async.render import select_gl_backend

    if getattr(args, "gpu_deterministic", True):
        enable_gpu_determinism()  # before anything below starts JAX
    select_gl_backend()  # before anything below imports mujoco (it reads MUJOCO_GL once)
    out = Path(args.out)
    if out.suffix.lower() not in VIDEO_SUFFIXES:
        raise ConfigError(f"--out {out}: give a {' or '.join(VIDEO_SUFFIXES)} file")
    check_output_file(out, "--out")
    if out.exists() and not args.overwrite:
        raise ConfigError(f"--out {out} exists; pass --overwrite to replace it")
    for flag in ("width", "height"):
        if getattr(args, flag) < 16:
            raise ConfigError(f"--{flag} must be >= 16 pixels, got {getattr(args, flag)}")
    if not args.fps > 0:
        raise ConfigError(f"--fps must be > 0, got {args.fps}")
    policies = parse_video_policies(args.policy)
    for g in args.guidance:
        if not Path(g).is_dir():
            raise ConfigError(f"--guidance {g}: not a folder")
    from mjx_async.eval.rollout import EvalSettings
    from mjx_async.eval.suites import check_env_sets

    check_env_sets(args.set)
    clip_file, clip_name = _find_clip(Path(args.motions), args.clip)
    settings = EvalSettings(
        seed=args.seed, num_envs=1, max_clips=None, max_steps=max_steps_of(args.max_seconds)
    )
    rollouts = evaluate_on_clip(
        policies,
        clip_file,
        clip_name,
        env_name=args.env,
        guidance=args.guidance,
        settings=settings,
        env_sets=args.set,
        npz_forward=str(getattr(args, "npz_forward", "numpy") or "numpy"),
    )
    for r in rollouts:
        fell = f"fell at step {r.fail_step}" if r.fail_step >= 0 else "no fall"
        print(f"eval-video: {r.label}: {clip_name}, {fell}")
    print(render_side_by_side(rollouts, out, fps=args.fps, width=args.width, height=args.height))
    return 0
