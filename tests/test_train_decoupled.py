"""The Decoupled baseline (train/decoupled.py): the reward split, the action assembly (JAX
and the NumPy export agree), the per-module PPO loss by hand and its gradient routing, the
configs, and a tiny end-to-end run of ``train student-decoupled`` (resume, export,
``NumpyPolicy``, eval)."""

from __future__ import annotations

import dataclasses
import json
from pathlib import Path
from types import SimpleNamespace
from typing import Any

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from mjx_async.errors import ConfigError
from mjx_async.pytree import pytree_dataclass
from mjx_async.train import checkpoint as ckpt
from mjx_async.train import decoupled as dc
from mjx_async.train import distill, ppo
from mjx_async.train.normalizer import NormalizerState, normalizer_init, normalizer_update

POLICIES = Path(__file__).parents[1] / "docs/results/policies"

# ----------------------------------------------------------------------------- rewards


def test_grouped_reward_sums_each_group_and_the_groups() -> None:
    from mjx_async.envs.rewards import grouped_reward

    terms = {"a": jnp.float32(1.5), "b": jnp.float32(-0.25), "c": jnp.float32(4.0)}
    total, groups = grouped_reward(terms, (("lower", ("a",)), ("upper", ("b", "c"))))
    assert float(groups["lower"]) == 1.5  # "a" only: the lower term is not in upper
    assert float(groups["upper"]) == 3.75
    assert float(total) == float(groups["lower"] + groups["upper"]) == 5.25


def test_decoupled_reward_splits_the_async_ca_terms() -> None:
    from mjx_async.envs.config import async_ca_reward, decoupled_config, decoupled_reward

    r = decoupled_reward()
    groups = dict(r.groups)
    assert groups["lower_body"] == (
        "track_base",
        "action_rate_lower_body",
        "joint_limit_lower_body",
        "torque_lower_body",
    )
    assert groups["upper_body"] == (
        "track_3pt",
        "guidance_joints",
        "action_rate_upper_body",
        "joint_limit_upper_body",
        "torque_upper_body",
    )
    ca = {t.name: t for t in async_ca_reward().terms}
    for t in r.terms:  # weights and params are ASYNC-CA's
        base = ca[t.name.removesuffix("_lower_body").removesuffix("_upper_body")]
        assert (t.weight, t.params) == (base.weight, base.params)
    cfg = decoupled_config()
    assert cfg.observation_set == "async_ca" and cfg.reward == r


def test_group_penalties_cover_their_joints_and_sum_to_the_whole_body() -> None:
    from mjx_async.envs.rewards import REWARD_TERMS, joint_group_indices, term_params
    from mjx_async.robot import JOINT_NAMES, UPPER_BODY_JOINT_NAMES

    upper = tuple(JOINT_NAMES.index(n) for n in UPPER_BODY_JOINT_NAMES)
    consts = SimpleNamespace(
        upper_body_joints=upper,
        joint_range_rad=jnp.tile(jnp.asarray([[-0.5, 0.5]]), (29, 1)),
        torque_limit_nm=jnp.linspace(10.0, 100.0, 29),
    )
    lower = joint_group_indices(consts, "lower_body")
    assert [JOINT_NAMES[i] for i in lower] == [
        n for n in JOINT_NAMES if "hip" in n or "knee" in n or "ankle" in n
    ]
    assert len(lower) == 12 and joint_group_indices(consts, "upper_body") == upper
    k = jax.random.split(jax.random.PRNGKey(0), 4)
    robot = SimpleNamespace(
        joint_pos=jax.random.uniform(k[0], (29,), minval=-1.0, maxval=1.0),
        joint_torque=jax.random.normal(k[1], (29,)) * 20.0,
    )
    before = SimpleNamespace(last_action=jax.random.normal(k[2], (29,)))
    after = SimpleNamespace(last_action=jax.random.normal(k[3], (29,)), robot=robot)
    given = {"joint_limit": {"soft_fraction": 0.95}}
    for name in ("action_rate", "joint_limit", "torque"):
        params = term_params(name, given.get(name, {}))
        assert term_params(f"{name}_lower_body", given.get(name, {})) == params
        whole = REWARD_TERMS[name](consts, before, after, params)
        lo = REWARD_TERMS[f"{name}_lower_body"](consts, before, after, params)
        up = REWARD_TERMS[f"{name}_upper_body"](consts, before, after, params)
        np.testing.assert_allclose(float(lo + up), float(whole), rtol=1e-5)
        assert float(lo) > 0.0 and float(up) > 0.0
    # a lower-body term reads only leg joints: moving an arm leaves it unchanged
    moved = SimpleNamespace(last_action=after.last_action.at[upper[3]].add(5.0), robot=robot)
    for group, same in (("lower_body", True), ("upper_body", False)):
        none = term_params(f"action_rate_{group}")
        a = REWARD_TERMS[f"action_rate_{group}"](consts, before, after, none)
        b = REWARD_TERMS[f"action_rate_{group}"](consts, before, moved, none)
        assert (float(a) == float(b)) is same


@pytest.mark.parametrize(
    "groups, match",
    [
        ((), "non-empty"),
        ((("a", ("track_3pt",)),), r"\['torque'\] are in no group"),
        ((("a", ("track_3pt",)), ("a", ("torque",))), "names group 'a' twice"),
        ((("a", ("track_3pt", "torque")), ("b", ("torque",))), "'torque' is in groups"),
        ((("a", ("track_3pt", "torque", "nope")),), r"lists \['nope'\]"),
    ],
)
def test_grouped_reward_config_rejects_bad_groups(groups: tuple, match: str) -> None:
    from mjx_async.envs.config import GroupedRewardConfig, RewardTerm

    terms = (RewardTerm("track_3pt", 1.0), RewardTerm("torque", -0.01))
    with pytest.raises(ConfigError, match=match):
        GroupedRewardConfig(terms=terms, groups=groups)


# ----------------------------------------------------------------------------- a small layout

#: A flat observation of 6 terms; history 2 steps of blocks (3, 1); 5 joints.
SEGMENTS = (("proprio", 4), ("history", 8), ("time", 1), ("plan", 6), ("base", 3), ("joints", 2))
JOINTS = ("j0", "j1", "j2", "j3", "j4")
LOWER = dc.ModuleSpec(
    joints=("j3", "j0"),
    obs_terms=("proprio", "history", "time", "base"),
    reward_group="lo",
    estimator=True,
)
UPPER = dc.ModuleSpec(
    joints=("j1", "j2", "j4"),
    obs_terms=("proprio", "history", "time", "plan", "joints"),
    reward_group="up",
)


def _cfg(**ppo_changes: Any) -> dc.DecoupledConfig:
    p = ppo.PPOConfig(
        num_envs=4,
        num_steps=2,
        num_minibatches=1,
        num_epochs=1,
        value_hidden=(8,),
        **ppo_changes,
    )
    arch = distill.StudentArch(
        encoder_hidden=(8,), latent_size=4, estimator_hidden=(8,), policy_hidden=(8,)
    )
    return dc.DecoupledConfig(ppo=p, student=arch, lower=LOWER, upper=UPPER)


def _networks(cfg: dc.DecoupledConfig) -> dc.DecoupledNetworks:
    return dc.networks_for(cfg, SEGMENTS, 2, (3, 1), JOINTS)


def _noisy(tree: Any, key: jax.Array, scale: float = 0.3) -> Any:
    leaves, treedef = jax.tree_util.tree_flatten(tree)
    keys = jax.random.split(key, len(leaves))
    noisy = [x + scale * jax.random.normal(k, x.shape) for x, k in zip(leaves, keys, strict=True)]
    return jax.tree_util.tree_unflatten(treedef, noisy)


def test_module_networks_select_their_terms_and_joints() -> None:
    networks = _networks(_cfg())
    lo, up = networks.lower, networks.upper
    assert lo.obs_segments == (
        ("proprio", 0, 4),
        ("history", 4, 12),
        ("time", 12, 13),
        ("base", 19, 22),
    )
    assert up.obs_segments == (
        ("proprio", 0, 4),
        ("history", 4, 12),
        ("time", 12, 13),
        ("plan", 13, 19),
        ("joints", 22, 24),
    )
    assert lo.joint_index == (0, 3) and up.joint_index == (1, 2, 4)
    assert lo.net.layout == distill.ObsLayout(4, 2, (3, 1), 1 + 3)
    assert up.net.layout == distill.ObsLayout(4, 2, (3, 1), 1 + 6 + 2)
    assert lo.net.student.estimate_size == 10 and up.net.student.estimate_size == 0
    assert lo.net.value.obs_size == 16 and up.net.value.obs_size == 21
    np.testing.assert_array_equal(lo.obs_index, [*range(13), 19, 20, 21])


def test_bad_module_specs_name_the_field() -> None:
    cfg = _cfg()
    with pytest.raises(ConfigError, match=r"DecoupledConfig.lower.obs_terms: \['time'\]"):
        dc.networks_for(cfg, SEGMENTS[:2] + SEGMENTS[3:], 2, (3, 1), JOINTS)
    with pytest.raises(
        ConfigError, match=r"driven by neither module \(.*\['j5'\]|\['j5'\] are driven"
    ):
        dc.networks_for(cfg, SEGMENTS, 2, (3, 1), (*JOINTS, "j5"))
    with pytest.raises(ConfigError, match="share"):
        dataclasses.replace(cfg, upper=dataclasses.replace(UPPER, joints=("j0", "j1")))
    with pytest.raises(ConfigError, match="both 'lo'"):
        dataclasses.replace(cfg, upper=dataclasses.replace(UPPER, reward_group="lo"))
    with pytest.raises(ConfigError, match="include 'history'"):
        dc.ModuleSpec(joints=("j0",), obs_terms=("proprio",), reward_group="x")


def test_default_modules_use_the_named_joint_groups() -> None:
    from mjx_async.robot import JOINT_NAMES, UPPER_BODY_JOINT_NAMES

    cfg = dc.decoupled_config()
    assert cfg.upper.joints == UPPER_BODY_JOINT_NAMES and len(cfg.lower.joints) == 12
    assert set(cfg.lower.joints) | set(cfg.upper.joints) == set(JOINT_NAMES)
    assert cfg.lower.estimator and not cfg.upper.estimator
    assert "guidance_base" in cfg.lower.obs_terms and "task_plan" not in cfg.lower.obs_terms
    assert {"task_plan", "task_error", "guidance_joints"} <= set(cfg.upper.obs_terms)
    from mjx_async.train.presets import config_from_json

    assert config_from_json(ckpt.config_to_json(cfg)) == cfg


# ----------------------------------------------------------------------------- assembly


@pytree_dataclass
class Saved:
    """What export reads of a Decoupled run's state (params and normaliser)."""

    params: dc.DecoupledParams
    normalizer: NormalizerState


def _export(tmp_path: Path, cfg: dc.DecoupledConfig, params: dc.DecoupledParams, norm) -> Any:
    from mjx_async.export import ExportMetadata, decoupled_policy_arrays
    from mjx_async.numpy_policy import NumpyPolicy

    path = ckpt.save_checkpoint(
        tmp_path / "run",
        Saved(params=params, normalizer=norm),
        iteration=1,
        env_steps=8,
        config={},
    )
    meta = ExportMetadata(
        joint_names=JOINTS,
        default_pose=np.arange(5, dtype=np.float32) * 0.1,
        action_scale=0.25,
        kp=np.arange(1, 6, dtype=np.float32),
        kd=1.0,
        obs_segments=SEGMENTS,
        control_dt_s=0.02,
        extra={"task": "student-decoupled", "env": "decoupled"},
    )
    parts = dc.export_parts(_networks(cfg))
    arrays = decoupled_policy_arrays(path, cfg, parts, meta)
    return NumpyPolicy.from_arrays(arrays), arrays


def test_action_assembly_by_hand_numpy_and_jax_agree(tmp_path: Path) -> None:
    """Policy MLPs with zero weights output their last biases: the lower module's 2 outputs
    land on j0 and j3, the upper module's 3 on j1, j2, j4."""
    cfg = _cfg()
    networks = _networks(cfg)
    params = dc.init_params(jax.random.PRNGKey(0), networks)

    def constant(p: distill.StudentActorCriticParams, bias: list[float]) -> Any:
        mean = list(p.student.policy.mean)
        last = mean[-1]
        mean[-1] = last.replace(w=jnp.zeros_like(last.w), b=jnp.asarray(bias, jnp.float32))
        policy = p.student.policy.replace(mean=tuple(mean))
        return p.replace(student=p.student.replace(policy=policy))

    fixed = params.replace(
        lower=constant(params.lower, [10.0, 13.0]), upper=constant(params.upper, [21.0, 22.0, 24.0])
    )
    obs = jax.random.normal(jax.random.PRNGKey(1), (3, 24))
    want = np.tile([10.0, 21.0, 22.0, 13.0, 24.0], (3, 1))
    np.testing.assert_array_equal(np.asarray(dc.decoupled_mean(networks, fixed, obs)), want)
    norm = normalizer_init(24)
    policy, _ = _export(tmp_path / "fixed", cfg, fixed, norm)
    np.testing.assert_array_equal(policy.action(np.asarray(obs)), want)
    np.testing.assert_array_equal(
        np.asarray(
            dc.assemble_actions(networks, [jnp.asarray([1.0, 2.0]), jnp.asarray([3.0, 4.0, 5.0])])
        ),
        [1.0, 3.0, 4.0, 2.0, 5.0],
    )

    # random networks and a fitted normaliser: the NumPy file acts as the JAX forward
    noisy = _noisy(params, jax.random.PRNGKey(2))
    raw = 2.0 * jax.random.normal(jax.random.PRNGKey(3), (16, 24)) + 1.0
    norm = normalizer_update(normalizer_init(24), raw)
    from mjx_async.train.normalizer import normalize

    x = normalize(norm, raw, clip=cfg.ppo.obs_clip)
    jax_action = np.asarray(dc.decoupled_mean(networks, noisy, x))
    policy, arrays = _export(tmp_path / "noisy", cfg, noisy, norm)
    assert policy.kind == "decoupled" and policy.obs_size == 24 and policy.action_size == 5
    assert [p.name for p in policy.parts] == ["lower", "upper"]
    np.testing.assert_array_equal(policy.parts[0].joint_index, [0, 3])
    assert policy.parts[0].policy.kind == "student"
    assert policy.parts[0].policy.student.estimate_size == 10
    assert policy.parts[1].policy.student.estimate_size == 0
    np.testing.assert_allclose(policy.action(np.asarray(raw)), jax_action, rtol=1e-5, atol=1e-5)
    traced = jax.jit(lambda o: policy.forward(o, xp=jnp).action)(raw)
    np.testing.assert_allclose(np.asarray(traced), jax_action, rtol=1e-5, atol=1e-5)
    np.testing.assert_array_equal(
        policy.log_std[[0, 3]], np.asarray(noisy.lower.student.policy.log_std)
    )
    doc = policy.obs_layout["decoupled"]
    assert [p["joints"] for p in doc["parts"]] == [["j0", "j3"], ["j1", "j2", "j4"]]

    # a file whose part disagrees with its top level, or leaves a joint free, is refused
    from mjx_async.numpy_policy import NumpyPolicy, PolicyFormatError

    bad = dict(arrays)
    bad["upper.kp"] = bad["upper.kp"] + 1.0
    with pytest.raises(PolicyFormatError, match="'kp' is not the top level's"):
        NumpyPolicy.from_arrays(bad)
    bad = dict(arrays)
    bad["part_upper_joint_index"] = np.asarray([1, 2, 3])
    with pytest.raises(PolicyFormatError, match="another part drives"):
        NumpyPolicy.from_arrays(bad)

    # a file written with the old timing key names (top level and parts) reads the same
    old_names = {"horizon": "planner_horizon", "tau_s": "waypoint_dt_s"}
    old = {}
    for key, value in arrays.items():
        prefix, dot, name = key.rpartition(".")
        old[f"{prefix}{dot}{old_names.get(name, name)}"] = value
    assert {"planner_horizon", "lower.waypoint_dt_s"} <= set(old) and "lower.tau_s" not in old
    read = NumpyPolicy.from_arrays(old)
    assert (read.horizon, read.tau_s) == (policy.horizon, policy.tau_s)
    for got, want in zip(read.parts, policy.parts, strict=True):
        assert (got.policy.horizon, got.policy.tau_s) == (want.policy.horizon, want.policy.tau_s)
    np.testing.assert_array_equal(read.action(np.asarray(raw)), policy.action(np.asarray(raw)))


# ----------------------------------------------------------------------------- the loss


def _minibatch(
    networks: dc.DecoupledNetworks, key: jax.Array, b: int = 12
) -> dc.DecoupledMinibatch:
    k = jax.random.split(key, 8)
    return dc.DecoupledMinibatch(
        obs=jax.random.normal(k[0], (b, 24)),
        action=jax.random.normal(k[1], (b, 5)),
        log_prob=-3.0 + jax.random.normal(k[2], (b, 2)),
        value=jax.random.normal(k[3], (b, 2)),
        advantage=jax.random.normal(k[4], (b, 2)),
        target=jax.random.normal(k[5], (b, 2)),
        teacher_action=jax.random.normal(k[6], (b, 5)),
        estimator_target=jax.random.normal(k[7], (b, 10)),
    )


def _log_prob_by_hand(mean: np.ndarray, log_std: np.ndarray, x: np.ndarray) -> np.ndarray:
    z = (x - mean) / np.exp(log_std)
    return np.sum(-0.5 * z * z - log_std - 0.5 * np.log(2 * np.pi), axis=-1)


def test_loss_is_the_sum_of_each_modules_clipped_surrogate_by_hand() -> None:
    cfg = dataclasses.replace(_cfg(normalize_advantages=False, clip_eps=0.2), rl_coef=1.0)
    cfg = dataclasses.replace(cfg, ppo=dataclasses.replace(cfg.ppo, vf_coef=0.0, ent_coef=0.0))
    networks = _networks(cfg)
    params = _noisy(dc.init_params(jax.random.PRNGKey(4), networks), jax.random.PRNGKey(5))
    mb = _minibatch(networks, jax.random.PRNGKey(6))
    total, parts = dc.decoupled_loss(cfg, networks, params, mb, 0.0, 0.0)
    want = 0.0
    for g, (name, m) in enumerate(networks.modules()):
        out = dc.module_forward(m, getattr(params, name).student, mb.obs)
        new = _log_prob_by_hand(
            np.asarray(out.mean),
            np.asarray(out.log_std),
            np.asarray(mb.action)[:, list(m.joint_index)],
        )
        ratio = np.exp(new - np.asarray(mb.log_prob[:, g]))
        adv = np.asarray(mb.advantage[:, g])
        surrogate = -np.mean(np.minimum(ratio * adv, np.clip(ratio, 0.8, 1.2) * adv))
        np.testing.assert_allclose(float(getattr(parts, name).policy_loss), surrogate, rtol=1e-5)
        want += surrogate
    np.testing.assert_allclose(float(total), want, rtol=1e-5)
    # the product policy's KL: from the summed log-ratios of both modules
    assert float(parts.approx_kl) > 0.0


def test_each_modules_loss_reaches_only_its_own_parameters() -> None:
    cfg = dataclasses.replace(_cfg(), lambda_act=1.0, lambda_se=1.0)
    networks = _networks(cfg)
    params = _noisy(dc.init_params(jax.random.PRNGKey(7), networks), jax.random.PRNGKey(8))
    mb = _minibatch(networks, jax.random.PRNGKey(9))

    def grads(which: str, batch: dc.DecoupledMinibatch) -> dc.DecoupledParams:
        return jax.grad(
            lambda p: getattr(dc.decoupled_loss(cfg, networks, p, batch, 1.0, 1.0)[1], which).loss
        )(params)

    def norm(tree: Any) -> float:
        return float(sum(jnp.sum(jnp.abs(x)) for x in jax.tree.leaves(tree)))

    g_lo, g_up = grads("lower", mb), grads("upper", mb)
    assert norm(g_lo.upper) == 0.0 and norm(g_lo.lower) > 0.0
    assert norm(g_up.lower) == 0.0 and norm(g_up.upper) > 0.0
    # the upper module's advantages, rewards' values and teacher joints do not move the lower
    other = mb.replace(
        advantage=mb.advantage.at[:, 1].multiply(-3.0),
        target=mb.target.at[:, 1].add(2.0),
        teacher_action=mb.teacher_action.at[:, [1, 2, 4]].add(1.0),
    )
    for a, b in zip(jax.tree.leaves(grads("lower", other)), jax.tree.leaves(g_lo), strict=True):
        np.testing.assert_array_equal(np.asarray(a), np.asarray(b))
    # the estimator head is the lower module's only
    assert len(params.upper.student.estimator) == 0 and len(params.lower.student.estimator) > 0


def test_gae_runs_on_each_modules_own_reward_and_value() -> None:
    cfg = _cfg()
    t, n = cfg.ppo.num_steps, cfg.ppo.num_envs
    k = jax.random.split(jax.random.PRNGKey(10), 4)
    batch = dc.DecoupledTransition(
        obs=jnp.zeros((t, n, 24)),
        raw_obs=jnp.zeros((t, n, 24)),
        action=jnp.zeros((t, n, 5)),
        log_prob=jnp.zeros((t, n, 2)),
        value=jax.random.normal(k[0], (t, n, 2)),
        reward=jax.random.normal(k[1], (t, n, 2)),
        terminated=jnp.zeros((t, n), bool).at[0, 1].set(True),
        truncated=jnp.zeros((t, n), bool),
        bootstrap_value=jax.random.normal(k[2], (t, n, 2)),
        teacher_action=jnp.zeros((t, n, 5)),
        estimator_target=jnp.zeros((t, n, 10)),
    )
    flat = dc.flat_minibatch(cfg, batch)
    p = cfg.ppo
    for g in range(2):
        adv, ret = ppo.gae(
            batch.reward[..., g],
            batch.value[..., g],
            batch.bootstrap_value[..., g],
            batch.terminated,
            batch.truncated,
            p.gamma,
            p.gae_lambda,
        )
        np.testing.assert_array_equal(np.asarray(flat.advantage[:, g]), np.asarray(adv).reshape(-1))
        np.testing.assert_array_equal(np.asarray(flat.target[:, g]), np.asarray(ret).reshape(-1))


# ----------------------------------------------------------------------------- end to end


@pytest.fixture(scope="module")
def tiny_motions(tmp_path_factory: pytest.TempPathFactory) -> Path:
    from mjx_async.motion.clip import save_clip
    from mjx_async.motion.procedural import generate_clip

    folder = tmp_path_factory.mktemp("decoupled_motions")
    save_clip(generate_clip("reach", 0, 1.0), folder / "reach_000.npz")
    save_clip(generate_clip("wave", 1, 1.0), folder / "wave_001.npz")
    return folder


def test_training_without_guidance_is_refused(tiny_motions: Path, tmp_path: Path, capsys) -> None:
    from mjx_async.cli import main

    run = tmp_path / "run"
    argv = ["train", "student-decoupled", "--preset", "quick", "--out", str(run)]
    argv += ["--motions", str(tiny_motions), "--teacher", str(POLICIES / "teacher.npz")]
    assert main(argv) == 2
    err = capsys.readouterr().err
    assert "pass --guidance DIR" in err and "--reference-guidance" in err
    assert not run.exists()


TINY = (
    "ppo.num_envs=2",
    "ppo.num_steps=4",
    "ppo.num_minibatches=1",
    "ppo.num_epochs=1",
    "ppo.num_iterations=2",
)


@pytest.mark.slow
def test_train_resume_export_and_eval_end_to_end(
    tiny_motions: Path, tmp_path: Path, capsys
) -> None:
    """The real decoupled env on two tiny clips with the committed teacher: 1 iteration,
    resume to 2 (bit for bit the straight run's), export one npz, load it with
    NumpyPolicy and run it (and the run folder) through eval's policy adapters."""
    from mjx_async.cli import TRAIN_RECORD, _build_env, main
    from mjx_async.envs.registry import get_config
    from mjx_async.eval.policies import load_policy_spec, npz_policy
    from mjx_async.numpy_policy import NumpyPolicy
    from mjx_async.robot import UPPER_BODY_JOINT_NAMES
    from mjx_async.train import runner

    sets = [a for s in TINY for a in ("--set", s)]
    base = ["train", "student-decoupled", "--preset", "quick", "--motions", str(tiny_motions)]
    base += ["--teacher", str(POLICIES / "teacher.npz"), "--reference-guidance", *sets]
    base += ["--checkpoint-every", "1"]
    run = tmp_path / "decoupled"
    assert main([*base, "--out", str(run), "--iterations", "1"]) == 0
    assert main([*base, "--out", str(run), "--resume"]) == 0
    straight = tmp_path / "straight"
    assert main([*base, "--out", str(straight)]) == 0
    record = json.loads((run / TRAIN_RECORD).read_text())
    assert record["task"] == "student-decoupled" and record["env_name"] == "decoupled"
    rows = runner.read_metrics_csv(run / runner.CSV_NAME)
    assert [int(r["iteration"]) for r in rows] == [1, 2]
    for r in rows:  # the modules' rewards sum to the env's reward
        np.testing.assert_allclose(r["reward_lower"] + r["reward_upper"], r["reward"], rtol=1e-5)
        lower_terms = sum(
            v
            for k, v in r.items()
            if k.startswith("reward/") and (k.endswith("_lower_body") or k == "reward/track_base")
        )
        np.testing.assert_allclose(r["reward_lower"], lower_terms, rtol=1e-4, atol=1e-6)
        assert r["update/lower/policy_loss"] == r["update/lower/policy_loss"]  # logged
        assert r["update/upper/estimator_loss"] == 0.0 and r["update/lower/estimator_loss"] > 0
    a, _ = ckpt.read_checkpoint(ckpt.latest_checkpoint(run))
    b, _ = ckpt.read_checkpoint(ckpt.latest_checkpoint(straight))
    for key in a:
        if key.startswith("params."):
            np.testing.assert_array_equal(a[key], b[key], err_msg=key)
    assert "params.lower.student.estimator[0].w" in a and "params.upper.value[0].w" in a
    assert not any(k.startswith("params.upper.student.estimator") for k in a)

    out = tmp_path / "decoupled.npz"
    assert main(["export", str(run), "--out", str(out)]) == 0
    policy = NumpyPolicy.load(out)
    assert policy.kind == "decoupled" and policy.action_size == 29
    assert policy.metadata["task"] == "student-decoupled"
    env = _build_env("decoupled", get_config("decoupled"), tiny_motions)
    assert policy.obs_size == env.observation_size
    lower, upper = policy.parts
    assert [policy.joint_names[i] for i in upper.joint_index] == list(UPPER_BODY_JOINT_NAMES)
    assert [policy.joint_names[i] for i in lower.joint_index] == list(dc.LOWER_BODY_JOINT_NAMES)
    np.testing.assert_array_equal(
        lower.policy.weights[0], a["params.lower.student.policy.mean[0].w"]
    )
    from mjx_async.deploy.policy import check_policy

    spec = check_policy(policy, tuple(policy.joint_names))  # the robot-side runner takes it
    assert spec.uses_guidance and spec.uses_time_index and spec.history_len == 25
    state = jax.jit(env.reset)(jax.random.PRNGKey(0))
    obs = np.asarray(state.obs)[None]
    want = policy.action(obs)
    assert want.shape == (1, 29) and np.all(np.isfinite(want))
    for forward in ("numpy", "jax"):
        act = npz_policy(out, forward=forward)
        assert act.kind == "decoupled" and act.env_name == "decoupled"
        np.testing.assert_allclose(
            np.asarray(act.bind(env)(jnp.asarray(obs))), want, rtol=1e-5, atol=1e-5
        )
    # a bare --policy of this kind fills table I's Decoupled row, not ASYNC-CA's
    from mjx_async.eval.suites import SUITES, select_policy

    rows = {r.label: r for r in SUITES["table1"].rows}
    assert rows["Decoupled"].env == "decoupled"
    assert select_policy(rows["Decoupled"], {}, act)[0] is act
    assert select_policy(rows["ASYNC-CA"], {}, act)[0] is None
    from_run = load_policy_spec(str(run))
    assert from_run.kind == "decoupled"
    np.testing.assert_allclose(
        np.asarray(from_run.bind(env)(jnp.asarray(obs))), want, rtol=1e-5, atol=1e-5
    )
