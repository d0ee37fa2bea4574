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


# --------------------------------------------------------------------------- mpc


def _motion_files(paths: Sequence[Path]) -> list[Path]:
    from mjx_async.errors import MotionError
    from mjx_async.motion.io import FORMAT_SUFFIXES

    files: list[Path] = []
    for p in paths:
        if p.is_dir():
            files.extend(
                sorted(
                    f for f in p.iterdir() if f.is_file() and f.suffix.lower() in FORMAT_SUFFIXES
                )
            )
        else:
            files.append(p)
    if not files:
        raise MotionError(f"no motion files in {[str(p) for p in paths]}")
    return files


def _cmd_mpc_complete(args: argparse.Namespace) -> int:
    from mjx_async.motion.io import detect_format, load_motion
    from mjx_async.mpc.batches import BatchSettings, complete_clips
    from mjx_async.mpc.config import MpcConfig

    clips = []
    for f in _motion_files(args.motions):
        fps = args.fps if detect_format(f) == "csv" else None
        clips.append(load_motion(f, fps=fps))
    settings = BatchSettings(MpcConfig(), args.plan_rate, args.horizon, args.tau)
    done = complete_clips(clips, args.out, settings, workers=args.workers, overwrite=args.overwrite)
    for row in sorted(done, key=lambda r: str(r["clip"])):
        print(
            f"{row['clip']}: {row['plans']} plans in {row['seconds']:.1f} s, "
            f"{100 * row['reachable_fraction']:.0f}% reachable, mean keypoint residual "
            f"{100 * row['mean_residual_pos_m']:.2f} cm"
        )
    print(f"{len(done)} clip(s) completed, {len(clips) - len(done)} already done -> {args.out}")
    return 0


def _cmd_mpc_accuracy(args: argparse.Namespace) -> int:
    from mjx_async.mpc.accuracy import accuracy_rows, markdown_table

    print(markdown_table(accuracy_rows(args.paths)))
    return 0


def _cmd_mpc_plot(args: argparse.Namespace) -> int:
    if args.video is not None:
        from mjx_async.render import select_gl_backend

        select_gl_backend()  # before anything imports mujoco
    from mjx_async.mpc.plot import plot_guidance_file

    out = args.out or Path(args.path).with_name(f"{Path(args.path).stem}_plan{args.plan}.png")
    print(plot_guidance_file(args.path, args.plan, out))
    if args.video is not None:
        from mjx_async.mpc.batches import load_guidance
        from mjx_async.mpc.plot import completion_video_frames, guidance_plan
        from mjx_async.render import write_video

        p = guidance_plan(load_guidance(args.path), args.plan)
        frames = completion_video_frames(
            p["plan_bk"], p["base_pose_bk"], p["q_up"], root_pose_w_tk=p["root_pose_w_tk"]
        )
        # Each waypoint is shown twice (repeat=2): real time is 2 / tau frames per second.
        print(write_video(frames, args.video, fps=2.0 / float(p["tau_s"])))
    return 0


# --------------------------------------------------------------------------- bench


def _cmd_bench_mpc(args: argparse.Namespace) -> int:
    from mjx_async.mpc.bench import run_bench

    print(
        run_bench(
            num_plans=args.plans,
            num_clips=args.clips,
            clip_seconds=args.clip_seconds,
            workers=args.workers,
        )
    )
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

    mpc = sub.add_parser(
        "mpc", help="mink MPC completion of sparse plans: guidance batches, accuracy, plots"
    )
    psub = mpc.add_subparsers(dest="mpc_command", metavar="SUBCOMMAND", required=True)
    comp = psub.add_parser(
        "complete",
        help="complete every plan of whole clips into guidance npz files (resumable)",
        description="Build the sparse plan at every planning time of a grid, complete it "
        "with the mink MPC and write one guidance file per clip (all cores; finished clips "
        "are kept when the command is run again).",
    )
    comp.add_argument(
        "--motions", type=Path, nargs="+", required=True, help="motion files or folders"
    )
    comp.add_argument("--plan-rate", type=float, required=True, help="planning rate (Hz)")
    comp.add_argument("--out", type=Path, required=True, help="output folder")
    comp.add_argument("--fps", type=float, default=None, help="frame rate of CSV motions")
    comp.add_argument("--horizon", type=int, default=20, help="waypoints per plan")
    comp.add_argument("--tau", type=float, default=0.05, help="waypoint spacing (s)")
    comp.add_argument("--workers", type=int, default=None, help="processes (default: all)")
    comp.add_argument(
        "--overwrite", action="store_true", help="recompute files written with other settings"
    )
    comp.set_defaults(func=_cmd_mpc_complete)
    acc = psub.add_parser(
        "accuracy", help="completed vs true base and keypoint residuals of guidance files"
    )
    acc.add_argument("paths", type=Path, nargs="+", help="guidance files or folders")
    acc.set_defaults(func=_cmd_mpc_accuracy)
    mplot = psub.add_parser("plot", help="PNG (and mp4) of one completed plan")
    mplot.add_argument("path", type=Path, help="a guidance file")
    mplot.add_argument("--plan", type=int, default=0, help="plan index k")
    mplot.add_argument("--out", type=Path, default=None, help="PNG path (default: beside it)")
    mplot.add_argument(
        "--video", type=Path, default=None, help="also render an mp4 (needs EGL/OSMesa)"
    )
    mplot.set_defaults(func=_cmd_mpc_plot)

    bench = sub.add_parser("bench", help="benchmarks")
    bsub = bench.add_subparsers(dest="bench_command", metavar="SUBCOMMAND", required=True)
    bmpc = bsub.add_parser(
        "mpc", help="time to complete one plan (one core) and batch plans/s (all cores)"
    )
    bmpc.add_argument("--plans", type=int, default=200, help="plans for the one-core timing")
    bmpc.add_argument("--clips", type=int, default=8, help="synthetic clips for throughput")
    bmpc.add_argument("--clip-seconds", type=float, default=20.0, help="length of each clip")
    bmpc.add_argument("--workers", type=int, default=None, help="processes (default: all)")
    bmpc.set_defaults(func=_cmd_bench_mpc)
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
