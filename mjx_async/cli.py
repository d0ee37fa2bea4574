"""The ``mjx-async`` command line.

This is the composition root: each sub-command imports what it needs inside its handler,
so ``mjx-async --help`` stays fast and a CPU-only user never imports what a command does
not use. Errors of the project's hierarchy print one clear line and exit with status 2.
"""

from __future__ import annotations

import argparse
import math
import sys
import warnings
from collections.abc import Sequence
from pathlib import Path
from typing import Any

from mjx_async.planner_timing import (
    HORIZON,
    UPDATE_RATE_HZ,
    WAYPOINT_RATE_HZ,
    tau_s_from_waypoint_rate,
    waypoint_rate_from_tau_s,
)

DEFAULT_QUICKSTART_DIR = Path("runs") / "quickstart"


# --------------------------------------------------------------------------- motions


def _generate_motions(out: Path, args: argparse.Namespace) -> None:
    """Write the built-in procedural set into ``out`` (resumable) and print its summary."""
    from mjx_async.motion.procedural import generate_default_set
    from mjx_async.motion.summary import summarize_motion_dir

    generate_default_set(
        out, num_clips=args.num, seed=args.seed, workers=args.workers, progress=True
    )
    print(summarize_motion_dir(out))


def _add_generate_args(p: argparse.ArgumentParser) -> None:
    p.add_argument("--num", type=int, default=120, help="number of procedural clips")
    p.add_argument("--seed", type=int, default=0, help="generator seed")
    p.add_argument("--workers", type=int, default=None, help="processes (default: all cores)")


def _cmd_motions_generate(args: argparse.Namespace) -> int:
    from mjx_async.outputs import check_output_dir

    _generate_motions(check_output_dir(args.out, "--out"), args)
    return 0


def _cmd_motions_import(args: argparse.Namespace) -> int:
    from mjx_async.motion.io import import_motions

    paths = import_motions(
        args.sources,
        args.out,
        fmt=args.format,
        max_joint_speed_radps=args.max_joint_speed,
        trim_start_glitches=args.trim_start_glitches,
        overwrite=args.overwrite,
        on_replace=lambda p: print(f"replaced {p}"),
        default_fps=args.fps,
        dof=args.dof,
        segment_seconds=args.segment_seconds,
        on_too_short=lambda c: print(
            f"{c.source or c.name}: {c.duration_s:.1f} s, shorter than one segment: skipped"
        ),
    )
    for p in paths:
        print(p)
    what = (
        "clip(s)" if args.segment_seconds is None else f"segment(s) of {args.segment_seconds:g} s"
    )
    print(f"imported {len(paths)} {what} into {args.out}")
    return 0


def _cmd_motions_info(args: argparse.Namespace) -> int:
    from mjx_async.motion.summary import describe_paths

    print(describe_paths(args.paths, fmt=args.format, default_fps=args.fps, dof=args.dof))
    return 0


def _cmd_motions_plot(args: argparse.Namespace) -> int:
    from mjx_async.motion.io import load_motion
    from mjx_async.motion.plot import plot_clip
    from mjx_async.outputs import check_output_file

    out = check_output_file(args.out or Path(args.path).with_suffix(".png"), "PNG")
    clip = load_motion(args.path, fmt=args.format, default_fps=args.fps, dof=args.dof)
    print(plot_clip(clip, out))
    return 0


def _cmd_motions_render(args: argparse.Namespace) -> int:
    from mjx_async.render import select_gl_backend

    select_gl_backend()
    from mjx_async.motion.io import load_motion
    from mjx_async.motion.resample import resample
    from mjx_async.outputs import check_output_file
    from mjx_async.render import render_qpos_frames, write_video

    check_output_file(args.out or Path(args.path).with_suffix(".mp4"), "mp4")

    clip = load_motion(args.path, fmt=args.format, default_fps=args.fps, dof=args.dof)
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
        if not p.exists():
            raise MotionError(f"--motions {p}: no such file or folder")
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
    from mjx_async.motion.io import load_motion
    from mjx_async.mpc.batches import BatchSettings, complete_clips
    from mjx_async.mpc.config import MpcConfig
    from mjx_async.mpc.guidance_dir import check_inputs_apart
    from mjx_async.outputs import check_output_dir

    check_output_dir(args.out, "--out")
    files = _motion_files(args.motions)
    check_inputs_apart(files, args.out)
    clips = [load_motion(f, fmt=args.format, default_fps=args.fps, dof=args.dof) for f in files]
    tau_s = tau_s_from_waypoint_rate(args.waypoint_rate_hz)
    settings = BatchSettings(MpcConfig(), args.update_rate_hz, args.horizon, tau_s)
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


def _cmd_mpc_lookup_error(args: argparse.Namespace) -> int:
    from mjx_async.eval.guidance_lookup import lookup_error, markdown_table

    rows = lookup_error(
        args.coarse, args.fine, coarse_rate_hz=args.coarse_rate, fine_rate_hz=args.fine_rate
    )
    print(markdown_table(rows))
    return 0


def _cmd_mpc_plot(args: argparse.Namespace) -> int:
    if args.video is not None:
        from mjx_async.render import select_gl_backend

        select_gl_backend()  # before anything imports mujoco
    from mjx_async.mpc.plot import plot_guidance_file
    from mjx_async.outputs import check_output_file

    out = args.out or Path(args.path).with_name(f"{Path(args.path).stem}_plan{args.plan}.png")
    check_output_file(out, "PNG")
    if args.video is not None:
        check_output_file(args.video, "--video")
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
    from mjx_async.bench.mpc import run_bench

    print(
        run_bench(
            num_plans=args.plans,
            num_clips=args.clips,
            clip_seconds=args.clip_seconds,
            workers=args.workers,
        )
    )
    return 0


def _cmd_bench_env(args: argparse.Namespace) -> int:
    from mjx_async.bench.env import run_from_args
    from mjx_async.outputs import check_output_file

    if args.out is not None:
        check_output_file(args.out, "--out")

    return run_from_args(args)


def _cmd_bench_ppo(args: argparse.Namespace) -> int:
    from mjx_async.bench.ppo import DEFAULT_SIZES, QUICK_SIZES, format_table, run_bench_ppo

    sizes = dict(QUICK_SIZES if args.quick else DEFAULT_SIZES)
    given = {
        "num_envs": args.envs,
        "num_steps": args.steps,
        "iterations": args.iterations,
        "num_epochs": args.epochs,
        "num_minibatches": args.minibatches,
        "hidden": args.hidden,
        "brax_epochs": args.brax_epochs,
    }
    sizes.update({k: v for k, v in given.items() if v is not None})
    hidden = sizes.pop("hidden")
    result = run_bench_ppo(
        args.env,
        policy_hidden=hidden,
        value_hidden=hidden,
        run_brax=not args.no_brax,
        seed=args.seed,
        **sizes,
    )
    print(format_table(result), flush=True)
    return 0 if result.finite else 1


def _cmd_bench_scaling(args: argparse.Namespace) -> int:
    from mjx_async.bench.scaling import run_from_args
    from mjx_async.outputs import check_output_file

    if args.json is not None:
        check_output_file(args.json, "--json")

    return run_from_args(args)


def _device_count(text: str) -> str:
    """``--devices``: a positive integer or ``all`` (kept as text; resolved by the runner)."""
    value = text.strip().lower()
    if value == "all" or (value.isdigit() and int(value) >= 1):
        return value if value == "all" else str(int(value))
    raise argparse.ArgumentTypeError(f"expected a positive integer or 'all', got {text!r}")


def _hidden_sizes(text: str) -> tuple[int, ...]:
    try:
        widths = tuple(int(w) for w in text.split(","))
    except ValueError:
        widths = ()
    if not widths or min(widths) < 1:
        raise argparse.ArgumentTypeError(f"expected widths like 512,256,128, got {text!r}")
    return widths


# --------------------------------------------------------------------------- train

#: Procedural clips generated into ``RUN/motions`` when ``train`` gets no ``--motions``.
DEFAULT_TRAIN_CLIPS = 8
#: The CLI's record of a run (task, preset, overrides, motions, teacher), beside config.json.
TRAIN_RECORD = "train.json"


def _build_env(
    env_name: str,
    env_cfg: object,
    motions: object,
    guidance: Sequence[Path] | None = None,
) -> object:
    """The named env on the clips of ``motions``: a folder of internal npz clips, or a
    list of such folders (clip names must be unique across them). ``guidance``: folders of
    ``mpc complete`` files for an env that reads guidance (``envs.guidance``)."""
    from mjx_async.envs.config import pace_outruns_plans
    from mjx_async.envs.guidance import config_uses_guidance, load_guidance_for
    from mjx_async.envs.registry import make_env
    from mjx_async.errors import ConfigError
    from mjx_async.motion.bank import MotionBank
    from mjx_async.motion.io import load_motion_dir

    if guidance and not config_uses_guidance(env_cfg):
        raise ConfigError(f"env {env_name!r} reads no guidance; drop --guidance")
    outrun = pace_outruns_plans(env_cfg)  # type: ignore[arg-type]
    if outrun is not None:
        warnings.warn(outrun, stacklevel=2)
    folders = [motions] if isinstance(motions, str | Path) else list(motions)  # type: ignore[call-overload]
    clips, seen = [], {}
    for folder in folders:
        for clip in load_motion_dir(folder):
            if clip.name in seen:
                raise ConfigError(
                    f"motion clip name {clip.name!r} is in both {seen[clip.name]} and {folder}"
                )
            seen[clip.name] = folder
            clips.append(clip)
    bank = MotionBank.from_clips(clips)
    guide = None if not guidance else load_guidance_for(list(guidance), bank, env_cfg)
    return make_env(env_name, bank, env_cfg, guidance=guide)  # type: ignore[arg-type]


def _load_teacher(run: Path, env: object) -> tuple[object, Path]:
    """The frozen distillation teacher of a PPO teacher run (the policy and observation
    normaliser of its latest checkpoint) or of a teacher exported from one (an npz file of
    `mjx-async export`), sized for ``env``'s teacher observation."""
    import jax
    import jax.numpy as jnp

    from mjx_async.errors import ConfigError
    from mjx_async.train import checkpoint as ckpt
    from mjx_async.train import distill, ppo
    from mjx_async.train import networks as nets
    from mjx_async.train.normalizer import normalizer_init
    from mjx_async.train.presets import config_from_json

    if run.is_file():
        from mjx_async.numpy_policy import NumpyPolicy, PolicyFormatError

        try:
            policy = NumpyPolicy.load(run)
        except PolicyFormatError as e:
            raise ConfigError(
                f"--teacher {run}: not a teacher run folder nor an exported policy ({e})"
            ) from e
        teacher = distill.teacher_from_export(
            policy,
            int(env.teacher_observation_size),  # type: ignore[attr-defined]
            int(env.action_size),  # type: ignore[attr-defined]
            source=f"--teacher {run}",
        )
        return teacher, run
    path = ckpt.latest_checkpoint(run)
    if path is None:
        raise ConfigError(f"--teacher {run}: no checkpoint in {ckpt.checkpoint_dir(run)}")
    arrays, info = ckpt.read_checkpoint(path)
    if "ppo" not in info.config:
        raise ConfigError(
            f"--teacher {run}: {path.name} is not a PPO teacher run (its config has "
            f"{sorted(info.config)}, no 'ppo')"
        )
    tcfg = config_from_json(info.config["ppo"], f"{path}: ppo")
    obs_size = int(env.teacher_observation_size)  # type: ignore[attr-defined]
    net = ppo.network_config(tcfg, obs_size, int(env.action_size))  # type: ignore[attr-defined]
    like = {
        "params.policy": nets.policy_init(jax.random.PRNGKey(0), net.policy),
        "normalizer": normalizer_init(obs_size),
    }
    filled = {}
    for prefix, tree in like.items():
        leaves, treedef = jax.tree_util.tree_flatten_with_path(tree)
        values = []
        for sub, leaf in leaves:
            key = f"{prefix}.{ckpt.leaf_key(sub)}"
            if key not in arrays:
                raise ckpt.CheckpointError(f"teacher checkpoint {path}: leaf {key!r} is missing")
            if arrays[key].shape != leaf.shape:
                raise ConfigError(
                    f"teacher checkpoint {path}: leaf {key!r} has shape {arrays[key].shape}, "
                    f"the student env's teacher observation needs {leaf.shape}"
                )
            values.append(jnp.asarray(arrays[key], leaf.dtype))
        filled[prefix] = jax.tree_util.tree_unflatten(treedef, values)
    teacher = distill.Teacher(
        params=filled["params.policy"],
        normalizer=filled["normalizer"],
        config=net.policy,
        normalize_obs=tcfg.normalize_obs,
        obs_clip=tcfg.obs_clip,
    )
    return teacher, path


def _check_guidance_source(env: object, args: argparse.Namespace) -> None:
    """Refuse to train an env that reads guidance on the clips' own (privileged) base and
    joints unless ``--reference-guidance`` asks for it, and guidance for an env without."""
    from mjx_async.envs.guidance import SOURCE_REFERENCE
    from mjx_async.errors import ConfigError

    source = getattr(env, "guidance_source", None)
    if args.guidance and source is None:
        raise ConfigError(f"train {args.task}: its env reads no guidance; drop --guidance")
    if source == SOURCE_REFERENCE and not args.reference_guidance:
        raise ConfigError(
            f"train {args.task}: the env reads MPC guidance and none was given; pass "
            "--guidance DIR (folders of `mjx-async mpc complete --update-rate R` files for "
            "every training clip, R the env planner's update_rate_hz), or "
            "--reference-guidance to train on the clips' own base and joints (privileged)"
        )
    if args.reference_guidance and args.guidance:
        raise ConfigError("--reference-guidance and --guidance exclude each other")


def _mib_as_bytes(text: str) -> int:
    """argparse type: a size in MiB (>= 0, finite) as whole bytes."""
    try:
        mib = float(text)
    except ValueError:
        mib = math.nan
    if not (math.isfinite(mib) and mib >= 0):
        raise argparse.ArgumentTypeError(f"{text!r} is not a size in MiB >= 0")
    return round(mib * 2**20)


def _cmd_train(args: argparse.Namespace) -> int:
    import time

    started = time.perf_counter()  # --time-limit counts setup and compile too
    if args.task == "post":  # self-guided post-training of a pretrained student
        from mjx_async.cli_post import run as run_post

        return run_post(args)
    from mjx_async.errors import ConfigError
    from mjx_async.train import distributed, presets

    if getattr(args, "prior", None) is not None:
        raise ConfigError(
            f"train {args.task} takes no --prior (the frozen pi_0 of train post's "
            "self-guidance, when it is not --from)"
        )
    if args.from_policy is not None and presets.TASKS[args.task].algorithm != "distill":
        raise ConfigError(
            f"train {args.task} takes no --from (a student task warm-starts from a "
            "pretrained student; train post post-trains one)"
        )

    if args.devices != "1":
        distributed.nvlink_multicast_off()  # before the GPU backend and NCCL start
    distributed.initialize_from_env()  # a no-op unless launched as a multi-process job
    task = presets.TASKS[args.task]
    cfg, env_cfg = presets.apply_overrides(
        presets.preset(args.task, args.preset), presets.env_config(args.task), args.set
    )
    if task.needs_teacher and args.teacher is None:
        raise ConfigError(
            f"train {args.task} needs --teacher RUN (a finished teacher run, or its exported npz)"
        )
    if not task.needs_teacher and args.teacher is not None:
        raise ConfigError(f"train {args.task} takes no --teacher (got {args.teacher})")
    from mjx_async.outputs import check_output_dir
    from mjx_async.train.checkpoint import latest_checkpoint

    run = check_output_dir(Path(args.out), "--out")
    record_path = run / TRAIN_RECORD
    latest = latest_checkpoint(run)
    if not args.resume and latest is not None:  # before anything is written
        raise ConfigError(
            f"--out {run} already holds a run (checkpoints, latest {latest.name}); pass "
            "--resume to continue it, or choose a new --out"
        )
    if args.resume:  # the run's own files are read before anything is written
        from mjx_async.train.runner import CSV_NAME, read_metrics_csv

        read_metrics_csv(run / CSV_NAME)
    if record_path.is_file():
        old = _read_train_record(record_path)
        if old.get("task") != args.task:
            raise ConfigError(
                f"{record_path}: run {run} trains task {old.get('task')!r}, not {args.task!r}"
            )
    if args.motions:
        motions = [Path(m) for m in args.motions]
    else:
        from mjx_async.motion.procedural import generate_default_set

        motions = [run / "motions"]
        print(f"train: {DEFAULT_TRAIN_CLIPS} built-in procedural clips -> {motions[0]}")
        generate_default_set(motions[0], num_clips=DEFAULT_TRAIN_CLIPS, seed=0, progress=True)
    env = _build_env(task.env_name, env_cfg, motions, args.guidance)
    _check_guidance_source(env, args)
    teacher, teacher_ckpt = None, None
    if args.teacher is not None:
        teacher, teacher_ckpt = _load_teacher(Path(args.teacher), env)
    warm = None
    if args.from_policy is not None and not (args.resume and latest is not None):
        warm = _load_warm_start(args.from_policy, cfg, env)
    run.mkdir(parents=True, exist_ok=True)
    record = {
        "task": args.task,
        "preset": args.preset,
        "sets": list(args.set),
        "env_name": task.env_name,
        # As given (relative paths stay relative: a run folder moved between machines
        # with its motions keeps working from the same working directory).
        "motions": [str(m) for m in motions],
        "guidance": [str(g) for g in args.guidance or ()],
        "reference_guidance": bool(args.reference_guidance),
        "teacher_run": None if args.teacher is None else str(Path(args.teacher).resolve()),
        "teacher_checkpoint": None if teacher_ckpt is None else str(teacher_ckpt.resolve()),
    }
    if args.from_policy is not None:
        old_from = old.get("warm_start") if record_path.is_file() else None
        record["warm_start"] = old_from or (None if warm is None else warm.source)
    return _train_with_record(
        cfg, env, run, teacher, record, args, started, args.task, warm_start=warm
    )


def _load_warm_start(path: Path, cfg: object, env: object) -> object:
    """The pretrained student a fresh student run starts from (``--from``): loaded and
    checked against the env (``post.load_pretrained``) and against the task's student
    architecture; nothing is written.

    Raises:
      ConfigError: not a student, another observation layout, or another architecture
        (naming the fields that differ).
    """
    import dataclasses

    from mjx_async.errors import ConfigError
    from mjx_async.train import decoupled, distill, post

    if not isinstance(cfg, distill.DistillConfig) or isinstance(
        cfg, post.PostConfig | decoupled.DecoupledConfig
    ):
        raise ConfigError(f"--from: a {type(cfg).__name__} run cannot warm-start from a student")
    frozen, arch = post.load_pretrained(path, env)
    want = dataclasses.replace(cfg.student, init_log_std=0.0)
    got = dataclasses.replace(arch, init_log_std=0.0)
    if got != want:
        diff = [
            f"{f.name}: {getattr(got, f.name)!r} (--from) vs {getattr(want, f.name)!r}"
            for f in dataclasses.fields(want)
            if getattr(got, f.name) != getattr(want, f.name)
        ]
        raise ConfigError(
            f"--from {path}: its student architecture differs from the task's ({'; '.join(diff)})"
        )
    print(f"train: warm start from {frozen.source}")
    return frozen


def _train_with_record(
    cfg: object,
    env: object,
    run: Path,
    teacher: object,
    record: dict,
    args: argparse.Namespace,
    started: float,
    label: str,
    warm_start: object = None,
) -> int:
    """``run_training`` with the ``train`` command's options, writing ``record`` to
    ``RUN/train.json`` once the first iteration is trained (a refused run keeps the old
    record), then the one-line summary; shared by every ``train`` task. ``warm_start``:
    ``RunOptions.warm_start``."""
    import json

    from mjx_async.train.runner import run_training

    record_path = run / TRAIN_RECORD
    written: list[bool] = []

    def write_record(iteration: int, row: dict[str, float]) -> None:
        if not written:
            record_path.write_text(json.dumps(record, indent=1))
            written.append(True)

    result = run_training(
        cfg,  # type: ignore[arg-type]
        env,
        run,
        teacher=teacher,  # type: ignore[arg-type]
        resume=args.resume,
        num_iterations=args.iterations,
        seed=args.seed,
        checkpoint_every=args.checkpoint_every,
        keep_last=args.keep_last,
        on_iteration=write_record,
        time_limit_s=None if args.time_limit is None else 60.0 * args.time_limit,
        time_limit_from=started,
        devices=args.devices,
        allow_config_change=args.allow_config_change,
        checkpoint_env_state={"always": True, "never": False}.get(
            args.checkpoint_env_state, "auto"
        ),
        checkpoint_env_state_max_bytes=args.checkpoint_env_state_max_bytes,
        warm_start=warm_start,
    )
    last = result.history[-1] if result.history else {}
    print(
        f"train {label}: iteration {int(last.get('iteration', 0))}, "
        f"{int(last.get('env_steps', 0))} env steps, episode_return "
        f"{last.get('episode_return', float('nan')):.4g}; checkpoint {result.last_checkpoint}"
    )
    return 0


def _read_train_record(path: Path) -> dict:
    """A run's ``train.json`` (``RunFolderError`` naming it when it cannot be read)."""
    import json

    from mjx_async.errors import RunFolderError

    try:
        record = json.loads(path.read_text(encoding="utf-8"))
    except (OSError, UnicodeDecodeError, json.JSONDecodeError) as e:
        raise RunFolderError(
            f"{path} cannot be read ({type(e).__name__}: {e}); it records the run's task and "
            "motions: restore it from a copy, or train into a new --out"
        ) from e
    if not isinstance(record, dict):
        raise RunFolderError(f"{path} holds a {type(record).__name__}, not a JSON object")
    return record


# --------------------------------------------------------------------------- export


#: How the env builds each observation term (written to the exported npz's
#: ``obs_layout_json`` so a robot-side program can assemble the flat observation).
_OBS_DESCRIPTIONS: dict[str, str] = {
    "proprio": "o_prop = [q (J, rad), qdot (J, rad/s), base angular velocity in the base "
    "frame (3, rad/s), gravity direction in the base frame (3)], joints in joint_names order",
    "history": "the last history_len control steps, oldest first: proprioception "
    "[history_len, 2J + 6] (o_prop before each of those steps; at reset the initial o_prop "
    "repeated), then actions [history_len, J] (the clipped policy outputs before "
    "action_scale, the newest is the last action applied; zeros at reset), each block "
    "flattened row-major",
    "time_index": "i_hat / H, i_hat = floor((t - t_k) / tau_s) saturated at H - 1 "
    "(t_k: time of the cached plan)",
    "task_plan": "cached plan T_k in the base frame at planning time b_{t_k}: [H, 3, 9] "
    "(waypoint, keypoint head / left_hand / right_hand, position 3 (m) + rot6d 6 = first "
    "two rotation-matrix columns), row-major",
    "task_error": "Delta T_k at t_k: [3, 6] se(3) log (v 3, w 3) of inv(T_ref) T_robot per "
    "keypoint (head / left_hand / right_hand)",
    "guidance_base": "completed floating-base trajectory of the cached plan in b_{t_k}: "
    "[H, 9] (waypoint; position 3 (m) + rot6d 6), waypoint 1 the identity, row-major "
    "(MPC guidance, mjx_async.mpc)",
    "guidance_joints": "completed upper-body joint reference of the cached plan: [H, 17] "
    "(rad, robot.UPPER_BODY_JOINT_NAMES order), row-major",
    "future_bodies": "reference body poses relative to the pelvis at the teacher's future "
    "frames: [F, B, 9] (position 3 + rot6d 6), row-major",
    "privileged": "[root linear velocity in the pelvis frame (3), root height (1), frame "
    "drift position 3 + rot6d 6]",
    "last_action": "the last clipped policy output (J, before action_scale)",
}


def _sizing_env(env_name: str, env_cfg: object) -> object:
    """The named env on one generated built-in clip, for what export reads of it (robot,
    config, observation terms and their sizes, none of which depend on the clips): a run
    exports without its training motions (e.g. on a fresh clone)."""
    from mjx_async.envs.registry import make_env
    from mjx_async.motion.bank import MotionBank
    from mjx_async.motion.procedural import generate_clip

    bank = MotionBank.from_clips([generate_clip("reach", 0, 2.0)])
    # an ASYNC-CA env built without guidance warns that it stands in the motion's own base:
    # true, and irrelevant here (nothing of this env is rolled out)
    from mjx_async.envs.guidance import reference_guidance_unannounced

    with reference_guidance_unannounced():
        return make_env(env_name, bank, env_cfg)  # type: ignore[arg-type]


def _cmd_export(args: argparse.Namespace) -> int:
    from mjx_async.errors import ConfigError, RunFolderError
    from mjx_async.export import ExportError, ExportMetadata, export_policy, export_student_policy
    from mjx_async.outputs import check_output_file
    from mjx_async.train import checkpoint as ckpt
    from mjx_async.train.presets import config_from_json

    check_output_file(args.out, "--out")
    run = Path(args.run)
    path = Path(args.checkpoint) if args.checkpoint is not None else ckpt.latest_checkpoint(run)
    if path is None:
        raise ExportError(f"export: no checkpoint in {ckpt.checkpoint_dir(run)}")
    info = ckpt.read_info(path)
    part = next((p for p in ("distill", "ppo") if p in info.config), None)
    if part is None:
        raise ExportError(
            f"export: {path} has no 'ppo' or 'distill' config (parts {sorted(info.config)})"
        )
    record_path = run / TRAIN_RECORD
    if not record_path.is_file():
        raise ConfigError(f"export: {record_path} is missing (a run of `mjx-async train`?)")
    record = _read_train_record(record_path)
    missing = [k for k in ("motions", "env_name", "task") if k not in record]
    if missing:
        raise RunFolderError(f"{record_path} lacks {missing} (a run of `mjx-async train`?)")
    cfg = config_from_json(info.config[part], f"{path}: {part}")
    env_cfg = config_from_json(info.config["env"], f"{path}: env")
    env = _sizing_env(record["env_name"], env_cfg)
    from mjx_async.envs.observations import OBS_TERMS

    robot = env.robot  # type: ignore[attr-defined]
    c = env.config  # type: ignore[attr-defined]
    terms = tuple(env.obs_terms)  # type: ignore[attr-defined]
    metadata = ExportMetadata(
        joint_names=tuple(robot.joint_names),
        default_pose=robot.default_joint_pos_rad,
        action_scale=c.action_scale,
        kp=robot.kp,
        kd=robot.kd,
        obs_segments=tuple((t, OBS_TERMS[t].size(env)) for t in terms),
        control_dt_s=c.control_dt_s,
        horizon=c.planner.horizon,
        tau_s=c.planner.tau_s,
        extra={
            "robot": "unitree_g1",
            "task": record["task"],
            "env": record["env_name"],
            "run": str(run.resolve()),
            "checkpoint": path.name,
            "iteration": info.iteration,
            "env_steps": info.env_steps,
            "action_clip": c.action_clip,
        },
        obs_descriptions={t: _OBS_DESCRIPTIONS[t] for t in terms if t in _OBS_DESCRIPTIONS},
        history_block_names=("proprio_history", "action_history"),
        estimate_segments=(("drift_pos", 3), ("drift_rot6d", 6), ("base_height_m", 1)),
    )
    if part == "ppo":
        print(export_policy(path, cfg, args.out, metadata=metadata))
        return 0
    from mjx_async.train import decoupled, distill

    if isinstance(cfg, decoupled.DecoupledConfig):  # one file, one sub-policy per module
        from mjx_async.export import export_decoupled_policy

        parts = decoupled.export_parts(decoupled.network_config(cfg, env))
        print(export_decoupled_policy(path, cfg, parts, args.out, metadata=metadata))
        return 0

    net = distill.network_config(cfg, env)
    if net.layout.history_blocks != (2 * robot.num_joints + 6, robot.num_joints):
        raise ExportError(
            f"export: {path}: the history blocks {net.layout.history_blocks} are not "
            "[proprioception, action]; cannot name them"
        )
    print(export_student_policy(path, cfg, net, args.out, metadata=metadata))
    return 0


# --------------------------------------------------------------------------- eval


def _cmd_select_ood(args: argparse.Namespace) -> int:
    from mjx_async.eval.ood_select import run

    return run(args)


def _cmd_eval(args: argparse.Namespace) -> int:
    from mjx_async.eval.command import run

    return run(args)


def _cmd_eval_video(args: argparse.Namespace) -> int:
    from mjx_async.eval.compare_video import run

    return run(args)


def _cmd_replot(args: argparse.Namespace) -> int:
    from mjx_async.eval.report import rewrite_report
    from mjx_async.outputs import check_output_dir

    for folder in args.reports:  # every one before the first is rewritten
        check_output_dir(folder, "REPORT")
    for folder in args.reports:
        print(rewrite_report(folder))
    return 0


# --------------------------------------------------------------------------- quickstart


#: Clips of the quickstart's evaluation and short training run (a subset of the set).
QUICKSTART_TRAIN_CLIPS = ("walk_straight", "reach", "wave", "squat")
#: The committed exports the quickstart evaluates (in a source checkout).
QUICKSTART_POLICIES = Path(__file__).resolve().parents[1] / "docs" / "results" / "policies"


def _cmd_quickstart(args: argparse.Namespace) -> int:
    """What the project does, at CPU size, every stage resumable: the built-in motions, MPC
    completion of their plans, the committed ASYNC-3PT students evaluated at 1 Hz (report,
    plots, MCAP episode, video where offscreen rendering works), then a few iterations of
    distillation from the committed teacher to show the training loop run."""
    import shutil

    from mjx_async.outputs import check_output_dir
    from mjx_async.render import select_gl_backend

    # Before the first stage imports mujoco (it reads MUJOCO_GL once): else the report's
    # video would find GLFW, which needs a display.
    select_gl_backend()
    out = check_output_dir(Path(args.out), "--out")
    motions = out / "motions"
    stages = 1 if args.motions_only else 5
    print(f"[1/{stages}] built-in procedural motion set -> {motions}")
    _generate_motions(motions, args)
    if args.motions_only:
        return 0
    subset = out / "clips"  # one clip of four kinds: a walk, a reach, a wave, a squat
    subset.mkdir(parents=True, exist_ok=True)
    for kind in QUICKSTART_TRAIN_CLIPS:
        found = sorted(motions.glob(f"{kind}_[0-9][0-9][0-9].npz"))
        if found and not (subset / found[0].name).exists():
            shutil.copyfile(found[0], subset / found[0].name)
    guidance = out / "guidance"
    rate = f"{UPDATE_RATE_HZ:g}"
    print(f"[2/{stages}] MPC completion of their {rate} Hz plans (mink QP) -> {guidance}")
    argv = ["mpc", "complete", "--motions", str(subset), "--update-rate", rate]
    if main([*argv, "--out", str(guidance)]) != 0:
        return 2
    student = QUICKSTART_POLICIES / "student.npz"
    sibling = QUICKSTART_POLICIES / "student_no_time_index.npz"
    report = out / "report"
    if student.is_file() and sibling.is_file():
        print(
            f"[3/{stages}] the committed ASYNC-3PT student and its no-time-index sibling on "
            f"these clips at 1 Hz (suite table2; the first run compiles for a few minutes) "
            f"-> {report}/index.md"
        )
        argv = ["eval", "--suite", "table2", "--motions", f"procedural={subset}"]
        argv += ["--policy", f"async3pt={student}", "--policy", f"async3pt_no_time_index={sibling}"]
        argv += ["--out", str(report), "--max-seconds", "6", "--num-envs", "4"]
        argv += ["--mcap", "--mcap-clips", "1"]
        if (report / "results.json").is_file():
            argv.append("--resume")  # keep the rows a stopped quickstart finished
        if _offscreen_rendering_works():
            argv += ["--video", "--video-clips", "1"]
        if main(argv) != 0:
            return 2
    else:
        print(f"[3/{stages}] skipped: no committed policies in {QUICKSTART_POLICIES}")
    teacher = QUICKSTART_POLICIES / "teacher.npz"
    run = out / "student"
    if teacher.is_file():
        print(
            f"[4/{stages}] distillation from the committed teacher, preset quick "
            f"({args.iterations} iterations: the loop runs; real training is on a GPU) -> {run}"
        )
        argv = ["train", "student", "--preset", "quick", "--out", str(run)]
        argv += ["--motions", str(subset), "--teacher", str(teacher)]
        argv += ["--iterations", str(args.iterations), "--resume"]
    else:
        print(f"[4/{stages}] PPO teacher, preset quick ({args.iterations} iterations) -> {run}")
        argv = ["train", "teacher", "--preset", "quick", "--out", str(run)]
        argv += ["--motions", str(subset), "--iterations", str(args.iterations), "--resume"]
    if main(argv) != 0:
        return 2
    policy = out / "student.npz" if teacher.is_file() else out / "teacher.npz"
    print(f"[5/{stages}] NumPy policy export of that run -> {policy}")
    if main(["export", str(run), "--out", str(policy)]) != 0:
        return 2
    print(
        f"quickstart: done. Report: {report / 'index.md'} (table, plots, MCAP episodes, "
        f"videos); guidance: {guidance}; run: {run}; export: {policy}. Train for real on a "
        "GPU with `mjx-async train teacher --preset paper` (README)."
    )
    return 0


def _offscreen_rendering_works() -> bool:
    """Whether MuJoCo can render offscreen here (EGL or OSMesa), tried in a child process
    so that a missing GL library cannot take this one down."""
    import subprocess

    code = (
        "from mjx_async.render import select_gl_backend; select_gl_backend(); "
        "import mujoco; m = mujoco.MjModel.from_xml_string('<mujoco><worldbody><geom "
        'size="1"/></worldbody></mujoco>\'); r = mujoco.Renderer(m, 32, 32); '
        "r.update_scene(mujoco.MjData(m)); r.render()"
    )
    try:
        done = subprocess.run(
            [sys.executable, "-c", code], capture_output=True, timeout=60, check=False
        )
    except (OSError, subprocess.TimeoutExpired):
        return False
    return done.returncode == 0


# --------------------------------------------------------------------------- parser


def _add_source_format(p: argparse.ArgumentParser) -> None:
    p.add_argument(
        "--format",
        choices=("csv", "npz", "mjlab", "pkl", "holosoma"),
        default=None,
        help="input format (default: from the file extension; npz files are told apart by "
        "their keys and shapes: internal, mjlab / BeyondMimic, holosoma)",
    )
    p.add_argument(
        "--fps",
        type=float,
        default=None,
        help="frame rate of the files that store none (CSV, where it is required); files "
        "that store their own rate (npz, pickles) keep it, so one --fps serves a mix",
    )
    p.add_argument(
        "--dof",
        type=int,
        choices=(23, 29),
        default=None,
        help="23: the pickles are 23-DoF G1 clips (dof_pos [T, 23]), imported with wrist "
        "pitch/yaw and waist roll/pitch held at the default pose (docs/motions.md); default: "
        "29, or what the file's joint list says",
    )


#: The sub-parsers object of an ``argparse`` parser (``add_subparsers``).
_Subparsers = argparse._SubParsersAction  # argparse gives it no public name


def _add_quickstart_parser(sub: _Subparsers) -> None:
    """``mjx-async quickstart``."""
    quick = sub.add_parser(
        "quickstart",
        help="the main job on the built-in default data",
        description="What the project does, sized for a CPU: generate the built-in "
        "procedural motion set, complete the 1 Hz plans of four of its clips with the MPC, "
        "evaluate the committed ASYNC-3PT student and its no-time-index sibling on them "
        "(suite table2: success, Pos_1s, Rot_1s, plots, an MCAP episode and, where offscreen "
        "rendering works, a video, in OUT/report/index.md), then run a few iterations of "
        "distillation from the committed teacher and export the result. Every stage resumes "
        "where it stopped.",
    )
    quick.add_argument("--out", type=Path, default=DEFAULT_QUICKSTART_DIR, help="run folder")
    quick.add_argument(
        "--iterations", type=int, default=3, help="iterations of the short training run"
    )
    quick.add_argument(
        "--motions-only", action="store_true", help="stop after generating the motion set"
    )
    _add_generate_args(quick)
    quick.set_defaults(func=_cmd_quickstart)


def _add_motions_parser(sub: _Subparsers) -> None:
    """``mjx-async motions`` and its sub-commands."""
    motions = sub.add_parser(
        "motions", help="motion clips: generate, import, inspect, plot, render"
    )
    msub = motions.add_subparsers(dest="motions_command", metavar="SUBCOMMAND", required=True)

    _add_motions_generate_parser(msub)
    _add_motions_import_parser(msub)
    _add_motions_info_parser(msub)
    _add_motions_plot_parser(msub)
    _add_motions_render_parser(msub)


def _add_motions_generate_parser(msub: _Subparsers) -> None:
    """``mjx-async motions generate``."""
    gen = msub.add_parser(
        "generate",
        help="write the built-in procedural motion set",
        description="Generate whole-body G1 reference motions with mink IK (resumable).",
    )
    gen.add_argument("--out", type=Path, required=True, help="output folder")
    _add_generate_args(gen)
    gen.set_defaults(func=_cmd_motions_generate)


def _add_motions_import_parser(msub: _Subparsers) -> None:
    """``mjx-async motions import``."""
    imp = msub.add_parser(
        "import",
        help="convert CSV / mjlab or holosoma NPZ / GMR pickle clips to the internal npz format",
        description="Validate every source first; write nothing if any is bad. All or "
        "nothing: the clips are staged in OUT and renamed into place once all are written.",
    )
    imp.add_argument("sources", nargs="+", type=Path, help="motion files")
    imp.add_argument("--out", type=Path, required=True, help="output folder")
    imp.add_argument(
        "--max-joint-speed",
        type=float,
        default=None,
        metavar="RAD_PER_S",
        help="limit every joint's frame-to-frame speed (retargeting IK flips become ramps; "
        "'motions info' shows each clip's max joint speed); default: joints as loaded",
    )
    imp.add_argument(
        "--trim-start-glitches",
        action="store_true",
        help="drop each clip's leading frames that jump to the next one (a capture's "
        "first frames off the motion; 'motions info' counts them); default: keep them",
    )
    imp.add_argument(
        "--overwrite",
        action="store_true",
        help="replace clips of the same names in OUT (each is named); without it they are "
        "refused and nothing is written",
    )
    imp.add_argument(
        "--segment-seconds",
        type=float,
        default=None,
        metavar="S",
        help="write each clip as its consecutive S-second segments NAME__s0, NAME__s1, ... "
        "(a shorter tail is dropped; more evaluation outcomes from few long clips); "
        "default: whole clips",
    )
    _add_source_format(imp)
    imp.set_defaults(func=_cmd_motions_import)


def _add_motions_info_parser(msub: _Subparsers) -> None:
    """``mjx-async motions info``."""
    info = msub.add_parser(
        "info",
        help="duration, rate, keypoint ranges, foot slip/penetration, joint-limit violations",
    )
    info.add_argument("paths", nargs="+", type=Path, help="clip files or folders of clips")
    _add_source_format(info)
    info.set_defaults(func=_cmd_motions_info)


def _add_motions_plot_parser(msub: _Subparsers) -> None:
    """``mjx-async motions plot``."""
    plot = msub.add_parser("plot", help="PNG of a clip's keypoint trajectories and base path")
    plot.add_argument("path", type=Path, help="a clip file")
    plot.add_argument("--out", type=Path, default=None, help="PNG path (default: beside it)")
    _add_source_format(plot)
    plot.set_defaults(func=_cmd_motions_plot)


def _add_motions_render_parser(msub: _Subparsers) -> None:
    """``mjx-async motions render``."""
    render = msub.add_parser(
        "render", help="mp4 video of a clip (needs offscreen OpenGL: EGL or OSMesa)"
    )
    render.add_argument("path", type=Path, help="a clip file")
    render.add_argument("--out", type=Path, default=None, help="mp4 path (default: beside it)")
    render.add_argument("--width", type=int, default=480, help="video width in pixels")
    render.add_argument("--height", type=int, default=360, help="video height in pixels")
    render.add_argument("--video-fps", type=float, default=30.0, help="video frame rate")
    render.add_argument("--seconds", type=float, default=None, help="render only the start")
    _add_source_format(render)
    render.set_defaults(func=_cmd_motions_render)


def _add_mpc_parser(sub: _Subparsers) -> None:
    """``mjx-async mpc`` and its sub-commands."""
    mpc = sub.add_parser(
        "mpc", help="mink MPC completion of sparse plans: guidance batches, accuracy, plots"
    )
    psub = mpc.add_subparsers(dest="mpc_command", metavar="SUBCOMMAND", required=True)
    _add_mpc_complete_parser(psub)
    _add_mpc_accuracy_parser(psub)
    _add_mpc_lookup_error_parser(psub)
    _add_mpc_plot_parser(psub)


def _positive_number(text: str) -> float:
    """A finite number > 0 (a rate in Hz or a spacing in s)."""
    try:
        value = float(text)
    except ValueError:
        value = math.nan
    if not (math.isfinite(value) and value > 0.0):
        raise argparse.ArgumentTypeError(f"must be a finite number > 0, got {text!r}")
    return value


class _TauAsWaypointRate(argparse.Action):
    """``--tau S``: a waypoint spacing (s), stored as the waypoint rate ``1 / S`` (Hz)."""

    def __call__(
        self,
        parser: argparse.ArgumentParser,
        namespace: argparse.Namespace,
        values: Any,
        option_string: str | None = None,
    ) -> None:
        setattr(namespace, self.dest, waypoint_rate_from_tau_s(values))


def _add_mpc_timing(p: argparse.ArgumentParser) -> None:
    """The planner timing of ``mpc complete`` (names and defaults: ``mjx_async.
    planner_timing``): ``--update-rate HZ`` (old name ``--plan-rate``, an alias) into
    ``args.update_rate_hz``, ``--horizon H`` into ``args.horizon`` and ``--waypoint-rate
    HZ`` (or ``--tau S``, converted to ``1 / S``) into ``args.waypoint_rate_hz``."""
    p.add_argument(
        "--update-rate",
        "--plan-rate",
        dest="update_rate_hz",
        type=float,
        required=True,
        metavar="HZ",
        help="plan updates per second (Hz): plans are completed on the grid t_k = k / HZ, "
        "which serves an env planner updating at HZ or at any rate HZ is a whole multiple "
        "of (10 serves 0.5, 1, 2, 5 and 10 Hz); --plan-rate is its old name, kept as an "
        "alias",
    )
    p.add_argument(
        "--horizon",
        type=int,
        default=HORIZON,
        metavar="H",
        help="waypoints per plan (default %(default)s; the env planner's horizon)",
    )
    spacing = p.add_mutually_exclusive_group()
    spacing.add_argument(
        "--waypoint-rate",
        dest="waypoint_rate_hz",
        type=_positive_number,
        default=WAYPOINT_RATE_HZ,
        metavar="HZ",
        help="waypoints per second of a plan, nu = 1 / tau (default %(default)g; the env "
        "planner's waypoint_rate_hz)",
    )
    spacing.add_argument(
        "--tau",
        dest="waypoint_rate_hz",
        type=_positive_number,
        action=_TauAsWaypointRate,
        default=argparse.SUPPRESS,
        metavar="S",
        help="the same as a waypoint spacing in seconds, tau = 1 / --waypoint-rate (an "
        "alias kept for older scripts: --tau 0.05 is --waypoint-rate 20)",
    )


def _add_mpc_complete_parser(psub: _Subparsers) -> None:
    """``mjx-async mpc complete``."""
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
    _add_mpc_timing(comp)
    comp.add_argument("--out", type=Path, required=True, help="output folder")
    _add_source_format(comp)
    comp.add_argument("--workers", type=int, default=None, help="processes (default: all)")
    comp.add_argument(
        "--overwrite", action="store_true", help="recompute files written with other settings"
    )
    comp.set_defaults(func=_cmd_mpc_complete)


def _add_mpc_accuracy_parser(psub: _Subparsers) -> None:
    """``mjx-async mpc accuracy``."""
    acc = psub.add_parser(
        "accuracy",
        help="completed vs true base and keypoint residuals of guidance files",
        description="Pool the guidance files into one table: the completed base against the "
        "clip's own base (position, and at the last waypoint @H; heading), the completed "
        "upper-body joints against the clip's own, the keypoint residuals against the plan, "
        "the reachable fraction and the solve time. 'hold pos', 'hold heading' and 'hold "
        "joints' are the same errors of the baseline that keeps the base and the joints "
        "where they were at planning time, for scale: a completion worth having is well "
        "under them.",
    )
    acc.add_argument("paths", type=Path, nargs="+", help="guidance files or folders")
    acc.set_defaults(func=_cmd_mpc_accuracy)


def _add_mpc_lookup_error_parser(psub: _Subparsers) -> None:
    """``mjx-async mpc lookup-error``."""
    look = psub.add_parser(
        "lookup-error",
        help="error of reading guidance off its grid (re-timed coarse plans vs fine ones)",
        description="Compare, for every plan of the FINE completion, the latest COARSE grid "
        "plan re-timed to it (what an env planning off the grid reads, envs.guidance) with "
        "the fine plan's own completion; one row per offset from the coarse grid.",
    )
    look.add_argument("coarse", type=Path, help="guidance folder of the env's grid")
    look.add_argument("fine", type=Path, help="guidance folder of the same clips, finer rate")
    look.add_argument(
        "--coarse-rate",
        type=float,
        default=UPDATE_RATE_HZ,
        help="coarse grid rate (Hz): the env planner's update rate (default %(default)g)",
    )
    look.add_argument("--fine-rate", type=float, default=10.0, help="fine grid rate (Hz)")
    look.set_defaults(func=_cmd_mpc_lookup_error)


def _add_mpc_plot_parser(psub: _Subparsers) -> None:
    """``mjx-async mpc plot``."""
    mplot = psub.add_parser("plot", help="PNG (and mp4) of one completed plan")
    mplot.add_argument("path", type=Path, help="a guidance file")
    mplot.add_argument("--plan", type=int, default=0, help="plan index k")
    mplot.add_argument("--out", type=Path, default=None, help="PNG path (default: beside it)")
    mplot.add_argument(
        "--video", type=Path, default=None, help="also render an mp4 (needs EGL/OSMesa)"
    )
    mplot.set_defaults(func=_cmd_mpc_plot)


def _add_train_parser(sub: _Subparsers) -> None:
    """``mjx-async train``."""
    train = sub.add_parser(
        "train",
        help="train a policy: teacher, student, student-scratch, student-no-time-index, "
        "student-sync, student-ca, student-ca-no-estimator or student-decoupled",
        description="Train TASK with a named preset (train/presets.py) on a folder of "
        "internal npz clips (default: a small built-in procedural set written into "
        "RUN/motions). Config fields are changed only with --set FIELD=VALUE (dotted into "
        "the preset's frozen config: e.g. num_envs=8 for the teacher, ppo.num_envs=8 or "
        "student.encoder=conv for a student, env.planner.update_rate_hz=2 for the env). "
        "RUN gets config.json, metrics.csv, checkpoints/, learning_curves.png, tb/ and "
        "train.json.",
    )
    train.add_argument(
        "task",
        choices=(
            "teacher",
            "student",
            "student-scratch",
            "student-no-time-index",
            "student-sync",
            "student-ca",
            "student-ca-no-estimator",
            "student-decoupled",
            "post",
        ),
        help="what to train (train/presets.py TASKS; post: self-guided post-training of a "
        "pretrained student, train/post.py)",
    )
    train.add_argument(
        "--preset",
        required=True,
        help="preset name: quick (CPU smoke run) or paper (one H100)",
    )
    train.add_argument("--out", type=Path, required=True, help="run folder RUN")
    train.add_argument(
        "--resume", action="store_true", help="continue the latest checkpoint of RUN"
    )
    train.add_argument(
        "--allow-config-change",
        action="store_true",
        help="with --resume: continue although the config (preset or --set) differs from "
        "the checkpoint's, e.g. a lower learning rate after a divergence; the differing "
        "fields are printed, and the state must still match in shapes",
    )
    train.add_argument(
        "--motions",
        type=Path,
        nargs="+",
        default=None,
        help="folder(s) of internal npz clips to train on (default: built-in procedural clips)",
    )
    train.add_argument(
        "--time-limit",
        type=float,
        default=None,
        metavar="MIN",
        help="stop cleanly within MIN minutes of wall-clock from the command's start "
        "(setup and compile included; no iteration is started that would end later; "
        "checkpoint written; --resume continues), e.g. to fit a batch job's time limit",
    )
    train.add_argument(
        "--teacher",
        type=Path,
        default=None,
        help="teacher run folder, or its exported npz (`mjx-async export`), for the "
        "distilled student tasks",
    )
    train.add_argument(
        "--iterations",
        type=int,
        default=None,
        help="stop after this many iterations of the run in all (counted from 0, so a "
        "resumed run runs the rest); the config's num_iterations (lr schedules, anneals) "
        "is unchanged (default: it)",
    )
    train.add_argument(
        "--guidance",
        type=Path,
        nargs="+",
        default=None,
        metavar="DIR",
        help="student-ca / student-decoupled: folder(s) of `mjx-async mpc complete` "
        "guidance files, one per "
        "training clip, at the env planner's update rate, horizon and waypoint spacing "
        "(checked clip by clip before anything is compiled)",
    )
    train.add_argument(
        "--reference-guidance",
        action="store_true",
        help="student-ca / student-decoupled without --guidance: observe and reward the "
        "clips' own base and "
        "upper-body joints instead of MPC completions (privileged; refused otherwise)",
    )
    train.add_argument(
        "--from",
        dest="from_policy",
        type=Path,
        default=None,
        metavar="POLICY",
        help="post: the pretrained student pi_0 (its run folder, a checkpoint, or its "
        "`mjx-async export` npz); its env is used. A student task: start a fresh run from "
        "that student (policy, estimator, normaliser, critic where it fits; fresh Adam), "
        "e.g. to fine-tune it with --set env.pace.low=0.5 --set env.pace.high=1.5",
    )
    train.add_argument(
        "--prior",
        type=Path,
        default=None,
        metavar="POLICY",
        help="post only: the frozen pi_0 that self-guidance pulls toward, when it is not "
        "--from (default: --from). Continues an earlier post-training: --from its export "
        "or checkpoint, --prior the student it was post-trained from",
    )
    train.add_argument("--seed", type=int, default=0, help="PRNG seed of a fresh run")
    train.add_argument(
        "--devices",
        type=_device_count,
        default="1",
        metavar="N|all",
        help="data-parallel devices: split the envs and minibatches over the first N local "
        "devices (or all devices of the job), parameters replicated; num_envs must divide by "
        "N. A run resumes on any device count (default: 1)",
    )
    train.add_argument(
        "--checkpoint-every", type=int, default=10, help="checkpoint every N iterations"
    )
    train.add_argument(
        "--keep-last", type=int, default=3, help="ckpt_*.npz files to keep (plus best.npz)"
    )
    train.add_argument(
        "--checkpoint-env-state",
        choices=("auto", "always", "never"),
        default="auto",
        help="store every env's MJX state in checkpoints, so that a resume continues the "
        "episodes in flight and is bit-exact ('auto': when it is at most "
        "--checkpoint-env-state-max-mib, e.g. a CPU run; 8192 G1 teacher envs take 691 MB "
        "against 19 MB for the learner); without it a resume restarts the envs (default: auto)",
    )
    train.add_argument(
        "--checkpoint-env-state-max-mib",
        dest="checkpoint_env_state_max_bytes",
        type=_mib_as_bytes,
        default=64 * 2**20,
        metavar="MIB",
        help="the largest env state that --checkpoint-env-state auto stores, in MiB: lower it "
        "to keep checkpoints small, raise it for bit-exact resumes of larger runs (default: 64)",
    )
    train.add_argument(
        "--set",
        action="append",
        default=[],
        metavar="FIELD=VALUE",
        help="override a config field (repeatable)",
    )
    train.set_defaults(func=_cmd_train)


def _add_export_parser(sub: _Subparsers) -> None:
    """``mjx-async export``."""
    export = sub.add_parser(
        "export",
        help="export a teacher or student run's policy to a NumPy npz (mjx_async.numpy_policy)",
        description="Write the latest (or --checkpoint) policy of RUN with its observation "
        "normaliser and the env / robot metadata (joint names, default pose, action scale, "
        "kp/kd, observation segments and a JSON description of how to build them, control "
        "dt, planner horizon, waypoint spacing). A teacher (PPO) run exports its Gaussian "
        "MLP; a student (distillation) run exports its history encoder (mlp or conv), "
        "estimator head (its estimate feeds the policy MLP; its value is diagnostics only) "
        "and policy MLP with the history / current split of the observation; a "
        "student-decoupled run writes one file with both modules' student sub-policies and "
        "their observation and joint index maps. "
        "mjx_async.numpy_policy.NumpyPolicy runs any of them on the flat observation, NumPy "
        "only.",
    )
    export.add_argument("run", type=Path, help="run folder of `mjx-async train`")
    export.add_argument("--out", type=Path, required=True, help="policy npz to write")
    export.add_argument(
        "--checkpoint", type=Path, default=None, help="checkpoint file (default: the latest)"
    )
    export.set_defaults(func=_cmd_export)


def _add_eval_parser(sub: _Subparsers) -> None:
    """``mjx-async eval``."""
    ev = sub.add_parser(
        "eval",
        help="evaluate policies on a paper experiment (table1, table2, replan, speed, ood)",
        description="Deterministic batched evaluation of policies (training runs, exported "
        "npz, or the scripted 'hold' / 'replay') on motion sets; writes REPORT/index.md with "
        "per-clip and aggregate CSV, markdown tables in the paper's units, plots, and "
        "optionally MCAP logs and videos. See docs/evaluation.md.",
    )
    from mjx_async.eval.command import add_arguments as _add_eval_arguments

    _add_eval_arguments(ev)
    ev.set_defaults(func=_cmd_eval)


def _add_eval_video_parser(sub: _Subparsers) -> None:
    """``mjx-async eval-video``."""
    video = sub.add_parser(
        "eval-video",
        help="one clip tracked by up to three policies, rendered side by side in one video",
        description="Evaluate each --policy on one clip as `mjx-async eval` does (one "
        "deterministic rollout from its first frame), render each rollout offscreen "
        "(MuJoCo's renderer through EGL or OSMesa) and tile them left to right under their "
        "labels into one mp4 or gif, e.g. a zero-shot and two post-trained students "
        "(mjx_async.eval.compare_video; docs/evaluation.md).",
    )
    from mjx_async.eval.compare_video import add_arguments as _add_video_arguments

    _add_video_arguments(video)
    video.set_defaults(func=_cmd_eval_video)


def _add_replot_parser(sub: _Subparsers) -> None:
    """``mjx-async replot``."""
    replot = sub.add_parser(
        "replot",
        help="redraw evaluation reports' tables and plots from their saved rows",
        description="Rewrite REPORT/index.md, table.md, aggregate.csv, results.json and "
        "plots/ from the report's results.json and rows/*.json, evaluating nothing (for "
        "reports made before a change to how they are drawn, such as those committed under "
        "docs/results).",
    )
    replot.add_argument(
        "reports",
        nargs="+",
        type=Path,
        metavar="REPORT",
        help="report folder written by 'mjx-async eval'",
    )
    replot.set_defaults(func=_cmd_replot)


def _cmd_merge_reports(args: argparse.Namespace) -> int:
    from mjx_async.eval.report_merge import merge_reports
    from mjx_async.outputs import check_output_dir

    check_output_dir(args.out, "--out")
    print(merge_reports(args.reports, args.out))
    return 0


def _add_merge_reports_parser(sub: _Subparsers) -> None:
    """``mjx-async merge-reports``."""
    merge = sub.add_parser(
        "merge-reports",
        help="merge evaluation reports of one suite, each with some of its rows, into one",
        description="Write OUT as one report holding every finished row of the REPORT "
        "folders: evaluations of the same suite, motion sets, settings and platform that "
        "each ran some of its rows (e.g. jobs that could not load every policy at once). "
        "The rows' files are copied and the tables and plots drawn over all of them, "
        "evaluating nothing; OUT can be resumed with every report's --policy slots. "
        "Reports of other evaluations, or a row finished in two of them, are refused "
        "(mjx_async.eval.report_merge).",
    )
    merge.add_argument(
        "reports", nargs="+", type=Path, metavar="REPORT", help="report folder of 'mjx-async eval'"
    )
    merge.add_argument(
        "--out", type=Path, required=True, help="new (or empty) folder for the merged report"
    )
    merge.set_defaults(func=_cmd_merge_reports)


def _add_select_ood_parser(sub: _Subparsers) -> None:
    """``mjx-async select-ood``."""
    ood = sub.add_parser(
        "select-ood",
        help="select OOD motion sets (ood1 / ood2) where a controller fails zero-shot",
        description="Evaluate POLICY zero-shot on every clip of the pool, select the clips "
        "where it falls or has Pos_1s above --pos-1s-cm, split them deterministically "
        "(seeded, independent of file order) into ood1 (post-training) and ood2 (held out), "
        "about 2:1, and write the lists with the per-clip metrics (CSV + JSON) and the clip "
        "folders LISTDIR/ood1 and LISTDIR/ood2 (mjx_async.eval.ood_select).",
    )
    from mjx_async.eval.ood_select import add_arguments as _add_ood_arguments

    _add_ood_arguments(ood)
    ood.set_defaults(func=_cmd_select_ood)


def _add_bench_parser(sub: _Subparsers) -> _Subparsers:
    """``mjx-async bench`` and its sub-commands; returns its sub-parsers (the deploy
    commands add ``bench deploy`` to them)."""
    bench = sub.add_parser("bench", help="benchmarks")
    bsub = bench.add_subparsers(dest="bench_command", metavar="SUBCOMMAND", required=True)
    _add_bench_mpc_parser(bsub)
    _add_bench_env_parser(bsub)
    _add_bench_ppo_parser(bsub)
    _add_bench_scaling_parser(bsub)
    return bsub


def _add_bench_mpc_parser(bsub: _Subparsers) -> None:
    """``mjx-async bench mpc``."""
    bmpc = bsub.add_parser(
        "mpc",
        help="time to complete one plan (one core) and batch plans/s (all cores)",
        description="Time the mink MPC completion on reachable synthetic plans (no files "
        "needed): the median and p90 ms to complete one independent 20-waypoint plan on one "
        "core over --plans plans, with and without the self-collision limit; the same along "
        "a synthetic clip planned at 10 Hz with the receding-horizon warm start on and off; "
        "and plans per second over --clips synthetic clips of --clip-seconds on --workers "
        "processes (start-up included) and on one.",
    )
    bmpc.add_argument("--plans", type=int, default=200, help="plans for the one-core timing")
    bmpc.add_argument("--clips", type=int, default=8, help="synthetic clips for throughput")
    bmpc.add_argument("--clip-seconds", type=float, default=20.0, help="length of each clip")
    bmpc.add_argument("--workers", type=int, default=None, help="processes (default: all)")
    bmpc.set_defaults(func=_cmd_bench_mpc)


def _add_bench_env_parser(bsub: _Subparsers) -> None:
    """``mjx-async bench env``."""
    benv = bsub.add_parser(
        "env",
        help="env steps/s of the teacher and student envs beside raw MJX physics and C MuJoCo",
        description="Env steps per second of each env at each batch size (vmapped env.step "
        "with random actions, auto-reset included) beside the raw MJX physics of the same "
        "preset (same substeps, random PD targets) and C MuJoCo (mujoco.rollout on all "
        "cores), in one process, as a markdown table with the env / raw ratios. Every "
        "rollout is compiled up front (--compile-threads at a time), then timed alone. "
        "Absolute figures count only from the GPU.",
    )
    benv.add_argument("--envs", type=int, nargs="+", default=[4096, 8192, 16384])
    benv.add_argument(
        "--names", nargs="*", default=["async3pt", "teacher"], help="env names (none: raw only)"
    )
    benv.add_argument("--physics", default="fast", help="physics preset (default: fast)")
    benv.add_argument("--steps", type=int, default=20, help="control steps per jitted call")
    benv.add_argument("--calls", type=int, default=5, help="timed calls per row")
    benv.add_argument("--cpu-batch", type=int, default=2048, help="C MuJoCo batch")
    benv.add_argument("--compile-threads", type=int, default=8, help="rollouts compiled at once")
    benv.add_argument(
        "--deadline", type=float, default=1e9, help="skip the rows left after this many seconds"
    )
    benv.add_argument("--out", type=Path, default=None, help="also write the table here")
    benv.set_defaults(func=_cmd_bench_env)


def _add_bench_ppo_parser(bsub: _Subparsers) -> None:
    """``mjx-async bench ppo``."""
    bppo = bsub.add_parser(
        "ppo",
        help="one PPO iteration split into rollout and update, beside brax's PPO",
        description="Time our PPO (rollout and update compiled and timed separately, then "
        "the fused iteration's env steps/s) and brax's PPO on the same env, batch and "
        "networks, in one process, and print a markdown table (see "
        "bench/ppo.py for how each number is measured). Without size options: "
        "the paper preset's batch, SGD and networks (`mjx-async train teacher --preset "
        "paper`), 10 timed iterations, 2 timed brax epochs. Also runnable as "
        "`python3 -P -m mjx_async.bench.ppo [options]`.",
    )
    bppo.add_argument(
        "--env",
        choices=("async3pt", "teacher", "toy"),
        default="async3pt",
        help="env (toy: the point mass, no MJX; for checking the plumbing)",
    )
    bppo.add_argument("--envs", type=int, default=None, help="parallel envs (paper preset)")
    bppo.add_argument("--steps", type=int, default=None, help="rollout steps per iteration (paper)")
    bppo.add_argument(
        "--iterations", type=int, default=None, help="timed iterations; brax steps per epoch (10)"
    )
    bppo.add_argument("--epochs", type=int, default=None, help="SGD epochs per iteration (paper)")
    bppo.add_argument("--minibatches", type=int, default=None, help="minibatches per epoch (paper)")
    bppo.add_argument(
        "--hidden",
        type=_hidden_sizes,
        default=None,
        help="policy and value MLP widths, comma-separated (paper: 512,256,128)",
    )
    bppo.add_argument(
        "--brax-epochs", type=int, default=None, help="timed brax epochs after the compile one (2)"
    )
    bppo.add_argument("--no-brax", action="store_true", help="time ours only")
    bppo.add_argument("--seed", type=int, default=0, help="PRNG seed")
    bppo.add_argument(
        "--quick",
        action="store_true",
        help="tiny sizes (8 envs x 8 steps, 2 iterations, 2 x 2 SGD, 32-32, 1 brax epoch); "
        "explicit options still win",
    )
    bppo.set_defaults(func=_cmd_bench_ppo)


def _add_bench_scaling_parser(bsub: _Subparsers) -> None:
    """``mjx-async bench scaling``."""
    bscale = bsub.add_parser(
        "scaling",
        help="student distillation iteration on 1, 2, 4, 8 devices (data parallel)",
        description="Time the student task's paper-preset distillation iteration (compile, "
        "s / iteration, env steps/s, speedup, efficiency) with the envs and minibatches "
        "split over each device count in turn, and print a markdown table (see "
        "bench/scaling.py). Also runnable as `python3 -P -m "
        "mjx_async.bench.scaling [options]`.",
    )
    bscale.add_argument(
        "--devices",
        type=int,
        nargs="+",
        default=[1, 2, 4, 8],
        help="device counts to time, in order (default: 1 2 4 8)",
    )
    bscale.add_argument(
        "--env",
        choices=("async3pt", "toy"),
        default="async3pt",
        help="env (toy: the history point mass, no MJX; for checking the plumbing)",
    )
    bscale.add_argument("--iterations", type=int, default=5, help="timed iterations per row")
    bscale.add_argument(
        "--weak", action="store_true", help="scale num_envs with the device count (weak scaling)"
    )
    bscale.add_argument("--envs", type=int, default=None, help="num_envs (default: the preset's)")
    bscale.add_argument("--steps", type=int, default=None, help="rollout steps per iteration")
    bscale.add_argument("--epochs", type=int, default=None, help="SGD epochs per iteration")
    bscale.add_argument("--minibatches", type=int, default=None, help="minibatches per epoch")
    bscale.add_argument(
        "--quick", action="store_true", help="the quick preset's sizes (explicit sizes still win)"
    )
    bscale.add_argument("--json", type=Path, default=None, help="also write the rows as JSON")
    bscale.set_defaults(func=_cmd_bench_scaling)


def build_parser() -> argparse.ArgumentParser:
    """The ``mjx-async`` parser: one ``_add_<command>_parser`` per sub-command."""
    parser = argparse.ArgumentParser(
        prog="mjx-async",
        description="Asynchronous sparse upper-body tracking for the Unitree G1 in MuJoCo MJX.",
    )
    parser.add_argument("--version", action="store_true", help="print the version and exit")
    sub = parser.add_subparsers(dest="command", metavar="COMMAND")
    _add_quickstart_parser(sub)
    _add_motions_parser(sub)
    _add_mpc_parser(sub)
    _add_train_parser(sub)
    _add_export_parser(sub)
    _add_eval_parser(sub)
    _add_eval_video_parser(sub)
    _add_replot_parser(sub)
    _add_merge_reports_parser(sub)
    _add_select_ood_parser(sub)
    bsub = _add_bench_parser(sub)
    from mjx_async.deploy.cli import add_parsers as add_deploy_parsers

    add_deploy_parsers(sub, bsub)  # deploy sim2sim / robot, bench deploy
    return parser


def main(argv: Sequence[str] | None = None) -> int:
    parser = build_parser()
    args = parser.parse_args(argv)
    # The command line as given (for records such as a report's "Command:" line), also when
    # main() is called from Python (quickstart, notebooks) rather than from the shell.
    args.argv = list(sys.argv[1:] if argv is None else argv)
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
