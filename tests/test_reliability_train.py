"""Training runs: a changed config or batch named on resume, corrupt run files and
checkpoints, an --out that holds a run, unwritable outputs, eval --set (issue 55).

The runner tests use the point-mass toy (no MJX); the CLI tests stop before any env is
built."""

from __future__ import annotations

import dataclasses
import json
from pathlib import Path

import jax
import jax.numpy as jnp
import numpy as np
import pytest
from reliability_common import tree_digest, unwritable

from mjx_async.cli import TRAIN_RECORD, main
from mjx_async.errors import ConfigError, RunFolderError
from mjx_async.pytree import pytree_dataclass
from mjx_async.train import checkpoint as ckpt
from mjx_async.train import runner
from mjx_async.train.toy import PointMass, PointMassState, point_mass_ppo_config

KW = dict(progress=False, tensorboard=False, plots=False, checkpoint_every=1)


def _cfg(**changes: object):
    base = dict(
        num_envs=8,
        num_steps=4,
        num_epochs=1,
        num_minibatches=2,
        num_iterations=3,
        policy_hidden=(8,),
        value_hidden=(8,),
    )
    return point_mass_ppo_config(**{**base, **changes})


@pytest.fixture
def run2(tmp_path: Path) -> Path:
    """A toy run of 2 iterations with the env state in its checkpoints."""
    run = tmp_path / "run"
    runner.run_training(_cfg(), PointMass(), run, num_iterations=2, checkpoint_env_state=True, **KW)
    return run


def test_changed_num_envs_names_the_field_and_the_cli_flag(run2: Path) -> None:
    before = tree_digest(run2)
    with pytest.raises(ConfigError) as e:
        runner.run_training(_cfg(num_envs=16), PointMass(), run2, resume=True, **KW)
    msg = str(e.value)
    assert "ppo.num_envs" in msg and "pass --allow-config-change" in msg
    assert "shape" not in msg and "allow_config_change=" not in msg
    assert tree_digest(run2) == before


def test_changed_num_envs_allowed_keeps_the_learner_and_restarts_the_envs(
    run2: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    kw = {**KW, "progress": True}
    out = runner.run_training(
        _cfg(num_envs=16),
        PointMass(),
        run2,
        resume=True,
        allow_config_change=True,
        checkpoint_env_state=True,
        **kw,
    )
    err = capsys.readouterr().err
    assert "the batch changed; every env restarts" in err and "ppo.num_envs" in err
    assert int(out.state.iteration) == 3 and out.state.env_state.pos_m.shape[0] == 16


@pytree_dataclass
class _ExtraState(PointMassState):
    extra: jax.Array


class _PointMassExtra(PointMass):
    """The point mass with one more env-state leaf (as a reward term added to the G1 env:
    ``--set env.reward.keypoint_ori.weight=1`` adds ``env_state.reward_terms[...]``)."""

    def reset(self, key: jax.Array) -> _ExtraState:
        s = super().reset(key)
        fields = {f.name: getattr(s, f.name) for f in dataclasses.fields(s)}
        return _ExtraState(**fields, extra=jnp.zeros((), jnp.float32))


def test_a_change_of_the_env_state_leaves_keeps_the_learner_and_restarts_the_envs(
    run2: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    kw = {**KW, "progress": True}
    learner = ckpt.read_checkpoint(ckpt.latest_checkpoint(run2))[0]
    out = runner.run_training(
        _cfg(learning_rate=1e-3),
        _PointMassExtra(),
        run2,
        resume=True,
        allow_config_change=True,
        checkpoint_env_state=True,
        num_iterations=2,
        **kw,
    )
    err = capsys.readouterr().err
    assert "change the env state's leaves; every env restarts" in err and "learning_rate" in err
    assert int(out.state.iteration) == 2 and out.state.env_state.extra.shape == (8,)
    # the learner is the checkpoint's; the envs are fresh (their positions differ)
    np.testing.assert_array_equal(
        np.asarray(out.state.params.value[0].w), learner["params.value[0].w"]
    )
    assert not np.array_equal(np.asarray(out.state.env_state.pos_m), learner["env_state.pos_m"])


def test_corrupt_metrics_csv_names_the_file_and_line(run2: Path) -> None:
    csv_path = run2 / runner.CSV_NAME
    lines = csv_path.read_text().splitlines()
    cells = lines[2].split(",")
    cells[3] = "0.1x"
    lines[2] = ",".join(cells)
    csv_path.write_text("\n".join(lines) + "\n")
    before = tree_digest(run2)
    with pytest.raises(RunFolderError, match=rf"{csv_path}: line 3, column '\w+' is not a number"):
        runner.run_training(_cfg(), PointMass(), run2, resume=True, **KW)
    assert tree_digest(run2) == before
    csv_path.write_bytes(b"\xff\xfe\x00garbage")
    with pytest.raises(RunFolderError, match=rf"{csv_path}: cannot read it"):
        runner.read_metrics_csv(csv_path)
    csv_path.write_text("iteration,env_steps\n1,2,3\n")
    with pytest.raises(RunFolderError, match="line 2 has more cells than the header"):
        runner.read_metrics_csv(csv_path)


def test_resume_passes_over_a_corrupt_latest_checkpoint_saying_so(
    run2: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    latest = ckpt.latest_checkpoint(run2)
    assert latest is not None and latest.name == "ckpt_00000002.npz"
    data = latest.read_bytes()
    latest.write_bytes(data[: len(data) // 2])  # a crash mid-write, a full disk
    out = runner.run_training(
        _cfg(),
        PointMass(),
        run2,
        resume=True,
        checkpoint_env_state=True,
        **{**KW, "progress": True},
    )
    err = capsys.readouterr().err
    assert "passing over 1 unreadable newer checkpoint(s): ckpt_00000002.npz" in err
    assert "resuming from ckpt_00000001.npz (iteration 1)" in err
    assert int(out.state.iteration) == 3
    rows = runner.read_metrics_csv(run2 / runner.CSV_NAME)
    assert [int(r["iteration"]) for r in rows] == [1, 2, 3]  # iteration 2 again, then 3
    assert ckpt.read_info(ckpt.checkpoint_path(run2, 2)).iteration == 2  # rewritten whole


def test_resume_with_no_readable_checkpoint_names_each(run2: Path) -> None:
    for path in ckpt.list_checkpoints(run2):
        path.write_bytes(b"PK\x03\x04 not a zip")
    before = tree_digest(run2)
    with pytest.raises(ckpt.CheckpointError, match=r"no readable checkpoint .*ckpt_00000002.*"):
        runner.run_training(_cfg(), PointMass(), run2, resume=True, **KW)
    assert tree_digest(run2) == before


# --------------------------------------------------------------------------- CLI


def _fake_run(run: Path) -> None:
    """A run folder as `mjx-async train teacher` leaves it (a checkpoint and the record)."""
    ckpt.save_checkpoint(run, {"w": np.zeros(2)}, iteration=1, env_steps=0, config={"ppo": {}})
    (run / TRAIN_RECORD).write_text(json.dumps({"task": "teacher", "motions": ["m"]}))


def test_train_into_a_run_folder_without_resume_writes_nothing(tmp_path: Path, capsys) -> None:
    run = tmp_path / "run"
    _fake_run(run)
    before = tree_digest(tmp_path)
    assert main(["train", "teacher", "--preset", "quick", "--out", str(run)]) == 2
    err = capsys.readouterr().err
    assert f"--out {run} already holds a run (checkpoints, latest ckpt_00000001.npz)" in err
    assert "pass --resume" in err and "resume=True" not in err
    assert not (run / "motions").exists()
    assert tree_digest(tmp_path) == before


def test_train_resume_with_a_corrupt_train_json_names_it(tmp_path: Path, capsys) -> None:
    run = tmp_path / "run"
    _fake_run(run)
    (run / TRAIN_RECORD).write_text('{"task": "teacher", "moti')
    before = tree_digest(tmp_path)
    assert main(["train", "teacher", "--preset", "quick", "--out", str(run), "--resume"]) == 2
    err = capsys.readouterr().err
    assert f"{run / TRAIN_RECORD} cannot be read (JSONDecodeError" in err
    assert tree_digest(tmp_path) == before


def test_export_with_a_corrupt_train_json_names_it(tmp_path: Path, capsys) -> None:
    run = tmp_path / "run"
    _fake_run(run)
    out = tmp_path / "policy.npz"
    for text, needle in (
        ("[1, 2", "cannot be read (JSONDecodeError"),
        ("[1, 2]", "holds a list, not a JSON object"),
        ('{"task": "teacher"}', "lacks ['motions', 'env_name']"),
    ):
        (run / TRAIN_RECORD).write_text(text)
        before = tree_digest(tmp_path)
        assert main(["export", str(run), "--out", str(out)]) == 2
        err = capsys.readouterr().err
        assert f"{run / TRAIN_RECORD}" in err and needle in err
        assert tree_digest(tmp_path) == before


@pytest.mark.parametrize(
    "argv",
    [
        ["train", "teacher", "--preset", "quick", "--out", "{out}/run"],
        ["export", "{run}", "--out", "{out}/policy.npz"],
        ["eval", "--suite", "table2", "--policy", "hold", "--out", "{out}/report"],
        ["motions", "generate", "--num", "1", "--out", "{out}/motions"],
        ["quickstart", "--out", "{out}/quick"],
        ["replot", "{out}"],
        ["motions", "plot", "{run}/clip.npz", "--out", "{out}/clip.png"],
        ["mpc", "plot", "{run}/guidance.npz", "--out", "{out}/plan.png"],
        ["mpc", "complete", "--motions", "{run}", "--update-rate", "1", "--out", "{out}/g"],
    ],
)
def test_unwritable_outputs_are_refused_before_any_work(tmp_path: Path, capsys, argv) -> None:
    run = tmp_path / "run"
    _fake_run(run)
    with unwritable(tmp_path / "locked") as locked:
        before = tree_digest(tmp_path)
        filled = [a.format(out=locked, run=run) for a in argv]
        assert main(filled) == 2
        err = capsys.readouterr().err
        assert str(locked) in err and "not writable" in err
        assert "Traceback" not in err and "PermissionError" not in err
        assert tree_digest(tmp_path) == before


def test_eval_unknown_set_field_is_exit_2(tmp_path: Path, capsys) -> None:
    motions = tmp_path / "m"
    motions.mkdir()
    out = tmp_path / "report"
    argv = ["eval", "--suite", "table2", "--policy", "hold", "--motions", str(motions)]
    for value, needle in (
        ("env.bogus=1", "unknown field 'bogus'"),
        ("env.planner.bogus=1", "unknown field 'bogus' of PlannerConfig"),
        ("env.action_scale=abc", "env.action_scale=abc"),
    ):
        assert main([*argv, "--out", str(out), "--set", value]) == 2
        err = capsys.readouterr().err
        assert needle in err and err.count("\n") == 1
        assert not out.exists()


def test_train_resume_with_a_corrupt_metrics_csv_writes_nothing(tmp_path: Path, capsys) -> None:
    run = tmp_path / "run"
    _fake_run(run)
    (run / runner.CSV_NAME).write_text("iteration,env_steps\n1,16\nnan?,32\n")
    before = tree_digest(tmp_path)
    assert main(["train", "teacher", "--preset", "quick", "--out", str(run), "--resume"]) == 2
    err = capsys.readouterr().err
    assert f"{run / runner.CSV_NAME}: line 3, column 'iteration' is not a number" in err
    assert not (run / "motions").exists()
    assert tree_digest(tmp_path) == before


def _drop_saved_field(run: Path, part: str, field: str) -> None:
    """Remove ``field`` from the ``part`` view of every checkpoint's saved config, as a run
    saved before the field was added to its config class."""
    paths = sorted(ckpt.checkpoint_dir(run).glob("ckpt_*.npz"))
    assert paths
    for path in paths:
        with np.load(path) as f:
            arrays = dict(f)
        meta = json.loads(arrays["__meta__"].tobytes().decode("utf-8"))
        del meta["config"][part][field]
        arrays["__meta__"] = np.frombuffer(json.dumps(meta).encode("utf-8"), np.uint8)
        np.savez(path, **arrays)
        assert field not in ckpt.read_info(path).config[part]


def _field_at_default(cfg: object) -> str:
    import dataclasses

    for f in dataclasses.fields(cfg):
        if f.default is not dataclasses.MISSING and getattr(cfg, f.name) == f.default:
            return f.name
    raise AssertionError("no field at its default")


def test_field_added_since_the_save_at_its_default_is_no_change(run2: Path) -> None:
    name = _field_at_default(_cfg())
    _drop_saved_field(run2, "ppo", name)
    out = runner.run_training(_cfg(), PointMass(), run2, resume=True, **KW)
    assert int(out.state.iteration) == 3


def test_field_added_since_the_save_off_its_default_is_named(run2: Path) -> None:
    import dataclasses

    cfg = _cfg()
    name = _field_at_default(cfg)
    default = getattr(cfg, name)
    changed = not default if isinstance(default, bool) else default / 2
    _drop_saved_field(run2, "ppo", name)
    before = tree_digest(run2)
    with pytest.raises(ConfigError, match=f"ppo.{name}"):
        runner.run_training(
            dataclasses.replace(cfg, **{name: changed}), PointMass(), run2, resume=True, **KW
        )
    assert tree_digest(run2) == before


def test_metrics_csv_widens_its_header_for_a_new_column(tmp_path: Path) -> None:
    path = tmp_path / runner.CSV_NAME
    log = runner._CsvLog(path, [])
    log.write({"iteration": 1.0, "reward/body_ori": 0.5})
    log.close()
    # a resume whose reward gained a term: the old row keeps its cells, the new one is nan
    log = runner._CsvLog(path, runner.read_metrics_csv(path))
    log.write({"iteration": 2.0, "reward/body_ori": 0.6, "reward/keypoint_ori": 0.7})
    log.write({"iteration": 3.0, "reward/body_ori": 0.7, "reward/keypoint_ori": 0.8})
    log.close()
    rows = runner.read_metrics_csv(path)
    assert [r["iteration"] for r in rows] == [1.0, 2.0, 3.0]
    assert np.isnan(rows[0]["reward/keypoint_ori"]) and rows[0]["reward/body_ori"] == 0.5
    assert [r["reward/keypoint_ori"] for r in rows[1:]] == [0.7, 0.8]
    assert not path.with_name(path.name + ".tmp").exists()
