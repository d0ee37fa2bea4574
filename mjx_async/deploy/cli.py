"""``mjx-async deploy ...`` and ``mjx-async bench deploy``: registered from here by one
hook in ``mjx_async.cli`` (``add_parsers``). Handlers import what they use."""

from __future__ import annotations

import argparse
import json
from pathlib import Path

from mjx_async.planner_timing import UPDATE_RATE_HZ

DEFAULT_POLICY = Path("docs") / "results" / "policies" / "student.npz"


def pace_arg(text: str) -> float:
    """``--pace``: a number in [0.25, 2] (``messages.PACE_MIN`` / ``PACE_MAX``)."""
    from mjx_async.deploy.messages import PACE_MAX, PACE_MIN, pace_ok

    try:
        value = float(text)
    except ValueError:
        value = None
    if value is None or not pace_ok(value):
        raise argparse.ArgumentTypeError(
            f"the pace must be a number in [{PACE_MIN:g}, {PACE_MAX:g}] (reference seconds "
            f"per robot second), got {text!r}"
        )
    return value


def add_parsers(sub: argparse._SubParsersAction, bench_sub: argparse._SubParsersAction) -> None:
    """Add ``deploy`` (to the top-level sub-commands) and ``deploy`` (to ``bench``)."""
    dep = sub.add_parser(
        "deploy",
        help="run an exported student on a robot (NumPy + MuJoCo, no JAX)",
        description="The robot-side runner: plans arrive asynchronously from a plan source, "
        "the runner assembles the student observation and commands the joints at 50 Hz.",
    )
    dsub = dep.add_subparsers(dest="deploy_command", metavar="SUBCOMMAND", required=True)

    s2s = dsub.add_parser(
        "sim2sim",
        help="the runner on the in-process C MuJoCo G1 with the planner simulator",
        description="Each clip from its first frame, as the MJX evaluation runs it; prints "
        "success / Pos_1s / Rot_1s (mjx_async.eval.metrics). With --out: a report over every "
        "--update-rate x --latency-ms (and --compare-mjx: the MJX evaluation of the same clips).",
    )
    s2s.add_argument("--policy", type=Path, default=DEFAULT_POLICY, help="exported student npz")
    s2s.add_argument(
        "--clip",
        action="append",
        default=None,
        help="a motion file or a built-in procedural clip KIND:SEED:DURATION_S (repeatable; "
        "default wave:0:8)",
    )
    s2s.add_argument(
        "--suite", choices=("builtin",), default=None, help="the built-in clip set instead"
    )
    s2s.add_argument(
        "--update-rate",
        "--rate",
        dest="update_rate_hz",
        type=float,
        action="append",
        default=None,
        metavar="HZ",
        help=f"plan updates per second of the planner simulator (repeatable; default "
        f"{UPDATE_RATE_HZ:g}); --rate is its old name, kept as an alias",
    )
    s2s.add_argument(
        "--latency-ms", type=float, action="append", default=None, help="plan latency (ms)"
    )
    s2s.add_argument("--jitter-ms", type=float, default=0.0, help="update interval jitter")
    s2s.add_argument("--drop-prob", type=float, default=0.0, help="probability of a lost plan")
    s2s.add_argument(
        "--pace",
        type=pace_arg,
        default=1.0,
        metavar="S",
        help="speed modulation: the planner plays the clip at S clip seconds per second "
        "(0.25-2) and its plans carry S, so the runner's time index progresses at S; with "
        "--compare-mjx the MJX evaluation runs at the same pace (a policy follows the pace "
        "only if trained with one)",
    )
    s2s.add_argument("--physics", choices=("faithful", "fast"), default="faithful")
    s2s.add_argument("--realtime", action="store_true", help="pace by the wall clock")
    s2s.add_argument("--max-seconds", type=float, default=None, help="cap per clip")
    s2s.add_argument("--log", type=Path, default=None, help="MCAP log of the (first) run")
    s2s.add_argument(
        "--video",
        type=Path,
        default=None,
        help="render the first clip's run offscreen to this mp4, the cached plan's waypoints "
        "drawn as red spheres (needs EGL or OSMesa)",
    )
    s2s.add_argument(
        "--viewer",
        action="store_true",
        help="watch the runs in the MuJoCo passive viewer with the plan drawn (needs a "
        "display; add --realtime to watch at the robot's pace)",
    )
    s2s.add_argument("--out", type=Path, default=None, help="report folder")
    s2s.add_argument(
        "--compare-mjx",
        action="append",
        choices=("mjx", "c_mujoco"),
        default=None,
        help="also evaluate the clips with the JAX env (imports JAX; lab comparison)",
    )
    s2s.add_argument("--seed", type=int, default=0)
    s2s.set_defaults(func=cmd_sim2sim)

    rob = dsub.add_parser(
        "robot",
        help="run on a robot: Unitree SDK2 DDS (or the C MuJoCo robot), plans over ZeroMQ "
        "or from an MCAP file",
    )
    rob.add_argument("--policy", type=Path, default=DEFAULT_POLICY)
    rob.add_argument("--robot", choices=("unitree-dds", "sim"), default="unitree-dds")
    rob.add_argument("--network-interface", default=None, help="DDS network interface")
    rob.add_argument("--domain-id", type=int, default=0, help="DDS domain (0: the real G1)")
    rob.add_argument(
        "--source",
        default="zmq",
        help="zmq | mcap:FILE | planner:CLIP (planner simulator on a clip spec)",
    )
    rob.add_argument("--plan-address", default="tcp://*:5601")
    rob.add_argument("--state-address", default="tcp://*:5602")
    rob.add_argument(
        "--update-rate",
        "--rate",
        dest="update_rate_hz",
        type=float,
        default=UPDATE_RATE_HZ,
        metavar="HZ",
        help="plan updates per second of --source planner:CLIP (default %(default)g); "
        "--rate is its old name, kept as an alias",
    )
    rob.add_argument(
        "--pace",
        type=pace_arg,
        default=None,
        metavar="S",
        help="speed modulation (0.25-2): the runner's time index progresses at S for every "
        "plan, overriding the plans' own index_rate (default: each plan's, 1 for plans "
        "without one); with --source planner:CLIP the planner also plays the clip at S",
    )
    rob.add_argument("--ramp-s", type=float, default=3.0, help="start-up ramp to the default pose")
    rob.add_argument("--plan-timeout-s", type=float, default=3.0)
    rob.add_argument("--duration-s", type=float, default=None, help="default: until Ctrl-C")
    rob.add_argument("--log", type=Path, default=None, help="MCAP log")
    rob.set_defaults(func=cmd_robot)

    bench = bench_sub.add_parser(
        "deploy",
        help="runner policy step (observation + NumPy forward) and 50 Hz loop jitter",
        description="Policy step: observation assembly + NumpyPolicy forward, p50 / p99 over "
        "--steps calls on one thread. Loop jitter: lateness of each 50 Hz tick of the runner in "
        "real-time mode on the C MuJoCo robot (physics included), p50 / p99 / max.",
    )
    bench.add_argument("--policy", type=Path, default=DEFAULT_POLICY)
    bench.add_argument("--steps", type=int, default=3000)
    bench.add_argument("--realtime-seconds", type=float, default=10.0)
    bench.add_argument("--json", type=Path, default=None)
    bench.set_defaults(func=cmd_bench)


def _clip_specs(args: argparse.Namespace) -> list[str]:
    from mjx_async.deploy.sim2sim import BUILTIN_SUITE

    if args.suite == "builtin":
        return list(BUILTIN_SUITE) + list(args.clip or [])
    return list(args.clip or ["wave:0:8"])


def cmd_sim2sim(args: argparse.Namespace) -> int:
    if args.video is not None:
        from mjx_async.render import select_gl_backend

        select_gl_backend()  # before anything imports mujoco
    from mjx_async.deploy import sim2sim as s2s
    from mjx_async.deploy.policy import load_checked_policy
    from mjx_async.deploy.robots import load_sim_robot_model

    hook = None
    if args.viewer:
        from mjx_async.deploy.view import PassiveViewer

        hook = PassiveViewer()  # refuses without a display, before any work
    specs = _clip_specs(args)
    rates = args.update_rate_hz or [UPDATE_RATE_HZ]
    lats = args.latency_ms or [0.0]
    if args.out is not None:
        s2s.sim2sim_report(
            args.policy, specs, rates, lats, args.out, physics=args.physics,
            mjx=tuple(args.compare_mjx or ()), max_seconds=args.max_seconds, pace=args.pace,
        )  # fmt: skip
        print(f"report: {args.out / 'report.md'}")
        return 0
    g1 = load_sim_robot_model(args.physics)
    policy, spec = load_checked_policy(args.policy, g1.joint_names)
    st = s2s.SimSettings(
        update_rate_hz=rates[0],
        latency_s=lats[0] / 1000.0,
        jitter_s=args.jitter_ms / 1000.0,
        drop_prob=args.drop_prob,
        physics=args.physics,
        realtime=args.realtime,
        seed=args.seed,
        pace=args.pace,
    )
    runs = []
    try:
        for i, c in enumerate(specs):
            clip = s2s.load_clip_spec(c)
            log = args.log if i == 0 else None
            video = args.video is not None and i == 0
            run = s2s.run_clip(
                policy,
                spec,
                clip,
                st,
                log_path=log,
                max_seconds=args.max_seconds,
                record_qpos=video,
                on_step=hook,
            )
            if video and run.qpos is not None and run.plan_points_w is not None:
                from mjx_async.render import render_qpos_frames, write_video

                step = max(1, round(1.0 / (30.0 * spec.control_dt_s)))  # about 30 frames/s
                n = min(len(run.qpos), len(run.plan_points_w))
                frames = render_qpos_frames(run.qpos[:n:step], markers_w=run.plan_points_w[:n:step])
                fps = 1.0 / (step * spec.control_dt_s)
                print(f"video: {write_video(frames, args.video, fps=fps)}")
            runs.append(run)
            r = run.result
            print(
                f"{clip.name}: {r.steps} steps in {run.seconds:.2f} s, plans accepted "
                f"{r.accepted}, rejected {len(r.rejected)}, {'FELL' if r.fell else 'ok'}"
            )
    finally:
        if hook is not None:
            hook.close()  # waits for the viewer's thread (deploy.view), also on Ctrl-C
    agg, _ = s2s.score(runs, g1.joint_range_rad)
    print(
        f"success {100 * agg['success_rate']:.1f} %, Pos_1s {agg['pos_1s_cm']:.2f} cm, "
        f"Rot_1s {agg['rot_1s_deg']:.2f} deg ({rates[0]:g} Hz, {lats[0]:g} ms"
        + (f", pace {args.pace:g})" if args.pace != 1.0 else ")")
    )
    if args.log is not None:
        print(f"log: {args.log}")
    return 0


def cmd_robot(args: argparse.Namespace) -> int:
    _one_blas_thread()
    from mjx_async.deploy.policy import load_checked_policy
    from mjx_async.deploy.robots import SimRobot, load_sim_robot_model
    from mjx_async.deploy.runner import Runner, RunnerConfig
    from mjx_async.deploy.safety import SafetyConfig
    from mjx_async.deploy.sources import McapPlanReplay, PlannerSimulator, ZmqPlanSource
    from mjx_async.errors import DeployError

    g1 = load_sim_robot_model("faithful")
    policy, spec = load_checked_policy(args.policy, g1.joint_names)
    if args.robot == "unitree-dds":
        from mjx_async.deploy.unitree_dds import UnitreeDdsRobot

        robot = UnitreeDdsRobot(
            g1.joint_names, domain_id=args.domain_id, network_interface=args.network_interface
        )
    else:
        robot = SimRobot(g1, policy.kp, policy.kd)
    if args.source == "zmq":
        source = ZmqPlanSource(args.plan_address, args.state_address)
    elif args.source.startswith("mcap:"):
        source = McapPlanReplay(args.source[5:])
    elif args.source.startswith("planner:"):
        from mjx_async.deploy.planner_sim import ClipReference
        from mjx_async.deploy.sim2sim import load_clip_spec

        ref = ClipReference(load_clip_spec(args.source[8:]), g1)
        source = PlannerSimulator(
            ref, g1, horizon=spec.horizon, tau_s=spec.tau_s, update_rate_hz=args.update_rate_hz,
            prime=False, clip_start_s=0.0, pace=1.0 if args.pace is None else args.pace,
        )  # fmt: skip
    else:
        raise DeployError(f"--source {args.source!r}: zmq, mcap:FILE or planner:CLIP")
    from mjx_async.deploy.log import DeployLog

    log = DeployLog(args.log, g1.joint_names) if args.log is not None else None
    cfg = RunnerConfig(
        realtime=True,
        duration_s=args.duration_s,
        safety=SafetyConfig(ramp_s=args.ramp_s, plan_timeout_s=args.plan_timeout_s),
        stop_on_fall=False,
        pace=args.pace,
    )
    runner = Runner(
        policy, spec, robot, source, cfg, g1.joint_range_rad, g1.torque_limit_nm, log=log
    )
    res = runner.run()
    print(
        f"{res.steps} steps, plans accepted {res.accepted}, rejected {len(res.rejected)}"
        + (" (interrupted)" if res.interrupted else "")
    )
    return 0


def _one_blas_thread() -> None:
    """One BLAS thread (set before NumPy is imported by the handler): the policy step is
    small, and on a robot computer the other cores belong to the robot's own processes."""
    import os

    for var in ("OPENBLAS_NUM_THREADS", "OMP_NUM_THREADS", "MKL_NUM_THREADS"):
        os.environ.setdefault(var, "1")


def cmd_bench(args: argparse.Namespace) -> int:
    _one_blas_thread()
    from mjx_async.deploy.bench import bench_deploy, format_bench

    out = bench_deploy(args.policy, steps=args.steps, realtime_seconds=args.realtime_seconds)
    print(format_bench(out))
    if args.json is not None:
        args.json.write_text(json.dumps(out, indent=1))
    return 0
