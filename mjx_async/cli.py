"""The ``mjx-async`` command line.

This is the composition root: each sub-command imports what it needs inside its handler,
so ``mjx-async --help`` stays fast and a CPU-only user never imports what a command does
not use. Errors of the project's hierarchy print one clear line and exit with status 2.
"""

from __future__ import annotations

import argparse
import sys
from collections.abc import Sequence
from pathlib import Path

DEFAULT_QUICKSTART_DIR = Path("runs") / "quickstart"


# --------------------------------------------------------------------------- motions


def _cmd_motions_generate(args: argparse.Namespace) -> int:
    from mjx_async.motion.procedural import generate_default_set
    from mjx_async.motion.summary import summarize_motion_dir

    generate_default_set(
        args.out, num_clips=args.num, seed=args.seed, workers=args.workers, progress=True
    )
    print(summarize_motion_dir(args.out))
    return 0


def _cmd_motions_import(args: argparse.Namespace) -> int:
    from mjx_async.motion.io import import_motions

    paths = import_motions(args.sources, args.out, fmt=args.format, fps=args.fps)
    for p in paths:
        print(p)
    print(f"imported {len(paths)} clip(s) into {args.out}")
    return 0


def _cmd_motions_info(args: argparse.Namespace) -> int:
    from mjx_async.motion.summary import describe_paths

    print(describe_paths(args.paths, fmt=args.format, fps=args.fps))
    return 0


def _cmd_motions_plot(args: argparse.Namespace) -> int:
    from mjx_async.motion.io import load_motion
    from mjx_async.motion.plot import plot_clip

    clip = load_motion(args.path, fmt=args.format, fps=args.fps)
    out = args.out or Path(args.path).with_suffix(".png")
    print(plot_clip(clip, out))
    return 0


def _cmd_motions_render(args: argparse.Namespace) -> int:
    from mjx_async.render import select_gl_backend

    select_gl_backend()
    from mjx_async.motion.io import load_motion
    from mjx_async.motion.resample import resample
    from mjx_async.render import render_qpos_frames, write_video

    clip = load_motion(args.path, fmt=args.format, fps=args.fps)
    clip = resample(clip, fps=args.video_fps)
    qpos = clip.qpos
    if args.seconds is not None:
        qpos = qpos[: int(args.seconds * args.video_fps) + 1]
    frames = render_qpos_frames(qpos, width=args.width, height=args.height)
    out = args.out or Path(args.path).with_suffix(".mp4")
    print(write_video(frames, out, fps=args.video_fps))
    return 0


# --------------------------------------------------------------------------- quickstart


def _cmd_quickstart(args: argparse.Namespace) -> int:
    from mjx_async.motion.procedural import generate_default_set
    from mjx_async.motion.summary import summarize_motion_dir

    motions = Path(args.out) / "motions"
    print(f"[1/1] built-in procedural motion set -> {motions}")
    generate_default_set(
        motions, num_clips=args.num, seed=args.seed, workers=args.workers, progress=True
    )
    print(summarize_motion_dir(motions))
    return 0


# --------------------------------------------------------------------------- parser


def _add_source_format(p: argparse.ArgumentParser) -> None:
    p.add_argument(
        "--format",
        choices=("csv", "npz", "mjlab", "pkl"),
        default=None,
        help="input format (default: from the file extension; npz files are told apart by "
        "their keys)",
    )
    p.add_argument(
        "--fps", type=float, default=None, help="frame rate, required for CSV (it has none)"
    )


def build_parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(
        prog="mjx-async",
        description="Asynchronous sparse upper-body tracking for the Unitree G1 in MuJoCo MJX.",
    )
    parser.add_argument("--version", action="store_true", help="print the version and exit")
    sub = parser.add_subparsers(dest="command", metavar="COMMAND")

    quick = sub.add_parser(
        "quickstart",
        help="the main job on the built-in default data",
        description="Generate the built-in procedural motion set and print its summary.",
    )
    quick.add_argument("--out", type=Path, default=DEFAULT_QUICKSTART_DIR, help="run folder")
    quick.add_argument("--num", type=int, default=120, help="number of procedural clips")
    quick.add_argument("--seed", type=int, default=0, help="generator seed")
    quick.add_argument("--workers", type=int, default=None, help="processes (default: all)")
    quick.set_defaults(func=_cmd_quickstart)

    motions = sub.add_parser(
        "motions", help="motion clips: generate, import, inspect, plot, render"
    )
    msub = motions.add_subparsers(dest="motions_command", metavar="SUBCOMMAND", required=True)

    gen = msub.add_parser(
        "generate",
        help="write the built-in procedural motion set",
        description="Generate whole-body G1 reference motions with mink IK (resumable).",
    )
    gen.add_argument("--out", type=Path, required=True, help="output folder")
    gen.add_argument("--num", type=int, default=120, help="number of clips")
    gen.add_argument("--seed", type=int, default=0, help="generator seed")
    gen.add_argument("--workers", type=int, default=None, help="processes (default: all cores)")
    gen.set_defaults(func=_cmd_motions_generate)

    imp = msub.add_parser(
        "import",
        help="convert CSV / mjlab NPZ / GMR pickle clips to the internal npz format",
        description="Validate every source first; write nothing if any is bad.",
    )
    imp.add_argument("sources", nargs="+", type=Path, help="motion files")
    imp.add_argument("--out", type=Path, required=True, help="output folder")
    _add_source_format(imp)
    imp.set_defaults(func=_cmd_motions_import)

    info = msub.add_parser(
        "info",
        help="duration, rate, keypoint ranges, foot slip/penetration, joint-limit violations",
    )
    info.add_argument("paths", nargs="+", type=Path, help="clip files or folders of clips")
    _add_source_format(info)
    info.set_defaults(func=_cmd_motions_info)

    plot = msub.add_parser("plot", help="PNG of a clip's keypoint trajectories and base path")
    plot.add_argument("path", type=Path, help="a clip file")
    plot.add_argument("--out", type=Path, default=None, help="PNG path (default: beside it)")
    _add_source_format(plot)
    plot.set_defaults(func=_cmd_motions_plot)

    render = msub.add_parser(
        "render", help="mp4 video of a clip (needs offscreen OpenGL: EGL or OSMesa)"
    )
    render.add_argument("path", type=Path, help="a clip file")
    render.add_argument("--out", type=Path, default=None, help="mp4 path (default: beside it)")
    render.add_argument("--width", type=int, default=480)
    render.add_argument("--height", type=int, default=360)
    render.add_argument("--video-fps", type=float, default=30.0, help="video frame rate")
    render.add_argument("--seconds", type=float, default=None, help="render only the start")
    _add_source_format(render)
    render.set_defaults(func=_cmd_motions_render)
    return parser


def main(argv: Sequence[str] | None = None) -> int:
    parser = build_parser()
    args = parser.parse_args(argv)
    if args.version:
        from mjx_async import __version__

        print(__version__)
        return 0
    if not getattr(args, "func", None):
        parser.print_help()
        return 0
    from mjx_async.errors import MjxAsyncError

    try:
        return int(args.func(args) or 0)
    except MjxAsyncError as exc:
        print(f"mjx-async: error: {exc}", file=sys.stderr)
        return 2
    except KeyboardInterrupt:
        print("mjx-async: interrupted", file=sys.stderr)
        return 130


if __name__ == "__main__":
    raise SystemExit(main())
