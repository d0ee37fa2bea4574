"""The host training loop: jitted PPO iterations, checkpoints, exact resume, logging.

``run_training(cfg, env, run_dir)`` writes into ``run_dir``::

    config.json          resolved configs (ppo, env, networks, run options)
    metrics.csv          one row per iteration (see ``CSV_COLUMNS`` for the first columns)
    tb/                  TensorBoard event files (if tensorboardX is importable)
    learning_curves.png  learning curves (rewritten at every checkpoint and at the end)
    checkpoints/         ckpt_<iteration>.npz (+ .json), best.npz (``train.checkpoint``)

Each iteration is ``ppo.make_iteration(cfg, env)`` for a ``PPOConfig``, or
``distill.make_distill_iteration(cfg, env, teacher)`` for a ``DistillConfig`` (student
distillation, or student-scratch with ``teacher=None``; its subclasses ``post.PostConfig``
and ``decoupled.DecoupledConfig`` have their own iteration); all are jitted and donating, and
everything else (metrics to host, finiteness checks, files, the progress bar) runs outside
jit. A checkpoint holds the full state (``ppo.TrainState`` / ``distill.DistillState``:
params, Adam state, normaliser, PRNG key, iteration, env states, episode counters and the
env's reset sampler) plus the env-step count, so
``resume=True`` continues the very same rollouts: on one machine, N iterations straight
and k + resume (N - k) give bitwise identical parameters.

``devices`` spreads the envs (and each minibatch) over several devices with one set of
replicated parameters (``train.sharding``): same results as one device up to float
reduction order; checkpoints are host arrays, so a run resumes on any device count. In a
multi-process job (``train.distributed``) only process 0 writes files.

A non-finite metric (loss, KL, reward, ...) or parameter stops the run with
``TrainingDivergedError`` naming the metric and the iteration; the bad state is never
written, the last good checkpoint stays.
"""

from __future__ import annotations

import csv
import dataclasses
import json
import math
import os
import sys
import time
import warnings
from collections.abc import Callable, Mapping
from pathlib import Path
from typing import Any, Literal

import jax
import jax.numpy as jnp
import numpy as np

from mjx_async.errors import ConfigError, MjxAsyncError, RunFolderError
from mjx_async.train import checkpoint as ckpt
from mjx_async.train import distill, distributed, ppo, sharding
from mjx_async.train.env_protocol import env_data, env_with_data

CONFIG_NAME = "config.json"
CSV_NAME = "metrics.csv"
PLOT_NAME = "learning_curves.png"
TB_DIR = "tb"
#: Default of ``run_training(checkpoint_env_state_max_bytes=...)``: with
#: ``checkpoint_env_state="auto"`` the env state is stored up to this size. It keeps every
#: checkpoint of a large run near the learner's size (the G1 teacher's learner is 19 MB;
#: 8192 envs of MJX state would add 691 MB to each), while a CPU-sized run resumes exactly.
CHECKPOINT_ENV_STATE_MAX_BYTES = 64 * 2**20
CSV_COLUMNS: tuple[str, ...] = (
    "iteration",
    "env_steps",
    "wall_time_s",
    "iteration_time_s",
    "steps_per_s",
)
#: Curves drawn by ``plot_learning_curves`` (those present in the history).
PLOT_METRICS: tuple[str, ...] = (
    "episode_return",
    "reward",
    "episode_length",
    "total_loss",
    "policy_loss",
    "value_loss",
    "entropy",
    "approx_kl",
    "clip_fraction",
    "grad_norm",
    "lr",
    "reset_bin_entropy",
    "reset_top10_mass",
    "steps_per_s",
)


class TrainingDivergedError(MjxAsyncError, FloatingPointError):
    """A metric or parameter became NaN or Inf (names it and the iteration)."""


@dataclasses.dataclass(frozen=True)
class RunResult:
    """What ``run_training`` returns.

    Attributes:
      state: the final ``TrainState`` / ``DistillState`` (device arrays).
      run_dir: the run folder.
      history: the CSV rows of the whole run (resumed parts included), oldest first.
      last_checkpoint: the newest checkpoint written or resumed from (``None`` if none).
      stopped_early: the run stopped at its ``time_limit_s`` before its last iteration.
    """

    state: Any
    run_dir: Path
    history: list[dict[str, float]]
    last_checkpoint: Path | None
    stopped_early: bool = False


# ----------------------------------------------------------------------------- helpers


#: Dict fields of the rollout statistics whose entries are logged as ``PREFIX/<name>``.
_TERM_DICTS: dict[str, str] = {"reward_terms": "reward", "terminations": "termination"}


def flatten_metrics(metrics: ppo.IterationMetrics) -> dict[str, float]:
    """``IterationMetrics`` -> ``{name: float}``, named by the field (``policy_loss``);
    a field name shared by two groups keeps its group (``rollout/x``, ``update/x``). The
    per-term reward means and termination shares are ``reward/<term>`` and
    ``termination/<term>``."""
    host = sharding.to_host(metrics)
    flat = []
    for path, v in jax.tree_util.tree_flatten_with_path(host)[0]:
        group = getattr(path[-2], "name", None) if len(path) >= 2 else None
        if group in _TERM_DICTS and isinstance(path[-1], jax.tree_util.DictKey):
            parts = [f"{_TERM_DICTS[group]}/{path[-1].key}"]
        else:
            parts = ckpt.leaf_key(path).split(".")
        flat.append((parts, float(np.asarray(v))))
    counts: dict[str, int] = {}
    for parts, _ in flat:
        counts[parts[-1]] = counts.get(parts[-1], 0) + 1
    return {(p[-1] if counts[p[-1]] == 1 else "/".join(p)): v for p, v in flat}


def _first_non_finite(values: Mapping[str, float]) -> tuple[str, float] | None:
    for name, v in values.items():
        if not math.isfinite(v):
            return name, v
    return None


def _non_finite_leaf(tree: Any) -> str | None:
    for path, leaf in jax.tree_util.tree_flatten_with_path(sharding.to_host(tree))[0]:
        arr = np.asarray(leaf)
        if np.issubdtype(arr.dtype, np.inexact) and not np.all(np.isfinite(arr)):
            return ckpt.leaf_key(path)
    return None


def _env_config(env: Any) -> Any:
    """What ``config.json`` records of an env: its ``config`` dataclass if it has one
    (e.g. ``TrackingEnv.config``), else the env itself (a dataclass of constants)."""
    config = getattr(env, "config", None)
    return config if dataclasses.is_dataclass(config) else env


def resolved_config(
    cfg: ppo.PPOConfig | distill.DistillConfig, env: Any, run: Mapping[str, Any]
) -> dict[str, Any]:
    """The JSON view of every config of a run: ``ppo`` (a ``PPOConfig``) or ``distill``
    (a ``DistillConfig``), then ``env``, ``networks``, ``run``."""
    from mjx_async.train import decoupled

    if isinstance(cfg, decoupled.DecoupledConfig):
        part, net = "distill", decoupled.network_config(cfg, env)
    elif isinstance(cfg, distill.DistillConfig):
        part, net = "distill", distill.network_config(cfg, env)
    else:
        part, net = "ppo", ppo.network_config(cfg, env.observation_size, env.action_size)
    return {
        part: ckpt.config_to_json(cfg),
        "env": ckpt.config_to_json(_env_config(env)),
        "networks": ckpt.config_to_json(net),
        "run": ckpt.config_to_json(dict(run)),
    }


def _write_json(path: Path, obj: Any) -> None:
    tmp = path.with_name(path.name + ".tmp")
    tmp.write_text(json.dumps(obj, indent=1, sort_keys=True))
    os.replace(tmp, path)


def read_metrics_csv(path: str | os.PathLike[str]) -> list[dict[str, float]]:
    """Rows of a ``metrics.csv`` as floats (``[]`` if the file does not exist).

    Raises ``RunFolderError`` naming the file, the line and the column when it cannot be
    read: not text, a cell that is not a number, a row longer than the header, or no
    ``iteration`` column."""
    path = Path(path)
    if not path.is_file():
        return []
    rows: list[dict[str, float]] = []
    try:
        with open(path, newline="", encoding="utf-8") as f:
            reader = csv.DictReader(f)
            for row in reader:
                if None in row:
                    raise RunFolderError(
                        f"{path}: line {reader.line_num} has more cells than the header "
                        f"({len(reader.fieldnames or [])} columns)"
                    )
                out = {}
                for k, v in row.items():
                    try:
                        out[k] = float(v) if v not in ("", None) else math.nan
                    except ValueError:
                        raise RunFolderError(
                            f"{path}: line {reader.line_num}, column {k!r} is not a number: "
                            f"{v[:40]!r}"
                        ) from None
                if "iteration" not in out or not math.isfinite(out["iteration"]):
                    raise RunFolderError(
                        f"{path}: line {reader.line_num} has no iteration number "
                        f"(columns {list(row)[:5]}...)"
                    )
                rows.append(out)
    except (UnicodeDecodeError, csv.Error, OSError) as e:
        raise RunFolderError(f"{path}: cannot read it ({type(e).__name__}: {e})") from e
    return rows


class _CsvLog:
    """Append-only CSV, flushed every row. Its header is the first row's keys; a later row
    with more keys (a resume that added a reward term) widens it: the file is rewritten
    once, atomically, the earlier rows' new cells empty (``nan`` when read back)."""

    def __init__(self, path: Path, rows: list[dict[str, float]]) -> None:
        self.path = path
        self.rows = list(rows)
        self.columns: list[str] = []
        for r in self.rows:
            self.columns += [k for k in r if k not in self.columns]
        self._file = self._rewrite()

    def _rewrite(self) -> Any:
        tmp = self.path.with_name(self.path.name + ".tmp")
        with open(tmp, "w", newline="") as f:
            if self.columns:
                w = csv.DictWriter(f, self.columns, restval="")
                w.writeheader()
                w.writerows(self.rows)
        os.replace(tmp, self.path)
        return open(self.path, "a", newline="")

    def write(self, row: dict[str, float]) -> None:
        self.rows.append(row)
        added = [k for k in row if k not in self.columns]
        if added:
            self.columns += added
            self._file.close()
            self._file = self._rewrite()
        else:
            csv.DictWriter(self._file, self.columns, restval="").writerow(row)
        self._file.flush()

    def close(self) -> None:
        self._file.close()


class _TensorBoard:
    """tensorboardX scalars under ``tb/``; a no-op (with one message) when unavailable."""

    def __init__(self, logdir: Path, enabled: bool) -> None:
        self.writer: Any = None
        if not enabled:
            return
        try:
            from tensorboardX import SummaryWriter
        except ImportError as e:
            print(
                f"run_training: TensorBoard logging off ({e}); CSV still written", file=sys.stderr
            )
            return
        self.writer = SummaryWriter(logdir=str(logdir))

    def write(self, row: Mapping[str, float]) -> None:
        if self.writer is None:
            return
        step = int(row["iteration"])
        for name, v in row.items():
            if name == "iteration":
                continue
            group = "perf" if name in CSV_COLUMNS else "train"
            self.writer.add_scalar(f"{group}/{name}", v, global_step=step)
        self.writer.flush()

    def close(self) -> None:
        if self.writer is not None:
            self.writer.close()


def plot_learning_curves(
    history: list[dict[str, float]], out_path: str | os.PathLike[str]
) -> Path | None:
    """Draw the ``PLOT_METRICS`` present in ``history`` against env steps into a PNG
    (written atomically), plus one panel with every ``reward/<term>`` and one with every
    ``termination/<term>`` when the env reports them. Returns the path, or ``None`` when
    ``history`` is empty."""
    if not history:
        return None
    import matplotlib

    matplotlib.use("Agg", force=False)
    from matplotlib import pyplot as plt

    names = [m for m in PLOT_METRICS if m in history[0]]
    groups = {
        title: [k for k in history[0] if k.startswith(prefix)]
        for title, prefix in (
            ("reward terms (mean per step)", "reward/"),
            ("terminations (share of ended episodes)", "termination/"),
        )
    }
    groups = {title: keys for title, keys in groups.items() if keys}
    cols = 3
    rows = max(1, math.ceil((len(names) + len(groups)) / cols))
    fig, axes = plt.subplots(rows, cols, figsize=(4 * cols, 2.6 * rows), squeeze=False)
    x = np.array([r["env_steps"] for r in history])
    ended = np.array([r.get("episodes", 1.0) > 0 for r in history])
    panels = list(axes.flat)
    for ax, title in zip(panels, [*names, *groups], strict=False):
        ax.set_title(title, fontsize=9)
        ax.tick_params(labelsize=7)
        ax.grid(alpha=0.3)
    for ax, name in zip(panels, names, strict=False):
        y = np.array([r[name] for r in history])
        if name in ("episode_return", "episode_length"):  # 0 means "no episode ended"
            ax.plot(x[ended], y[ended], lw=1.2, marker=".", ms=3)
        else:
            ax.plot(x, y, lw=1.2)
    for ax, keys in zip(panels[len(names) :], groups.values(), strict=False):
        for key in keys:
            ax.plot(x, [r[key] for r in history], lw=1.0, label=key.split("/", 1)[1])
        ax.legend(fontsize=6, ncol=2)
    for ax in panels[len(names) + len(groups) :]:
        ax.axis("off")
    for ax in axes[-1]:
        ax.set_xlabel("env steps", fontsize=8)
    fig.tight_layout()
    out_path = Path(out_path)
    tmp = out_path.with_name(out_path.name + ".tmp")
    try:
        fig.savefig(tmp, format="png", dpi=80)
        os.replace(tmp, out_path)
    finally:
        plt.close(fig)
        tmp.unlink(missing_ok=True)
    return out_path


_ITERATION_CACHE: dict[Any, Callable[[ppo.TrainState], Any]] = {}


def _iteration_fn(
    cfg: ppo.PPOConfig, env: Any, mesh: jax.sharding.Mesh | None = None
) -> Callable[[ppo.TrainState], Any]:
    """``ppo.make_iteration``, reused across runs with equal (hashable) cfg, env, mesh."""
    try:
        key = (cfg, env) if mesh is None else (cfg, env, mesh)
        hash(key)
    except TypeError:
        return ppo.make_iteration(cfg, env, mesh)
    if key not in _ITERATION_CACHE:
        if len(_ITERATION_CACHE) >= 8:
            _ITERATION_CACHE.pop(next(iter(_ITERATION_CACHE)))
        _ITERATION_CACHE[key] = ppo.make_iteration(cfg, env, mesh)
    return _ITERATION_CACHE[key]


# ----------------------------------------------------------------------------- the loop


def _distill_iteration_fn(
    cfg: distill.DistillConfig,
    env: Any,
    teacher: distill.Teacher | None,
    mesh: jax.sharding.Mesh | None = None,
) -> Callable[[distill.DistillState], Any]:
    """``distill.make_distill_iteration`` (not cached: the teacher holds arrays),
    ``post.make_post_iteration`` for a ``post.PostConfig`` (``teacher`` is then pi_0), or
    ``decoupled.make_decoupled_iteration`` for a ``decoupled.DecoupledConfig``."""
    from mjx_async.train import decoupled, post

    if isinstance(cfg, post.PostConfig):
        return post.make_post_iteration(cfg, env, teacher, mesh)  # type: ignore[arg-type]
    if isinstance(cfg, decoupled.DecoupledConfig):
        return decoupled.make_decoupled_iteration(cfg, env, teacher, mesh)
    return distill.make_distill_iteration(cfg, env, teacher, mesh)


@dataclasses.dataclass(frozen=True)
class RunOptions:
    """How ``run_training`` runs and records a run: everything but what is trained.

    Attributes:
      resume: continue from the latest readable checkpoint in ``run_dir`` (a fresh start
        if there is none). Without it, a ``run_dir`` that already holds checkpoints is
        refused.
      num_iterations: total iterations of the run, counted from 0 (a resumed run runs
        the rest); default ``cfg.num_iterations`` (``cfg.ppo.num_iterations``).
      seed: PRNG seed of a fresh start (a resumed run continues its stored key).
      progress: show a tqdm bar (iteration, env steps/s, episode return).
      checkpoint_every: checkpoint every this many iterations (and at the end).
      keep_last: ``ckpt_*.npz`` files to keep.
      best_metric: metric for ``best.npz`` (higher is better); ``None`` for no best.
      tensorboard: also write TensorBoard event files (skipped with a message if
        tensorboardX is missing).
      plots: write ``learning_curves.png`` at the end and at checkpoints (see
        ``plot_every_s``).
      plot_every_s: redraw the plot at a checkpoint only when this many seconds have
        passed since the last drawing (the first checkpoint always draws). Drawing takes
        0.5-2 s of host time, which at one checkpoint every ~10 s of GPU training was
        ~10 % of the wall time; 0 redraws at every checkpoint.
      on_iteration: called as ``on_iteration(iteration, row)`` after each iteration's
        logging and checkpoint (e.g. for eval); an exception it raises ends the run.
      allow_config_change: let ``resume`` continue under a config that differs from the
        checkpoint's (e.g. a lower learning rate after a divergence); the state must still
        match in structure, shapes and dtypes. The differing fields are printed.
      time_limit_s: stop cleanly (checkpoint written, ``RunResult.stopped_early`` set)
        once this many seconds have passed since ``time_limit_from``, or as soon as the
        next iteration (timed by the last one, the compile of the first not counted) would
        end after that, so that a job with a wall-clock limit (a batch-queue slot) ends
        resumable;
        ``None``: no limit.
      time_limit_from: the ``time.perf_counter()`` reading the limit counts from; default
        the start of the training loop. The CLI passes its own start, so that loading
        motions, building the env and compiling count against the limit too.
      devices: ``1`` (default: one device, the plain path), an integer ``N`` or ``"all"``
        (``sharding.resolve_devices``): split the ``num_envs`` envs and every minibatch
        across the devices, parameters replicated, gradients and normaliser statistics
        over the global batch (``train.sharding``). ``num_envs`` must divide by the device
        count. The device count is recorded under ``run`` in ``config.json`` but is not
        part of the resume check: a run resumes on any device count.
      checkpoint_env_state: also store the batched env state (``ENV_BATCHED_FIELDS``:
        MJX data of every env and the running episode sums), so that a resume continues
        the episodes in flight and reproduces the uninterrupted run bit for bit. Without
        it a checkpoint holds the learner (parameters, Adam state, normaliser, learning
        rate, PRNG key, the reset sampler's statistics) and a resume restarts every env
        with a fresh reset. ``"auto"`` (default): store it when it is at most
        ``checkpoint_env_state_max_bytes`` (a CPU run of 256 G1 teacher envs: 22 MB), not
        when larger (8192 G1 teacher envs: 691 MB per checkpoint, against 19 MB for the learner,
        and about a second per checkpoint on an H200). A run resumes from either kind.
      checkpoint_env_state_max_bytes: the largest env state ``"auto"`` stores, in bytes
        (>= 0; default ``None``: ``CHECKPOINT_ENV_STATE_MAX_BYTES``, 64 MiB). Lower it to
        keep checkpoints small, raise it for exact resumes of larger runs.
    """

    resume: bool = False
    num_iterations: int | None = None
    seed: int = 0
    progress: bool = True
    checkpoint_every: int = 10
    keep_last: int = 3
    best_metric: str | None = "episode_return"
    tensorboard: bool = True
    plots: bool = True
    plot_every_s: float = 60.0
    on_iteration: Callable[[int, dict[str, float]], None] | None = None
    allow_config_change: bool = False
    time_limit_s: float | None = None
    time_limit_from: float | None = None
    devices: sharding.DeviceSpec = 1
    checkpoint_env_state: bool | Literal["auto"] = "auto"
    checkpoint_env_state_max_bytes: int | None = None
    #: A pretrained student (``post.FrozenPolicy``, from ``post.load_pretrained``) that a
    #: fresh distillation run starts from (``post.warm_state``: its policy, estimator,
    #: normaliser and, where it fits, critic; fresh Adam moments); for post-training, the
    #: ``pi_1`` it starts from when that is not its ``pi_0`` (``post.init``'s ``start``).
    #: Ignored on resume, whose checkpoint holds the state.
    warm_start: Any = None


def _resolve_options(options: RunOptions | None, fields: dict[str, Any]) -> RunOptions:
    """``options`` (default ``RunOptions()``) with ``fields`` in place of its own."""
    names = {f.name for f in dataclasses.fields(RunOptions)}
    unknown = sorted(set(fields) - names)
    if unknown:
        raise TypeError(f"run_training() got unexpected keyword argument(s) {unknown}")
    base = RunOptions() if options is None else options
    return dataclasses.replace(base, **fields) if fields else base


@dataclasses.dataclass(frozen=True)
class _Setup:
    """What the checks of ``run_training`` settle before any state is built or loaded."""

    opts: RunOptions
    run_dir: Path
    is_distill: bool
    total: int
    mesh: jax.sharding.Mesh | None
    main_process: bool
    progress: bool
    init_fn: Callable[..., Any]
    #: the env's clip arrays (``env_protocol.env_data``), ``init_fn``'s second argument
    env_data: Any
    config: dict[str, Any]
    parts: tuple[str, ...]
    steps_per_iteration: int
    template: Any
    checkpoint_env_state: bool


@dataclasses.dataclass(frozen=True)
class _Start:
    """The state a run's loop starts from, resumed or fresh, and what it continues."""

    state: Any
    latest: Path | None
    wall_offset: float
    # env steps done before this process's first iteration (a resume may change the batch)
    env_steps_offset: int
    history: list[dict[str, float]]


@dataclasses.dataclass(frozen=True)
class _LoopEnd:
    """What the training loop leaves: the last state and checkpoint, and if it stopped early."""

    state: Any
    last_ckpt: Path | None
    stopped_early: bool


def run_training(
    cfg: ppo.PPOConfig | distill.DistillConfig,
    env: Any,
    run_dir: str | os.PathLike[str],
    options: RunOptions | None = None,
    *,
    teacher: distill.Teacher | None = None,
    **option_fields: Any,
) -> RunResult:
    """Train ``cfg`` on ``env`` in a host loop, with checkpoints and logs in ``run_dir``.

    Args:
      cfg: a ``PPOConfig`` (PPO, e.g. the teacher) or a ``DistillConfig`` (the student:
        distillation from ``teacher``, or student-scratch with ``teacher=None``).
      env: an env following ``mjx_async.train.env_protocol.Env``.
      run_dir: the run folder (created).
      options: how the run is run and recorded (``RunOptions``; default ``RunOptions()``).
      teacher: the frozen teacher of a ``DistillConfig`` run (``None`` only when its
        ``lambda_act`` stays 0); must be ``None`` for a ``PPOConfig``.
      **option_fields: ``RunOptions`` fields by name, in place of those of ``options``
        (``run_training(cfg, env, run_dir, resume=True, num_iterations=5)``).

    Returns:
      A ``RunResult``.

    Raises:
      ConfigError: bad arguments, or ``resume`` with a config that differs from the
        checkpoint's (names the differing fields).
      TrainingDivergedError: a NaN / Inf metric or parameter (names it and the
        iteration); the last good checkpoint is left as it was.
      CheckpointError: no checkpoint of the run is readable (newer unreadable ones are
        passed over, saying so: ``newest_readable_checkpoint``), or the one resumed does
        not match the state.
    """
    opts = _resolve_options(options, option_fields)
    setup = _prepare_run(cfg, env, run_dir, opts, teacher)
    begin = _start_state(setup)
    end = _training_loop(cfg, env, teacher, setup, begin)
    return _finish_run(setup, begin.history, end)


def _prepare_run(
    cfg: ppo.PPOConfig | distill.DistillConfig,
    env: Any,
    run_dir: str | os.PathLike[str],
    opts: RunOptions,
    teacher: distill.Teacher | None,
) -> _Setup:
    """Check the options, build the init fn, create ``run_dir`` and resolve the config."""
    checkpoint_env_state = opts.checkpoint_env_state  # "auto" is decided below
    is_distill = isinstance(cfg, distill.DistillConfig)
    if not is_distill and not isinstance(cfg, ppo.PPOConfig):
        raise ConfigError(
            f"run_training cfg must be a PPOConfig or a DistillConfig, got {type(cfg).__name__}"
        )
    if not is_distill and teacher is not None:
        raise ConfigError("run_training teacher= is for a DistillConfig; cfg is a PPOConfig")
    ppo_cfg: ppo.PPOConfig = cfg.ppo if is_distill else cfg
    total = ppo_cfg.num_iterations if opts.num_iterations is None else opts.num_iterations
    _check_loop_options(opts, total)
    mesh = sharding.mesh_for(opts.devices)
    sharding.check_env_batch(ppo_cfg.num_envs, mesh, "ppo.num_envs" if is_distill else "num_envs")
    main_process = distributed.is_main_process()
    progress = opts.progress and main_process
    init_fn = _make_init_fn(cfg, env, teacher, opts, is_distill)
    run_dir = Path(run_dir)
    run_dir.mkdir(parents=True, exist_ok=True)
    run_opts = {
        "seed": opts.seed,
        "num_iterations": total,
        "checkpoint_every": opts.checkpoint_every,
        "keep_last": opts.keep_last,
        "best_metric": opts.best_metric,
        "devices": sharding.num_devices(mesh),
        "checkpoint_env_state": checkpoint_env_state,
    }
    env_state_max_bytes = _checked_env_state_max_bytes(opts)
    if is_distill:
        run_opts["teacher"] = None if teacher is None else teacher.config
    config = resolved_config(cfg, env, run_opts)
    parts = ("distill" if is_distill else "ppo", "env", "networks")
    steps_per_iteration = ppo_cfg.num_envs * ppo_cfg.num_steps

    template = jax.eval_shape(init_fn, jax.random.PRNGKey(opts.seed))
    if checkpoint_env_state == "auto":
        env_bytes = env_state_bytes(template)
        checkpoint_env_state = env_bytes <= env_state_max_bytes
        if not checkpoint_env_state and progress:
            print(
                f"run_training: checkpoints leave out the env state ({env_bytes / 2**20:.0f} "
                f"MiB > {env_state_max_bytes / 2**20:.0f} MiB): a resume restarts the "
                "envs (checkpoint_env_state=True keeps them)",
                file=sys.stderr,
            )
        config["run"]["checkpoint_env_state"] = checkpoint_env_state
    return _Setup(
        opts=opts,
        run_dir=run_dir,
        is_distill=is_distill,
        total=total,
        mesh=mesh,
        main_process=main_process,
        progress=progress,
        init_fn=init_fn,
        env_data=env_data(env),
        config=config,
        parts=parts,
        steps_per_iteration=steps_per_iteration,
        template=template,
        checkpoint_env_state=checkpoint_env_state,
    )


def _check_loop_options(opts: RunOptions, total: int) -> None:
    """Refuse a bad iteration count, checkpoint cadence, seed, plot interval or time limit."""
    for name, value, lo in (
        ("num_iterations", total, 0),
        ("checkpoint_every", opts.checkpoint_every, 1),
        ("keep_last", opts.keep_last, 1),
        ("seed", opts.seed, 0),
    ):
        if not isinstance(value, int) or isinstance(value, bool) or value < lo:
            raise ConfigError(f"run_training {name} must be an integer >= {lo}, got {value!r}")
    if isinstance(opts.plot_every_s, bool) or not (
        isinstance(opts.plot_every_s, (int, float))
        and math.isfinite(opts.plot_every_s)
        and opts.plot_every_s >= 0
    ):
        raise ConfigError(
            f"run_training plot_every_s must be >= 0 seconds, got {opts.plot_every_s!r}"
        )
    if opts.time_limit_s is not None and not opts.time_limit_s > 0:
        raise ConfigError(
            f"run_training time_limit_s must be > 0 seconds, got {opts.time_limit_s!r}"
        )


def _make_init_fn(
    cfg: ppo.PPOConfig | distill.DistillConfig,
    env: Any,
    teacher: distill.Teacher | None,
    opts: RunOptions,
    is_distill: bool,
) -> Callable[..., Any]:
    """Check ``env`` (and ``teacher``) against ``cfg`` and return its init,
    ``init_fn(key, data=None) -> state``: ``data`` is the env's clip arrays
    (``env_protocol.env_data``) passed to a jitted init as an argument, so that the clips
    are not constants of its program."""
    from mjx_async.train import decoupled, post

    is_post = isinstance(cfg, post.PostConfig)  # post-training: ``teacher`` is the frozen pi_0
    is_decoupled = isinstance(cfg, decoupled.DecoupledConfig)  # the Decoupled baseline
    if is_post:
        post.check_env(env, teacher, cfg)  # type: ignore[arg-type]
    elif is_decoupled:
        decoupled.check_env(env, teacher, cfg)
    elif is_distill:
        distill.check_env(env, teacher, cfg)
    else:
        ppo.check_env(env)
    pretrained = opts.warm_start

    def init_fn(key: jax.Array, data: Any = None) -> Any:
        e = env_with_data(env, data)
        if is_post:
            return post.init(cfg, e, teacher, key, start=pretrained)  # type: ignore[arg-type]
        if is_decoupled:
            return decoupled.init(cfg, e, teacher, key)
        if not is_distill:
            return ppo.init(cfg, e, key)  # type: ignore[arg-type]
        state = distill.init(cfg, e, teacher, key)  # type: ignore[arg-type]
        return state if pretrained is None else post.warm_state(state, pretrained)

    return init_fn


def _checked_env_state_max_bytes(opts: RunOptions) -> int:
    """Refuse a bad ``checkpoint_env_state`` (or its byte limit); return the byte limit."""
    checkpoint_env_state = opts.checkpoint_env_state
    if checkpoint_env_state not in (True, False, "auto"):
        raise ConfigError(
            "run_training checkpoint_env_state must be True, False or 'auto', got "
            f"{checkpoint_env_state!r}"
        )
    env_state_max_bytes = (
        CHECKPOINT_ENV_STATE_MAX_BYTES
        if opts.checkpoint_env_state_max_bytes is None
        else opts.checkpoint_env_state_max_bytes
    )
    if (
        not isinstance(env_state_max_bytes, int)
        or isinstance(env_state_max_bytes, bool)
        or env_state_max_bytes < 0
    ):
        raise ConfigError(
            "run_training checkpoint_env_state_max_bytes must be an integer >= 0 bytes, got "
            f"{opts.checkpoint_env_state_max_bytes!r}"
        )
    return env_state_max_bytes


def _start_state(setup: _Setup) -> _Start:
    """Resume from the run's checkpoint (refusing a config change) or build fresh; write config."""
    opts, run_dir = setup.opts, setup.run_dir
    latest = ckpt.latest_checkpoint(run_dir)
    if latest is not None and not opts.resume:
        raise ConfigError(
            f"run dir {run_dir} already holds checkpoints (latest {latest.name}); pass "
            "--resume to continue it, or choose a new run dir"
        )
    if opts.resume and latest is not None:
        begin = _resume_state(setup)
    else:
        if opts.resume and setup.progress:
            print(f"run_training: nothing to resume in {run_dir}; starting fresh", file=sys.stderr)
        if setup.mesh is None:
            state = jax.jit(setup.init_fn)(jax.random.PRNGKey(opts.seed), setup.env_data)
        else:
            shardings = sharding.state_shardings(setup.mesh, setup.template)
            state = jax.jit(setup.init_fn, out_shardings=shardings)(
                jax.random.PRNGKey(opts.seed), setup.env_data
            )
        begin = _Start(state=state, latest=latest, wall_offset=0.0, env_steps_offset=0, history=[])
    if setup.main_process:
        _write_json(run_dir / CONFIG_NAME, setup.config)
    return begin


def _resume_state(setup: _Setup) -> _Start:
    """Load the newest readable checkpoint: the full state, or its learner with fresh envs."""
    opts, run_dir, config, progress = setup.opts, setup.run_dir, setup.config, setup.progress
    latest, saved = newest_readable_checkpoint(run_dir, say=setup.main_process)
    diff = [
        d
        for part in setup.parts
        for d in ckpt.config_diff(
            upgraded_config_view(saved.config.get(part), part), config[part], part
        )
    ]
    if diff and not opts.allow_config_change:
        raise ConfigError(
            f"cannot resume {latest}: the config differs from the checkpoint's in "
            f"{', '.join(diff)}; pass --allow-config-change to continue "
            "anyway, or resume with the checkpoint's config"
        )
    has_env = any(
        k.startswith("env_state.") or k == "env_state" for k in ckpt.stored_leaf_names(latest)
    )
    # a changed batch cannot continue the stored envs: they restart (the learner stays)
    batch_changed = any(d.rsplit(".", 1)[-1] == "num_envs" for d in diff)
    why = "the batch changed" if has_env else f"{latest.name} holds no env state"
    state = None
    if setup.checkpoint_env_state and has_env and not batch_changed:
        try:
            state, info = _load_naming_changes(latest, setup.template, (), diff)
        except ckpt.CheckpointError:
            if not _env_state_differs(latest, setup.template):
                raise
            # e.g. a reward term added: the stored envs lack its leaves; they restart
            why = f"the changed {', '.join(diff)} change the env state's leaves"
    if state is None:
        learner, info = _load_naming_changes(
            latest, learner_part(setup.template), sharding.ENV_BATCHED_FIELDS, diff
        )
        # every env starts a fresh episode (keyed by the seed and the iteration)
        fresh = jax.jit(setup.init_fn)(
            jax.random.fold_in(jax.random.PRNGKey(opts.seed), info.iteration), setup.env_data
        )
        state = learner.replace(**{f: getattr(fresh, f) for f in sharding.ENV_BATCHED_FIELDS})
        if progress:
            print(
                f"run_training: {why}; every env restarts with a fresh reset",
                file=sys.stderr,
            )
    if setup.mesh is not None:
        state = sharding.put_state(state, setup.mesh)
    if diff:
        print(
            f"run_training: resuming {latest.name} with changed {', '.join(diff)}",
            file=sys.stderr,
        )
    # env steps done before this process's first iteration (a resume may change the batch)
    env_steps_offset = int(info.env_steps) - int(info.iteration) * setup.steps_per_iteration
    history = [r for r in read_metrics_csv(run_dir / CSV_NAME) if r["iteration"] <= info.iteration]
    if progress:
        print(f"run_training: resuming {run_dir} from iteration {info.iteration}", file=sys.stderr)
    return _Start(
        state=state,
        latest=latest,
        wall_offset=info.wall_time_s,
        env_steps_offset=env_steps_offset,
        history=history,
    )


def _training_loop(
    cfg: ppo.PPOConfig | distill.DistillConfig,
    env: Any,
    teacher: distill.Teacher | None,
    setup: _Setup,
    begin: _Start,
) -> _LoopEnd:
    """Run the iterations with logs, progress bar, time limit, checkpoints and plots."""
    opts, run_dir, total, mesh = setup.opts, setup.run_dir, setup.total, setup.mesh
    steps_per_iteration, history = setup.steps_per_iteration, begin.history
    state = begin.state
    iteration_fn = _make_iteration_fn(cfg, env, teacher, mesh, setup.is_distill)
    start = int(sharding.to_host(state.iteration))
    last_ckpt = begin.latest if opts.resume else None
    last_plot_t: float | None = None  # perf_counter of the last checkpoint-time plot
    csv_log = _CsvLog(run_dir / CSV_NAME, history) if setup.main_process else None
    tb = _TensorBoard(run_dir / TB_DIR, opts.tensorboard and setup.main_process)
    from tqdm import tqdm

    bar = tqdm(
        total=total,
        initial=min(start, total),
        disable=not setup.progress,
        unit="it",
        desc=_progress_label(cfg),
        dynamic_ncols=True,
    )
    if start < total:  # the bar would sit at its start for the whole first compile
        bar.set_postfix_str("compiling the first iteration (minutes on a CPU) ...")
    t_start = time.perf_counter()
    t_limit0 = t_start if opts.time_limit_from is None else opts.time_limit_from
    row: dict[str, float] = {}
    stopped_early = False
    try:
        it = start
        while it < total:
            t0 = time.perf_counter()
            state, metrics = iteration_fn(state)
            values = flatten_metrics(metrics)  # blocks until the iteration is done
            it += 1
            dt = time.perf_counter() - t0
            row = {
                "iteration": float(it),
                "env_steps": float(begin.env_steps_offset + it * steps_per_iteration),
                "wall_time_s": begin.wall_offset + time.perf_counter() - t_start,
                "iteration_time_s": dt,
                "steps_per_s": steps_per_iteration / max(dt, 1e-9),
                **values,
            }
            bad = _first_non_finite(values)
            if bad is not None:
                if csv_log is not None:
                    csv_log.write(row)
                where = f"last good checkpoint: {last_ckpt}" if last_ckpt else "no checkpoint"
                raise TrainingDivergedError(
                    f"metric {bad[0]!r} is {bad[1]} at iteration {it} of {run_dir}; "
                    f"stopping without saving this state ({where})"
                )
            history.append(row)
            if csv_log is not None:
                csv_log.write(row)
            tb.write(row)
            bar.update(1)
            bar.set_postfix(
                steps_s=f"{row['steps_per_s']:.3g}",
                ret=f"{row.get('episode_return', float('nan')):.3f}",
                refresh=False,
            )
            out_of_time = _out_of_time(opts.time_limit_s, t_limit0, dt, it, start)
            if it % opts.checkpoint_every == 0 or it == total or out_of_time:
                last_ckpt, last_plot_t = _write_checkpoint(
                    setup, begin, state, it, values, row, last_ckpt, last_plot_t
                )
            if opts.on_iteration is not None:
                opts.on_iteration(it, row)
            if out_of_time and it < total:
                stopped_early = True
                if setup.progress:
                    print(
                        f"run_training: time limit of {opts.time_limit_s:.0f} s reached at "
                        f"iteration {it}; checkpoint {last_ckpt.name if last_ckpt else '-'} "
                        "written, resume to continue",
                        file=sys.stderr,
                    )
                break
    finally:
        bar.close()
        if csv_log is not None:
            csv_log.close()
        tb.close()
    return _LoopEnd(state=state, last_ckpt=last_ckpt, stopped_early=stopped_early)


def _make_iteration_fn(
    cfg: ppo.PPOConfig | distill.DistillConfig,
    env: Any,
    teacher: distill.Teacher | None,
    mesh: jax.sharding.Mesh | None,
    is_distill: bool,
) -> Callable[[Any], Any]:
    """The jitted iteration of ``cfg``, on one device or over ``mesh``."""
    # (the one-device calls keep their old arity: tests replace these two functions)
    if is_distill:
        args = (cfg, env, teacher) if mesh is None else (cfg, env, teacher, mesh)
        return _distill_iteration_fn(*args)
    return _iteration_fn(cfg, env) if mesh is None else _iteration_fn(cfg, env, mesh)


def _out_of_time(
    time_limit_s: float | None, t_limit0: float, dt: float, it: int, start: int
) -> bool:
    """Whether the run stops at iteration ``it`` for its time limit (every process agrees)."""
    out_of_time = False
    if time_limit_s is not None:
        elapsed = time.perf_counter() - t_limit0
        # the first iteration of a process includes the compile: no forecast from it
        steady_dt = dt if it > start + 1 else 0.0
        out_of_time = elapsed + steady_dt >= time_limit_s
        out_of_time = distributed.agree(out_of_time)  # every process stops together
    return out_of_time


def _write_checkpoint(
    setup: _Setup,
    begin: _Start,
    state: Any,
    it: int,
    values: dict[str, float],
    row: dict[str, float],
    last_ckpt: Path | None,
    last_plot_t: float | None,
) -> tuple[Path | None, float | None]:
    """Check the parameters, save iteration ``it`` and maybe redraw; new (last_ckpt, plot time)."""
    opts, run_dir, mesh = setup.opts, setup.run_dir, setup.mesh
    leaf = _non_finite_leaf(state.params)
    if leaf is not None:
        raise TrainingDivergedError(
            f"parameter {leaf!r} is not finite at iteration {it} of {run_dir}; "
            f"not saving it (last good checkpoint: {last_ckpt})"
        )
    # A sharded state is gathered to the host first (every process takes
    # part); only process 0 writes.
    saved = state if setup.checkpoint_env_state else learner_part(state)
    saved = saved if mesh is None else sharding.to_host(saved)
    if setup.main_process:
        last_ckpt = ckpt.save_checkpoint(
            run_dir,
            saved,
            iteration=it,
            env_steps=begin.env_steps_offset + it * setup.steps_per_iteration,
            config=setup.config,
            metrics=values,
            wall_time_s=row["wall_time_s"],
            keep_last=opts.keep_last,
            best_metric=opts.best_metric,
        )
        now = time.perf_counter()
        if opts.plots and (last_plot_t is None or now - last_plot_t >= opts.plot_every_s):
            _plot_quietly(begin.history, run_dir / PLOT_NAME)
            last_plot_t = now
    else:
        last_ckpt = ckpt.checkpoint_path(run_dir, it)
    return last_ckpt, last_plot_t


def _finish_run(setup: _Setup, history: list[dict[str, float]], end: _LoopEnd) -> RunResult:
    """Draw the final plot and return the run's ``RunResult``."""
    if setup.opts.plots and setup.main_process:
        _plot_quietly(history, setup.run_dir / PLOT_NAME)
    return RunResult(
        state=end.state,
        run_dir=setup.run_dir,
        history=history,
        last_checkpoint=end.last_ckpt,
        stopped_early=end.stopped_early,
    )


def newest_readable_checkpoint(
    run_dir: str | os.PathLike[str], say: bool = True
) -> tuple[Path, ckpt.CheckpointInfo]:
    """The newest ``ckpt_*.npz`` of a run that can be read, and its info. Newer ones that
    cannot be read (a crash or a full disk mid-write, a bad copy) are passed over, saying
    so on stderr when ``say``; they are left as they are.

    Raises:
      CheckpointError: no checkpoint, or none of them readable (names each and why).
    """
    paths = ckpt.list_checkpoints(run_dir)
    if not paths:
        raise ckpt.CheckpointError(f"no checkpoint in {ckpt.checkpoint_dir(run_dir)}")
    skipped: list[str] = []
    for path in reversed(paths):
        try:
            info = ckpt.read_info(path)
        except ckpt.CheckpointError as e:
            skipped.append(f"{path.name} ({e})")
            continue
        if skipped and say:
            print(
                f"run_training: passing over {len(skipped)} unreadable newer checkpoint(s): "
                f"{'; '.join(skipped)}; resuming from {path.name} (iteration {info.iteration})",
                file=sys.stderr,
            )
        return path, info
    raise ckpt.CheckpointError(
        f"no readable checkpoint in {ckpt.checkpoint_dir(run_dir)}: {'; '.join(skipped)}"
    )


def _env_state_differs(path: Path, like: Any) -> bool:
    """Whether the checkpoint's env-state leaves are not the names of ``like``'s."""
    stored = {k for k in ckpt.stored_leaf_names(path) if k.startswith("env_state")}
    paths = jax.tree_util.tree_flatten_with_path(like)[0]
    wanted = {k for k in (ckpt.leaf_key(p) for p, _ in paths) if k.startswith("env_state")}
    return stored != wanted


def _load_naming_changes(
    path: Path, like: Any, ignore: tuple[str, ...], diff: list[str]
) -> tuple[Any, ckpt.CheckpointInfo]:
    """``ckpt.load_checkpoint``; a mismatch (a leaf of another shape) also names the
    config fields that changed, which are what caused it."""
    try:
        return ckpt.load_checkpoint(path, like=like, ignore=ignore)
    except ckpt.CheckpointError as e:
        if not diff:
            raise
        raise ckpt.CheckpointError(
            f"{e}; the config fields changed since the checkpoint ({', '.join(diff)}) change "
            "the state's shapes, so it cannot continue with them"
        ) from e


def _progress_label(cfg: Any) -> str:
    """The progress bar's name for a run of ``cfg``: ``post``, ``decoupled``, ``distill``
    (a student) or ``ppo`` (a teacher)."""
    from mjx_async.train import decoupled, post

    if isinstance(cfg, post.PostConfig):
        return "post"
    if isinstance(cfg, decoupled.DecoupledConfig):
        return "decoupled"
    return "distill" if isinstance(cfg, distill.DistillConfig) else "ppo"


def upgraded_config_view(saved: Any, where: str) -> Any:
    """A checkpoint's config view as this version writes it: a field added to a config
    class since the run was saved (absent from ``saved``) takes its default, which keeps
    the old behaviour, so a resume does not count it as a change. A view that does not
    rebuild (not a config dataclass, or an unknown class) is returned as it is."""
    if not (isinstance(saved, dict) and "__class__" in saved):
        return saved
    from mjx_async.train.presets import config_from_json

    try:
        return ckpt.config_to_json(config_from_json(saved, where))
    except ConfigError:
        return saved


def env_state_bytes(state: Any) -> int:
    """Bytes of a train state's (or template's) ``ENV_BATCHED_FIELDS``."""
    leaves = jax.tree_util.tree_leaves([getattr(state, f) for f in sharding.ENV_BATCHED_FIELDS])
    return int(sum(math.prod(x.shape) * _itemsize(x.dtype) for x in leaves))


def _itemsize(dtype: Any) -> int:
    if jax.dtypes.issubdtype(dtype, jax.dtypes.prng_key):
        return 8  # the threefry key data: 2 x uint32
    return jnp.dtype(dtype).itemsize


def learner_part(state: Any) -> Any:
    """The learner part of a train state (or of its ``jax.eval_shape`` template): the
    ``ENV_BATCHED_FIELDS`` set to ``None``. It is what a default checkpoint stores, so
    ``ckpt.load_checkpoint(path, like=learner_part(template))`` reads one."""
    return state.replace(**{f: None for f in sharding.ENV_BATCHED_FIELDS})


def _plot_quietly(history: list[dict[str, float]], path: Path) -> None:
    """Plotting must never end a run: a failure becomes a warning."""
    try:
        plot_learning_curves(history, path)
    except Exception as e:
        warnings.warn(f"run_training: could not write {path}: {e}", stacklevel=2)
