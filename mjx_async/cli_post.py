"""``mjx-async train post``: self-guided post-training of a pretrained student (CLI glue).

The env is the student's own: the ``env`` of its checkpoint's run (``train.json``) or of
its export's metadata (``async3pt`` for ASYNC-3PT, ``async_ca`` for ASYNC-CA), with the
env config of its checkpoint (an export: the registry default) ended by falls alone
(``post.POST_TERMINATIONS``), then ``--set env.*``.
Everything about ``--from`` is checked before anything is written. The algorithm is
``mjx_async.train.post``.
"""

from __future__ import annotations

import argparse
import json
import time
from pathlib import Path
from typing import Any

from mjx_async.errors import ConfigError, MjxAsyncError


def _source_env(path: Path, flag: str = "--from") -> tuple[str, Any]:
    """``(env_name, env_config)`` of the pretrained student at ``path`` (read only);
    errors name it as the option ``flag`` gave it."""
    from mjx_async.envs.registry import get_config
    from mjx_async.train import checkpoint as ckpt
    from mjx_async.train.post import is_export_name
    from mjx_async.train.presets import config_from_json

    where = f"{flag} {path}"
    if is_export_name(path):
        from mjx_async.numpy_policy import NumpyPolicy, PolicyFormatError

        try:
            policy = NumpyPolicy.load(path)
        except PolicyFormatError as e:
            raise ConfigError(f"{where}: not a student export nor a checkpoint ({e})") from e
        if policy.kind != "student":
            raise ConfigError(
                f"{where}: a {policy.kind!r} export is not a student; post-training "
                "starts from a student (ASYNC-3PT / ASYNC-CA) export or checkpoint"
            )
        env_name = policy.metadata.get("env")
        if not isinstance(env_name, str):
            raise ConfigError(f"{where}: its metadata names no env (key 'env')")
        return env_name, get_config(env_name)
    if path.is_dir():
        found = ckpt.latest_checkpoint(path)
        if found is None:
            raise ConfigError(f"{where}: no checkpoint in {ckpt.checkpoint_dir(path)}")
        ckpt_path, run = found, path
    elif path.is_file():
        ckpt_path = path
        run = path.parent.parent if path.parent.name == "checkpoints" else path.parent
    else:
        raise ConfigError(f"{where}: no such file or folder")
    try:
        info = ckpt.read_info(ckpt_path)
    except (MjxAsyncError, OSError, ValueError, KeyError) as e:
        raise ConfigError(f"{where}: not a student export nor a checkpoint ({e})") from e
    if "distill" not in info.config:
        raise ConfigError(
            f"{where}: not a student checkpoint (its config has {sorted(info.config)}, no "
            "'distill'): post-training starts from a student, not a teacher"
        )
    record = run / "train.json"
    try:
        env_name = json.loads(record.read_text(encoding="utf-8"))["env_name"]
    except (OSError, ValueError, KeyError, TypeError) as e:
        raise ConfigError(
            f"{where}: cannot read the env of its run from {record} ({type(e).__name__}: {e})"
        ) from e
    return str(env_name), config_from_json(info.config["env"], f"{ckpt_path}: env")


def run(args: argparse.Namespace) -> int:
    """``train post`` (``args`` of ``mjx-async train``; ``args.from_policy`` is ``--from``,
    the policy ``pi_1`` starts from, and ``args.prior`` the frozen ``pi_0``, by default
    ``--from``)."""
    started = time.perf_counter()
    from mjx_async import cli
    from mjx_async.outputs import check_output_dir
    from mjx_async.train import post, presets
    from mjx_async.train.checkpoint import latest_checkpoint
    from mjx_async.train.runner import CSV_NAME, read_metrics_csv

    if args.from_policy is None:
        raise ConfigError("train post needs --from POLICY (a student run, checkpoint or export)")
    if args.teacher is not None:
        raise ConfigError("train post takes no --teacher: the frozen pi_0 (--from) guides it")
    if not args.motions:
        raise ConfigError("train post needs --motions DIR... (the clips to post-train on)")
    if args.preset not in ("quick", "paper"):
        raise ConfigError(f"unknown preset {args.preset!r} for train post; quick or paper")
    run_dir = check_output_dir(Path(args.out), "--out")
    latest = latest_checkpoint(run_dir)
    if not args.resume and latest is not None:
        raise ConfigError(
            f"--out {run_dir} already holds a run (latest {latest.name}); pass --resume to "
            "continue it, or choose a new --out"
        )
    if args.resume:
        read_metrics_csv(run_dir / CSV_NAME)
    record_path = run_dir / cli.TRAIN_RECORD
    old_record = cli._read_train_record(record_path) if record_path.is_file() else None
    if old_record is not None and old_record.get("task") != "post":
        raise ConfigError(f"{record_path}: run {run_dir} is not a post-training run")
    source = Path(args.from_policy)
    env_name, env_cfg = _source_env(source)
    prior = None if getattr(args, "prior", None) is None else Path(args.prior)
    if prior is not None:
        prior_env, _ = _source_env(prior, "--prior")
        if prior_env != env_name:
            raise ConfigError(
                f"--prior {prior}: a student of env {prior_env!r}, --from {source} one of "
                f"{env_name!r}; pi_0 and the policy post-training starts from share one env"
            )
    if args.resume and old_record is not None:
        saved = old_record.get("prior")
        given = None if prior is None else str(prior.resolve())
        if saved != given:
            raise ConfigError(
                f"--resume: run {run_dir} self-guides toward --prior {saved or '(its --from)'}"
                f", this command toward {given or '(its --from)'}; give the run's --prior"
            )
    env_sets = [s for s in args.set if s.startswith(presets.ENV_PREFIX)]
    algo_sets = [s for s in args.set if not s.startswith(presets.ENV_PREFIX)]
    placeholder = post.PostConfig()
    env_cfg = post.post_env_config(env_cfg)
    _, env_cfg = presets.apply_overrides(placeholder, env_cfg, env_sets)
    motions = [Path(m) for m in args.motions]
    env = cli._build_env(env_name, env_cfg, motions, args.guidance)
    args.task = "post"
    cli._check_guidance_source(env, args)
    start, arch = post.load_pretrained(source, env)
    frozen = start if prior is None else post.load_pretrained(prior, env, "--prior")[0]
    cfg, _ = presets.apply_overrides(post.preset(args.preset, arch), env_cfg, algo_sets)
    post.check_env(env, frozen, cfg)  # names the --prior file when its network differs
    run_dir.mkdir(parents=True, exist_ok=True)
    record = {
        "task": "post",
        "preset": args.preset,
        "sets": list(args.set),
        "env_name": env_name,
        "motions": [str(m) for m in motions],
        "guidance": [str(g) for g in args.guidance or ()],
        "reference_guidance": bool(args.reference_guidance),
        "from": str(source.resolve()),
        "from_source": start.source,
        **({} if prior is None else {"prior": str(prior.resolve()), "prior_source": frozen.source}),
    }
    warm = None if prior is None else start  # pi_1 starts from --from, pi_0 is --prior
    return cli._train_with_record(
        cfg, env, run_dir, frozen, record, args, started, "post", warm_start=warm
    )
