"""``mjx-async eval``: evaluate policies on a suite and write the report folder.

The argparse parser lives in ``mjx_async.cli`` (which imports this module only when the
command runs); this module turns the parsed arguments into a ``suites.run_suite`` call whose rows a
``report.ReportWriter`` writes as each one finishes (a suite that stops part-way leaves a
partial report of its finished rows).
"""

from __future__ import annotations

import argparse
import dataclasses
import json
import os
import shlex
import sys
from collections.abc import Mapping, Sequence
from pathlib import Path
from typing import Any

from mjx_async.errors import ConfigError

#: The XLA flag behind ``--gpu-deterministic``, on by default (it implies
#: ``--xla_gpu_exclude_nondeterministic_ops`` and turns autotuning off).
GPU_DETERMINISM_FLAG = "--xla_gpu_deterministic_ops=true"


def _backends_started() -> bool:
    """Whether JAX has already created its backends (XLA_FLAGS is read then, once)."""
    try:
        from jax._src import xla_bridge
    except ImportError:  # pragma: no cover - JAX always has it in the pinned versions
        return False
    started = getattr(xla_bridge, "backends_are_initialized", None)
    return bool(started()) if callable(started) else False


def enable_gpu_determinism() -> str:
    """Put ``GPU_DETERMINISM_FLAG`` into ``os.environ["XLA_FLAGS"]`` (kept if already
    there) and return the new value.

    Raises ``ConfigError`` when ``XLA_FLAGS`` already sets ``--xla_gpu_deterministic_ops``
    to another value, or when JAX's backends already exist without the flag on a GPU (an
    in-process caller that ran JAX first: the flag would be ignored). JAX already running
    on CPU alone is no error: XLA:CPU gives the same numbers with or without the flag."""
    flags = os.environ.get("XLA_FLAGS", "")
    if GPU_DETERMINISM_FLAG in flags.split():
        return flags
    name = GPU_DETERMINISM_FLAG.split("=")[0]
    other = [f for f in flags.split() if f.split("=")[0] == name]
    if other:
        raise ConfigError(
            f"XLA_FLAGS sets {other[0]}, which contradicts the default "
            f"{GPU_DETERMINISM_FLAG}; drop it from XLA_FLAGS, or pass --no-gpu-deterministic"
        )
    if _backends_started():
        if not _gpu_present():
            return flags
        raise ConfigError(
            "--gpu-deterministic: JAX has already started its GPU backend, so XLA_FLAGS can "
            f"no longer change; set XLA_FLAGS='{GPU_DETERMINISM_FLAG}' before JAX starts, or "
            "pass --no-gpu-deterministic to accept run-to-run differences"
        )
    os.environ["XLA_FLAGS"] = f"{flags} {GPU_DETERMINISM_FLAG}".strip()
    return os.environ["XLA_FLAGS"]


def _gpu_present() -> bool:
    """Whether the started JAX has a GPU device (only called once its backends exist)."""
    import jax

    return any(d.platform == "gpu" for d in jax.devices())


def platform_description() -> str:
    """The device, JAX / jaxlib / MuJoCo versions and ``XLA_FLAGS`` the report comes from
    (numbers differ between processors, docs/results/README.md)."""
    from importlib.metadata import PackageNotFoundError, version

    import jax

    dev = jax.devices()[0]
    parts = [f"{dev.device_kind} ({dev.platform}, {jax.device_count()} device(s))"]
    for pkg in ("jax", "jaxlib", "mujoco", "mujoco-mjx"):
        try:
            parts.append(f"{pkg} {version(pkg)}")
        except PackageNotFoundError:
            parts.append(f"{pkg} ?")
    flags = os.environ.get("XLA_FLAGS", "").strip()
    parts.append(f"XLA_FLAGS `{flags}`" if flags else "no XLA_FLAGS")
    return ", ".join(parts)


def resume_key(
    args: argparse.Namespace, suite_name: str, motion_sets: Mapping[str, Any], settings: Any
) -> dict[str, Any]:
    """What must match for ``--resume`` to keep a report's finished rows (as JSON values)."""
    from mjx_async.eval.rollout import canonical_settings

    return json.loads(
        json.dumps(
            {
                "suite": suite_name,
                "policies": sorted(args.policy),
                "motion_sets": {k: str(v) for k, v in motion_sets.items()},
                "settings": canonical_settings(dataclasses.asdict(settings)),
                "env_sets": list(args.set),
                # only when given, so that keys written before the option hold
                **({"guidance": sorted(args.guidance)} if getattr(args, "guidance", None) else {}),
                # only when not the default, so that keys written before the option hold
                **({} if _npz_forward(args) == "numpy" else {"npz_forward": _npz_forward(args)}),
            }
        )
    )


def _npz_forward(args: argparse.Namespace) -> str:
    return str(getattr(args, "npz_forward", "numpy") or "numpy")


#: Fields of the report's ``resume_key`` that every kept row must share with the resume.
#: (``policies`` may differ: each row carries its own policy in its row key.)
SHARED_KEY_FIELDS: tuple[str, ...] = (
    "suite",
    "motion_sets",
    "settings",
    "env_sets",
    "npz_forward",
)
#: The value of a shared field that a key leaves out.
_KEY_DEFAULTS: dict[str, Any] = {"npz_forward": "numpy"}


def shared_key(key: dict[str, Any]) -> dict[str, Any]:
    """The ``SHARED_KEY_FIELDS`` of a report's ``resume_key`` (a left-out field at its
    default, the settings canonical): what every row of one report shares."""
    from mjx_async.eval.rollout import canonical_settings

    shared = {k: key.get(k, _KEY_DEFAULTS.get(k)) for k in SHARED_KEY_FIELDS}
    if isinstance(shared["settings"], dict):
        shared["settings"] = canonical_settings(shared["settings"])
    return shared


def policy_digest(spec: str) -> str | None:
    """SHA-256 of the file behind a ``--policy`` path (a run folder: its latest checkpoint),
    so that a resume notices a policy that changed under the same name; ``None`` for a
    scripted policy or a path that does not exist (loading it then fails with its own
    error)."""
    import hashlib

    from mjx_async.eval.policies import SCRIPTED

    if spec in SCRIPTED:
        return None
    path = Path(spec)
    if path.is_dir():
        from mjx_async.train import checkpoint as ckpt

        latest = ckpt.latest_checkpoint(path)
        if latest is None:
            return None
        path = Path(latest)
    if not path.is_file():
        return None
    digest = hashlib.sha256()
    with path.open("rb") as f:
        for block in iter(lambda: f.read(1 << 20), b""):
            digest.update(block)
    return digest.hexdigest()


def row_resume_keys(
    key: dict[str, Any],
    suite: Any,
    named: dict[str, str],
    default: str | None,
    platform: str = "",
) -> dict[str, dict[str, Any]]:
    """Row label -> what must match for ``--resume`` to keep that row: the report's shared
    fields, the platform (device, versions, XLA_FLAGS: ``platform_description``), the
    row's policy spec and its file's digest. So a resume may add or drop ``--policy``
    slots (table1's students arrive one by one): rows whose policy is the same are kept,
    the others run; rows made on another platform run again, so that a report's
    ``Platform:`` line holds for all its rows. Rows with no policy get no key (they are
    not evaluated)."""
    shared = shared_key(key)
    shared["platform"] = platform
    digests: dict[str, str | None] = {}
    keys: dict[str, dict[str, Any]] = {}
    for row in suite.rows:
        spec = named.get(row.slot, default)
        if spec is None:
            continue
        if spec not in digests:
            digests[spec] = policy_digest(spec)
        keys[row.label] = {**shared, "policy": spec, "policy_sha256": digests[spec]}
    return keys


def _check_resumable(out: Path, key: dict[str, Any]) -> None:
    """Raise ``ConfigError`` unless ``out`` holds a report whose ``SHARED_KEY_FIELDS``
    match ``key`` (its policies may differ; each row's own key decides whether it is kept)."""
    try:
        old = json.loads((out / "results.json").read_text()).get("resume_key")
    except FileNotFoundError:
        raise ConfigError(f"--resume: {out} holds no report (no results.json)") from None
    except (OSError, ValueError, AttributeError, RecursionError) as e:
        raise ConfigError(f"--resume: cannot read {out / 'results.json'}: {e}") from e
    if old is None:
        raise ConfigError(
            f"--resume: the report in {out} has no resume_key (written before --resume "
            "existed); evaluate again without --resume"
        )
    then, now = shared_key(old), shared_key(key)
    changed = [k for k in SHARED_KEY_FIELDS if then[k] != now[k]]
    if changed:
        k = changed[0]
        raise ConfigError(
            f"--resume: the report in {out} is of another evaluation: {', '.join(changed)} "
            f"differ ({k}: {then[k]!r} there, {now[k]!r} now)"
        )


def max_steps_of(max_seconds: float | None) -> int | None:
    """``--max-seconds`` as 50 Hz control steps (``None``: the whole clip)."""
    if max_seconds is None:
        return None
    if not max_seconds > 0:
        raise ConfigError(f"--max-seconds must be > 0, got {max_seconds}")
    return max(1, round(max_seconds / 0.02))


def parse_guidance_args(
    specs: Sequence[str], motion_sets: Mapping[str, Any]
) -> dict[str, list[str]]:
    """``--guidance [NAME=]DIR`` values as ``{set name: [folders]}``.

    Raises:
      ConfigError: a NAME that is not a motion set, a bare DIR with several sets, or a
        folder that does not exist.
    """
    out: dict[str, list[str]] = {}
    for spec in specs:
        name, sep, folder = spec.partition("=")
        if not sep:
            if len(motion_sets) != 1:
                raise ConfigError(
                    f"--guidance {spec}: name the motion set (NAME=DIR), the sets are "
                    f"{sorted(motion_sets)}"
                )
            name, folder = next(iter(motion_sets)), spec
        if name not in motion_sets:
            raise ConfigError(
                f"--guidance {spec}: {name!r} is not a motion set ({sorted(motion_sets)})"
            )
        if not Path(folder).is_dir():
            raise ConfigError(f"--guidance {spec}: {folder} is not a folder")
        out.setdefault(name, []).append(folder)
    return out


def add_arguments(p: argparse.ArgumentParser) -> None:
    """The ``eval`` sub-command's arguments (no heavy imports)."""
    p.add_argument(
        "--policy",
        action="append",
        default=[],
        required=True,
        metavar="[SLOT=]P",
        help="a training run folder, a checkpoint file, an exported .npz, 'hold' (default "
        "pose) or 'replay' (kinematic reference replay); SLOT=P fills one row slot of the "
        "suite (teacher, sync, async3pt_scratch, async3pt, async3pt_no_time_index, "
        "decoupled, async_ca_no_estimator, async_ca; the ood suite's post-trained "
        "students: async_ca_post_sg, async_ca_post_nosg, async3pt_post); repeatable",
    )
    p.add_argument(
        "--motions",
        action="append",
        default=[],
        metavar="[NAME=]DIR",
        help="folder of internal npz clips, repeatable (NAME=DIR names the set, e.g. for the "
        "ood suite); default: the built-in procedural set written into REPORT/motions",
    )
    p.add_argument(
        "--motions-list",
        action="append",
        default=[],
        metavar="[NAME=]LIST",
        help="a motion set given as a list of clip names: a CSV with a 'clip' column (such "
        "as docs/results/ood_selection/ood1.csv), a JSON list (ood1.json) or a text file "
        "of one name a line; the clips are the files of --motions-pool named after them. "
        "A bare LIST names the set after the file (ood1.csv: ood1). Repeatable, and "
        "combines with --motions. A list naming a clip the pool lacks is refused before "
        "anything is written",
    )
    p.add_argument(
        "--motions-pool",
        action="append",
        default=[],
        metavar="DIR",
        help="folder of internal npz clips in which --motions-list finds its clips "
        "(repeatable; a clip must be in exactly one)",
    )
    p.add_argument(
        "--guidance",
        action="append",
        default=[],
        metavar="[NAME=]DIR",
        help="MPC guidance for the rows whose env reads it (ASYNC-CA, Decoupled): a folder "
        "of `mjx-async mpc complete` files of motion set NAME (a bare DIR: the only set), "
        "repeatable; a folder may hold several update rates, each row reads its own. Without "
        "it those rows are 'not available' (they never fall back to the clips' own base and "
        "joints)",
    )
    p.add_argument(
        "--suite",
        required=True,
        choices=("table1", "table2", "replan", "speed", "ood"),
        help="which experiment of the paper",
    )
    p.add_argument("--out", type=Path, required=True, help="report folder REPORT")
    p.add_argument(
        "--seed",
        type=int,
        default=0,
        help="evaluation PRNG seed (it changes nothing unless --action-noise or --set gives "
        "the evaluation randomness: plan jitter, latency or drops; the default draws nothing)",
    )
    p.add_argument(
        "--action-noise",
        type=float,
        default=0.0,
        metavar="STD",
        help="add Gaussian noise of this std (action units) to every action, as training's "
        "sampled actions explore (a robustness check, and the conditions a PPO fine-tune "
        "trains in); a clip then gives a new outcome per --seed; default 0: none",
    )
    p.add_argument("--max-clips", type=int, default=None, help="evaluate only the first N clips")
    p.add_argument(
        "--max-seconds", type=float, default=None, help="evaluate at most this long per clip"
    )
    p.add_argument("--num-envs", type=int, default=16, help="rollouts per batch")
    p.add_argument("--mcap", action="store_true", help="write an MCAP log per episode")
    p.add_argument(
        "--mcap-clips",
        type=int,
        default=None,
        metavar="N",
        help="with --mcap: log only the first N episodes of each row (default: every one; "
        "a 10 s episode is about 0.5 MB)",
    )
    p.add_argument(
        "--video", action="store_true", help="render mp4s (needs offscreen OpenGL: EGL/OSMesa)"
    )
    p.add_argument("--video-clips", type=int, default=1, help="episodes rendered per row")
    p.add_argument(
        "--set",
        action="append",
        default=[],
        metavar="env.FIELD=VALUE",
        help="override an env config field of every row (repeatable)",
    )
    p.add_argument(
        "--resume",
        action="store_true",
        help="continue the report in OUT that an earlier run of the same evaluation (suite, "
        "motion sets, settings, --set) left part-way: a finished row is kept when its policy "
        "is the same (spec and file content), and the other rows run; --policy slots may be "
        "added or dropped",
    )
    add_run_arguments(p)


def add_run_arguments(p: argparse.ArgumentParser) -> None:
    """``--npz-forward`` and ``--gpu-deterministic``: how policies and XLA run, shared by
    ``eval`` and ``bench.repeat_check`` (no heavy imports)."""
    from mjx_async.eval.policies import NPZ_FORWARDS

    p.add_argument(
        "--npz-forward",
        choices=NPZ_FORWARDS,
        default=NPZ_FORWARDS[0],
        help="how exported .npz policies run: 'numpy' (default) calls the NumPy deployment "
        "code on the host every control step (jax.pure_callback), 'jax' traces the same "
        "arithmetic with jax.numpy into the rollout (full-precision float32 matmuls; no "
        "host round trip, and the persistent compilation cache can serve it; results "
        "differ from 'numpy' by float rounding)",
    )
    p.add_argument(
        "--gpu-deterministic",
        action=argparse.BooleanOptionalAction,
        default=True,
        help=f"add {GPU_DETERMINISM_FLAG} to XLA_FLAGS before JAX starts (the default): on a "
        "GPU, XLA then avoids atomics-based reductions and scatters and does not autotune, "
        "so a rerun gives the same numbers bit for bit (without it, two runs of one row on "
        "an H100 differed from the first step and 6 of 75 clips changed outcome; it costs "
        "about 1.4x the rollout time and 13%% more compile, docs/evaluation.md). "
        "--no-gpu-deterministic leaves XLA_FLAGS alone. No effect on CPU, which is "
        "deterministic anyway",
    )


def run(args: argparse.Namespace) -> int:
    """Handle ``mjx-async eval``."""
    if getattr(args, "gpu_deterministic", True):
        enable_gpu_determinism()  # before anything below starts JAX
    if getattr(args, "video", False):
        from mjx_async.render import select_gl_backend

        select_gl_backend()  # before anything below imports mujoco (it reads MUJOCO_GL once)
    from mjx_async.eval.policies import parse_policy_args
    from mjx_async.eval.report import ReportWriter
    from mjx_async.eval.rollout import EvalSettings
    from mjx_async.eval.suites import (
        DEFAULT_EVAL_CLIPS,
        SuiteResult,
        check_env_sets,
        default_motions,
        get_suite,
        parse_motion_args,
        parse_motion_lists,
        run_suite,
    )
    from mjx_async.outputs import check_output_dir

    check_output_dir(args.out, "--out")  # before minutes of evaluation
    suite = get_suite(args.suite)
    named, default = parse_policy_args(args.policy)
    check_env_sets(args.set, suite)
    max_steps = max_steps_of(args.max_seconds)
    settings = EvalSettings(
        seed=args.seed,
        num_envs=args.num_envs,
        max_clips=args.max_clips,
        max_steps=max_steps,
        record_plans=bool(args.mcap),
        action_noise_std=float(getattr(args, "action_noise", 0.0) or 0.0),
    )
    if args.video_clips < 1:
        raise ConfigError(f"--video-clips must be >= 1, got {args.video_clips}")
    if args.mcap_clips is not None and args.mcap_clips < 1:
        raise ConfigError(f"--mcap-clips must be >= 1, got {args.mcap_clips}")
    if args.mcap_clips is not None and not args.mcap:
        raise ConfigError("--mcap-clips needs --mcap (it limits the MCAP logs of each row)")
    lists = getattr(args, "motions_list", None) or []
    pools = getattr(args, "motions_pool", None) or []
    if pools and not lists:
        raise ConfigError("--motions-pool is where --motions-list finds its clips: give a list")
    if args.motions or lists:
        motion_sets: dict[str, Any] = dict(parse_motion_args(args.motions))
        for name, listed in parse_motion_lists(lists, pools).items():
            if name in motion_sets:
                raise ConfigError(f"--motions-list: set name {name!r} is also a --motions set")
            motion_sets[name] = listed
    else:
        n = args.max_clips or DEFAULT_EVAL_CLIPS
        folder = Path(args.out) / "motions"
        print(f"eval: {n} built-in procedural clips -> {folder}")
        motion_sets = {"procedural": str(default_motions(folder, n))}
    given = getattr(args, "argv", None)
    command = "mjx-async " + " ".join(
        shlex.quote(a) for a in (sys.argv[1:] if given is None else given)
    )
    writer = ReportWriter(
        args.out,
        mcap=args.mcap,
        mcap_clips=args.mcap_clips,
        video=args.video,
        video_clips=args.video_clips,
        command=command,
        platform=platform_description(),
    )
    writer.resume_key = resume_key(args, suite.name, motion_sets, settings)
    writer.row_keys = row_resume_keys(
        writer.resume_key, suite, named, default, platform=writer.platform
    )
    finished = None
    if getattr(args, "resume", False):
        _check_resumable(Path(args.out), writer.resume_key)
        finished = writer.load_finished(suite)
        kept = sum(len(v) for v in finished.values())
        print(f"eval: resuming {args.out}: {kept} finished row result(s) found")
        for row in writer.not_kept:
            print(
                f"eval: --resume: the finished row {row} is not kept: this run gives its "
                "slot no --policy (pass it again, the same file, to keep the row)",
                file=sys.stderr,
            )
    done: list[int] = []

    def on_row(partial: SuiteResult) -> None:
        writer.update(partial)
        done.append(len(partial.rows))

    try:
        result = run_suite(
            suite,
            named,
            default,
            motion_sets,
            settings,
            env_sets=args.set,
            progress=print,
            on_row=on_row,
            finished=finished,
            npz_forward=_npz_forward(args),
            guidance=parse_guidance_args(args.guidance, motion_sets),
        )
    except BaseException:
        if done:
            print(
                f"eval: stopped after {done[-1]} finished row(s); their partial report is "
                f"{Path(args.out) / 'index.md'}",
                file=sys.stderr,
            )
        raise
    index = writer.update(result)
    print(index)
    return 0
