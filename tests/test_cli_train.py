"""``mjx-async train`` / ``export``, the presets and ``--set`` overrides, and the runner's
distillation path.

The end-to-end test trains the real MJX teacher env on CPU for 2 + 1 iterations (one MJX
compile per process; the persistent cache of conftest.py makes later runs fast), then
exports the policy and loads it with ``NumpyPolicy``.
"""

from __future__ import annotations

import dataclasses
import json
from pathlib import Path

import jax
import numpy as np
import pytest

from mjx_async.cli import TRAIN_RECORD, main
from mjx_async.errors import ConfigError
from mjx_async.train import checkpoint as ckpt
from mjx_async.train import distill, ppo, presets, runner

#: Tiny sizes on top of the quick preset for the end-to-end CPU test.
TINY = ("num_envs=4", "num_steps=4", "num_minibatches=1", "num_epochs=1", "policy_hidden=16")


# ----------------------------------------------------------------------------- presets


@pytest.mark.parametrize("task", list(presets.TASKS))
def test_presets_are_fresh_and_sized_as_documented(task: str) -> None:
    quick, paper = presets.preset(task, "quick"), presets.preset(task, "paper")
    assert presets.preset(task, "quick") == quick
    assert presets.preset(task, "quick") is not quick
    expected = ppo.PPOConfig if task == "teacher" else distill.DistillConfig
    assert isinstance(quick, expected) and isinstance(paper, expected)
    q = quick if task == "teacher" else quick.ppo
    p = paper if task == "teacher" else paper.ppo
    assert 4 <= q.num_envs <= 8 and q.num_steps <= 32 and q.num_iterations <= 20
    assert 4096 <= p.num_envs <= 8192 and 24 <= p.num_steps <= 32
    assert 100e6 <= p.num_envs * p.num_steps * p.num_iterations <= 300e6
    assert p.value_hidden == (512, 256, 128)
    if task == "teacher":
        assert p.policy_hidden == (512, 256, 128)
    else:
        assert paper.student.policy_hidden == (512, 256, 128)
        scratch = task == "student-scratch"
        assert (paper.lambda_act == 0.0) is scratch and (quick.lambda_se == 0.0) is scratch
        # an imitating student steps at a constant rate (session 34); scratch is PPO's
        assert paper.log_std_from_teacher is not scratch
        assert quick.log_std_from_teacher is not scratch
        if scratch:
            assert p == presets.preset("teacher", "paper")
        else:
            assert (p.lr_schedule, p.learning_rate, p.ent_coef) == ("constant", 5e-4, 0.0)
            teacher = presets.preset("teacher", "paper")
            changes = {"lr_schedule": "constant", "learning_rate": 5e-4, "ent_coef": 0.0}
            assert p == dataclasses.replace(teacher, **changes)


def test_unknown_task_and_preset_are_config_errors() -> None:
    with pytest.raises(ConfigError, match="unknown preset 'huge'"):
        presets.preset("teacher", "huge")
    with pytest.raises(ConfigError, match="unknown task 'robot'"):
        presets.preset("robot", "quick")


def test_overrides_walk_the_dataclasses() -> None:
    cfg, env_cfg = presets.apply_overrides(
        presets.preset("student", "quick"),
        presets.env_config("student"),
        [
            "ppo.num_envs=6",
            "ppo.value_hidden=32,16",
            "ppo.learning_rate=1",
            "ppo.value_clip_eps=none",
            "ppo.normalize_obs=false",
            "ppo.adam.b2=0.99",
            "student.encoder=conv",
            "lambda_act_end=0.25",
            "env.planner.update_rate_hz=2",
            "env.action_scale=0.5",
            "env.termination.terms=anchor_height, anchor_orientation,nan_state",
        ],
    )
    assert env_cfg.termination.terms == ("anchor_height", "anchor_orientation", "nan_state")
    assert cfg.ppo.num_envs == 6 and cfg.ppo.value_hidden == (32, 16)
    assert cfg.ppo.learning_rate == 1.0 and isinstance(cfg.ppo.learning_rate, float)
    assert cfg.ppo.value_clip_eps is None and cfg.ppo.normalize_obs is False
    assert cfg.ppo.adam.b2 == 0.99 and cfg.student.encoder == "conv"
    assert cfg.lambda_act_end == 0.25
    assert env_cfg.planner.update_rate_hz == 2.0 and env_cfg.action_scale == 0.5
    base = presets.preset("student", "quick")
    assert base.ppo.num_envs != 6  # the preset object is untouched


def test_physics_group_takes_a_preset_name_then_fields() -> None:
    from mjx_async.envs.physics import physics_preset

    _, env_cfg = presets.apply_overrides(
        presets.preset("teacher", "quick"),
        presets.env_config("teacher"),
        ["env.physics=faithful", "env.physics.simulator=c_mujoco"],
    )
    assert env_cfg.physics.contacts == "full" and env_cfg.physics.simulator == "c_mujoco"
    assert env_cfg.physics.solver_iterations == physics_preset("faithful").solver_iterations
    with pytest.raises(ConfigError, match="unknown physics preset 'fastest'"):
        presets.apply_overrides(
            presets.preset("teacher", "quick"),
            presets.env_config("teacher"),
            ["env.physics=fastest"],
        )


def test_reward_terms_are_set_by_name_and_added_by_weight() -> None:
    base = presets.env_config("teacher")
    _, env_cfg = presets.apply_overrides(
        presets.preset("teacher", "quick"),
        base,
        [
            "env.reward.body_ori.sigma=0.3",
            "env.reward.keypoint_ori.weight=1",
            "env.reward.torque.weight=-0.02",
        ],
    )
    terms = {t.name: t for t in env_cfg.reward.terms}
    assert terms["body_ori"].param_dict() == {"sigma": 0.3} and terms["body_ori"].weight == 1.0
    assert terms["torque"].weight == -0.02
    # the added term comes last, with its registered default params
    assert env_cfg.reward.terms[-1].name == "keypoint_ori"
    assert terms["keypoint_ori"].weight == 1.0 and terms["keypoint_ori"].param_dict() == {
        "sigma": 0.4
    }
    assert [t.name for t in env_cfg.reward.terms[:-1]] == [t.name for t in base.reward.terms]
    # the result round-trips through a run's config file (a resume rebuilds it)
    assert presets.config_from_json(ckpt.config_to_json(env_cfg)) == env_cfg


@pytest.mark.parametrize(
    ("task", "assignment", "match"),
    [
        (
            "teacher",
            "env.reward.nope.weight=1",
            r"'nope' is neither a field of RewardConfig nor a reward term",
        ),
        (
            "teacher",
            "env.reward.body_ori.nope=1",
            r"reward term 'body_ori' has no field 'nope'; it has: weight, sigma",
        ),
        ("teacher", "env.reward.body_ori=1", r"name a field of the term"),
        (
            "teacher",
            "env.reward.keypoint_ori.sigma=0.3",
            r"no term 'keypoint_ori'; add it by setting its weight",
        ),
        (
            "teacher",
            "env.reward.body_ori.weight=inf",
            r"RewardTerm\(body_ori\)\.weight must be finite",
        ),
        ("teacher", "env.reward.body_ori.sigma=abc", r"body_ori.sigma=abc"),
        (
            "student-decoupled",
            "env.reward.keypoint_ori.weight=1",
            r"a new term 'keypoint_ori' would belong to no group",
        ),
    ],
)
def test_bad_reward_overrides_name_the_term(task: str, assignment: str, match: str) -> None:
    with pytest.raises(ConfigError, match=match):
        presets.apply_overrides(
            presets.preset(task, "quick"), presets.env_config(task), [assignment]
        )


@pytest.mark.parametrize(
    ("assignment", "match"),
    [
        ("nope=1", r"unknown field 'nope' of PPOConfig"),
        ("adam.nope=1", r"unknown field 'nope' of AdamConfig"),
        ("env.planner.nope=1", r"unknown field 'nope' of PlannerConfig"),
        ("num_envs=abc", r"num_envs=abc: expected an integer"),
        ("num_envs=0", r"PPOConfig\.num_envs must be an integer >= 1"),
        ("num_minibatches=7", r"num_minibatches=7 must divide"),
        ("adam=3", r"'adam' is a group"),
        ("normalize_obs=maybe", r"expected true or false"),
        ("num_envs", r"expected field=value"),
    ],
)
def test_bad_overrides_name_the_field(assignment: str, match: str) -> None:
    with pytest.raises(ConfigError, match=match):
        presets.apply_overrides(
            presets.preset("teacher", "quick"), presets.env_config("teacher"), [assignment]
        )


def test_config_from_json_round_trips() -> None:
    for task in presets.TASKS:
        for obj in (presets.preset(task, "paper"), presets.env_config(task)):
            assert presets.config_from_json(ckpt.config_to_json(obj)) == obj
    with pytest.raises(ConfigError, match="refusing"):
        presets.config_from_json({"__class__": "os.system"})


def test_config_from_json_takes_fields_added_since_the_run_at_their_default() -> None:
    """A run saved before a field existed (the session-34 student had no
    ``log_std_from_teacher``) loads with the field at its default, the old behaviour; a
    bad value and a missing field without a default still fail."""
    view = ckpt.config_to_json(presets.preset("student", "paper"))
    assert view["log_std_from_teacher"] is True
    del view["log_std_from_teacher"]
    del view["ppo"]["adam"]["weight_decay"]
    old = presets.config_from_json(view)
    assert old.log_std_from_teacher is False and old.ppo.adam.weight_decay == 0.0
    assert old.ppo == presets.preset("student", "paper").ppo
    run_view = {"distill": view, "env": ckpt.config_to_json(presets.env_config("student"))}
    assert presets.config_from_json(run_view)["distill"] == old  # a run's config.json
    with pytest.raises(ConfigError, match="policy_hidden"):
        presets.config_from_json({**view, "ppo": {**view["ppo"], "policy_hidden": "ab"}})
    bare = {"__class__": "mjx_async.train.checkpoint.CheckpointInfo"}
    with pytest.raises(ConfigError, match="cannot build"):
        presets.config_from_json(bare)


def test_held_noise_is_set_from_the_command_line_and_kept_in_the_run_config() -> None:
    """``--set hold_log_std=true`` (with a chosen ``student.init_log_std``) reaches the
    distillation config, survives the run's config.json, and a run saved before the field
    existed loads with the noise free, as it trained."""
    cfg, env_cfg = presets.apply_overrides(
        presets.preset("student-ca", "paper"),
        presets.env_config("student-ca"),
        ["hold_log_std=true", "log_std_from_teacher=false", "student.init_log_std=-1.35"],
    )
    assert cfg.hold_log_std and not cfg.log_std_from_teacher
    assert cfg.student.init_log_std == -1.35
    view = ckpt.config_to_json(cfg)
    assert presets.config_from_json(view) == cfg
    del view["hold_log_std"]
    assert presets.config_from_json(view).hold_log_std is False
    assert presets.preset("student-ca", "paper").hold_log_std is False
    with pytest.raises(ConfigError, match="hold_log_std"):
        presets.apply_overrides(
            presets.preset("student-ca", "paper"), env_cfg, ["hold_log_std=maybe"]
        )


# ----------------------------------------------------------------------------- CLI errors


@pytest.mark.parametrize(
    ("argv", "needle"),
    [
        (["train", "teacher", "--preset", "huge"], "unknown preset 'huge'"),
        (["train", "teacher", "--preset", "quick", "--set", "nope=1"], "'nope'"),
        (["train", "teacher", "--preset", "quick", "--set", "env.nope=1"], "'nope'"),
        (["train", "teacher", "--preset", "quick", "--set", "num_envs=-1"], "num_envs"),
        (["train", "student", "--preset", "quick"], "needs --teacher"),
        (["train", "teacher", "--preset", "quick", "--teacher", "x"], "takes no --teacher"),
    ],
)
def test_train_bad_arguments_exit_2(argv: list[str], needle: str, tmp_path: Path, capsys) -> None:
    assert main([*argv, "--out", str(tmp_path / "run")]) == 2
    err = capsys.readouterr().err
    assert "error" in err and needle in err
    assert not (tmp_path / "run").exists()  # rejected before anything was written


def test_export_of_a_run_without_its_record_or_config_says_why(tmp_path: Path, capsys) -> None:
    # Student runs export too (tests/test_export_student.py); a bare folder is refused.
    run = tmp_path / "student"
    ckpt.save_checkpoint(
        run, {"w": np.zeros(2)}, iteration=1, env_steps=0, config={"distill": {}, "env": {}}
    )
    out = tmp_path / "p.npz"
    assert main(["export", str(run), "--out", str(out)]) == 2
    assert "train.json is missing" in capsys.readouterr().err
    assert not out.exists()
    other = tmp_path / "other"
    ckpt.save_checkpoint(other, {"w": np.zeros(2)}, iteration=1, env_steps=0, config={"env": {}})
    assert main(["export", str(other), "--out", str(out)]) == 2
    assert "no 'ppo' or 'distill' config" in capsys.readouterr().err
    assert not out.exists()
    assert main(["export", str(tmp_path / "empty"), "--out", str(out)]) == 2
    assert "no checkpoint" in capsys.readouterr().err


# ----------------------------------------------------------------------------- runner: distill


def test_run_training_drives_distillation_with_exact_resume(tmp_path: Path) -> None:
    from test_train_distill import SynthEnv, _synth_cfg, _synth_teacher

    cfg = _synth_cfg()
    cfg = dataclasses.replace(cfg, ppo=dataclasses.replace(cfg.ppo, num_iterations=4))
    env, teacher = SynthEnv(), _synth_teacher()
    kw = dict(teacher=teacher, progress=False, checkpoint_every=2, tensorboard=False, plots=False)
    kw["checkpoint_env_state"] = True  # exact resume: the episodes in flight continue
    straight = runner.run_training(cfg, env, tmp_path / "a", **kw)
    assert isinstance(straight.state, distill.DistillState)
    assert int(straight.state.iteration) == 4
    assert "action_mse" in straight.history[0] and "lambda_act" in straight.history[0]
    config = json.loads((tmp_path / "a" / runner.CONFIG_NAME).read_text())
    assert set(config) == {"distill", "env", "networks", "run"}
    assert config["run"]["teacher"]["obs_size"] == 18
    runner.run_training(cfg, env, tmp_path / "b", num_iterations=2, **kw)
    resumed = runner.run_training(cfg, env, tmp_path / "b", resume=True, **kw)
    for x, y in zip(
        jax.tree_util.tree_leaves(jax.device_get(resumed.state.params)),
        jax.tree_util.tree_leaves(jax.device_get(straight.state.params)),
        strict=True,
    ):
        assert np.asarray(x).tobytes() == np.asarray(y).tobytes()
    with pytest.raises(ConfigError, match=r"distill\.lambda_act"):
        runner.run_training(
            dataclasses.replace(cfg, lambda_act=0.5), env, tmp_path / "b", resume=True, **kw
        )
    with pytest.raises(ConfigError, match="teacher= is for a DistillConfig"):
        runner.run_training(cfg.ppo, env, tmp_path / "c", **kw)


# ----------------------------------------------------------------------------- end to end


@pytest.fixture(scope="module")
def tiny_motions(tmp_path_factory: pytest.TempPathFactory) -> Path:
    from mjx_async.motion.clip import save_clip
    from mjx_async.motion.procedural import generate_clip

    folder = tmp_path_factory.mktemp("motions")
    save_clip(generate_clip("reach", 0, 1.5), folder / "reach_000.npz")
    save_clip(generate_clip("wave", 1, 1.5), folder / "wave_001.npz")
    return folder


def _train(run: Path, motions: Path, *extra: str) -> int:
    sets = [a for s in TINY for a in ("--set", s)]
    argv = ["train", "teacher", "--preset", "quick", "--out", str(run), "--motions", str(motions)]
    return main([*argv, "--checkpoint-every", "1", *sets, *extra])


def test_train_resume_export_end_to_end(tiny_motions: Path, tmp_path: Path, capsys) -> None:
    from mjx_async.numpy_policy import NumpyPolicy
    from mjx_async.robot import load_g1

    run = tmp_path / "teacher"
    assert _train(run, tiny_motions, "--iterations", "2") == 0
    assert [ckpt.read_info(p).iteration for p in ckpt.list_checkpoints(run)] == [1, 2]
    rows = runner.read_metrics_csv(run / runner.CSV_NAME)
    assert [int(r["iteration"]) for r in rows] == [1, 2]
    assert [r["env_steps"] for r in rows] == [16.0, 32.0]
    # per-term reward means (summing to the mean step reward) and termination shares
    teacher_terms = ("anchor_height", "anchor_orientation", "ee_height", "nan_state")
    for r in rows:
        terms = [v for k, v in r.items() if k.startswith("reward/")]
        assert len(terms) >= 7 and "reward/feet_pos" in r
        assert sum(terms) == pytest.approx(r["reward"], rel=1e-4, abs=1e-6)
        shares = [r[f"termination/{n}"] for n in (*teacher_terms, "anchor_xy")]
        assert all(0.0 <= v <= 1.0 for v in shares)
    config = json.loads((run / runner.CONFIG_NAME).read_text())
    assert config["ppo"]["num_envs"] == 4 and config["ppo"]["policy_hidden"] == [16]
    assert config["env"]["__class__"].endswith("EnvConfig")
    record = json.loads((run / TRAIN_RECORD).read_text())
    assert record["task"] == "teacher" and record["preset"] == "quick"
    assert record["sets"] == list(TINY) and record["motions"] == [str(tiny_motions)]
    first_two = [dict(r) for r in rows]

    # Without --resume the run is refused; a changed config is refused on resume.
    assert _train(run, tiny_motions, "--iterations", "3") == 2
    assert "resume" in capsys.readouterr().err
    assert _train(run, tiny_motions, "--resume", "--set", "learning_rate=1e-3") == 2
    assert "ppo.learning_rate" in capsys.readouterr().err
    assert json.loads((run / TRAIN_RECORD).read_text()) == record  # refused: kept

    assert _train(run, tiny_motions, "--resume", "--iterations", "3") == 0
    rows = runner.read_metrics_csv(run / runner.CSV_NAME)
    assert [int(r["iteration"]) for r in rows] == [1, 2, 3]
    assert rows[:2] == first_two
    assert ckpt.read_info(ckpt.latest_checkpoint(run)).iteration == 3
    # --allow-config-change continues under the changed config and says what changed
    capsys.readouterr()
    changed = ("--resume", "--allow-config-change", "--set", "learning_rate=1e-3")
    assert _train(run, tiny_motions, *changed, "--iterations", "4") == 0
    assert "with changed ppo.learning_rate" in capsys.readouterr().err
    assert json.loads((run / runner.CONFIG_NAME).read_text())["ppo"]["learning_rate"] == 1e-3
    assert ckpt.read_info(ckpt.latest_checkpoint(run)).iteration == 4

    out = tmp_path / "policy.npz"
    assert main(["export", str(run), "--out", str(out)]) == 0
    policy = NumpyPolicy.load(out)
    g1 = load_g1()
    assert policy.joint_names == tuple(g1.joint_names)
    np.testing.assert_allclose(policy.kp, g1.kp, rtol=1e-6)
    np.testing.assert_allclose(policy.default_pose, g1.default_joint_pos_rad, rtol=1e-6)
    assert policy.control_dt_s == pytest.approx(0.02)
    assert policy.horizon == 20 and policy.tau_s == pytest.approx(0.05)
    names = [n for n, _ in policy.obs_segments]
    assert names == ["proprio", "future_bodies", "privileged", "last_action"]
    assert policy.metadata["iteration"] == 4 and policy.metadata["task"] == "teacher"
    action = policy.action(np.zeros(policy.obs_size, np.float32))
    assert action.shape == (29,) and np.all(np.isfinite(action))
    stored, _ = ckpt.read_checkpoint(ckpt.latest_checkpoint(run))
    np.testing.assert_array_equal(policy.weights[0], stored["params.policy.mean[0].w"])

    # The teacher run loads as the frozen distillation teacher of the student env.
    from mjx_async.cli import _build_env, _load_teacher

    student_env = _build_env("async3pt", presets.env_config("student"), tiny_motions)
    teacher, path = _load_teacher(run, student_env)
    assert path == ckpt.latest_checkpoint(run)
    distill.check_env(student_env, teacher, presets.preset("student", "quick"))
    np.testing.assert_array_equal(
        np.asarray(teacher.params.mean[0].w), stored["params.policy.mean[0].w"]
    )
    np.testing.assert_array_equal(np.asarray(teacher.normalizer.mean), stored["normalizer.mean"])

    # Its policy-only subset (what a student's device carry holds) loads as the same teacher.
    slim_run = tmp_path / "teacher_policy"
    slim = ckpt.save_subset(path, slim_run, ("params.policy", "normalizer"))
    assert slim.name == path.name and slim.stat().st_size < path.stat().st_size / 2
    names = ckpt.stored_leaf_names(slim)
    assert not any(k.startswith(("params.value", "opt_state")) for k in names)
    same, slim_path = _load_teacher(slim_run, student_env)
    assert slim_path == slim
    for a, b in zip(jax.tree.leaves(same.params), jax.tree.leaves(teacher.params), strict=True):
        np.testing.assert_array_equal(np.asarray(a), np.asarray(b))
    np.testing.assert_array_equal(np.asarray(same.normalizer.m2), np.asarray(teacher.normalizer.m2))

    # The exported npz loads as a teacher that acts as the run's does.
    from_npz, npz_path = _load_teacher(out, student_env)
    assert npz_path == out
    distill.check_env(student_env, from_npz, presets.preset("student", "quick"))
    assert from_npz.config.hidden == teacher.config.hidden
    obs = 3.0 * jax.random.normal(jax.random.PRNGKey(1), (64, student_env.teacher_observation_size))
    np.testing.assert_allclose(
        np.asarray(distill.teacher_action(from_npz, obs)),
        np.asarray(distill.teacher_action(teacher, obs)),
        rtol=1e-6,
        atol=1e-6,
    )
    log_std = np.asarray(from_npz.params.log_std)
    np.testing.assert_array_equal(log_std, stored["params.policy.log_std"])
    # a file that is not an export, or an export of the wrong size, is refused by name
    bad = tmp_path / "not_a_policy.npz"
    bad.write_bytes(b"not an npz")
    with pytest.raises(ConfigError, match="not a teacher run folder nor an exported policy"):
        _load_teacher(bad, student_env)
    with pytest.raises(ConfigError, match=r"takes \d+ observations"):
        distill.teacher_from_export(NumpyPolicy.load(out), 7, 29)


def test_train_task_choices_are_the_preset_tasks() -> None:
    """The CLI lists its task choices without importing the training code: keep in sync."""
    from mjx_async.cli import build_parser
    from mjx_async.eval.policies import TASK_KINDS

    parser = build_parser()
    sub = next(a for a in parser._subparsers._actions if a.dest == "command")
    train = sub.choices["train"]
    task = next(a for a in train._actions if a.dest == "task")
    # plus "post" (self-guided post-training of a pretrained student, train/post.py)
    assert tuple(task.choices) == (*presets.TASKS, "post")
    assert set(TASK_KINDS) == set(presets.TASKS)


def test_student_ca_needs_mpc_guidance(tmp_path: Path, capsys) -> None:
    """An env that reads guidance never trains on the clips' own base and joints by
    accident: without --guidance (or --reference-guidance) it is refused before anything is
    written, and --guidance on an env without guidance terms is refused too."""
    from mjx_async.motion.clip import save_clip
    from mjx_async.motion.procedural import generate_clip

    motions = tmp_path / "motions"
    motions.mkdir()
    save_clip(generate_clip("reach", 0, 1.5), motions / "reach.npz")
    teacher = str(Path(__file__).parents[1] / "docs/results/policies/teacher.npz")
    run = tmp_path / "run"
    common = ["--preset", "quick", "--out", str(run), "--motions", str(motions)]
    assert main(["train", "student-ca", *common, "--teacher", teacher]) == 2
    err = capsys.readouterr().err
    assert "pass --guidance DIR" in err and "--reference-guidance" in err
    assert not run.exists()
    argv = ["train", "student", *common, "--teacher", teacher, "--guidance", str(motions)]
    assert main(argv) == 2
    assert "reads no guidance" in capsys.readouterr().err
    assert not run.exists()
