"""ASYNC-CA guidance: the loader of ``mpc complete`` folders, its rejections, the lookup and
re-timing of grid plans, the motion-reference fallback and its labelling, the base
sliding-window and joint rewards by hand, and one env contract test (MPC guidance).

Guidance files are written by ``mpc.batches.write_clip`` from the clips' own plans
(``clip_plans``) with a known perturbation standing in for the QP completion (no MPC run).
"""

from __future__ import annotations

import dataclasses
import logging
import math
from pathlib import Path
from types import SimpleNamespace

import jax
import jax.numpy as jnp
import numpy as np
import pytest
from env_fns import CompiledEnv

from mjx_async import geometry as geo
from mjx_async import guidance_file
from mjx_async.envs import guidance as gd
from mjx_async.envs.config import async_ca_config, student_config
from mjx_async.envs.observations import OBS_TERMS
from mjx_async.envs.registry import make_env
from mjx_async.envs.rewards import TRACK_BASE_DEFAULTS, guidance_joints_value, track_base_value
from mjx_async.errors import ConfigError
from mjx_async.motion.bank import MotionBank
from mjx_async.motion.procedural import generate_clip
from mjx_async.mpc import batches
from mjx_async.mpc.config import MpcConfig

NUM_ENVS = 2
H = 20
TAU = 0.05
DT = 0.02


def _fake_completion(arrays: dict[str, np.ndarray]) -> dict[str, np.ndarray]:
    """Arrays of a completed clip: the reference's own base / joints, perturbed known ways."""
    k, h = arrays["plan_bk"].shape[:2]
    out = dict(arrays)
    out.pop("q_up_tk")
    base = arrays["ref_base_pose_bk"].copy()
    base[..., 2] += 0.002 * np.arange(h)  # waypoint 1 stays the identity
    out["base_pose_bk"] = base
    out["q_up"] = arrays["ref_q_up"] + 0.01
    out["keypoint_pose_bk"] = arrays["plan_bk"]
    out["residual_pos_m"] = np.zeros((k, h, 3))
    out["residual_rot_rad"] = np.zeros((k, h, 3))
    out["tracked"] = np.ones((k, h, 3), bool)
    out["reachable"] = np.ones(k, bool)
    out["qp_failures"] = np.zeros(k, np.int32)
    out["collision_backtracks"] = np.zeros(k, np.int32)
    out["initial_clip_rad"] = np.zeros(k)
    out["solve_time_s"] = np.zeros(k)
    return out


def _write_folder(clips, folder: Path, update_rate_hz: float = 1.0) -> Path:
    settings = batches.BatchSettings(MpcConfig(), update_rate_hz, horizon=H, tau_s=TAU)
    for clip in clips:
        job = batches.make_job(clip, folder)
        batches.write_clip(job, settings, _fake_completion(batches.clip_plans(job, settings)))
    return folder


def _rewrite(src: Path, dst: Path, **changes) -> Path:
    """Copy guidance file ``src`` into folder ``dst`` with keys replaced."""
    dst.mkdir(parents=True, exist_ok=True)
    with np.load(src, allow_pickle=False) as z:
        data = {k: z[k] for k in z.files}
    data.update({k: np.asarray(v) for k, v in changes.items()})
    np.savez(dst / src.name, **data)
    return dst


def _load(folder, bank, **kw):
    args = {"update_rate_hz": 1.0, "horizon": H, "tau_s": TAU, **kw}
    return gd.load_guidance_bank(folder, bank, **args)


@pytest.fixture(scope="module")
def clips():
    return [generate_clip("reach", 0, 1.5), generate_clip("wave", 1, 2.0)]


@pytest.fixture(scope="module")
def bank(clips) -> MotionBank:
    return MotionBank.from_clips(clips)


@pytest.fixture(scope="module")
def folder(clips, tmp_path_factory) -> Path:
    return _write_folder(clips, tmp_path_factory.mktemp("guidance"))


@pytest.fixture(scope="module")
def gbank(folder, bank) -> gd.GuidanceBank:
    return _load(folder, bank)


# --------------------------------------------------------------------------- loader


def test_format_tag_matches_the_mpc_writer() -> None:
    assert gd.GUIDANCE_FORMAT == batches.FORMAT == guidance_file.FORMAT
    assert guidance_file.FORMAT == "mjx_async.mpc_guidance/1"  # the files already written


def test_written_files_hold_exactly_the_defined_keys(folder) -> None:
    """The writer (mpc) and the readers (env, mpc) share one list of keys."""
    for path in folder.glob("*.npz"):
        with np.load(path, allow_pickle=False) as z:
            assert set(z.files) == {*guidance_file.HEADER_KEYS, *guidance_file.PLAN_KEYS}


def test_loader_packs_the_files_by_clip(folder, bank, gbank) -> None:
    assert gbank.names == bank.names
    files = {
        str(batches.load_guidance(p)["clip_name"]): batches.load_guidance(p)
        for p in folder.glob("*.npz")
    }
    nums = [files[n]["plan_frame"].shape[0] for n in bank.names]
    assert nums == [2, 3]  # 1.5 s and 2.0 s at 1 Hz: t_k = 0, 1 (, 2)
    np.testing.assert_array_equal(gbank.num_plans, nums)
    assert gbank.base_pose_bk.shape == (2, 3, H, 7)
    assert gbank.q_up.shape == (2, 3, H, 17)
    for c, name in enumerate(bank.names):
        f = files[name]
        n = nums[c]
        np.testing.assert_array_equal(gbank.plan_frame[c, :n], f["plan_frame"])
        np.testing.assert_allclose(gbank.base_pose_bk[c, :n], f["base_pose_bk"], atol=1e-7)
        np.testing.assert_allclose(gbank.q_up[c, :n], f["q_up"], atol=1e-7)
    assert int(gbank.plan_frame[0, 2]) == np.iinfo(np.int32).max  # padding is never read


def test_loader_accepts_several_folders_and_ignores_other_clips(folder, clips, tmp_path) -> None:
    a, b = tmp_path / "a", tmp_path / "b"
    files = sorted(folder.glob("*.npz"))
    _rewrite(files[0], a)
    _rewrite(files[1], b)
    one = MotionBank.from_clips([clips[1]])
    g = _load([a, b], one)
    assert g.names == (clips[1].name,)
    assert g.num_clips == 1


@pytest.mark.parametrize(
    ("kwargs", "match"),
    [
        (
            {"update_rate_hz": 2.0},
            r"update_rate_hz = 1 does not match the env planner's update_rate",
        ),
        ({"horizon": 10}, r"horizon = 20 does not match the env planner's horizon \(10\)"),
        ({"tau_s": 0.02}, r"tau_s = 0.05 does not match the env planner's waypoint spacing"),
    ],
)
def test_loader_rejects_other_planner_settings(folder, bank, kwargs, match) -> None:
    with pytest.raises(gd.GuidanceError, match=r"\(clip '[^']+'\): " + match):
        _load(folder, bank, **kwargs)


def test_loader_for_an_env_config(folder, bank, gbank) -> None:
    import dataclasses

    g = gd.load_guidance_for(folder, bank, async_ca_config())
    np.testing.assert_array_equal(g.q_up, gbank.q_up)
    cfg = async_ca_config()
    two = dataclasses.replace(cfg, planner=dataclasses.replace(cfg.planner, update_rate_hz=2.0))
    with pytest.raises(gd.GuidanceError, match=r"completed at \[1.0\] Hz; .* updates at 2 Hz"):
        gd.load_guidance_for(folder, bank, two)


def _old_format_copy(src: Path, dst: Path) -> Path:
    """Copy guidance file ``src`` into folder ``dst`` as files were written before the grid
    rate had the planner's name: ``plan_rate_hz`` instead of ``update_rate_hz``."""
    dst.mkdir(parents=True, exist_ok=True)
    with np.load(src, allow_pickle=False) as z:
        data = {("plan_rate_hz" if k == "update_rate_hz" else k): z[k] for k in z.files}
    np.savez(dst / src.name, **data)
    return dst / src.name


def test_files_with_the_old_rate_key_read_the_same(folder, clips, bank, gbank, tmp_path) -> None:
    """Files that carry ``plan_rate_hz`` (written before the rename) read under the current
    name everywhere: the reader, the env's loader and rate scan, and ``mpc complete``'s
    resume, which keeps them instead of calling them other settings."""
    old_dir = tmp_path / "old"
    paths = [_old_format_copy(p, old_dir) for p in sorted(folder.glob("*.npz"))]
    with np.load(paths[0]) as z:
        assert "plan_rate_hz" in z.files and "update_rate_hz" not in z.files
    data = guidance_file.read_guidance_file(paths[0])
    assert float(data["update_rate_hz"]) == 1.0 and "plan_rate_hz" not in data
    some = guidance_file.read_guidance_file(paths[0], keys=["update_rate_hz"])
    assert set(some) == {"format", "update_rate_hz"}
    assert float(batches.load_guidance(paths[0])["update_rate_hz"]) == 1.0
    assert gd.guidance_rates(old_dir) == [1.0]
    old = _load(old_dir, bank)
    assert (old.update_rate_hz, old.names) == (gbank.update_rate_hz, gbank.names)
    for field in ("plan_frame", "num_plans", "base_pose_bk", "q_up"):
        np.testing.assert_array_equal(getattr(old, field), getattr(gbank, field))
    with pytest.raises(gd.GuidanceError, match=r"update_rate_hz = 1 does not match .*\(2\)"):
        _load(old_dir, bank, update_rate_hz=2.0)
    settings = batches.BatchSettings(MpcConfig(), 1.0, horizon=H, tau_s=TAU)
    jobs = [batches.make_job(c, old_dir) for c in clips]
    assert batches.complete_jobs(jobs, settings, workers=1, progress=False) == []  # all kept
    with np.load(paths[0]) as z:
        assert "plan_rate_hz" in z.files  # not rewritten


def test_loader_rejects_missing_clips(folder, clips) -> None:
    other = MotionBank.from_clips([generate_clip("reach", 0, 1.5, name="not_in_folder")])
    with pytest.raises(gd.GuidanceError, match=r"missing \['not_in_folder'\].*must match"):
        _load(folder, other)


def test_loader_rejects_nan_other_lengths_and_duplicates(folder, bank, tmp_path) -> None:
    files = sorted(folder.glob("*.npz"))
    with np.load(files[0]) as z:
        base = z["base_pose_bk"].copy()
        name = str(z["clip_name"])
    base[1, 3, 0] = np.nan
    bad = _rewrite(files[0], tmp_path / "nan", base_pose_bk=base)
    _rewrite(files[1], bad)
    with pytest.raises(gd.GuidanceError, match=r"base_pose_bk has NaN or inf in 1 plan\(s\)"):
        _load(bad, bank)
    short = _rewrite(files[0], tmp_path / "len", timeline_num_frames=np.int64(7))
    _rewrite(files[1], short)
    c = bank.names.index(name)
    want = int(bank.lengths[c])
    with pytest.raises(
        gd.GuidanceError, match=rf"timeline_num_frames = 7 .*clip '{name}' \({want}\)"
    ):
        _load(short, bank)
    dup = _rewrite(files[0], tmp_path / "dup")
    with pytest.raises(gd.GuidanceError, match=f"clip '{name}' has two guidance files"):
        _load([folder, dup], bank)


def test_loader_rejects_other_files_and_empty_folders(tmp_path, bank) -> None:
    with pytest.raises(gd.GuidanceError, match="does not exist"):
        _load(tmp_path / "nowhere", bank)
    (tmp_path / "empty").mkdir()
    with pytest.raises(gd.GuidanceError, match="no guidance files"):
        _load(tmp_path / "empty", bank)
    np.savez(tmp_path / "other.npz", x=np.zeros(3))
    with pytest.raises(gd.GuidanceError, match="not an MPC guidance file"):
        _load(tmp_path, bank)


def test_loader_rejects_half_written_and_broken_files(folder, bank, tmp_path) -> None:
    """A corrupt or half-written file, or one whose arrays do not fit its own horizon, is
    refused by the env's loader and by mpc's reader alike, naming the file."""
    files = sorted(folder.glob("*.npz"))
    half = tmp_path / "half"
    half.mkdir()
    raw = files[0].read_bytes()
    (half / files[0].name).write_bytes(raw[: len(raw) // 2])
    _rewrite(files[1], half)
    match = rf"{files[0].name}: not a readable npz guidance file.*mpc complete"
    with pytest.raises(gd.GuidanceError, match=match):
        _load(half, bank)
    with pytest.raises(batches.MpcError, match=rf"{files[0].name}: not a readable npz guidance"):
        batches.load_guidance(half / files[0].name)
    with np.load(files[0]) as z:
        name = str(z["clip_name"])
        q_up = z["q_up"][:, :-1]
    broken = _rewrite(files[0], tmp_path / "broken", q_up=q_up)
    _rewrite(files[1], broken)
    match = rf"{files[0].name} \(clip '{name}'\): q_up has shape"
    with pytest.raises(gd.GuidanceError, match=match):
        _load(broken, bank)
    with pytest.raises(batches.MpcError, match=match):
        batches.load_guidance(broken / files[0].name)


# --------------------------------------------------------------------------- lookup


def test_retime_by_hand() -> None:
    base = geo.se3(jnp.array([[0.0, 0, 0], [0.1, 0, 0], [0.3, 0, 0]]), geo.quat_identity((3,)))
    q = jnp.array([[0.0, 1.0], [1.0, 1.0], [3.0, 0.0]])
    same = gd.retime_guidance(base, q, 0.0, TAU)
    np.testing.assert_array_equal(same.base_pose_bk, base)
    np.testing.assert_array_equal(same.q_up, q)
    # half a waypoint later: times u = 0.5, 1.5, 2.5 -> clamped 2
    r = gd.retime_guidance(base, q, 0.5 * TAU, TAU)
    np.testing.assert_allclose(r.base_pose_bk[:, 0], [0.0, 0.15, 0.25], atol=1e-6)
    np.testing.assert_allclose(r.base_pose_bk[:, 3:], geo.quat_identity((3,)), atol=1e-6)
    np.testing.assert_allclose(r.q_up, [[0.5, 1.0], [2.0, 0.5], [3.0, 0.0]], atol=1e-6)
    # a yawed base: re-expressed relative to the base at the offset
    yaw = geo.quat_from_yaw(jnp.array([0.0, math.pi / 2, math.pi / 2]))
    base2 = geo.se3(jnp.array([[0.0, 0, 0], [1.0, 0, 0], [1.0, 1.0, 0]]), yaw)
    r2 = gd.retime_guidance(base2, q, TAU, TAU)  # u = 1, 2, 2
    np.testing.assert_allclose(r2.base_pose_bk[0], geo.se3_identity(()), atol=1e-6)
    # waypoint 2: (1, 1) seen from (1, 0) yawed 90 deg is 1 m straight ahead, no rotation
    np.testing.assert_allclose(r2.base_pose_bk[1], [1.0, 0, 0, 1, 0, 0, 0], atol=1e-6)


def test_lookup_reads_the_latest_grid_plan(gbank, folder, bank) -> None:
    c = bank.names.index(generate_clip("wave", 1, 2.0).name)
    f = jax.jit(gd.mpc_guidance_at, static_argnums=3)
    for frame, k in ((0, 0), (50, 1), (100, 2), (130, 2)):
        g = f(gbank, jnp.int32(c), jnp.int32(frame), DT)
        off = (frame - 50 * k) * DT
        want = gd.retime_guidance(gbank.base_pose_bk[c, k], gbank.q_up[c, k], off, TAU)
        np.testing.assert_allclose(g.base_pose_bk, want.base_pose_bk, atol=1e-6)
        np.testing.assert_allclose(g.q_up, want.q_up, atol=1e-6)
    on_grid = f(gbank, jnp.int32(c), jnp.int32(50), DT)
    np.testing.assert_array_equal(on_grid.base_pose_bk, gbank.base_pose_bk[c, 1])
    # 25 frames after t_k = 1 s: 10 waypoints in, the rest holds the plan's last waypoint
    late = f(gbank, jnp.int32(c), jnp.int32(75), DT)
    np.testing.assert_allclose(late.q_up[:10], gbank.q_up[c, 1, 10:], atol=1e-6)
    np.testing.assert_allclose(late.q_up[10:], np.tile(gbank.q_up[c, 1, -1], (10, 1)), atol=1e-6)


def test_reference_fallback_equals_the_files_reference_fields(folder, bank, g1) -> None:
    """The motion's own base / joints in b_tk, as the env builds them, are the guidance
    files' ``ref_base_pose_bk`` / ``ref_q_up`` (two independent computations)."""
    f = jax.jit(
        lambda c, k: gd.reference_guidance_at(
            bank,
            c,
            k,
            control_dt_s=DT,
            tau_s=TAU,
            horizon=H,
            upper_body_joint_idx=g1.upper_body_joint_idx,
        )
    )
    for path in folder.glob("*.npz"):
        data = batches.load_guidance(path)
        c = bank.names.index(str(data["clip_name"]))
        for k, frame in enumerate(data["plan_frame"]):
            g = f(jnp.int32(c), jnp.int32(frame))
            np.testing.assert_allclose(
                g.base_pose_bk[:, :3], data["ref_base_pose_bk"][k, :, :3], atol=1e-5
            )
            np.testing.assert_allclose(
                np.abs(
                    np.sum(
                        np.asarray(g.base_pose_bk[:, 3:]) * data["ref_base_pose_bk"][k, :, 3:], -1
                    )
                ),
                1.0,
                atol=1e-5,
            )
            np.testing.assert_allclose(g.q_up, data["ref_q_up"][k], atol=1e-5)
    assert gd.planning_frame_index(jnp.int32(57), jnp.int32(7)) == 50
    assert gd.planning_frame_index(jnp.int32(2), jnp.int32(3)) == 0


# --------------------------------------------------------------------------- rewards


def _cache(n: int, base_pose_w, valid: bool = True):
    return SimpleNamespace(
        steps_since_update=jnp.int32(n),
        base_pose_w=jnp.asarray(base_pose_w),
        valid=valid,
        index_rate=None,
    )


def test_track_base_by_hand() -> None:
    guide = geo.se3(jnp.array([[0.0, 0, 0], [0.1, 0, 0], [0.2, 0, 0]]), geo.quat_identity((3,)))
    yaw90 = geo.quat_from_yaw(jnp.float32(math.pi / 2))
    b_tk = geo.se3(jnp.array([1.0, 2.0, 0.8]), yaw90)
    # n = 1: u = 1 * 0.02 * 20 = 0.4 -> 0.04 m ahead of b_tk (its x axis is world +y)
    on = geo.se3(jnp.array([1.0, 2.04, 0.8]), yaw90)
    r = track_base_value(_cache(1, b_tk), guide, on, DT, 20.0)
    np.testing.assert_allclose(r, DT * (20.0 + 20.0), rtol=1e-5)
    # 0.1 m to the side (e_p = 0.01 m^2) and turned 0.3 rad further (e_R = 0.3)
    off = geo.se3(jnp.array([0.9, 2.04, 0.8]), geo.quat_from_yaw(jnp.float32(math.pi / 2 + 0.3)))
    r = track_base_value(_cache(1, b_tk), guide, off, DT, 20.0)
    np.testing.assert_allclose(
        r, DT * (20 * math.exp(-0.01 / 0.05) + 20 * math.exp(-1.0)), rtol=1e-4
    )
    # saturated index: n = 10 -> u = 4 -> clipped to the last waypoint (0.2 m ahead)
    far = geo.se3(jnp.array([1.0, 2.2, 0.8]), yaw90)
    np.testing.assert_allclose(
        track_base_value(_cache(10, b_tk), guide, far, DT, 20.0), 0.8, rtol=1e-5
    )
    # params override, invalid cache gives 0
    position_only = dataclasses.replace(TRACK_BASE_DEFAULTS, w_p=1.0, w_R=0.0)
    r = track_base_value(_cache(1, b_tk), guide, on, DT, 20.0, position_only)
    np.testing.assert_allclose(r, DT, rtol=1e-5)
    assert float(track_base_value(_cache(1, b_tk, valid=False), guide, on, DT, 20.0)) == 0.0


def test_guidance_joints_by_hand() -> None:
    q = jnp.array([[0.0, 0.0], [1.0, -1.0], [2.0, -2.0]])
    cache = _cache(1, geo.se3_identity(()))
    # u = 0.4: reference (0.4, -0.4); robot (0.4, -0.1): mean sq = 0.045
    r = guidance_joints_value(cache, q, jnp.array([0.4, -0.1]), DT, 20.0, sigma=0.3)
    np.testing.assert_allclose(r, math.exp(-0.045 / 0.09), rtol=1e-5)
    r0 = guidance_joints_value(cache, q, jnp.array([0.4, -0.4]), DT, 20.0)
    np.testing.assert_allclose(r0, 1.0, rtol=1e-6)


# --------------------------------------------------------------------------- labelling


def test_reference_fallback_is_labelled_and_warned_once(bank, monkeypatch, caplog) -> None:
    monkeypatch.setattr(gd, "_warned_reference", False)
    with caplog.at_level(logging.WARNING, logger="mjx_async.envs.guidance"):
        env = make_env("async_ca", bank)
        make_env("async_ca", bank)
    assert env.guidance_source == gd.SOURCE_REFERENCE == "reference (no MPC guidance given)"
    assert env.uses_guidance and env.guidance is None
    warned = [r for r in caplog.records if "no MPC guidance given" in r.getMessage()]
    assert len(warned) == 1
    assert make_env("async3pt", bank).guidance_source is None


def test_guidance_given_to_the_wrong_env_is_rejected(bank, gbank) -> None:
    with pytest.raises(ConfigError, match="env without guidance terms"):
        make_env("async3pt", bank, student_config(), guidance=gbank)
    import dataclasses

    cfg = async_ca_config()
    cfg2 = dataclasses.replace(cfg, planner=dataclasses.replace(cfg.planner, update_rate_hz=2.0))
    with pytest.raises(ConfigError, match=r"at 1 Hz, not a whole multiple .*update_rate_hz=2"):
        make_env("async_ca", bank, cfg2, guidance=gbank)
    one = MotionBank.from_clips([generate_clip("wave", 1, 2.0)])
    with pytest.raises(ConfigError, match="do not match the MotionBank"):
        make_env("async_ca", one, guidance=gbank)


# --------------------------------------------------------------------------- env contract


@pytest.fixture(scope="module")
def env(bank, gbank):
    return make_env("async_ca", bank, guidance=gbank)


@pytest.fixture(scope="module")
def fns(env) -> CompiledEnv:
    return CompiledEnv(env)


def test_async_ca_env_contract(env, fns, gbank) -> None:
    """jit reset / step, shapes, 20 random steps finite, guidance of the cached plan in the
    state and the observation, compile once."""
    assert env.guidance_source == "mpc"
    assert env.obs_terms[-2:] == ("guidance_base", "guidance_joints")
    student = make_env("async3pt", env.bank).observation_size
    assert env.observation_size == student + H * 9 + H * 17
    assert {"track_3pt", "track_base", "guidance_joints"} <= set(env.reward_names)
    s = fns.reset_at(
        jax.random.split(jax.random.PRNGKey(0), NUM_ENVS),
        jnp.arange(NUM_ENVS, dtype=jnp.int32),
        jnp.array([0, 13], jnp.int32),
    )
    assert s.obs.shape == (NUM_ENVS, env.observation_size)
    assert s.guide.base_pose_bk.shape == (NUM_ENVS, H, 7)
    assert s.guide.q_up.shape == (NUM_ENVS, H, 17)
    key = jax.random.PRNGKey(1)
    states = [s]
    for _ in range(20):
        key, k = jax.random.split(key)
        a = jax.random.uniform(k, (NUM_ENVS, env.action_size), minval=-1.0, maxval=1.0)
        s = fns.step(s, a)
        states.append(s)
    assert fns.step_traces == 1
    lookup = jax.vmap(lambda c, f: gd.mpc_guidance_at(gbank, c, f, DT))
    guide_size = H * 9 + H * 17
    for st in states:
        for leaf in jax.tree.leaves((st.obs, st.reward, st.reward_terms, st.metrics, st.guide)):
            assert np.isfinite(np.asarray(leaf, np.float64)).all()
        frame_k = gd.planning_frame_index(st.frame_idx, st.cache.steps_since_update)
        want = lookup(st.clip_idx, frame_k)
        np.testing.assert_allclose(st.guide.base_pose_bk, want.base_pose_bk, atol=1e-6)
        np.testing.assert_allclose(st.guide.q_up, want.q_up, atol=1e-6)
        np.testing.assert_allclose(
            st.obs[:, -H * 17 :], st.guide.q_up.reshape(NUM_ENVS, -1), atol=1e-6
        )
        base_obs = st.obs[:, -guide_size : -H * 17].reshape(NUM_ENVS, H, 9)
        np.testing.assert_allclose(base_obs[..., :3], st.guide.base_pose_bk[..., :3], atol=1e-6)
    # env 0 starts on the grid (frame 0): its guidance is the file's plan 0
    np.testing.assert_array_equal(states[0].guide.base_pose_bk[0], gbank.base_pose_bk[0, 0])
    assert OBS_TERMS["guidance_joints"].size(env) == H * 17
    positive = np.stack([np.asarray(st.reward_terms["track_base"]) for st in states[1:]])
    assert (positive > 0).all()


def _two_rate_folder(folder: Path, clips, tmp_path: Path) -> Path:
    """One folder with the 1 Hz files of ``folder`` and 2 Hz completions of ``clips``."""
    both = tmp_path / "both"
    for p in folder.glob("*.npz"):
        _rewrite(p, both)
    _write_folder(clips, tmp_path / "two_hz", update_rate_hz=2.0)
    for p in (tmp_path / "two_hz").glob("*.npz"):
        (both / f"{p.stem}_2hz.npz").write_bytes(p.read_bytes())
    return both


def test_loader_maps_prefixed_sets_and_picks_the_rate(folder, clips, tmp_path) -> None:
    """An evaluation's joint bank names clips ``set/clip``: ``{set: folders}`` matches
    them; a folder holding two plan rates serves each rate its own files, and a clip
    completed only at another rate is refused naming the file and both rates."""
    import dataclasses

    both = _two_rate_folder(folder, clips, tmp_path)
    joint = MotionBank.from_clips(
        [dataclasses.replace(c, name=f"procedural/{c.name}") for c in clips]
    )
    one = _load({"procedural": [both]}, joint)
    two = _load({"procedural": [both]}, joint, update_rate_hz=2.0)
    assert one.names == joint.names and two.names == joint.names
    np.testing.assert_array_equal(one.num_plans, [2, 3])  # 1.5 s, 2.0 s at 1 Hz
    np.testing.assert_array_equal(two.num_plans, [4, 5])  # at 2 Hz: t_k = 0 ... 1.5 (, 2.0)
    assert two.update_rate_hz == 2.0
    with pytest.raises(gd.GuidanceError, match=r"missing \['procedural/"):
        _load([both], joint)  # unprefixed files do not match set-qualified names
    with pytest.raises(gd.GuidanceError, match=r"update_rate_hz = 1 does not match.*\(5\)"):
        _load({"procedural": [folder]}, joint, update_rate_hz=5.0)


def test_the_finest_serving_grid_is_taken(folder, clips, bank, tmp_path) -> None:
    """A 1 Hz env reads a 2 Hz grid (a whole multiple: its 1 Hz plans are on it, and an
    off-grid plan is re-timed by at most 0.48 s instead of 0.98 s); a 3 Hz grid does not
    serve 2 Hz updates."""
    both = _two_rate_folder(folder, clips, tmp_path)
    assert gd.guidance_rates(both) == [1.0, 2.0]
    g = gd.load_guidance_for(both, bank, async_ca_config())
    assert g.update_rate_hz == 2.0
    np.testing.assert_array_equal(g.num_plans, [4, 5])
    env = make_env("async_ca", bank, async_ca_config(), guidance=g)
    assert env.guidance_source == gd.SOURCE_MPC
    # the 2 Hz grid holds the 1 Hz plans: on the 1 Hz grid both read the same completion
    one = _load(folder, bank)
    for frame in (0, 50):
        a = gd.mpc_guidance_at(one, 1, frame, DT)
        b = gd.mpc_guidance_at(g, 1, frame, DT)
        np.testing.assert_allclose(a.base_pose_bk, b.base_pose_bk, atol=1e-6)
        np.testing.assert_allclose(a.q_up, b.q_up, atol=1e-6)
    assert gd.grid_serves_rate(10.0, 0.5) and gd.grid_serves_rate(10.0, 2.0)
    assert not gd.grid_serves_rate(3.0, 2.0) and not gd.grid_serves_rate(0.5, 1.0)


def test_lookup_error_is_zero_on_the_grid_and_grows_off_it(clips, tmp_path) -> None:
    """``eval.guidance_lookup``: fine plans on the coarse grid read exactly the coarse
    completion; off the grid the re-timed plan holds its last waypoint past the horizon, so
    its base error grows with the offset (the reach clip moves its pelvis)."""
    from mjx_async.eval.guidance_lookup import lookup_error, markdown_table

    coarse = _write_folder(clips, tmp_path / "c", update_rate_hz=1.0)
    fine = _write_folder(clips, tmp_path / "f", update_rate_hz=5.0)
    rows = lookup_error(coarse, fine, coarse_rate_hz=1.0, fine_rate_hz=5.0)
    assert [round(r.offset_s, 1) for r in rows] == [0.0, 0.2, 0.4, 0.6, 0.8]
    assert rows[0].base_pos_cm < 1e-4 and rows[0].q_up_deg < 1e-4
    assert rows[-1].base_pos_cm > rows[1].base_pos_cm > 0.0
    assert "| 0.80 |" in markdown_table(rows)
    with pytest.raises(ConfigError, match="whole multiple"):
        lookup_error(coarse, fine, coarse_rate_hz=2.0, fine_rate_hz=5.0)
