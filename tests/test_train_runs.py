"""Host training loop: exact resume, checkpoints (round trip, last-K, best, corruption),
NaN stops, CSV / TensorBoard / plots."""

from __future__ import annotations

import dataclasses
import json
import shutil
import sys
from pathlib import Path

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from mjx_async.errors import ConfigError, MjxAsyncError
from mjx_async.pytree import pytree_dataclass
from mjx_async.train import checkpoint as ckpt
from mjx_async.train import ppo, runner
from mjx_async.train.toy import PointMass, PointMassState, point_mass_ppo_config

ITERS = 6
#: checkpoints with the env state: resumes continue the episodes in flight bit-exactly
EXACT = dict(checkpoint_env_state=True)
#: checkpoints of the learner only: resumes restart the envs
LEARNER = dict(checkpoint_env_state=False)


def _cfg(**changes: object) -> ppo.PPOConfig:
    base = dict(
        num_envs=16,
        num_steps=8,
        num_epochs=2,
        num_minibatches=2,
        num_iterations=ITERS,
        policy_hidden=(16, 16),
        value_hidden=(16, 16),
    )
    return point_mass_ppo_config(**{**base, **changes})


def _leaves(state: object) -> list[tuple[str, np.ndarray]]:
    flat = jax.tree_util.tree_flatten_with_path(jax.device_get(state))[0]
    return [(ckpt.leaf_key(p), np.asarray(x)) for p, x in flat]


def _assert_bitwise_equal(a: object, b: object) -> None:
    la, lb = _leaves(a), _leaves(b)
    assert [k for k, _ in la] == [k for k, _ in lb]
    for (key, x), (_, y) in zip(la, lb, strict=True):
        assert x.dtype == y.dtype and x.shape == y.shape, key
        assert x.tobytes() == y.tobytes(), f"leaf {key} differs"


@pytest.fixture(scope="module")
def straight(tmp_path_factory: pytest.TempPathFactory) -> runner.RunResult:
    """An uninterrupted 6-iteration run, checkpoints every 2, keeping 2."""
    run_dir = tmp_path_factory.mktemp("straight")
    return runner.run_training(
        _cfg(), PointMass(), run_dir, checkpoint_every=2, keep_last=2, progress=False, **EXACT
    )


# ----------------------------------------------------------------------------- resume


class _InterruptError(Exception):
    pass


def test_interrupted_and_resumed_run_is_bitwise_identical(
    straight: runner.RunResult, tmp_path: Path
) -> None:
    def crash_at_5(it: int, row: dict[str, float]) -> None:
        if it == 5:
            raise _InterruptError

    with pytest.raises(_InterruptError):
        runner.run_training(
            _cfg(),
            PointMass(),
            tmp_path,
            checkpoint_every=2,
            progress=False,
            on_iteration=crash_at_5,
            **EXACT,
        )
    latest = ckpt.latest_checkpoint(tmp_path)
    assert latest is not None and ckpt.read_info(latest).iteration == 4
    resumed = runner.run_training(
        _cfg(), PointMass(), tmp_path, resume=True, checkpoint_every=2, progress=False, **EXACT
    )
    assert int(resumed.state.iteration) == ITERS
    _assert_bitwise_equal(resumed.state, straight.state)
    # The CSV was cut back to the checkpoint and continued: iterations 1..6 once each,
    # and the resumed iterations logged the very same metrics.
    rows = runner.read_metrics_csv(tmp_path / runner.CSV_NAME)
    assert [int(r["iteration"]) for r in rows] == list(range(1, ITERS + 1))
    for mine, ref in zip(rows, straight.history, strict=True):
        for name in ("episode_return", "policy_loss", "value_loss", "approx_kl", "env_steps"):
            assert mine[name] == ref[name], (name, mine["iteration"])
    assert rows[-1]["wall_time_s"] >= rows[3]["wall_time_s"]


def test_split_run_three_plus_three_is_bitwise_identical(
    straight: runner.RunResult, tmp_path: Path
) -> None:
    first = runner.run_training(
        _cfg(), PointMass(), tmp_path, num_iterations=3, checkpoint_every=100, progress=False,
        **EXACT,
    )  # fmt: skip
    assert int(first.state.iteration) == 3
    assert first.last_checkpoint == ckpt.checkpoint_path(tmp_path, 3)
    second = runner.run_training(
        _cfg(), PointMass(), tmp_path, resume=True, num_iterations=ITERS, progress=False,
        **EXACT,
    )  # fmt: skip
    _assert_bitwise_equal(second.state, straight.state)


def test_time_limit_stops_with_a_checkpoint_and_resumes_exactly(
    straight: runner.RunResult, tmp_path: Path
) -> None:
    """A run that hits its wall-clock limit checkpoints where it stopped; resuming it gives
    the uninterrupted run's parameters bit for bit."""
    first = runner.run_training(
        _cfg(), PointMass(), tmp_path, checkpoint_every=100, progress=True, time_limit_s=1e-9,
        **EXACT,
    )  # fmt: skip
    assert first.stopped_early and int(first.state.iteration) == 1
    assert first.last_checkpoint == ckpt.checkpoint_path(tmp_path, 1)
    second = runner.run_training(
        _cfg(), PointMass(), tmp_path, resume=True, progress=False, **EXACT
    )
    assert not second.stopped_early
    _assert_bitwise_equal(second.state, straight.state)
    with pytest.raises(ConfigError, match="time_limit_s"):
        runner.run_training(_cfg(), PointMass(), tmp_path / "x", time_limit_s=0.0)


_ENV_FIELDS = ("env_state", "episode_return", "episode_length")


def test_default_checkpoints_hold_the_learner_and_a_resume_restarts_the_envs(
    tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    """With ``checkpoint_env_state=False`` a checkpoint stores no env leaf; resuming it loads
    the learner exactly and gives every env a fresh reset keyed by the seed and iteration."""
    cfg = _cfg()
    first = runner.run_training(
        cfg, PointMass(), tmp_path, num_iterations=2, progress=False, **LEARNER
    )
    path = ckpt.latest_checkpoint(tmp_path)
    names = ckpt.stored_leaf_names(path)
    assert any(n.startswith("params.") for n in names) and "iteration" in names
    assert not [n for n in names if n.split(".")[0] in _ENV_FIELDS]
    again = runner.run_training(
        cfg, PointMass(), tmp_path, resume=True, num_iterations=2, progress=True, **LEARNER
    )
    assert "holds no env state" in capsys.readouterr().err
    for field in ("params", "opt_state", "normalizer", "lr", "iteration", "key"):
        _assert_bitwise_equal(getattr(again.state, field), getattr(first.state, field))
    fresh = jax.jit(lambda k: ppo.init(cfg, PointMass(), k))(
        jax.random.fold_in(jax.random.PRNGKey(0), 2)
    )
    for field in _ENV_FIELDS:
        _assert_bitwise_equal(getattr(again.state, field), getattr(fresh, field))
    assert float(jnp.max(jnp.abs(again.state.env_state.pos_m - first.state.env_state.pos_m))) > 0
    # it trains on from there, the CSV continuing at iteration 3
    rest = runner.run_training(cfg, PointMass(), tmp_path, resume=True, progress=False, **LEARNER)
    assert int(rest.state.iteration) == ITERS
    rows = runner.read_metrics_csv(tmp_path / runner.CSV_NAME)
    assert [int(r["iteration"]) for r in rows] == list(range(1, ITERS + 1))
    assert all(np.isfinite(r["episode_return"]) for r in rows)


def test_options_object_and_keywords_run_the_same(tmp_path: Path) -> None:
    """``RunOptions`` and its fields given as keywords are one thing; keywords replace the
    object's fields; an unknown keyword is a TypeError naming it."""
    opts = runner.RunOptions(num_iterations=2, seed=3, progress=False, **LEARNER)
    by_object = runner.run_training(_cfg(), PointMass(), tmp_path / "a", opts)
    by_keywords = runner.run_training(
        _cfg(), PointMass(), tmp_path / "b", num_iterations=2, seed=3, progress=False, **LEARNER
    )
    _assert_bitwise_equal(by_object.state.params, by_keywords.state.params)
    assert [r["episode_return"] for r in by_object.history] == [
        r["episode_return"] for r in by_keywords.history
    ]
    mixed = runner.run_training(_cfg(), PointMass(), tmp_path / "c", opts, num_iterations=1)
    assert len(mixed.history) == 1
    with pytest.raises(TypeError, match="num_iteration"):
        runner.run_training(_cfg(), PointMass(), tmp_path / "d", num_iteration=1)


def test_auto_keeps_a_small_env_state_and_leaves_out_a_large_one(
    tmp_path: Path, monkeypatch: pytest.MonkeyPatch, capsys: pytest.CaptureFixture[str]
) -> None:
    """The default ``"auto"``: a CPU-sized env state is checkpointed (exact resume), one
    over ``checkpoint_env_state_max_bytes`` (default ``CHECKPOINT_ENV_STATE_MAX_BYTES``) is
    not, with a message; config.json says which."""
    small = runner.run_training(_cfg(), PointMass(), tmp_path / "small", num_iterations=1)
    names = ckpt.stored_leaf_names(small.last_checkpoint)
    assert "env_state.pos_m" in names and "episode_return" in names
    assert json.loads((tmp_path / "small" / runner.CONFIG_NAME).read_text())["run"][
        "checkpoint_env_state"
    ]
    template = jax.eval_shape(lambda k: ppo.init(_cfg(), PointMass(), k), jax.random.PRNGKey(0))
    size = runner.env_state_bytes(template)
    assert size == sum(np.asarray(x).nbytes for x in _env_leaves(small.state))
    assert runner.CHECKPOINT_ENV_STATE_MAX_BYTES == 64 * 2**20
    capsys.readouterr()
    large = runner.run_training(
        _cfg(), PointMass(), tmp_path / "large", num_iterations=1,
        checkpoint_env_state_max_bytes=size - 1,
    )  # fmt: skip
    assert "checkpoints leave out the env state" in capsys.readouterr().err
    names = ckpt.stored_leaf_names(large.last_checkpoint)
    assert not [n for n in names if n.split(".")[0] in _ENV_FIELDS]
    # the module default is what "auto" reads when no limit is given
    monkeypatch.setattr(runner, "CHECKPOINT_ENV_STATE_MAX_BYTES", size - 1)
    default = runner.run_training(_cfg(), PointMass(), tmp_path / "default", num_iterations=1)
    assert not json.loads((tmp_path / "default" / runner.CONFIG_NAME).read_text())["run"][
        "checkpoint_env_state"
    ]
    assert "env_state.pos_m" not in ckpt.stored_leaf_names(default.last_checkpoint)
    for bad in (-1, 1.5, True):
        with pytest.raises(ConfigError, match="checkpoint_env_state_max_bytes"):
            runner.run_training(
                _cfg(), PointMass(), tmp_path / "x", checkpoint_env_state_max_bytes=bad
            )
    with pytest.raises(ConfigError, match="checkpoint_env_state"):
        runner.run_training(_cfg(), PointMass(), tmp_path / "x", checkpoint_env_state="yes")


def _env_leaves(state: ppo.TrainState) -> list[jax.Array]:
    leaves = jax.tree_util.tree_leaves([getattr(state, f) for f in _ENV_FIELDS])
    return [jax.random.key_data(x) if jnp.issubdtype(x.dtype, jax.dtypes.prng_key) else x
            for x in leaves]  # fmt: skip


def test_checkpoints_with_and_without_env_state_resume_either_way(
    straight: runner.RunResult, tmp_path: Path
) -> None:
    """A checkpoint with the env state (older runs, or ``checkpoint_env_state``) resumes
    without it (the stored envs are skipped), and one without resumes with it (fresh
    envs); the learner is restored either way."""
    latest = ckpt.latest_checkpoint(straight.run_dir)
    assert [n for n in ckpt.stored_leaf_names(latest) if n.startswith("env_state")]
    run = tmp_path / "with"
    run.mkdir()
    (run / "checkpoints").mkdir()
    shutil.copy(latest, run / "checkpoints" / latest.name)
    shutil.copy(straight.run_dir / runner.CSV_NAME, run / runner.CSV_NAME)
    loaded = runner.run_training(
        _cfg(), PointMass(), run, resume=True, num_iterations=ITERS, progress=False, **LEARNER
    )
    _assert_bitwise_equal(loaded.state.params, straight.state.params)
    assert not np.array_equal(
        np.asarray(loaded.state.env_state.pos_m), np.asarray(straight.state.env_state.pos_m)
    )
    runner.run_training(
        _cfg(), PointMass(), tmp_path / "without", num_iterations=2, progress=False, **LEARNER
    )
    resumed = runner.run_training(
        _cfg(), PointMass(), tmp_path / "without", resume=True, progress=False, **EXACT
    )
    assert int(resumed.state.iteration) == ITERS
    names = ckpt.stored_leaf_names(ckpt.latest_checkpoint(tmp_path / "without"))
    assert [n for n in names if n.startswith("env_state")]  # EXACT writes them again


class _FakeClock:
    """``runner.time`` stand-in: ``perf_counter`` reads ``now``, which the test advances."""

    def __init__(self) -> None:
        self.now = 0.0

    def perf_counter(self) -> float:
        return self.now


def _timed_iterations(
    monkeypatch: pytest.MonkeyPatch, cfg: ppo.PPOConfig, compile_s: float, step_s: float
) -> _FakeClock:
    """Every iteration takes ``step_s`` on a fake clock, the first ``compile_s``."""
    clock = _FakeClock()
    real = runner._iteration_fn(cfg, PointMass())
    calls = []

    def timed(state: ppo.TrainState) -> tuple[ppo.TrainState, ppo.IterationMetrics]:
        clock.now += compile_s if not calls else step_s
        calls.append(1)
        return real(state)

    monkeypatch.setattr(runner, "_iteration_fn", lambda c, e: timed)
    monkeypatch.setattr(runner, "time", clock)
    return clock


def test_time_limit_starts_no_iteration_that_would_end_past_it(
    tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    """Iterations of 10 s after a 100 s compile, limit 135 s: iteration 4 ends at 130 s and a
    fifth would end at 140 s, so the run stops after 4 (the compile is not a forecast)."""
    cfg = _cfg(num_iterations=10)
    clock = _timed_iterations(monkeypatch, cfg, compile_s=100.0, step_s=10.0)
    out = runner.run_training(cfg, PointMass(), tmp_path, progress=False, time_limit_s=135.0)
    assert out.stopped_early and int(out.state.iteration) == 4
    assert clock.now == 130.0
    assert out.last_checkpoint == ckpt.checkpoint_path(tmp_path, 4)


def test_time_limit_counts_from_time_limit_from(
    tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    """Setup before the loop counts when the caller says so (the CLI passes its own start):
    400 s already spent of a 500 s limit leaves room for the compile and 5 iterations."""
    cfg = _cfg(num_iterations=20)
    clock = _timed_iterations(monkeypatch, cfg, compile_s=40.0, step_s=10.0)
    clock.now = 400.0
    out = runner.run_training(
        cfg, PointMass(), tmp_path, progress=False, time_limit_s=500.0, time_limit_from=0.0
    )
    assert out.stopped_early and int(out.state.iteration) == 6 and clock.now == 490.0


def test_resume_with_a_different_config_is_refused(
    straight: runner.RunResult, tmp_path: Path
) -> None:
    runner.run_training(_cfg(), PointMass(), tmp_path, num_iterations=1, progress=False)
    with pytest.raises(ConfigError, match=r"ppo\.learning_rate"):
        runner.run_training(
            _cfg(learning_rate=1e-3), PointMass(), tmp_path, resume=True, progress=False
        )
    out = runner.run_training(
        _cfg(learning_rate=1e-3),
        PointMass(),
        tmp_path,
        resume=True,
        num_iterations=2,
        progress=False,
        allow_config_change=True,
    )
    assert int(out.state.iteration) == 2
    assert out.history[-1]["lr"] == pytest.approx(1e-3)


def test_existing_run_dir_without_resume_is_refused(straight: runner.RunResult) -> None:
    with pytest.raises(ConfigError, match="pass --resume"):
        runner.run_training(_cfg(), PointMass(), straight.run_dir, progress=False)


def test_resume_with_nothing_to_resume_starts_fresh(
    straight: runner.RunResult, tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    out = runner.run_training(
        _cfg(), PointMass(), tmp_path, resume=True, num_iterations=2, progress=True
    )
    assert int(out.state.iteration) == 2
    err = capsys.readouterr().err
    assert "starting fresh" in err
    assert "2/2" in err  # the tqdm bar


def test_tensorboard_missing_degrades_with_a_message(
    straight: runner.RunResult,
    tmp_path: Path,
    monkeypatch: pytest.MonkeyPatch,
    capsys: pytest.CaptureFixture[str],
) -> None:
    monkeypatch.setitem(sys.modules, "tensorboardX", None)  # import -> ImportError
    runner.run_training(_cfg(), PointMass(), tmp_path, num_iterations=1, progress=False)
    assert "TensorBoard logging off" in capsys.readouterr().err
    assert not (tmp_path / runner.TB_DIR).exists()
    assert len(runner.read_metrics_csv(tmp_path / runner.CSV_NAME)) == 1


@pytest.mark.parametrize(
    ("kwargs", "field"),
    [
        ({"checkpoint_every": 0}, "checkpoint_every"),
        ({"keep_last": 0}, "keep_last"),
        ({"num_iterations": -1}, "num_iterations"),
        ({"plot_every_s": -1.0}, "plot_every_s"),
        ({"plot_every_s": float("nan")}, "plot_every_s"),
    ],
)
def test_bad_run_arguments_name_the_argument(
    tmp_path: Path, kwargs: dict[str, int], field: str
) -> None:
    with pytest.raises(ConfigError, match=field):
        runner.run_training(_cfg(), PointMass(), tmp_path, progress=False, **kwargs)


# ----------------------------------------------------------------------------- logs


@pytest.mark.parametrize(("plot_every_s", "drawings"), [(0.0, 4 + 1), (1e9, 1 + 1)])
def test_checkpoint_plots_are_throttled_by_plot_every_s(
    tmp_path: Path, monkeypatch: pytest.MonkeyPatch, plot_every_s: float, drawings: int
) -> None:
    # 4 iterations, a checkpoint after each: every checkpoint draws with 0 s, only the
    # first with a long interval; the end of the run always draws.
    drawn: list[int] = []
    monkeypatch.setattr(runner, "plot_learning_curves", lambda h, p: drawn.append(len(h)))
    runner.run_training(
        _cfg(),
        PointMass(),
        tmp_path,
        num_iterations=4,
        checkpoint_every=1,
        plot_every_s=plot_every_s,
        progress=False,
        tensorboard=False,
    )
    assert len(drawn) == drawings
    assert drawn[0] == 1 and drawn[-1] == 4


def test_csv_config_tensorboard_and_plots_are_written(straight: runner.RunResult) -> None:
    run_dir = straight.run_dir
    rows = runner.read_metrics_csv(run_dir / runner.CSV_NAME)
    assert len(rows) == ITERS
    for col in (
        *runner.CSV_COLUMNS,
        "episode_return",
        "reward",
        "policy_loss",
        "value_loss",
        "entropy",
        "approx_kl",
        "lr",
        "total_loss",
    ):
        assert col in rows[0], col
    cfg = _cfg()
    assert [r["env_steps"] for r in rows] == [
        float(i * cfg.num_envs * cfg.num_steps) for i in range(1, ITERS + 1)
    ]
    assert all(r["steps_per_s"] > 0 for r in rows)
    assert rows[0]["lr"] == pytest.approx(cfg.learning_rate)

    config = json.loads((run_dir / runner.CONFIG_NAME).read_text())
    assert set(config) == {"ppo", "env", "networks", "run"}
    assert config["ppo"]["learning_rate"] == cfg.learning_rate
    assert config["ppo"]["adam"]["b2"] == cfg.adam.b2
    assert config["env"]["max_steps"] == PointMass().max_steps
    assert config["networks"]["policy"]["obs_size"] == 6
    assert config["run"]["checkpoint_every"] == 2

    png = run_dir / runner.PLOT_NAME
    assert png.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
    pytest.importorskip("tensorboardX")
    assert list((run_dir / runner.TB_DIR).glob("events.out.tfevents.*"))


def test_flatten_metrics_names_every_field(straight: runner.RunResult) -> None:
    # (``reset_sampler``: a group of the env's sampler statistics, None for PointMass;
    # ``reward_terms`` / ``terminations``: per-term groups, ``{}`` for PointMass and logged
    # as ``reward/<term>``, ``termination/<term>``: test_train_ppo.py checks those)
    groups = ("reset_sampler", "reward_terms", "terminations")
    fields = [f.name for f in dataclasses.fields(ppo.RolloutStats) if f.name not in groups]
    fields += [f.name for f in dataclasses.fields(ppo.UpdateMetrics) if f.name != "parts"]
    fields += [f.name for f in dataclasses.fields(ppo.LossParts)]
    for name in fields:
        assert name in straight.history[0], name


def test_logged_names_are_those_of_the_committed_teacher_run(straight: runner.RunResult) -> None:
    """A PPO run logs the names, in order, of the committed teacher run's metrics.csv
    (besides its env's reward terms, terminations and reset sampler, which PointMass has
    not)."""
    from test_train_distill import committed_log_names

    names = [n for n in straight.history[0] if n not in runner.CSV_COLUMNS]
    assert names == committed_log_names("teacher")


# ----------------------------------------------------------------------------- checkpoints


def _template(cfg: ppo.PPOConfig) -> ppo.TrainState:
    return jax.eval_shape(lambda k: ppo.init(cfg, PointMass(), k), jax.random.PRNGKey(0))


def test_checkpoint_round_trip_and_metadata(straight: runner.RunResult) -> None:
    path = ckpt.latest_checkpoint(straight.run_dir)
    assert path == ckpt.checkpoint_path(straight.run_dir, ITERS)
    state, info = ckpt.load_checkpoint(path, like=_template(_cfg()))
    _assert_bitwise_equal(state, straight.state)
    assert isinstance(state, ppo.TrainState)
    assert isinstance(state.env_state, PointMassState)
    cfg = _cfg()
    assert info.iteration == ITERS
    assert info.env_steps == ITERS * cfg.num_envs * cfg.num_steps
    assert info.metrics["policy_loss"] == straight.history[-1]["policy_loss"]
    assert info.config["ppo"]["num_envs"] == cfg.num_envs
    assert info.wall_time_s > 0
    side = json.loads(path.with_suffix(".json").read_text())
    assert side["iteration"] == ITERS


def test_save_subset_keeps_only_the_named_leaves(
    straight: runner.RunResult, tmp_path: Path
) -> None:
    src = ckpt.latest_checkpoint(straight.run_dir)
    out = ckpt.save_subset(src, tmp_path / "slim", ("params.policy", "normalizer"))
    assert out == ckpt.checkpoint_path(tmp_path / "slim", ITERS)
    full, info = ckpt.read_checkpoint(src)
    part, part_info = ckpt.read_checkpoint(out)
    assert part and all(k.startswith(("params.policy.", "normalizer.")) for k in part)
    assert set(part) == {k for k in full if k.startswith(("params.policy.", "normalizer."))}
    for k, v in part.items():
        np.testing.assert_array_equal(v, full[k])
    assert (part_info.iteration, part_info.config) == (info.iteration, info.config)
    side = json.loads(out.with_suffix(".json").read_text())
    assert side["subset"] == ["params.policy", "normalizer"]
    assert side["prng_keys"] == {} and side["subset_of"] == str(src.resolve())
    # a subset is no resume point: the first missing leaf is named
    with pytest.raises(ckpt.CheckpointError, match="of the template is missing"):
        ckpt.load_checkpoint(out, like=_template(_cfg()))
    with pytest.raises(ckpt.CheckpointError, match=r"no leaf under 'params\.critic'"):
        ckpt.save_subset(src, tmp_path / "x", ("params.critic",))
    with pytest.raises(ckpt.CheckpointError, match="overwrite its source"):
        ckpt.save_subset(src, straight.run_dir, ("params.policy",))
    assert ckpt.read_checkpoint(src)[0].keys() == full.keys()  # the source is untouched


def test_bf16_bits_round_to_nearest_even_and_keep_range() -> None:
    x = np.array(
        [1.0, 1.0 + 2**-8, 1.0 + 3 * 2**-8, -2.5, 1e-38, 3e38, np.inf, -np.inf, 0.0, -0.0],
        np.float32,
    )
    bits = ckpt.float32_to_bf16_bits(x)
    assert bits.dtype == np.uint16
    # 1 + 2**-8 is a tie: to the even mantissa (1.0); 1 + 3 * 2**-8 ties up to 1 + 2**-6
    assert list(bits[:4]) == [0x3F80, 0x3F80, 0x3F82, 0xC020]
    back = ckpt.bf16_bits_to_float32(bits)
    assert back.dtype == np.float32
    np.testing.assert_allclose(back[4:6], x[4:6], rtol=2**-8)  # no under- or overflow
    assert back[4] > 0 and np.isfinite(back[5])
    assert list(back[6:8]) == [np.inf, -np.inf]
    assert back[8] == 0 and np.signbit(back[9])
    nan = ckpt.bf16_bits_to_float32(ckpt.float32_to_bf16_bits(np.array([np.nan], np.float32)))
    assert np.isnan(nan).all()
    rng = np.random.default_rng(1)
    y = (rng.normal(size=10_000) * 10.0 ** rng.uniform(-30, 30, 10_000)).astype(np.float32)
    z = ckpt.bf16_bits_to_float32(ckpt.float32_to_bf16_bits(y))
    assert np.all(np.abs(z - y) <= np.abs(y) * 2**-8)
    np.testing.assert_array_equal(ckpt.float32_to_bf16_bits(z), ckpt.float32_to_bf16_bits(y))


def test_compact_copy_stores_moments_as_bf16_and_resumes(
    straight: runner.RunResult, tmp_path: Path
) -> None:
    src = ckpt.latest_checkpoint(straight.run_dir)
    out = ckpt.compact_copy(src, tmp_path / "compact")
    assert out == ckpt.checkpoint_path(tmp_path / "compact", ITERS)
    with np.load(out) as data:
        raw = {k: data[k].dtype for k in data.files}
    moments = [k for k in raw if k.startswith("opt_state.") and k != "opt_state.step"]
    assert moments and all(raw[k] == np.uint16 for k in moments)
    assert all(raw[k] != np.uint16 for k in raw if not k.startswith("opt_state."))
    state, info = ckpt.load_checkpoint(out, like=_template(_cfg()))
    ref, ref_info = ckpt.load_checkpoint(src, like=_template(_cfg()))
    assert (info.iteration, info.config) == (ref_info.iteration, ref_info.config)
    _assert_bitwise_equal((state.params, state.normalizer), (ref.params, ref.normalizer))
    for (key, a), (_, b) in zip(_leaves(state.opt_state), _leaves(ref.opt_state), strict=True):
        np.testing.assert_allclose(a, b, rtol=2**-8, err_msg=key)
    side = json.loads(out.with_suffix(".json").read_text())
    assert sorted(side["bf16_leaves"]) == sorted(moments)
    # a subset of a compact copy holds float32 again and says nothing of bfloat16
    part = ckpt.save_subset(out, tmp_path / "part", ("params.policy", "opt_state.mu"))
    assert "bf16_leaves" not in json.loads(part.with_suffix(".json").read_text())
    assert ckpt.read_checkpoint(part)[0]["opt_state.mu.policy.log_std"].dtype == np.float32
    # the compact copy is a resume point: training goes on from it
    shutil.copytree(straight.run_dir / "checkpoints", tmp_path / "run/checkpoints")
    for p in ckpt.list_checkpoints(tmp_path / "run"):
        p.unlink()
    shutil.copy(out, ckpt.checkpoint_path(tmp_path / "run", ITERS))
    more = runner.run_training(
        _cfg(), PointMass(), tmp_path / "run", resume=True, num_iterations=ITERS + 2,
        progress=False, **LEARNER,
    )  # fmt: skip
    assert int(more.state.iteration) == ITERS + 2
    with pytest.raises(ckpt.CheckpointError, match=r"no float32 leaf under 'params\.critic'"):
        ckpt.compact_copy(src, tmp_path / "x", ("params.critic",))
    with pytest.raises(ckpt.CheckpointError, match="overwrite its source"):
        ckpt.compact_copy(src, straight.run_dir)
    # a listed leaf that is not bfloat16 in the file is named
    bad = dict(np.load(out))
    bad["opt_state.mu.policy.log_std"] = bad["opt_state.mu.policy.log_std"].astype(np.int16)
    np.savez(tmp_path / "ckpt_00000099.npz", **bad)
    with pytest.raises(ckpt.CheckpointError, match=r"opt_state\.mu\.policy\.log_std.*int16"):
        ckpt.read_checkpoint(tmp_path / "ckpt_00000099.npz")


def test_typed_prng_keys_round_trip(tmp_path: Path) -> None:
    tree = {"key": jax.random.split(jax.random.key(3), 4), "x": jnp.arange(3.0)}
    path = ckpt.save_checkpoint(tmp_path, tree, iteration=1, env_steps=0, config={})
    loaded, _ = ckpt.load_checkpoint(path, like=tree)
    assert jnp.issubdtype(loaded["key"].dtype, jax.dtypes.prng_key)
    np.testing.assert_array_equal(
        jax.random.key_data(loaded["key"]), jax.random.key_data(tree["key"])
    )


def test_template_mismatch_names_the_leaf(straight: runner.RunResult) -> None:
    path = ckpt.latest_checkpoint(straight.run_dir)
    with pytest.raises(ckpt.CheckpointError, match=r"params\.policy\.mean\[0\]\.w.*shape"):
        ckpt.load_checkpoint(path, like=_template(_cfg(policy_hidden=(8, 16))))
    with pytest.raises(ckpt.CheckpointError, match=r"params\.policy\.mean\[3\]\.w.*missing"):
        ckpt.load_checkpoint(path, like=_template(_cfg(policy_hidden=(16, 16, 16))))
    template = _template(_cfg())
    wrong_dtype = template.replace(lr=jax.ShapeDtypeStruct((), jnp.float16))
    with pytest.raises(ckpt.CheckpointError, match=r"'lr'.*float32.*float16"):
        ckpt.load_checkpoint(path, like=wrong_dtype)
    fewer = template.replace(env_state=template.env_state.replace(key=None))
    with pytest.raises(ckpt.CheckpointError, match=r"env_state\.key.*not in the template"):
        ckpt.load_checkpoint(path, like=fewer)


def test_latest_checkpoint_edge_cases(tmp_path: Path) -> None:
    assert ckpt.latest_checkpoint(tmp_path) is None
    assert ckpt.best_checkpoint(tmp_path) is None
    folder = ckpt.checkpoint_dir(tmp_path)
    folder.mkdir()
    (folder / "ckpt_00000009.npz.tmp").write_bytes(b"half")  # a crashed write
    assert ckpt.latest_checkpoint(tmp_path) is None
    for i in (2, 10):
        ckpt.save_checkpoint(tmp_path, {"w": jnp.zeros(1)}, iteration=i, env_steps=0, config={})
    assert ckpt.latest_checkpoint(tmp_path) == folder / "ckpt_00000010.npz"
    assert ckpt.latest_checkpoint(folder) == folder / "ckpt_00000010.npz"


def test_keep_last_k_and_best(tmp_path: Path) -> None:
    metric = [1.0, 3.0, 2.0, float("nan"), 0.5]
    for i, m in enumerate(metric, start=1):
        ckpt.save_checkpoint(
            tmp_path,
            {"w": jnp.full((2,), float(i))},
            iteration=i,
            env_steps=10 * i,
            config={"a": 1},
            metrics={"ret": m},
            keep_last=2,
            best_metric="ret",
        )
    kept = ckpt.list_checkpoints(tmp_path)
    assert [p.name for p in kept] == ["ckpt_00000004.npz", "ckpt_00000005.npz"]
    assert sorted(p.name for p in ckpt.checkpoint_dir(tmp_path).glob("*.json")) == [
        "ckpt_00000004.json",
        "ckpt_00000005.json",
    ]
    best = ckpt.best_checkpoint(tmp_path)
    assert best is not None
    state, info = ckpt.load_checkpoint(best, like={"w": jnp.zeros((2,))})
    assert info.iteration == 2 and info.metrics["ret"] == 3.0
    np.testing.assert_array_equal(state["w"], [2.0, 2.0])
    assert not list(ckpt.checkpoint_dir(tmp_path).glob("*.tmp"))
    # "min" ranks the other way.
    for i, m in enumerate([2.0, 1.0, 4.0], start=1):
        ckpt.save_checkpoint(
            tmp_path / "min",
            {"w": jnp.zeros(1)},
            iteration=i,
            env_steps=0,
            config={},
            metrics={"loss": m},
            best_metric="loss",
            best_mode="min",
        )
    assert ckpt.read_info(ckpt.best_checkpoint(tmp_path / "min")).iteration == 2


def test_corrupt_checkpoint_gives_a_clear_error_and_spares_the_previous(tmp_path: Path) -> None:
    tree = {"w": jnp.arange(1000.0)}
    good = ckpt.save_checkpoint(tmp_path, tree, iteration=1, env_steps=0, config={})
    bad = ckpt.save_checkpoint(tmp_path, tree, iteration=2, env_steps=0, config={})
    data = bad.read_bytes()
    bad.write_bytes(data[: len(data) // 2])  # truncated
    with pytest.raises(ckpt.CheckpointError, match=r"ckpt_00000002\.npz.*corrupt or truncated"):
        ckpt.load_checkpoint(bad, like=tree)
    bad.write_bytes(b"not a zip at all")
    with pytest.raises(ckpt.CheckpointError, match="corrupt"):
        ckpt.read_checkpoint(bad)
    np.savez(bad, w=np.arange(1000.0))  # an npz, but no metadata
    with pytest.raises(ckpt.CheckpointError, match="not a checkpoint"):
        ckpt.read_checkpoint(bad)
    with pytest.raises(ckpt.CheckpointError, match="does not exist"):
        ckpt.read_checkpoint(tmp_path / "nope.npz")
    loaded, info = ckpt.load_checkpoint(good, like=tree)
    assert info.iteration == 1
    np.testing.assert_array_equal(loaded["w"], tree["w"])


def test_a_failed_write_leaves_the_previous_checkpoint(
    tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    tree = {"w": jnp.arange(4.0)}
    ckpt.save_checkpoint(tmp_path, tree, iteration=1, env_steps=0, config={}, keep_last=1)

    def exploding_savez(f: object, **arrays: object) -> None:
        f.write(b"PK\x03\x04 half")  # type: ignore[attr-defined]
        raise OSError("disk full")

    monkeypatch.setattr(np, "savez", exploding_savez)
    with pytest.raises(OSError, match="disk full"):
        ckpt.save_checkpoint(tmp_path, tree, iteration=2, env_steps=0, config={}, keep_last=1)
    monkeypatch.undo()
    assert [p.name for p in ckpt.list_checkpoints(tmp_path)] == ["ckpt_00000001.npz"]
    assert not list(ckpt.checkpoint_dir(tmp_path).glob("*.tmp"))
    ckpt.load_checkpoint(ckpt.latest_checkpoint(tmp_path), like=tree)


def test_resume_from_a_corrupt_latest_checkpoint_falls_back_or_is_a_clear_error(
    straight: runner.RunResult, tmp_path: Path
) -> None:
    """A corrupt newest checkpoint is passed over (tests/test_reliability_train.py); with
    no readable one left, the error names it."""
    runner.run_training(
        _cfg(), PointMass(), tmp_path, num_iterations=2, checkpoint_every=1, progress=False
    )
    latest = ckpt.latest_checkpoint(tmp_path)
    latest.write_bytes(latest.read_bytes()[:100])
    out = runner.run_training(
        _cfg(), PointMass(), tmp_path, resume=True, num_iterations=2, progress=False
    )
    assert int(out.state.iteration) == 2
    ckpt.load_checkpoint(ckpt.checkpoint_path(tmp_path, 1), like=_template(_cfg()))
    for path in ckpt.list_checkpoints(tmp_path):
        path.write_bytes(path.read_bytes()[:100])
    with pytest.raises(ckpt.CheckpointError, match=r"ckpt_00000002\.npz"):
        runner.run_training(_cfg(), PointMass(), tmp_path, resume=True, progress=False)


# ----------------------------------------------------------------------------- NaN


@pytree_dataclass
class _NaNState:
    inner: PointMassState
    t: jax.Array
    obs: jax.Array
    final_obs: jax.Array
    reward: jax.Array
    terminated: jax.Array
    truncated: jax.Array


@dataclasses.dataclass(frozen=True)
class _NaNRewardAfter:
    """PointMass whose reward becomes NaN after ``nan_after_steps`` steps of each env."""

    nan_after_steps: int
    inner: PointMass = dataclasses.field(default_factory=PointMass)

    @property
    def observation_size(self) -> int:
        return self.inner.observation_size

    @property
    def action_size(self) -> int:
        return self.inner.action_size

    def _wrap(self, s: PointMassState, t: jax.Array, reward: jax.Array) -> _NaNState:
        return _NaNState(s, t, s.obs, s.final_obs, reward, s.terminated, s.truncated)

    def reset(self, key: jax.Array) -> _NaNState:
        s = self.inner.reset(key)
        return self._wrap(s, jnp.zeros((), jnp.int32), s.reward)

    def step(self, state: _NaNState, action: jax.Array) -> _NaNState:
        s = self.inner.step(state.inner, action)
        t = state.t + 1
        return self._wrap(s, t, jnp.where(t > self.nan_after_steps, jnp.nan, s.reward))


def test_nan_metric_stops_the_run_and_keeps_the_last_good_checkpoint(tmp_path: Path) -> None:
    cfg = _cfg()
    env = _NaNRewardAfter(nan_after_steps=3 * cfg.num_steps)  # NaN in iteration 4
    with pytest.raises(runner.TrainingDivergedError, match=r"metric '\w+' is nan at iteration 4"):
        runner.run_training(cfg, env, tmp_path, checkpoint_every=2, progress=False)
    latest = ckpt.latest_checkpoint(tmp_path)
    assert latest == ckpt.checkpoint_path(tmp_path, 2)
    template = jax.eval_shape(lambda k: ppo.init(cfg, env, k), jax.random.PRNGKey(0))
    state, info = ckpt.load_checkpoint(latest, like=template)
    assert info.iteration == 2
    assert all(np.all(np.isfinite(x)) for x in jax.tree_util.tree_leaves(state.params))
    assert isinstance(runner.TrainingDivergedError("x"), MjxAsyncError)


def test_nan_at_a_checkpoint_iteration_is_not_saved(
    tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    cfg = _cfg(num_iterations=2)
    real = runner._iteration_fn(cfg, PointMass())

    def poisoned(state: ppo.TrainState) -> tuple[ppo.TrainState, ppo.IterationMetrics]:
        state, metrics = real(state)
        if int(state.iteration) == 2:
            parts = metrics.update.parts.replace(approx_kl=jnp.asarray(jnp.inf))
            update = metrics.update.replace(parts=parts)
            metrics = metrics.replace(update=update)
        return state, metrics

    monkeypatch.setattr(runner, "_iteration_fn", lambda c, e: poisoned)
    with pytest.raises(runner.TrainingDivergedError, match=r"'approx_kl' is inf at iteration 2"):
        runner.run_training(cfg, PointMass(), tmp_path, checkpoint_every=1, progress=False)
    assert [p.name for p in ckpt.list_checkpoints(tmp_path)] == ["ckpt_00000001.npz"]


def test_env_steps_stay_cumulative_when_a_resume_changes_the_batch(tmp_path: Path) -> None:
    """A learner-only checkpoint resumed with twice the envs: the env-step count adds the new
    batch to what the checkpoint says was done, not iteration x the new batch."""
    small = _cfg()
    first = runner.run_training(
        small, PointMass(), tmp_path, num_iterations=2, progress=False, checkpoint_env_state=False
    )
    done = 2 * small.num_envs * small.num_steps
    assert first.history[-1]["env_steps"] == done
    big = _cfg(num_envs=2 * small.num_envs)
    out = runner.run_training(
        big,
        PointMass(),
        tmp_path,
        resume=True,
        num_iterations=3,
        progress=False,
        allow_config_change=True,
        checkpoint_env_state=False,
    )
    want = done + big.num_envs * big.num_steps
    assert out.history[-1]["env_steps"] == want
    assert ckpt.read_info(out.last_checkpoint).env_steps == want


def test_learning_curves_draw_the_reward_and_termination_terms(tmp_path: Path) -> None:
    from matplotlib import image

    history = [
        {
            "env_steps": 100.0 * i,
            "episode_return": float(i),
            "episodes": 1.0,
            "reward/anchor_pos": 0.1 * i,
            "reward/feet_pos": 0.2,
            "termination/anchor_xy": 0.5 / i,
        }
        for i in range(1, 5)
    ]
    with_terms = runner.plot_learning_curves(history, tmp_path / "a.png")
    plain = [{k: v for k, v in r.items() if "/" not in k} for r in history]
    without = runner.plot_learning_curves(plain, tmp_path / "b.png")
    assert with_terms is not None and without is not None
    # the same one-row grid; the two term panels are drawn instead of left blank
    a, b = image.imread(with_terms), image.imread(without)
    assert a.shape == b.shape
    right = slice(a.shape[1] // 3, None)
    assert np.abs(a[:, right] - b[:, right]).mean() > 0.01
