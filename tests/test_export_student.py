"""Student (distillation) policy export: NumPy parity with ``distill.student_forward`` for
both encoder kinds, the observation layout in the file, no-JAX import, bad files, and the
``mjx-async export`` command on a student run (env built, never compiled)."""

from __future__ import annotations

import dataclasses
import json
import shutil
import subprocess
import sys
from pathlib import Path

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from mjx_async.export import ExportError, ExportMetadata, export_student_policy
from mjx_async.numpy_policy import FORMAT_VERSION, NumpyPolicy, PolicyFormatError, load_policy
from mjx_async.pytree import pytree_dataclass
from mjx_async.train import checkpoint as ckpt
from mjx_async.train import distill, ppo
from mjx_async.train import networks as nets
from mjx_async.train.inference import make_inference_fn
from mjx_async.train.normalizer import (
    NormalizerState,
    normalize,
    normalizer_init,
    normalizer_update,
)

N_OBS = 96
LAYOUT = distill.ObsLayout(head_size=7, history_len=25, history_blocks=(10, 4), tail_size=9)
ACTIONS = 5
SEGMENTS = (("proprio", 7), ("history", 25 * 14), ("time_index", 1), ("task", 8))


@pytree_dataclass
class Saved:
    """What export reads of a ``DistillState`` (params and normalizer)."""

    params: distill.StudentActorCriticParams
    normalizer: NormalizerState


def _cfg(encoder: str, activation: str = "elu", normalize_obs: bool = True):
    arch = distill.StudentArch(
        encoder=encoder,
        encoder_hidden=(32,),
        conv_channels=(8, 6),
        conv_kernel=5,
        conv_stride=2,
        latent_size=12,
        estimator_hidden=(16,),
        policy_hidden=(32, 16),
        activation=activation,
    )
    cfg = distill.DistillConfig(ppo=ppo.PPOConfig(normalize_obs=normalize_obs), student=arch)
    net = distill.StudentNetworks(
        layout=LAYOUT,
        student=arch.network(LAYOUT, ACTIONS),
        value=nets.ValueConfig(LAYOUT.size, hidden=(8,)),
    )
    return cfg, net


def _metadata(**changes: object) -> ExportMetadata:
    base = ExportMetadata(
        joint_names=tuple(f"j{i}" for i in range(ACTIONS)),
        default_pose=np.linspace(-0.2, 0.2, ACTIONS),
        action_scale=0.25,
        kp=40.0,
        kd=1.0,
        obs_segments=SEGMENTS,
        control_dt_s=0.02,
        horizon=20,
        tau_s=0.05,
        extra={"env": "synthetic"},
        obs_descriptions={"history": "proprio [25, 10] then actions [25, 4]"},
        history_block_names=("proprio_history", "action_history"),
        estimate_segments=(("drift_pos", 3), ("drift_rot6d", 6), ("base_height_m", 1)),
    )
    return dataclasses.replace(base, **changes)


def _state(net: distill.StudentNetworks, seed: int = 0) -> tuple[Saved, np.ndarray]:
    """Random (non-trivial) student weights, a normaliser fitted to random observations
    (variance shrunk so that some features hit the clip), and ``[N_OBS, O]`` raw obs."""
    key = jax.random.PRNGKey(seed)
    k_init, k_noise, k_value, k_obs = jax.random.split(key, 4)
    student = nets.student_init(k_init, net.student)
    leaves, treedef = jax.tree_util.tree_flatten(student)
    keys = jax.random.split(k_noise, len(leaves))
    noisy = [x + 0.1 * jax.random.normal(k, x.shape) for x, k in zip(leaves, keys, strict=True)]
    student = jax.tree_util.tree_unflatten(treedef, noisy)
    params = distill.StudentActorCriticParams(
        student=student, value=nets.value_init(k_value, net.value)
    )
    offset = np.linspace(-2.0, 2.0, LAYOUT.size, dtype=np.float32)
    scale = np.linspace(0.1, 3.0, LAYOUT.size, dtype=np.float32)
    raw = offset + scale * np.asarray(jax.random.normal(k_obs, (N_OBS, LAYOUT.size)))
    norm = normalizer_update(normalizer_init(LAYOUT.size), jnp.asarray(raw))
    norm = norm.replace(m2=norm.m2 * 0.1)
    return Saved(params=params, normalizer=norm), raw.astype(np.float32)


def _jax_forward(
    cfg: distill.DistillConfig, net: distill.StudentNetworks, state: Saved, raw: np.ndarray
) -> nets.StudentOutput:
    obs = jnp.asarray(raw)
    if cfg.ppo.normalize_obs:  # as distill.rollout does (distill._observe)
        obs = normalize(state.normalizer, obs, clip=cfg.ppo.obs_clip)
    return distill.student_forward(net, state.params.student, obs)


@pytest.fixture(scope="module", params=["mlp", "conv"])
def exported(request: pytest.FixtureRequest, tmp_path_factory: pytest.TempPathFactory):
    cfg, net = _cfg(request.param)
    state, raw = _state(net)
    path = tmp_path_factory.mktemp(f"student_{request.param}") / "p.npz"
    export_student_policy(state, cfg, net, path, metadata=_metadata())
    return path, raw, _jax_forward(cfg, net, state, raw), request.param


@pytest.mark.parametrize("encoder", ["mlp", "conv"])
@pytest.mark.parametrize(("activation", "normalize_obs"), [("elu", True), ("tanh", False)])
def test_numpy_student_matches_jax(
    tmp_path: Path, encoder: str, activation: str, normalize_obs: bool
) -> None:
    cfg, net = _cfg(encoder, activation, normalize_obs)
    state, raw = _state(net, seed=3)
    want = _jax_forward(cfg, net, state, raw)
    assert np.std(np.asarray(want.mean)) > 0.1  # not a near-zero policy
    # the training-format forward is make_inference_fn's
    act = make_inference_fn(
        net,
        state.params.student,
        state.normalizer,
        normalize_obs=cfg.ppo.normalize_obs,
        obs_clip=cfg.ppo.obs_clip,
    )
    np.testing.assert_array_equal(np.asarray(act(jnp.asarray(raw))), np.asarray(want.mean))
    policy = load_policy(
        export_student_policy(state, cfg, net, tmp_path / "p.npz", metadata=_metadata())
    )
    assert policy.kind == "student" and policy.student.encoder_kind == encoder
    out = policy.forward(raw)
    assert out.action.shape == (N_OBS, ACTIONS) and out.action.dtype == np.float32
    # 1e-5 absolute; the inflated normalizer drives some outputs to |a| ~ 15, where
    # float32 summation order (XLA's threads vs NumPy's BLAS) alone differs by ~10 ulp,
    # hence the 1e-6 relative allowance on top (7e-7 seen).
    tol = {"atol": 1e-5, "rtol": 1e-6}
    np.testing.assert_allclose(out.action, want.mean, **tol)
    np.testing.assert_allclose(out.latent, want.latent, **tol)
    np.testing.assert_allclose(out.estimate, want.estimate, **tol)
    np.testing.assert_allclose(policy(raw[0]), want.mean[0], **tol)  # unbatched
    batched = policy.action(raw.reshape(4, N_OBS // 4, -1))  # any leading axes
    np.testing.assert_allclose(batched.reshape(N_OBS, -1), want.mean, **tol)
    if normalize_obs:
        assert np.any(np.abs(policy.normalize(raw)) == cfg.ppo.obs_clip)  # clip exercised
    # the same arithmetic traced with jax.numpy (eval --npz-forward jax), through eval's
    # adapter, inside jit: as close to the NumPy forward as two float32 sums can be
    from types import SimpleNamespace

    from mjx_async.eval.policies import npz_policy

    env = SimpleNamespace(observation_size=LAYOUT.size, action_size=ACTIONS)
    act = npz_policy(tmp_path / "p.npz", forward="jax").bind(env)
    traced = np.asarray(jax.jit(act)(jnp.asarray(raw)))
    assert traced.dtype == np.float32
    np.testing.assert_allclose(traced, out.action, **tol)
    with jax.default_matmul_precision("highest"):
        fwd = jax.jit(lambda o: (lambda r: (r.latent, r.estimate))(policy.forward(o, xp=jnp)))
        latent, estimate = fwd(jnp.asarray(raw))
    np.testing.assert_allclose(np.asarray(latent), out.latent, **tol)
    np.testing.assert_allclose(np.asarray(estimate), out.estimate, **tol)
    host = npz_policy(tmp_path / "p.npz").bind(env)  # the host callback: NumPy's own bits
    np.testing.assert_array_equal(np.asarray(jax.jit(host)(jnp.asarray(raw))), out.action)


def test_export_from_a_checkpoint_equals_export_from_the_state(tmp_path: Path) -> None:
    cfg, net = _cfg("conv")
    state, raw = _state(net)
    path = ckpt.save_checkpoint(tmp_path, state, iteration=2, env_steps=0, config={})
    a = export_student_policy(path, cfg, net, tmp_path / "a.npz", metadata=_metadata())
    b = export_student_policy(state, cfg, net, tmp_path / "b.npz", metadata=_metadata())
    with np.load(a) as da, np.load(b) as db:
        assert sorted(da.files) == sorted(db.files)
        for k in da.files:
            np.testing.assert_array_equal(da[k], db[k], err_msg=k)
    want = _jax_forward(cfg, net, state, raw).mean
    np.testing.assert_allclose(load_policy(a).action(raw), want, atol=1e-5, rtol=0)


def test_student_file_documents_the_observation_layout(exported) -> None:
    path, raw, _, encoder = exported
    p = NumpyPolicy.load(path)
    assert (p.format_version, p.obs_size, p.action_size) == (FORMAT_VERSION, LAYOUT.size, 5)
    lay = p.student.layout
    assert (lay.head_size, lay.history_len, lay.block_sizes, lay.tail_size) == (7, 25, (10, 4), 9)
    assert lay.block_names == ("proprio_history", "action_history")
    assert p.student.estimate_segments == (
        ("drift_pos", 3),
        ("drift_rot6d", 6),
        ("base_height_m", 1),
    )
    assert p.student.estimate_diagnostics_only is True
    assert p.student.latent_size == 12 and p.student.estimate_size == 10
    assert len(p.student.conv_weights) == (2 if encoder == "conv" else 0)
    # The NumPy split is distill.split_obs.
    cur, hist = lay.split(raw)
    want_cur, want_hist = distill.split_obs(LAYOUT, jnp.asarray(raw))
    np.testing.assert_array_equal(cur, want_cur)
    np.testing.assert_array_equal(hist, want_hist)
    doc = p.obs_layout
    segs = doc["segments"]
    assert [(s["name"], s["start"], s["stop"], s["part"]) for s in segs] == [
        ("proprio", 0, 7, "current_head"),
        ("history", 7, 357, "history"),
        ("time_index", 357, 358, "current_tail"),
        ("task", 358, 366, "current_tail"),
    ]
    assert segs[1]["description"].startswith("proprio [25, 10]")
    blocks = doc["history"]["blocks"]
    assert [(b["name"], b["start"], b["stop"], b["shape"]) for b in blocks] == [
        ("proprio_history", 7, 257, [25, 10]),
        ("action_history", 257, 357, [25, 4]),
    ]
    assert "oldest step first" in doc["history"]["order"]
    # A robot-side program assembles the flat observation segment by segment.
    parts = {
        n: raw[:, s["start"] : s["stop"]]
        for n, s in zip(("proprio", "history", "time_index", "task"), segs, strict=True)
    }
    np.testing.assert_array_equal(p.assemble_obs(parts), raw)
    with np.load(path, allow_pickle=False) as data:
        assert all(data[k].dtype != object for k in data.files)
        assert str(data["policy_kind"]) == "student"


def test_student_runner_does_not_import_jax(exported) -> None:
    path, raw, want, _ = exported
    obs_path = path.with_name("obs.npy")
    np.save(obs_path, raw)
    code = (
        "import sys, json, numpy as np\n"
        "from mjx_async.numpy_policy import load_policy\n"
        f"p = load_policy({str(path)!r})\n"
        f"out = p.forward(np.load({str(obs_path)!r}))\n"
        "bad = sorted(m for m in sys.modules if m.split('.')[0] in ('jax', 'jaxlib'))\n"
        "print(json.dumps({'bad': bad, 'action': out.action.tolist()}))\n"
    )
    out = subprocess.run(
        [sys.executable, "-c", code], capture_output=True, text=True, check=True, timeout=60
    )
    result = json.loads(out.stdout.strip().splitlines()[-1])
    assert result["bad"] == []
    np.testing.assert_allclose(np.array(result["action"]), want.mean, atol=1e-5, rtol=0)


# ----------------------------------------------------------------------------- bad files


def _rewrite(src: Path, dst: Path, drop: str | None = None, **changes: np.ndarray) -> Path:
    with np.load(src) as data:
        arrays = {k: data[k] for k in data.files if k != drop}
    arrays.update(changes)
    np.savez(dst, **arrays)
    return dst


def test_bad_student_files_give_clear_errors(exported, tmp_path: Path) -> None:
    path, _, _, encoder = exported
    cases: list[tuple[dict, str]] = [
        ({"drop": "encoder_0_w"}, r"missing key 'encoder_0_w'"),
        ({"drop": "obs_history_len"}, r"missing key 'obs_history_len' \(policy_kind 'student'\)"),
        ({"drop": "estimator_num_layers"}, r"missing key 'estimator_num_layers'"),
        (
            {"drop": "policy_kind"},
            rf"missing key 'policy_kind' \(format_version {FORMAT_VERSION}\)",
        ),
        ({"format_version": np.asarray(99)}, r"format_version 99, this runner reads 1, 2, 3"),
        ({"format_version": np.asarray(1)}, r"format_version 1 holds MLP policies only"),
        ({"policy_kind": np.asarray("rnn")}, r"policy_kind 'rnn'"),
        ({"encoder_kind": np.asarray("rnn")}, r"encoder_kind 'rnn'"),
        ({"obs_history_len": np.asarray(24)}, r"encoder layer 0: w has \d+ inputs, expected \d+"),
        ({"layer_0_w": np.zeros((30, 32), np.float32)}, r"layer 0: w has 30 inputs, expected 38"),
        ({"estimator_0_w": np.zeros((11, 16), np.float32)}, r"estimator layer 0: w has 11 inputs"),
        ({"estimate_segment_sizes": np.asarray([3, 6, 2])}, r"estimate segment sizes sum to 11"),
        ({"obs_mean": np.zeros(5, np.float32)}, r"'obs_mean' has shape \(5,\), expected \(366,\)"),
        (
            {"obs_segment_sizes": np.asarray([6, 351, 1, 8])},
            r"does not start and end on obs segment",
        ),
        ({"obs_history_block_sizes": np.asarray([10, 4, 1])}, r"obs_history_block_names \(2,\)"),
        ({"obs_layout_json": np.asarray("[1, 2]")}, r"obs_layout_json must be a JSON object"),
    ]
    if encoder == "conv":
        cases += [
            ({"drop": "conv_stride"}, r"missing key 'conv_stride'"),
            ({"drop": "conv_1_b"}, r"missing key 'conv_1_b' \(conv_num_layers=2\)"),
            (
                {"conv_0_w": np.zeros((5, 13, 8), np.float32)},
                r"conv 0: w has 13 input channels, expected 14",
            ),
            ({"conv_1_w": np.zeros((5, 8, 7), np.float32)}, r"conv 1: w .* and b \(6,\)"),
            ({"conv_num_layers": np.asarray(0)}, r"encoder_kind 'conv' with conv_num_layers=0"),
            ({"conv_stride": np.asarray(9)}, r"conv 1: kernel 5 leaves no time steps"),
        ]
    else:
        cases += [
            (
                {"encoder_0_w": np.zeros((349, 32), np.float32)},
                r"encoder layer 0: w has 349 inputs, expected 350",
            ),
            ({"conv_num_layers": np.asarray(1)}, r"encoder_kind 'mlp' with conv_num_layers=1"),
        ]
    for i, (change, msg) in enumerate(cases):
        change = dict(change)
        drop = change.pop("drop", None)
        bad = _rewrite(path, tmp_path / f"bad{i}.npz", drop=drop, **change)
        with pytest.raises(PolicyFormatError, match=msg):
            NumpyPolicy.load(bad)
    p = NumpyPolicy.load(path)
    with pytest.raises(PolicyFormatError, match=r"\[\.\.\., 366\]"):
        p.action(np.zeros((2, 365), np.float32))


def test_export_student_rejects_mismatches(tmp_path: Path) -> None:
    cfg, net = _cfg("conv")
    state, _ = _state(net)
    out = tmp_path / "p.npz"
    other = dataclasses.replace(net, student=dataclasses.replace(net.student, policy_hidden=(32,)))
    with pytest.raises(ExportError, match=r"policy has 3 layers, policy_hidden=\(32,\) implies 2"):
        export_student_policy(state, cfg, other, out, metadata=_metadata())
    mlp_cfg, mlp_net = _cfg("mlp")
    with pytest.raises(ExportError, match=r"2 conv layers, encoder='mlp'"):
        export_student_policy(state, mlp_cfg, mlp_net, out, metadata=_metadata())
    wide = dataclasses.replace(net, student=dataclasses.replace(net.student, conv_kernel=3))
    with pytest.raises(ExportError, match=r"conv layer 0: w has shape \(5, 14, 8\).*\(3, 14, 8\)"):
        export_student_policy(state, cfg, wide, out, metadata=_metadata())
    with pytest.raises(ExportError, match="obs_segments sizes"):
        export_student_policy(state, cfg, net, out, metadata=_metadata(obs_segments=(("x", 5),)))
    with pytest.raises(ExportError, match="history_block_names"):
        export_student_policy(state, cfg, net, out, metadata=_metadata(history_block_names=("a",)))
    with pytest.raises(ExportError, match="estimate_segments"):
        export_student_policy(
            state, cfg, net, out, metadata=_metadata(estimate_segments=(("e", 9),))
        )
    with pytest.raises(
        ExportError, match=r"needs a checkpoint path or a state with \.params\.student"
    ):
        export_student_policy(object(), cfg, net, out, metadata=_metadata())
    teacher_like = ckpt.save_checkpoint(
        tmp_path / "t", {"w": jnp.zeros(2)}, iteration=1, env_steps=0, config={}
    )
    with pytest.raises(ExportError, match=r"params\.student\.policy\.log_std' is missing"):
        export_student_policy(teacher_like, cfg, net, out, metadata=_metadata())
    assert not out.exists()  # nothing written on any failure


# ----------------------------------------------------------------------------- CLI


@pytest.mark.parametrize("encoder", ["conv"])
def test_cli_exports_a_student_run(tmp_path: Path, capsys, encoder: str) -> None:
    """A student run folder (checkpoint of initialised params + config + train record, no
    training and no MJX compile) exports through ``mjx-async export``; the NumPy actions
    equal ``student_forward`` on the env's full-size observation."""
    from mjx_async.cli import TRAIN_RECORD, _build_env, main
    from mjx_async.motion.clip import save_clip
    from mjx_async.motion.procedural import generate_clip
    from mjx_async.robot import load_g1
    from mjx_async.train import presets, runner

    motions = tmp_path / "motions"
    save_clip(generate_clip("reach", 0, 1.5), motions / "reach_000.npz")
    env_cfg = presets.env_config("student")
    env = _build_env("async3pt", env_cfg, motions)
    base = presets.preset("student", "quick")
    cfg = dataclasses.replace(base, student=dataclasses.replace(base.student, encoder=encoder))
    net = distill.network_config(cfg, env)
    key = jax.random.PRNGKey(5)
    student = nets.student_init(key, net.student)
    leaves, treedef = jax.tree_util.tree_flatten(student)
    keys = jax.random.split(jax.random.PRNGKey(6), len(leaves))
    noisy = [x + 0.05 * jax.random.normal(k, x.shape) for x, k in zip(leaves, keys, strict=True)]
    params = distill.StudentActorCriticParams(
        student=jax.tree_util.tree_unflatten(treedef, noisy),
        value=nets.value_init(key, net.value),
    )
    O = env.observation_size
    raw = np.asarray(jax.random.normal(jax.random.PRNGKey(7), (8, O)), np.float32)
    norm = normalizer_update(normalizer_init(O), jnp.asarray(raw))
    state = Saved(params=params, normalizer=norm)
    run = tmp_path / "student"
    config = runner.resolved_config(cfg, env, {"seed": 0})
    ckpt.save_checkpoint(run, state, iteration=4, env_steps=64, config=config)
    (run / TRAIN_RECORD).write_text(
        json.dumps({"task": "student", "env_name": "async3pt", "motions": str(motions)})
    )
    out = tmp_path / "student.npz"
    assert main(["export", str(run), "--out", str(out)]) == 0
    assert str(out) in capsys.readouterr().out
    policy = NumpyPolicy.load(out)
    assert policy.kind == "student" and policy.student.encoder_kind == encoder
    assert policy.obs_size == O and policy.action_size == 29
    assert [n for n, _ in policy.obs_segments] == list(env.obs_terms)
    assert policy.student.layout.block_sizes == (64, 29)
    assert policy.metadata["task"] == "student" and policy.metadata["iteration"] == 4
    assert policy.joint_names == tuple(load_g1().joint_names)
    doc = policy.obs_layout
    assert all("description" in s for s in doc["segments"])
    assert [b["name"] for b in doc["history"]["blocks"]] == ["proprio_history", "action_history"]
    obs = normalize(norm, jnp.asarray(raw), clip=cfg.ppo.obs_clip)
    want = distill.student_forward(net, params.student, obs).mean
    np.testing.assert_allclose(policy.action(raw), want, atol=1e-5, rtol=0)
    # export needs no training motions: the same export with the motion folder gone
    shutil.rmtree(motions)
    assert main(["export", str(run), "--out", str(tmp_path / "again.npz")]) == 0
    again = NumpyPolicy.load(tmp_path / "again.npz")
    assert again.obs_segments == policy.obs_segments and again.obs_size == O
    assert again.metadata == policy.metadata
    np.testing.assert_array_equal(again.action(raw), policy.action(raw))
    with pytest.raises(SystemExit):
        main(["export", "--help"])
    assert "student" in capsys.readouterr().out


def test_student_without_estimator_head_exports_and_matches_jax(tmp_path: Path) -> None:
    """The ASYNC-CA w.o. estimator student (``StudentArch.estimator = False``): no head
    parameters, the policy MLP takes ``[current, latent]``, the file has 0 estimator
    layers, and NumpyPolicy reproduces the JAX forward."""
    cfg, net = _cfg("mlp")
    arch = dataclasses.replace(cfg.student, estimator=False)
    cfg = dataclasses.replace(cfg, student=arch)
    net = dataclasses.replace(net, student=arch.network(LAYOUT, ACTIONS))
    assert net.student.estimate_size == 0
    assert net.student.policy.obs_size == LAYOUT.current_size + arch.latent_size
    state, raw = _state(net, seed=5)
    assert state.params.student.estimator == ()
    want = _jax_forward(cfg, net, state, raw)
    assert want.estimate.shape == (N_OBS, 0)
    path = export_student_policy(
        state, cfg, net, tmp_path / "p.npz", metadata=_metadata(estimate_segments=())
    )
    with np.load(path) as z:
        assert int(z["estimator_num_layers"]) == 0
        assert not [k for k in z.files if k.startswith("estimator_0")]
    policy = load_policy(path)
    assert policy.student.estimate_size == 0
    out = policy.forward(raw)
    assert out.estimate.shape == (N_OBS, 0)
    np.testing.assert_allclose(out.action, want.mean, atol=1e-5, rtol=1e-6)
    # The distillation loss has no L_se (zero) and stays finite.
    mb = distill.DistillMinibatch(
        obs=jnp.asarray(raw[:8]),
        action=jnp.zeros((8, ACTIONS)),
        log_prob=jnp.zeros(8),
        value=jnp.zeros(8),
        advantage=jnp.linspace(-1.0, 1.0, 8),
        target=jnp.zeros(8),
        teacher_action=jnp.ones((8, ACTIONS)),
        estimator_target=jnp.ones((8, distill.ESTIMATE_SIZE)),
    )
    total, parts = distill.distill_loss(cfg, net, state.params, mb, 1.0, 1.0)
    assert np.isfinite(float(total))
    assert float(parts.estimator_loss) == 0.0 and float(parts.action_loss) > 0.0


def test_the_sizing_env_of_an_async_ca_export_does_not_warn_about_guidance(caplog) -> None:
    """`export` sizes the observations on an env built without guidance; the warning that
    such an env stands in the motion's own base concerns rollouts, not an export."""
    import logging

    from mjx_async import cli
    from mjx_async.envs import guidance as guide_lib
    from mjx_async.envs.registry import get_config

    before = guide_lib._warned_reference
    with caplog.at_level(logging.WARNING, logger=guide_lib.__name__):
        env = cli._sizing_env("async_ca", get_config("async_ca"))
    assert env.guidance is None and env.uses_guidance
    assert not [r for r in caplog.records if "no MPC guidance given" in r.getMessage()]
    assert guide_lib._warned_reference == before  # a later env without guidance still warns
