"""Policy export to npz and the NumPy-only runner: JAX parity, no-JAX import, bad files."""

from __future__ import annotations

import dataclasses
import inspect
import json
import subprocess
import sys
from pathlib import Path

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from mjx_async import numpy_policy
from mjx_async.export import NORMALIZER_EPS, ExportError, ExportMetadata, export_policy
from mjx_async.numpy_policy import FORMAT_VERSION, NumpyPolicy, PolicyFormatError, load_policy
from mjx_async.train import checkpoint as ckpt
from mjx_async.train import ppo
from mjx_async.train.inference import make_inference_fn
from mjx_async.train.normalizer import normalize, normalizer_update
from mjx_async.train.toy import PointMass, point_mass_ppo_config

N_OBS = 256


def _metadata(**changes: object) -> ExportMetadata:
    base = ExportMetadata(
        joint_names=("force_x", "force_y"),
        default_pose=(0.1, -0.2),
        action_scale=(0.5, 0.25),
        kp=40.0,
        kd=(1.0, 2.0),
        obs_segments=(("pos_m", 2), ("vel_mps", 2), ("target_offset_m", 2)),
        control_dt_s=0.1,
        horizon=20,
        tau_s=0.1,
        extra={"env": "PointMass"},
    )
    return dataclasses.replace(base, **changes)


def _trained_like_state(cfg: ppo.PPOConfig) -> tuple[ppo.TrainState, np.ndarray]:
    """A state with random (non-trivial) policy weights and a normaliser fitted to a rollout,
    and the rollout's ``[N_OBS, 6]`` raw observations."""
    env = PointMass()
    state = ppo.init(cfg, env, jax.random.PRNGKey(7))
    key = jax.random.PRNGKey(1)
    env_state = jax.vmap(env.reset)(jax.random.split(key, 64))
    obs = []
    for i in range(N_OBS // 64):
        obs.append(np.asarray(env_state.obs))
        action = jax.random.uniform(jax.random.fold_in(key, i), (64, 2), minval=-1, maxval=1)
        env_state = jax.vmap(env.step)(env_state, action)
    raw = np.concatenate(obs)
    norm = normalizer_update(state.normalizer, jnp.asarray(raw))
    norm = norm.replace(m2=norm.m2 * 0.05)  # smaller variance: some inputs hit the clip
    leaves, treedef = jax.tree_util.tree_flatten(state.params.policy.mean)
    keys = jax.random.split(jax.random.PRNGKey(2), len(leaves))
    noisy = [x + 0.15 * jax.random.normal(k, x.shape) for x, k in zip(leaves, keys, strict=True)]
    policy = state.params.policy.replace(mean=jax.tree_util.tree_unflatten(treedef, noisy))
    params = state.params.replace(policy=policy)
    return state.replace(params=params, normalizer=norm), raw


def _jax_mean(cfg: ppo.PPOConfig, state: ppo.TrainState, raw: np.ndarray) -> np.ndarray:
    """The training-format forward (``make_inference_fn``) of the run's policy."""
    net = ppo.network_config(cfg, 6, 2)
    act = make_inference_fn(
        net.policy,
        state.params.policy,
        state.normalizer,
        normalize_obs=cfg.normalize_obs,
        obs_clip=cfg.obs_clip,
    )
    return np.asarray(act(jnp.asarray(raw)))


@pytest.fixture(scope="module")
def exported(tmp_path_factory: pytest.TempPathFactory) -> tuple[Path, np.ndarray, np.ndarray]:
    cfg = point_mass_ppo_config(policy_hidden=(32, 32))
    state, raw = _trained_like_state(cfg)
    path = export_policy(state, cfg, tmp_path_factory.mktemp("exp") / "p.npz", metadata=_metadata())
    return path, raw, _jax_mean(cfg, state, raw)


@pytest.mark.parametrize("activation", ["elu", "tanh", "relu"])
@pytest.mark.parametrize("normalize_obs", [True, False])
def test_numpy_policy_matches_jax(tmp_path: Path, activation: str, normalize_obs: bool) -> None:
    cfg = point_mass_ppo_config(
        policy_hidden=(32, 16), activation=activation, normalize_obs=normalize_obs
    )
    state, raw = _trained_like_state(cfg)
    want = _jax_mean(cfg, state, raw)
    assert np.std(want) > 0.1  # not a near-zero policy
    policy = load_policy(export_policy(state, cfg, tmp_path / "p.npz", metadata=_metadata()))
    got = policy.action(raw)
    assert got.shape == (N_OBS, 2) and got.dtype == np.float32
    np.testing.assert_allclose(got, want, atol=1e-5, rtol=0)
    if normalize_obs:
        z = policy.normalize(raw)
        assert np.any(np.abs(z) == cfg.obs_clip)  # the clip is exercised
    np.testing.assert_allclose(policy(raw[0]), want[0], atol=1e-5, rtol=0)  # unbatched
    # eval --npz-forward jax: the same arithmetic traced with jax.numpy inside jit
    from types import SimpleNamespace

    from mjx_async.eval.policies import npz_policy

    env = SimpleNamespace(observation_size=raw.shape[-1], action_size=2)
    act = npz_policy(tmp_path / "p.npz", forward="jax").bind(env)
    np.testing.assert_allclose(np.asarray(jax.jit(act)(jnp.asarray(raw))), got, atol=1e-5)


def test_exported_fields(exported: tuple[Path, np.ndarray, np.ndarray]) -> None:
    path, raw, _ = exported
    p = NumpyPolicy.load(path)
    m = _metadata()
    assert p.joint_names == m.joint_names
    np.testing.assert_array_equal(p.kp, [40.0, 40.0])
    np.testing.assert_array_equal(p.kd, [1.0, 2.0])
    assert p.obs_segments == m.obs_segments
    assert (p.control_dt_s, p.horizon, p.tau_s) == (0.1, 20, 0.1)
    assert p.metadata == {"env": "PointMass"}
    assert p.activation == "elu" and len(p.weights) == 3
    assert (p.obs_size, p.action_size) == (6, 2)
    with np.load(path, allow_pickle=False) as data:
        assert int(data["format_version"]) == FORMAT_VERSION
        np.testing.assert_allclose(data["obs_std"], np.sqrt(data["obs_var"] + NORMALIZER_EPS))
        assert all(data[k].dtype != object for k in data.files)
    action = p.action(raw)
    np.testing.assert_allclose(
        p.joint_targets(action),
        np.array([0.1, -0.2], np.float32) + np.array([0.5, 0.25], np.float32) * action,
        rtol=1e-6,
    )
    np.testing.assert_allclose(
        p.pd_torque(np.array([1.0, 1.0]), np.array([0.5, 2.0]), np.array([0.1, -1.0])),
        [40.0 * 0.5 - 1.0 * 0.1, 40.0 * -1.0 + 2.0 * 1.0],
        rtol=1e-6,
    )
    with pytest.raises(PolicyFormatError, match=r"\[\.\.\., 6\]"):
        p.action(np.zeros((3, 5)))
    with pytest.raises(PolicyFormatError, match=r"\[\.\.\., 2\]"):
        p.joint_targets(np.zeros(3))


def test_normalizer_eps_matches_the_trainer() -> None:
    assert inspect.signature(normalize).parameters["eps"].default == NORMALIZER_EPS
    assert numpy_policy.NORMALIZER_EPS is NORMALIZER_EPS  # one definition, re-exported


def test_export_from_a_checkpoint_file_equals_export_from_the_state(tmp_path: Path) -> None:
    cfg = point_mass_ppo_config(policy_hidden=(32, 32))
    state, raw = _trained_like_state(cfg)
    path = ckpt.save_checkpoint(tmp_path, state, iteration=3, env_steps=0, config={})
    a = export_policy(path, cfg, tmp_path / "a.npz", metadata=_metadata())
    b = export_policy(state, cfg, tmp_path / "b.npz", metadata=_metadata())
    with np.load(a) as da, np.load(b) as db:
        assert sorted(da.files) == sorted(db.files)
        for k in da.files:
            np.testing.assert_array_equal(da[k], db[k], err_msg=k)
    np.testing.assert_allclose(
        load_policy(a).action(raw), _jax_mean(cfg, state, raw), atol=1e-5, rtol=0
    )


def test_runner_does_not_import_jax(exported: tuple[Path, np.ndarray, np.ndarray]) -> None:
    path, raw, want = exported
    np.save(path.with_name("obs.npy"), raw)
    code = (
        "import sys, json, numpy as np\n"
        "from mjx_async.numpy_policy import load_policy\n"
        f"p = load_policy({str(path)!r})\n"
        f"a = p.action(np.load({str(path.with_name('obs.npy'))!r}))\n"
        "bad = sorted(m for m in sys.modules if m.split('.')[0] in ('jax', 'jaxlib'))\n"
        "print(json.dumps({'bad': bad, 'action': a.tolist()}))\n"
    )
    out = subprocess.run(
        [sys.executable, "-c", code], capture_output=True, text=True, check=True, timeout=60
    )
    result = json.loads(out.stdout.strip().splitlines()[-1])
    assert result["bad"] == []
    np.testing.assert_allclose(np.array(result["action"]), want, atol=1e-5, rtol=0)


# ----------------------------------------------------------------------------- bad files


def _rewrite(src: Path, dst: Path, drop: str | None = None, **changes: np.ndarray) -> Path:
    with np.load(src) as data:
        arrays = {k: data[k] for k in data.files if k != drop}
    arrays.update(changes)
    np.savez(dst, **arrays)
    return dst


def test_bad_policy_files_give_clear_errors(
    exported: tuple[Path, np.ndarray, np.ndarray], tmp_path: Path
) -> None:
    path = exported[0]
    cases = [
        ({"drop": "kp"}, r"missing key 'kp'"),
        ({"drop": "layer_1_b"}, r"missing key 'layer_1_b'"),
        (
            {"format_version": np.asarray(FORMAT_VERSION + 1)},
            rf"format_version {FORMAT_VERSION + 1}",
        ),
        ({"default_pose": np.zeros(3, np.float32)}, r"'default_pose' has shape \(3,\)"),
        ({"layer_1_w": np.zeros((31, 32), np.float32)}, r"layer 1: w has 31 inputs"),
        ({"obs_segment_sizes": np.asarray([2, 2, 3])}, r"sum to 7"),
        ({"activation": np.asarray("gelu")}, r"activation 'gelu'"),
    ]
    for i, (change, msg) in enumerate(cases):
        drop = change.pop("drop", None)
        bad = _rewrite(path, tmp_path / f"bad{i}.npz", drop=drop, **change)
        with pytest.raises(PolicyFormatError, match=msg):
            NumpyPolicy.load(bad)
    garbage = tmp_path / "garbage.npz"
    garbage.write_bytes(b"\x00" * 64)
    with pytest.raises(PolicyFormatError, match="not a readable npz"):
        NumpyPolicy.load(garbage)
    pickled = tmp_path / "pickled.npz"
    np.savez(pickled, kp=np.array([{"a": 1}], dtype=object))
    with pytest.raises(PolicyFormatError):
        NumpyPolicy.load(pickled)
    with pytest.raises(PolicyFormatError, match="does not exist"):
        NumpyPolicy.load(tmp_path / "missing.npz")


def test_version_1_teacher_files_still_load(
    exported: tuple[Path, np.ndarray, np.ndarray], tmp_path: Path
) -> None:
    path, raw, want = exported
    with np.load(path) as data:
        arrays = {k: data[k] for k in data.files if k not in ("policy_kind", "obs_layout_json")}
    arrays["format_version"] = np.asarray(1, np.int64)
    np.savez(tmp_path / "v1.npz", **arrays)
    old = NumpyPolicy.load(tmp_path / "v1.npz")
    assert (old.format_version, old.kind, old.obs_layout, old.student) == (1, "mlp", {}, None)
    np.testing.assert_allclose(old.action(raw), want, atol=1e-5, rtol=0)
    new = NumpyPolicy.load(path)
    assert (new.format_version, new.kind) == (FORMAT_VERSION, "mlp")
    assert [s["name"] for s in new.obs_layout["segments"]] == [
        "pos_m",
        "vel_mps",
        "target_offset_m",
    ]
    assert new.obs_layout["segments"][2]["start"] == 4
    parts = {"pos_m": raw[:, :2], "vel_mps": raw[:, 2:4], "target_offset_m": raw[:, 4:]}
    np.testing.assert_array_equal(new.assemble_obs(parts), raw)
    with pytest.raises(PolicyFormatError, match=r"missing segments \['vel_mps'\]"):
        new.assemble_obs({"pos_m": raw[:, :2], "target_offset_m": raw[:, 4:]})


#: The planner timing keys of files written before they had one name each.
OLD_TIMING_KEYS = {"horizon": "planner_horizon", "tau_s": "waypoint_dt_s"}
COMMITTED_POLICIES = sorted((Path(__file__).parents[1] / "docs/results/policies").glob("*.npz"))


def _rewritten(src: Path, dst: Path, rename: dict[str, str], **extra: np.ndarray) -> Path:
    """``src``'s arrays saved to ``dst`` with the keys of ``rename`` renamed, plus ``extra``."""
    with np.load(src, allow_pickle=False) as data:
        arrays = {rename.get(k, k): data[k] for k in data.files}
    np.savez(dst, **arrays, **extra)
    return dst


def test_a_file_with_the_old_timing_key_names_loads_as_one_with_the_new(
    exported: tuple[Path, np.ndarray, np.ndarray], tmp_path: Path
) -> None:
    path, raw, _ = exported
    with np.load(path) as data:
        assert {"horizon", "tau_s"} <= set(data.files)
        assert not {"planner_horizon", "waypoint_dt_s"} & set(data.files)  # never written
    old = _rewritten(path, tmp_path / "old.npz", OLD_TIMING_KEYS)
    with np.load(old) as data:
        assert "planner_horizon" in data.files and "horizon" not in data.files
    new_policy, old_policy = NumpyPolicy.load(path), NumpyPolicy.load(old)
    assert (old_policy.horizon, old_policy.tau_s) == (new_policy.horizon, new_policy.tau_s)
    assert (old_policy.horizon, old_policy.tau_s) == (20, 0.1)
    np.testing.assert_array_equal(old_policy.action(raw), new_policy.action(raw))
    # both names with equal values read too
    same = {"planner_horizon": np.asarray(20, np.int64), "waypoint_dt_s": np.asarray(0.1)}
    both = NumpyPolicy.load(_rewritten(path, tmp_path / "both.npz", {}, **same))
    assert (both.horizon, both.tau_s) == (20, 0.1)


def test_both_names_of_a_timing_key_with_different_values_are_refused(
    exported: tuple[Path, np.ndarray, np.ndarray], tmp_path: Path
) -> None:
    path, _, _ = exported
    bad = _rewritten(path, tmp_path / "both.npz", {}, waypoint_dt_s=np.asarray(0.05))
    match = r"both 'waypoint_dt_s' \(the older name of 'tau_s'\) and 'tau_s', with different"
    with pytest.raises(PolicyFormatError, match=match):
        NumpyPolicy.load(bad)
    with np.load(path) as data:
        arrays = {k: data[k] for k in data.files}
    arrays["planner_horizon"] = np.asarray(10, np.int64)
    with pytest.raises(PolicyFormatError, match=r"'planner_horizon' .* \(10 and 20\)"):
        NumpyPolicy.from_arrays(arrays)


@pytest.mark.parametrize("path", COMMITTED_POLICIES, ids=lambda p: p.name)  # none: skipped
def test_committed_exports_load_under_the_current_timing_names(path: Path) -> None:
    """The committed exports (written with the old key names, not rewritten) load."""
    with np.load(path, allow_pickle=False) as data:
        key = {new: new if new in data.files else old for new, old in OLD_TIMING_KEYS.items()}
        horizon, tau_s = int(data[key["horizon"]]), float(data[key["tau_s"]])
    policy = NumpyPolicy.load(path)
    assert (policy.horizon, policy.tau_s) == (horizon, tau_s)
    assert horizon > 0 and tau_s > 0


def test_export_rejects_mismatching_metadata(tmp_path: Path) -> None:
    cfg = point_mass_ppo_config(policy_hidden=(32, 32))
    state, _ = _trained_like_state(cfg)
    out = tmp_path / "p.npz"
    with pytest.raises(ExportError, match="joint_names has 3 names"):
        export_policy(state, cfg, out, metadata=_metadata(joint_names=("a", "b", "c")))
    with pytest.raises(ExportError, match="obs_segments"):
        export_policy(state, cfg, out, metadata=_metadata(obs_segments=(("x", 5),)))
    with pytest.raises(ExportError, match=r"default_pose must be a scalar or \[2\]"):
        export_policy(state, cfg, out, metadata=_metadata(default_pose=(0.0, 0.0, 0.0)))
    with pytest.raises(ExportError, match="implies 2"):
        export_policy(
            state, dataclasses.replace(cfg, policy_hidden=(32,)), out, metadata=_metadata()
        )
    with pytest.raises(ExportError, match="needs a checkpoint path or a state"):
        export_policy(object(), cfg, out, metadata=_metadata())
    ckpt_path = ckpt.save_checkpoint(
        tmp_path, {"w": jnp.zeros(2)}, iteration=1, env_steps=0, config={}
    )
    with pytest.raises(ExportError, match=r"params\.policy"):
        export_policy(ckpt_path, cfg, out, metadata=_metadata())
    assert not out.exists()  # nothing written on any failure
