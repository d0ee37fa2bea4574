"""Self-guided post-training (train/post.py): both self-guidance losses by hand, gradients
only into pi_1, the critic warm-up, exact resume on a synthetic env, loading pi_0 from
files (bad ones refused before anything is written), and one real `train post` run
(one MJX compile) with resume and export."""

from __future__ import annotations

import dataclasses
import json
import types
from pathlib import Path
from typing import Any

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from mjx_async.errors import ConfigError
from mjx_async.train import distill as ds
from mjx_async.train import networks as nets
from mjx_async.train import post, ppo, runner
from mjx_async.train.inference import make_inference_fn
from mjx_async.train.normalizer import normalize, normalizer_init, normalizer_update

POLICIES = Path(__file__).parents[1] / "docs/results/policies"
ACTION_SCALE = 0.25


@pytest.fixture(scope="module")
def g1():
    from mjx_async.robot import load_g1

    return load_g1()


def _fake_env(g1: Any) -> Any:
    """What ``guidance_fk`` reads of an env: the robot and the action scale / clip."""
    return types.SimpleNamespace(
        robot=g1, config=types.SimpleNamespace(action_scale=ACTION_SCALE, action_clip=100.0)
    )


def _joint(g1: Any, name: str) -> int:
    return tuple(g1.joint_names).index(name)


# ----------------------------------------------------------------------------- losses


def _knee_geometry(fk: post.GuidanceFK, g1: Any, body: str) -> float:
    """Squared distance of ``body``'s origin from the left knee's hinge axis at the default
    pose (from the FK of the default pose: the hinge anchor and axis in the world)."""
    from mjx_async import geometry as geo
    from mjx_async.motion.kinematics import forward_kinematics

    tree = fk.tree
    q = np.asarray(fk.qpos_base).copy()
    q[list(fk.joint_qpos_adr)] = np.asarray(g1.default_joint_pos_rad)
    pos, quat = forward_kinematics(tree, jnp.asarray(q))
    k = tree.body_names.index("left_knee_link")
    j = tree.joint_names.index("left_knee_joint")
    anchor = np.asarray(pos[k]) + np.asarray(geo.quat_rotate(quat[k], tree.joint_pos_b[j]))
    axis = np.asarray(geo.quat_rotate(quat[k], tree.joint_axis_b[j]))
    r = np.asarray(pos[tree.body_names.index(body)]) - anchor
    r_perp = r - np.dot(r, axis) * axis
    return float(np.dot(r_perp, r_perp))


def test_action_loss_by_hand_and_zero_when_equal() -> None:
    a0 = jnp.array([[0.0, 1.0, 2.0], [1.0, 1.0, 1.0]])
    a1 = a0 + jnp.array([[1.0, 0.0, 0.0], [0.0, 2.0, -1.0]])
    # (1) and (4 + 1): mean over the batch of the squared norms = (1 + 5) / 2
    assert float(ds.action_loss(a1, a0)) == pytest.approx(3.0)
    assert float(ds.action_loss(a0, a0)) == 0.0


def test_fk_loss_by_hand_for_a_knee_bend_and_the_lower_body_weight(g1: Any) -> None:
    """Bending the left knee by ``delta`` moves the ankle on a circle about the knee axis:
    ``||dp||^2 = 2 r^2 (1 - cos delta)`` with ``r`` its distance from the axis; the torso
    does not move. The loss is that times the ankle's weight."""
    delta = 0.3
    bodies = ("left_ankle_roll_link", "torso_link", "right_ankle_roll_link")
    a0 = jnp.zeros((1, 29))
    a1 = a0.at[0, _joint(g1, "left_knee_joint")].set(delta / ACTION_SCALE)
    r2 = None
    for w_lower in (1.0, 4.0):
        cfg = post.post_config(fk_bodies=bodies, fk_weights=(w_lower, 1.0, w_lower))
        fk = post.guidance_fk(cfg, _fake_env(g1))
        if r2 is None:
            r2 = _knee_geometry(fk, g1, "left_ankle_roll_link")
            assert 0.05 < r2**0.5 < 0.5  # the shank: tens of centimetres
        expected = w_lower * 2.0 * r2 * (1.0 - np.cos(delta))
        got = float(post.fk_loss(fk, a1, a0))
        assert got == pytest.approx(expected, rel=1e-4)
        assert float(post.fk_loss(fk, a0, a0)) == 0.0
        assert float(post.fk_loss(fk, a1, a1)) == 0.0
    # an upper-body-only loss does not see a knee bend
    cfg = post.post_config(fk_bodies=("torso_link",), fk_weights=(1.0,))
    fk = post.guidance_fk(cfg, _fake_env(g1))
    assert float(post.fk_loss(fk, a1, a0)) == pytest.approx(0.0, abs=1e-12)


def test_default_fk_weights_upweight_the_legs() -> None:
    cfg = post.PostConfig()
    w = dict(zip(cfg.fk_bodies, cfg.fk_weights, strict=True))
    assert all(w[b] == post.LOWER_BODY_WEIGHT for b in post.LOWER_BODIES)
    assert all(w[b] == 1.0 for b in post.UPPER_BODIES)
    assert post.LOWER_BODY_WEIGHT > 1.0


@pytest.mark.parametrize(
    "changes, match",
    [
        ({"lambda_fk": -1.0}, "lambda_fk"),
        ({"fk_weights": (1.0,)}, "one weight per fk_bodies"),
        ({"fk_bodies": ("pelvis", "pelvis"), "fk_weights": (1.0, 1.0)}, "distinct"),
        ({"critic_warmup_iterations": -1}, "critic_warmup_iterations"),
    ],
)
def test_bad_post_config_names_the_field(changes: dict, match: str) -> None:
    with pytest.raises(ConfigError, match=match):
        post.post_config(**changes)


def test_unknown_fk_body_is_refused(g1: Any) -> None:
    cfg = post.post_config(fk_bodies=("left_foot_link",), fk_weights=(1.0,))
    with pytest.raises(ConfigError, match="left_foot_link"):
        post.guidance_fk(cfg, _fake_env(g1))


# ----------------------------------------------------------------------------- synthetic env


def _synth_env(g1: Any):
    from test_train_distill import SynthEnv

    @dataclasses.dataclass(frozen=True)
    class Synth29(SynthEnv):
        """SynthEnv with the G1's 29 actions (ignored by its dynamics) and robot."""

        action_size = 29
        robot = g1
        config = types.SimpleNamespace(action_scale=ACTION_SCALE, action_clip=100.0)

    return Synth29()


def _synth_post_cfg(**changes: Any) -> post.PostConfig:
    base = post.PostConfig(
        ppo=ppo.PPOConfig(
            num_envs=4,
            num_steps=5,
            num_iterations=4,
            num_epochs=2,
            num_minibatches=2,
            learning_rate=3e-3,
            value_hidden=(16,),
            normalize_obs=True,
        ),
        student=ds.StudentArch(
            encoder_hidden=(16,), latent_size=8, estimator_hidden=(8,), policy_hidden=(16,)
        ),
        critic_warmup_iterations=2,
    )
    return dataclasses.replace(base, **changes)


def _frozen(cfg: post.PostConfig, env: Any) -> post.FrozenPolicy:
    net = ds.network_config(cfg, env)
    return post.FrozenPolicy(
        params=nets.student_init(jax.random.PRNGKey(3), net.student),
        normalizer=normalizer_init(env.observation_size),
        value=None,
        config=net,
        source="synthetic pi_0",
    )


def _bytes(tree: Any) -> list[bytes]:
    return [np.asarray(x).tobytes() for x in jax.tree_util.tree_leaves(jax.device_get(tree))]


def _post_minibatch(b: int = 6) -> post.PostMinibatch:
    k = jax.random.split(jax.random.PRNGKey(5), 8)
    return post.PostMinibatch(
        base=ds.DistillMinibatch(
            obs=jax.random.normal(k[0], (b, 17)),
            action=jax.random.normal(k[1], (b, 29)),
            log_prob=jax.random.normal(k[2], (b,)) - 30.0,
            value=jax.random.normal(k[3], (b,)),
            advantage=jax.random.normal(k[4], (b,)),
            target=jax.random.normal(k[5], (b,)),
            teacher_action=jnp.zeros((b, 29)),
            estimator_target=jax.random.normal(k[6], (b, 10)),
        ),
        raw_obs=jax.random.normal(k[7], (b, 17)),
    )


def test_gradients_flow_only_into_pi_1_and_the_gate_freezes_the_actor(g1: Any) -> None:
    env = _synth_env(g1)
    cfg = _synth_post_cfg()
    frozen = _frozen(cfg, env)
    net = ds.network_config(cfg, env)
    fk = post.guidance_fk(cfg, env)
    mb = _post_minibatch()
    # pi_1 != pi_0 so that both self-guidance terms have a gradient
    student = nets.student_init(jax.random.PRNGKey(9), net.student)
    params = ds.StudentActorCriticParams(
        student=student, value=nets.value_init(jax.random.PRNGKey(1), net.value)
    )

    def loss(p: Any, f: post.FrozenPolicy, gate: float) -> jax.Array:
        return post.post_loss(cfg, net, fk, f, p, mb, 1.0, 1.0, gate)[0]

    g_params, g_frozen = jax.grad(loss, argnums=(0, 1))(params, frozen, 1.0)
    assert all(float(jnp.max(jnp.abs(x))) == 0.0 for x in jax.tree_util.tree_leaves(g_frozen))
    assert any(float(jnp.max(jnp.abs(x))) > 0.0 for x in jax.tree_util.tree_leaves(g_params))
    _, parts = post.post_loss(cfg, net, fk, frozen, params, mb, 1.0, 1.0, 1.0)
    assert float(parts.action_loss) > 0.0 and float(parts.fk_loss) > 0.0
    # with the same parameters (pi_1 = pi_0) and the same observation both losses are 0
    same_mb = mb.replace(base=mb.base.replace(obs=mb.raw_obs))
    same = params.replace(student=frozen.params)
    _, parts = post.post_loss(cfg, net, fk, frozen, same, same_mb, 1.0, 1.0, 1.0)
    assert float(parts.action_loss) == 0.0 and float(parts.fk_loss) == 0.0
    # the gate is recorded, not in the loss: update() gates the actor's step instead
    g_warm = jax.grad(loss)(params, frozen, 0.0)
    assert _bytes(g_warm) == _bytes(g_params)


def test_the_critic_warm_up_holds_the_actor_still_while_its_moments_follow_its_gradient(
    g1: Any,
) -> None:
    env = _synth_env(g1)
    cfg = _synth_post_cfg(critic_warmup_iterations=1)
    frozen = _frozen(cfg, env)
    fk = post.guidance_fk(cfg, env)
    state = post.init(cfg, env, frozen, jax.random.PRNGKey(0))
    state, batch, _ = post.rollout(cfg, env, frozen, state)
    warm, _ = post.update(cfg, env, frozen, fk, state, batch)  # iteration 0: warm-up
    assert _bytes(warm.params.student) == _bytes(state.params.student)
    assert _bytes(warm.params.value) != _bytes(state.params.value)
    # Adam's moments of the held actor are those of its real gradient, not zeros
    moments = jax.tree_util.tree_leaves(warm.opt_state.mu.student)
    assert any(float(jnp.max(jnp.abs(m))) > 0.0 for m in moments)
    acting, _ = post.update(cfg, env, frozen, fk, state.replace(iteration=1), batch)
    assert _bytes(acting.params.student) != _bytes(state.params.student)


def test_pi_0_acts_through_make_inference_fn(g1: Any) -> None:
    """``frozen_action`` is ``inference.make_inference_fn`` of pi_0's student and frozen
    normaliser, bit for bit, normalising or not."""
    env = _synth_env(g1)
    frozen = _frozen(_synth_post_cfg(), env)
    raw = 3.0 * jax.random.normal(jax.random.PRNGKey(4), (7, 17)) + 1.0
    frozen = frozen.replace(normalizer=normalizer_update(frozen.normalizer, raw))
    for normalize_obs in (True, False):
        f = frozen.replace(normalize_obs=normalize_obs, obs_clip=2.0)
        act = make_inference_fn(
            f.config, f.params, f.normalizer, normalize_obs=normalize_obs, obs_clip=2.0
        )
        np.testing.assert_array_equal(np.asarray(post.frozen_action(f, raw)), np.asarray(act(raw)))


def test_post_loss_and_its_gradient_are_the_hand_composed_ones_bitwise(g1: Any) -> None:
    """``post_loss`` (built on ``distill.loss_parts`` and ``ppo.loss_parts``) and its
    gradient equal, bit for bit, the module docstring's loss composed here from the pure
    pieces (PPO's clipped surrogate, value loss and entropy, ``L_act``, ``L_fk``, ``L_se``),
    with the mean's uses in this order: ``L_act``, ``L_fk``, the log-probability."""
    env = _synth_env(g1)
    cfg = _synth_post_cfg(rl_coef=0.8, lambda_fk=0.6)
    cfg = dataclasses.replace(cfg, ppo=dataclasses.replace(cfg.ppo, ent_coef=0.01, vf_coef=0.3))
    frozen = _frozen(cfg, env)
    raw = jax.random.normal(jax.random.PRNGKey(8), (20, 17)) * 2.0 + 1.0
    frozen = frozen.replace(normalizer=normalizer_update(frozen.normalizer, raw))
    net = ds.network_config(cfg, env)
    fk = post.guidance_fk(cfg, env)
    mb = _post_minibatch()
    params = ds.StudentActorCriticParams(
        student=nets.student_init(jax.random.PRNGKey(9), net.student),
        value=nets.value_init(jax.random.PRNGKey(1), net.value),
    )
    p = cfg.ppo
    lam_act, lam_se, gate = 0.7, 0.3, 1.0

    def by_hand(prm: Any) -> jax.Array:
        b = mb.base
        out = ds.student_forward(net, prm.student, b.obs)
        x0 = normalize(frozen.normalizer, mb.raw_obs, clip=frozen.obs_clip)
        a0 = jax.lax.stop_gradient(ds.student_forward(frozen.config, frozen.params, x0).mean)
        act = ds.action_loss(out.mean, a0)
        fkl = post.fk_loss(fk, out.mean, a0)
        log_prob = nets.gaussian_log_prob(out.mean, out.log_std, b.action)
        adv = (b.advantage - jnp.mean(b.advantage)) / (jnp.std(b.advantage) + 1e-8)
        pg, _ = ppo.policy_loss(log_prob, b.log_prob, adv, p.clip_eps)
        values = nets.value_apply(net.value, prm.value, b.obs)
        vl = ppo.value_loss(values, b.value, b.target, p.value_clip_eps)
        ent = ppo.entropy_bonus(out.log_std)
        se = ds.estimator_loss(
            out.estimate,
            b.estimator_target,
            cfg.frame_pos_weight,
            cfg.frame_rot_weight,
            cfg.height_weight,
        )
        actor = (
            cfg.rl_coef * (pg - p.ent_coef * ent)
            + lam_act * act
            + cfg.lambda_fk * fkl
            + lam_se * se.total
        )
        return actor + p.vf_coef * vl

    def loss(prm: Any) -> jax.Array:
        return post.post_loss(cfg, net, fk, frozen, prm, mb, lam_act, lam_se, gate)[0]

    want, g_want = jax.value_and_grad(by_hand)(params)
    got, g_got = jax.value_and_grad(loss)(params)
    assert _bytes(got) == _bytes(want)
    assert _bytes(g_got) == _bytes(g_want)


def test_post_run_warms_the_critic_then_fine_tunes_and_resumes_exactly(
    g1: Any, tmp_path: Path
) -> None:
    env = _synth_env(g1)
    cfg = _synth_post_cfg()
    frozen = _frozen(cfg, env)
    before = _bytes(frozen)
    kw: dict[str, Any] = dict(
        teacher=frozen,
        progress=False,
        checkpoint_every=1,
        keep_last=4,
        tensorboard=False,
        plots=False,
    )
    kw["checkpoint_env_state"] = True
    straight = runner.run_training(cfg, env, tmp_path / "a", **kw)
    assert isinstance(straight.state, ds.DistillState) and int(straight.state.iteration) == 4
    assert _bytes(frozen) == before  # pi_0 untouched (not donated, never updated)
    rows = straight.history
    assert [r["actor_gate"] for r in rows] == [0.0, 0.0, 1.0, 1.0]
    assert all(np.isfinite(r["fk_loss"]) and np.isfinite(r["action_loss"]) for r in rows)
    from mjx_async.train import checkpoint as ckpt

    def student_of(i: int) -> list[np.ndarray]:
        arrays, _ = ckpt.read_checkpoint(ckpt.checkpoint_path(tmp_path / "a", i))
        return [arrays[k] for k in sorted(arrays) if k.startswith("params.student.")]

    pi0 = _bytes(frozen.params)
    # the keys sort as the leaves do not; compare as sets of byte strings
    assert sorted(a.tobytes() for a in student_of(2)) == sorted(pi0)  # critic-only so far
    assert sorted(a.tobytes() for a in student_of(4)) != sorted(pi0)  # then fine-tuned
    config = json.loads((tmp_path / "a" / runner.CONFIG_NAME).read_text())
    assert config["distill"]["__class__"].endswith("post.PostConfig")
    assert config["distill"]["critic_warmup_iterations"] == 2
    runner.run_training(cfg, env, tmp_path / "b", num_iterations=3, **kw)
    resumed = runner.run_training(cfg, env, tmp_path / "b", resume=True, **kw)
    assert _bytes(resumed.state.params) == _bytes(straight.state.params)
    assert _bytes(resumed.state.opt_state) == _bytes(straight.state.opt_state)
    with pytest.raises(ConfigError, match=r"distill\.lambda_fk"):
        runner.run_training(
            dataclasses.replace(cfg, lambda_fk=0.5), env, tmp_path / "b", resume=True, **kw
        )


# ----------------------------------------------------------------------------- files


@pytest.fixture(scope="module")
def tiny_motions(tmp_path_factory: pytest.TempPathFactory) -> Path:
    from mjx_async.motion.clip import save_clip
    from mjx_async.motion.procedural import generate_clip

    folder = tmp_path_factory.mktemp("post_motions")
    save_clip(generate_clip("reach", 0, 1.0), folder / "reach_000.npz")
    save_clip(generate_clip("wave", 1, 1.0), folder / "wave_001.npz")
    return folder


@pytest.fixture(scope="module")
def envs(tiny_motions: Path) -> dict[str, Any]:
    """The async3pt and async_ca envs on the tiny clips (built, not compiled)."""
    from mjx_async.cli import _build_env
    from mjx_async.envs.registry import get_config

    return {
        name: _build_env(name, get_config(name), tiny_motions) for name in ("async3pt", "async_ca")
    }


def test_a_student_export_loads_as_pi_0_acting_as_its_numpy_policy(envs: dict) -> None:
    from mjx_async.numpy_policy import NumpyPolicy

    path = POLICIES / "student.npz"
    frozen, arch = post.load_pretrained(path, envs["async3pt"])
    assert frozen.value is None and arch.policy_hidden == (512, 256, 128)
    policy = NumpyPolicy.load(path)
    obs = np.random.default_rng(0).normal(size=(5, policy.obs_size)).astype(np.float32)
    np.testing.assert_allclose(
        np.asarray(post.frozen_action(frozen, jnp.asarray(obs))),
        policy.action(obs),
        rtol=2e-4,
        atol=2e-4,
    )


def test_bad_from_files_are_refused_naming_the_file_and_the_mismatch(
    envs: dict, tmp_path: Path
) -> None:
    student, teacher = POLICIES / "student.npz", POLICIES / "teacher.npz"
    with pytest.raises(ConfigError, match=r"student\.npz.*observation layout.*async_ca|async"):
        post.load_pretrained(student, envs["async_ca"])
    with pytest.raises(ConfigError, match=r"teacher\.npz: a 'mlp' export is not a student"):
        post.load_pretrained(teacher, envs["async3pt"])
    junk = tmp_path / "junk.npz"
    junk.write_bytes(b"not a policy")
    with pytest.raises(ConfigError, match=r"junk\.npz: not a student export nor a checkpoint"):
        post.load_pretrained(junk, envs["async3pt"])
    with pytest.raises(ConfigError, match="no such file"):
        post.load_pretrained(tmp_path / "missing", envs["async3pt"])
    with pytest.raises(ConfigError, match="no checkpoint"):
        post.load_pretrained(tmp_path, envs["async3pt"])


def test_train_post_cli_refuses_bad_input_before_writing(
    tiny_motions: Path, tmp_path: Path, capsys
) -> None:
    from mjx_async.cli import main

    out = tmp_path / "run"
    base = ["train", "post", "--preset", "quick", "--out", str(out)]
    teacher = str(POLICIES / "teacher.npz")
    assert main([*base, "--from", teacher, "--motions", str(tiny_motions)]) == 2
    assert "is not a student" in capsys.readouterr().err
    assert main([*base, "--motions", str(tiny_motions)]) == 2
    assert "needs --from" in capsys.readouterr().err
    student = str(POLICIES / "student.npz")
    assert main([*base, "--from", student]) == 2
    assert "needs --motions" in capsys.readouterr().err
    argv = [*base, "--from", student, "--motions", str(tiny_motions), "--guidance", str(tmp_path)]
    assert main(argv) == 2
    assert "guidance" in capsys.readouterr().err
    argv = ["train", "teacher", "--preset", "quick", "--out", str(out), "--from", student]
    assert main(argv) == 2
    assert "takes no --from" in capsys.readouterr().err  # a student task warm-starts
    assert not out.exists()


def test_an_async_ca_student_without_guidance_is_refused(
    tiny_motions: Path, tmp_path: Path, capsys
) -> None:
    """A student whose env reads MPC guidance (its export's metadata says async_ca) is not
    post-trained on the clips' own base and joints unless --reference-guidance asks."""
    from mjx_async.cli import main

    with np.load(POLICIES / "student.npz") as z:
        arrays = {k: z[k] for k in z.files}
    meta = json.loads(str(arrays["metadata_json"]))
    arrays["metadata_json"] = np.asarray(json.dumps({**meta, "env": "async_ca"}))
    ca = tmp_path / "ca_student.npz"
    np.savez(ca, **arrays)
    out = tmp_path / "run"
    argv = ["train", "post", "--from", str(ca), "--motions", str(tiny_motions)]
    assert main([*argv, "--preset", "quick", "--out", str(out)]) == 2
    err = capsys.readouterr().err
    assert "pass --guidance DIR" in err and "--reference-guidance" in err
    # with --reference-guidance the env is built and pi_0 is checked against it: the
    # ASYNC-3PT weights do not fit the async_ca observation, named with the file
    argv += ["--reference-guidance", "--preset", "quick", "--out", str(out)]
    assert main(argv) == 2
    err = capsys.readouterr().err
    assert "ca_student.npz" in err and "observation layout" in err
    assert not out.exists()


TINY = (
    "ppo.num_envs=2",
    "ppo.num_steps=4",
    "ppo.num_minibatches=1",
    "ppo.num_epochs=1",
    "ppo.num_iterations=3",
    "critic_warmup_iterations=1",
)


def test_train_post_end_to_end_resume_and_export(tiny_motions: Path, tmp_path: Path) -> None:
    """The real async3pt env from the committed ASYNC-3PT export: 2 iterations, resume to
    3, export; the exported student is pi_1 and NumpyPolicy runs it."""
    from mjx_async.cli import TRAIN_RECORD, main
    from mjx_async.numpy_policy import NumpyPolicy
    from mjx_async.train import checkpoint as ckpt

    run = tmp_path / "post"
    student = POLICIES / "student.npz"
    sets = [a for s in TINY for a in ("--set", s)]
    argv = ["train", "post", "--from", str(student), "--motions", str(tiny_motions)]
    argv += ["--preset", "quick", "--out", str(run), "--checkpoint-every", "1", *sets]
    assert main([*argv, "--iterations", "2"]) == 0
    record = json.loads((run / TRAIN_RECORD).read_text())
    assert record["task"] == "post" and record["env_name"] == "async3pt"
    # the student's env, ended by falls alone (post.POST_TERMINATIONS)
    terms = json.loads((run / runner.CONFIG_NAME).read_text())["env"]["termination"]["terms"]
    assert terms == ["fallen", "tilt", "nan_state"]
    assert main([*argv, "--resume"]) == 0
    rows = runner.read_metrics_csv(run / runner.CSV_NAME)
    assert [int(r["iteration"]) for r in rows] == [1, 2, 3]
    assert [r["actor_gate"] for r in rows] == [0.0, 1.0, 1.0]
    out = tmp_path / "post.npz"
    assert main(["export", str(run), "--out", str(out)]) == 0
    policy = NumpyPolicy.load(out)
    assert policy.kind == "student" and policy.metadata["task"] == "post"
    stored, _ = ckpt.read_checkpoint(ckpt.latest_checkpoint(run))
    np.testing.assert_array_equal(policy.weights[0], stored["params.student.policy.mean[0].w"])
    # critic-only first iteration: pi_1 was still pi_0 at iteration 1
    first, _ = ckpt.read_checkpoint(ckpt.checkpoint_path(run, 1))
    np.testing.assert_array_equal(
        first["params.student.policy.mean[0].w"], NumpyPolicy.load(student).weights[0]
    )
    action = policy.action(np.zeros(policy.obs_size, np.float32))
    assert action.shape == (29,) and np.all(np.isfinite(action))


def test_post_from_a_post_trained_policy_guides_toward_its_prior(
    tiny_motions: Path, tmp_path: Path, capsys
) -> None:
    """``train post --from POST --prior PI_0``: pi_1 starts at POST's weights while
    self-guidance compares it with PI_0 (L_act > 0 from the first iteration, where a run
    without --prior has pi_1 = pi_0 and L_act = 0); the record names the prior and a
    resume that gives another one is refused."""
    from mjx_async.cli import TRAIN_RECORD, main
    from mjx_async.train import checkpoint as ckpt

    student = POLICIES / "student.npz"
    with np.load(student) as z:
        arrays = {k: z[k] for k in z.files}
    arrays["layer_3_b"] = arrays["layer_3_b"] + np.float32(0.05)  # another policy
    moved = tmp_path / "student_post.npz"
    np.savez(moved, **arrays)
    sets = [a for s in TINY for a in ("--set", s)]
    base = ["train", "post", "--motions", str(tiny_motions), "--preset", "quick", *sets]
    base += ["--checkpoint-every", "1", "--iterations", "1"]
    run = tmp_path / "cont"
    argv = [*base, "--from", str(moved), "--prior", str(student), "--out", str(run)]
    assert main(argv) == 0
    first, _ = ckpt.read_checkpoint(ckpt.checkpoint_path(run, 1))
    np.testing.assert_array_equal(first["params.student.policy.mean[3].b"], arrays["layer_3_b"])
    record = json.loads((run / TRAIN_RECORD).read_text())
    assert record["prior"] == str(student.resolve()) and "--prior" in record["prior_source"]
    assert record["from"] == str(moved.resolve())
    plain = tmp_path / "plain"
    assert main([*base, "--from", str(moved), "--out", str(plain)]) == 0
    mse = [
        float(runner.read_metrics_csv(r / runner.CSV_NAME)[0]["action_mse"]) for r in (run, plain)
    ]
    assert mse[0] > 1e-4 and mse[1] == 0.0
    # a resume toward another prior (or none) is refused before it trains
    resume = [*base[:-2], "--iterations", "2", "--resume", "--from", str(moved), "--out", str(run)]
    assert main(resume) == 2
    assert "self-guides toward --prior" in capsys.readouterr().err
    assert main([*resume, "--prior", str(moved)]) == 2
    assert len(runner.read_metrics_csv(run / runner.CSV_NAME)) == 1
    # bad priors are named as --prior
    teacher = str(POLICIES / "teacher.npz")
    out = tmp_path / "bad"
    assert main([*base, "--from", str(moved), "--prior", teacher, "--out", str(out)]) == 2
    assert "--prior" in (err := capsys.readouterr().err) and "is not a student" in err
    argv = ["train", "student", "--preset", "quick", "--out", str(out), "--prior", str(student)]
    assert main(argv) == 2
    assert "takes no --prior" in capsys.readouterr().err
    assert not out.exists()


# ----------------------------------------------------------------------------- warm start


def test_a_student_run_warm_started_from_a_student_starts_at_its_parameters(
    g1: Any, tmp_path: Path
) -> None:
    """``RunOptions.warm_start``: a fresh distillation run begins at the pretrained
    student's networks and normaliser (fresh Adam moments), trains on from there, and a
    resume ignores the warm start (its checkpoint holds the state)."""
    env = _synth_env(g1)
    cfg = _synth_post_cfg()
    dcfg = ds.DistillConfig(ppo=cfg.ppo, student=cfg.student)
    frozen = _frozen(cfg, env)
    state = post.warm_state(ds.init(dcfg, env, None, jax.random.PRNGKey(0)), frozen)
    assert _bytes(state.params.student) == _bytes(frozen.params)
    assert _bytes(state.normalizer) == _bytes(frozen.normalizer)
    assert all(not np.any(np.asarray(m)) for m in jax.tree_util.tree_leaves(state.opt_state.mu))
    kw: dict[str, Any] = dict(
        teacher=ds.random_teacher(jax.random.PRNGKey(7), 18, 29, hidden=(16,), mean_scale=1.0),
        progress=False,
        checkpoint_every=1,
        tensorboard=False,
        plots=False,
        warm_start=frozen,
    )
    run = runner.run_training(dcfg, env, tmp_path / "w", num_iterations=1, **kw)
    cold = runner.run_training(
        dcfg, env, tmp_path / "c", num_iterations=1, **{**kw, "warm_start": None}
    )
    assert _bytes(run.state.params.student) != _bytes(cold.state.params.student)
    resumed = runner.run_training(dcfg, env, tmp_path / "w", resume=True, num_iterations=2, **kw)
    assert int(resumed.state.iteration) == 2


def test_train_from_is_for_student_tasks_with_the_same_architecture(
    tiny_motions: Path, tmp_path: Path, capsys
) -> None:
    from mjx_async.cli import main

    teacher = str(POLICIES / "teacher.npz")
    common = ["--preset", "quick", "--motions", str(tiny_motions), "--out", str(tmp_path / "r")]
    argv = ["train", "teacher", *common, "--from", str(POLICIES / "student.npz")]
    assert main(argv) == 2
    assert "takes no --from" in capsys.readouterr().err
    argv = ["train", "student", *common, "--teacher", teacher, "--from", teacher]
    assert main(argv) == 2
    assert "not a student" in capsys.readouterr().err
    # the committed student has the paper preset's architecture, not the quick one's
    argv = ["train", "student", *common, "--teacher", teacher]
    assert main([*argv, "--from", str(POLICIES / "student.npz")]) == 2
    assert "architecture differs" in capsys.readouterr().err
    assert not (tmp_path / "r").exists()


def test_the_progress_bar_names_the_kind_of_run() -> None:
    """A post-training run's progress bar says ``post`` (not ``distill``, the config it
    extends), a student ``distill``, a teacher ``ppo``."""
    arch = ds.StudentArch()
    assert runner._progress_label(post.preset("quick", arch)) == "post"
    assert runner._progress_label(ds.DistillConfig()) == "distill"
    assert runner._progress_label(ppo.PPOConfig()) == "ppo"


def test_the_post_env_ends_episodes_on_falls_only() -> None:
    from mjx_async.envs.registry import get_config

    for name in ("async3pt", "async_ca"):
        student = get_config(name)
        assert {"ee_height", "anchor_xy", "anchor_height"} <= set(student.termination.terms)
        cfg = post.post_env_config(student)
        assert cfg.termination.terms == ("fallen", "tilt", "nan_state")
        # the thresholds and everything else stay the student's
        assert cfg.termination.fall_height_m == student.termination.fall_height_m == 0.35
        assert cfg.reward == student.reward and cfg.planner == student.planner


def test_the_paper_preset_post_trains_at_a_small_step() -> None:
    """lr 3e-5: at 1e-4 a falls-only ASYNC-CA run clipped a fifth of its samples an
    iteration and blew up (docs/results/checkpoints/ca_post_sg_fall)."""
    cfg = post.preset("paper", ds.StudentArch())
    assert cfg.ppo.learning_rate == 3e-5
    assert (cfg.ppo.num_envs, cfg.ppo.num_steps, cfg.ppo.num_iterations) == (4096, 24, 300)
    assert cfg.critic_warmup_iterations == 30
    assert post.preset("quick", ds.StudentArch()).ppo.learning_rate == 1e-4
