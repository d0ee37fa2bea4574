"""Evaluation rollouts on one small env: hold-the-default-pose falls, kinematic replay has
zero error, runs are deterministic, and every episode's MCAP log reads back whole.

One student env (2 clips of 3 s, 2 envs) and two compiled evaluators (hold, replay) are
shared by the module. ``eval_common.ENV_SETS`` puts the waypoints at the control rate so
that eq. (11)'s time index ``floor(n dt / tau)`` has no quantisation lag: a robot exactly on
the reference then has zero planning-frame error (up to the env's float32 plan sampling).
"""

from __future__ import annotations

from pathlib import Path
from types import SimpleNamespace

import numpy as np
import pytest
from eval_common import ENV_SETS, NUM_ENVS, write_clips
from mcap.reader import make_reader

from mjx_async import mcap_io
from mjx_async.errors import ConfigError, McapError
from mjx_async.eval import metrics as mt
from mjx_async.eval.policies import hold_policy, replay_policy
from mjx_async.eval.report import episode_of, write_episode_logs
from mjx_async.eval.rollout import (
    METRIC_KEYS,
    EvalSettings,
    Evaluator,
    scaled_time_index,
    time_index_offset,
)
from mjx_async.eval.suites import SuiteRow, row_env_config, summarize_record

SETTINGS = EvalSettings(num_envs=NUM_ENVS, record_plans=True)


@pytest.fixture(scope="module")
def env(tmp_path_factory):
    from mjx_async.envs.registry import make_env
    from mjx_async.motion.bank import MotionBank
    from mjx_async.motion.io import load_motion_dir

    folder = write_clips(tmp_path_factory.mktemp("eval_motions"))
    bank = MotionBank.from_clips(load_motion_dir(folder))
    cfg = row_env_config(SuiteRow("w/ time index", "async3pt", "async3pt"), hold_policy(), ENV_SETS)
    assert cfg.planner.tau_s == cfg.control_dt_s
    return make_env("async3pt", bank, cfg)


@pytest.fixture(scope="module")
def hold(env):
    ev = Evaluator(env, hold_policy(), SETTINGS)
    return ev, ev.run()


@pytest.fixture(scope="module")
def replay(env):
    return Evaluator(env, replay_policy(), SETTINGS).run()


def test_holding_the_default_pose_falls(env, hold) -> None:
    _, rec = hold
    assert rec.num_rollouts == 2 and list(rec.steps) == [150, 150]
    # Zero actions = PD targets at the default pose, no balance: both robots fall.
    assert rec.failed.all()
    z = rec.fields["robot.root_pose_w"][..., 2]
    fall_h = env.config.termination.fall_height_m
    for i, s in enumerate(rec.fail_step):
        assert 20 < s < 140
        assert z[i, s] < fall_h and np.all(z[i, :s] >= fall_h)
        assert rec.valid[i].sum() == s + 1  # the episode ends at the fall
    # Before falling, the joints are driven to the default pose.
    q = rec.fields["robot.joint_pos"]
    q0 = np.asarray(env.robot.default_joint_pos_rad)
    assert np.abs(q[:, 15] - q0).max() < np.abs(q[:, 0] - q0).max() + 0.2
    per, agg, rows = summarize_record(rec)
    assert agg["success_rate"] == 0.0 and agg["num_success"] == 0
    assert np.isnan(agg["pos_1s_cm"]) and np.isnan(agg["joint_limit_margin"])
    assert [r["success_rate"] for r in rows] == [0.0, 0.0]
    assert [r["fail_step"] for r in rows] == rec.fail_step.tolist()
    # Per-rollout errors exist and are large once the reference moves on.
    assert np.all(per.pos_loc_cm > 1.0)


def test_evaluation_is_deterministic(hold) -> None:
    ev, rec = hold
    again = ev.run()
    for key, a in rec.fields.items():
        np.testing.assert_array_equal(a, again.fields[key], err_msg=key)


def test_a_clips_rollout_does_not_depend_on_its_batch_companions(hold) -> None:
    ev, rec = hold
    assert list(ev.clip_ids) == [0, 1]
    try:
        ev.clip_ids = np.asarray([1, 1])  # clip 1 beside itself, not beside clip 0
        alone = ev.run()
    finally:
        ev.clip_ids = np.asarray([0, 1])
    for key in ("robot.root_pose_w", "robot.joint_pos", "metrics.planning_pos_err_m"):
        a, b = rec.fields[key][1], alone.fields[key][0]
        n = min(len(a), len(b))
        assert n > 10, key
        np.testing.assert_array_equal(a[:n], b[:n], err_msg=key)


def test_kinematic_replay_has_zero_tracking_error(env, replay) -> None:
    rec = replay
    assert not rec.failed.any() and rec.valid.sum() == 2 * 150
    per, agg, _ = summarize_record(rec)
    assert agg["success_rate"] == 1.0
    # Root-relative errors: the robot is the reference.
    assert agg["pos_loc_cm"] < 1e-3 and agg["rot_loc_deg"] < 1e-2
    assert agg["linvel_loc"] < 1e-2 and agg["angvel_loc"] < 1e-2
    # Planning frame: zero on every step (plans sample the reference at whole frames
    # exactly: ``motion.bank.frame_interval``).
    err = rec.fields["metrics.planning_pos_err_m"]
    assert np.all(err < 2e-5), float(err.max())
    assert agg["pos_1s_cm"] < 0.1 and agg["rot_1s_deg"] < 0.5
    assert agg["linvel_1s"] < 0.05 and agg["angvel_1s"] < 0.2
    # Plans refresh every second: the counter runs 1..50 then starts again.
    np.testing.assert_array_equal(rec.fields["steps_since_update"][0, :51], [*range(1, 51), 1])
    # The joint-limit margin is the reference's own, computed from the bank by hand.
    bank_q = np.asarray(env.bank.joint_pos)
    expected = [
        mt.joint_limit_margin_frames(bank_q[c, 1:151], rec.joint_range_rad).mean() for c in range(2)
    ]
    np.testing.assert_allclose(per.joint_limit_margin, expected, atol=1e-5)


def test_one_compile_serves_every_plan_update_rate(env, hold) -> None:
    """The plan update rate is an argument of the compiled evaluation: the 1 Hz env's
    evaluator run at 5 Hz gives what an env built at 5 Hz gives, without a second
    compile, and the plans then refresh every 10 steps."""
    import dataclasses

    from mjx_async.envs.registry import make_env

    ev, rec_1hz = hold
    fast = ev.run(update_rate_hz=5.0)
    assert ev._chunk_fn._cache_size() == 1 and ev._reset_fn._cache_size() == 1
    assert fast.settings.update_rate_hz == 5.0 and rec_1hz.settings.update_rate_hz is None
    np.testing.assert_array_equal(fast.fields["steps_since_update"][0, :11], [*range(1, 11), 1])
    np.testing.assert_array_equal(rec_1hz.fields["steps_since_update"][0, :11], range(1, 12))
    planner = dataclasses.replace(env.config.planner, update_rate_hz=5.0)
    env_5hz = make_env("async3pt", env.bank, dataclasses.replace(env.config, planner=planner))
    built = Evaluator(env_5hz, hold_policy(), SETTINGS).run()
    np.testing.assert_array_equal(built.fail_step, fast.fail_step)
    for key, a in built.fields.items():
        np.testing.assert_allclose(fast.fields[key], a, rtol=1e-5, atol=1e-6, err_msg=key)
    with pytest.raises(ConfigError, match="update_rate_hz"):
        ev.run(update_rate_hz=20.0)


def test_update_period_override_is_refused_where_the_rate_is_fixed(env) -> None:
    import copy
    import dataclasses

    sync = copy.copy(env)
    sync.config = dataclasses.replace(
        env.config, planner=dataclasses.replace(env.config.planner, synchronous=True)
    )
    with pytest.raises(ConfigError, match="synchronous"):
        sync.with_update_period(5)
    guided = copy.copy(env)
    guided.guidance = object()  # precomputed MPC guidance: completed for one rate
    with pytest.raises(ConfigError, match="guidance was completed for update_rate_hz=1"):
        guided.with_update_period(5)
    assert env.with_update_period(5)._period_steps == 5 and env._period_steps == 50


def test_time_index_override() -> None:
    from mjx_async.envs.config import student_config

    fake = SimpleNamespace(config=student_config())  # tau 0.05 s, dt 0.02 s, H 20
    n = np.array([0, 5, 10, 99])
    np.testing.assert_allclose(scaled_time_index(fake, n, 1.0), [0, 2 / 20, 4 / 20, 19 / 20])
    # rate 0.5: floor(0.5 n dt / tau) = 0, 1, 2, 19 (saturated)
    np.testing.assert_allclose(scaled_time_index(fake, n, 0.5), [0, 1 / 20, 2 / 20, 19 / 20])
    np.testing.assert_allclose(scaled_time_index(fake, n, 1.5), [0, 3 / 20, 6 / 20, 19 / 20])


def test_time_index_offset_and_rate_without_index(env) -> None:
    assert time_index_offset(env) == 64 + 25 * (64 + 29)
    no_index = SimpleNamespace(obs_terms=("proprio", "history", "task_plan"))
    assert time_index_offset(no_index) is None
    with pytest.raises(ConfigError, match="time_index_rate"):
        EvalSettings(time_index_rate=0.0)


def test_mcap_logs_read_back_with_every_channel(hold, tmp_path: Path) -> None:
    _, rec = hold
    paths = write_episode_logs(rec, tmp_path)
    assert [p.name for p in paths] == ["reach_000.mcap", "walk_straight_001.mcap"]
    topics = {
        mcap_io.TOPIC_TF,
        mcap_io.TOPIC_ROOT_POSE,
        mcap_io.TOPIC_JOINT_STATE,
        mcap_io.TOPIC_KEYPOINTS,
        mcap_io.TOPIC_PLAN,
        mcap_io.TOPIC_METRICS,
    }
    for i, path in enumerate(paths):
        log = mcap_io.read_mcap(path)
        assert set(log.messages) == topics
        n = int(rec.valid[i].sum())
        for topic in topics - {mcap_io.TOPIC_PLAN}:
            assert len(log.messages[topic]) == n, topic
        ep = episode_of(rec, i, "x")
        assert len(log.messages[mcap_io.TOPIC_PLAN]) == len(ep.plan_update_steps()) >= 2
        last = log.messages[mcap_io.TOPIC_METRICS][-1][1]
        for key in METRIC_KEYS:
            assert key.split(".")[-1] in last
        assert last["fallen"] == 1.0  # the log ends with the fall
        np.testing.assert_allclose(
            log.messages[mcap_io.TOPIC_JOINT_STATE][3][1]["position"],
            rec.fields["robot.joint_pos"][i, 3],
            rtol=1e-6,
        )
        # The official mcap reader agrees.
        with path.open("rb") as f:
            counts: dict[str, int] = {}
            for _, channel, _ in make_reader(f, validate_crcs=True).iter_messages():
                counts[channel.topic] = counts.get(channel.topic, 0) + 1
        assert counts == {t: len(m) for t, m in log.messages.items()}


def test_truncated_or_corrupt_episode_logs_raise(hold, tmp_path: Path) -> None:
    _, rec = hold
    path = write_episode_logs(rec, tmp_path)[0]
    data = path.read_bytes()
    for cut in (len(data) // 3, len(data) - 9):
        bad = tmp_path / f"cut_{cut}.mcap"
        bad.write_bytes(data[:cut])
        with pytest.raises(McapError, match=str(bad.name)):
            mcap_io.read_mcap(bad)
    flipped = bytearray(data)
    flipped[len(data) // 2] ^= 0xFF
    bad = tmp_path / "flipped.mcap"
    bad.write_bytes(bytes(flipped))
    with pytest.raises(McapError):
        mcap_io.read_mcap(bad)


def test_logs_need_recorded_plans(hold) -> None:
    _, rec = hold
    fields = {k: v for k, v in rec.fields.items() if k != "cache.plan_bk"}
    import dataclasses

    with pytest.raises(ValueError, match="record_plans"):
        episode_of(dataclasses.replace(rec, fields=fields), 0, "x")


def _mlp_export(env, path: Path, seed: int, hidden: tuple[int, ...] = (16,)) -> Path:
    """An exported MLP policy (random weights, a normaliser off the identity) that fits
    ``env``: what ``mjx-async export`` writes for a PPO run of that env."""
    import jax

    from mjx_async.export import ExportMetadata, export_policy
    from mjx_async.train import networks as nets
    from mjx_async.train import ppo
    from mjx_async.train.normalizer import normalizer_init

    obs, act = int(env.observation_size), int(env.action_size)
    cfg = ppo.PPOConfig(policy_hidden=hidden, normalize_obs=True)
    net = ppo.network_config(cfg, obs, act)
    norm = normalizer_init(obs)
    norm = norm.replace(mean=norm.mean + 0.01 * seed, count=norm.count + 10.0)
    state = SimpleNamespace(
        params=SimpleNamespace(policy=nets.policy_init(jax.random.PRNGKey(seed), net.policy)),
        normalizer=norm,
    )
    meta = ExportMetadata(
        joint_names=tuple(env.robot.joint_names),
        default_pose=np.zeros(act),
        action_scale=0.25,
        kp=40.0,
        kd=1.0,
        obs_segments=(("obs", obs),),
        control_dt_s=float(env.config.control_dt_s),
        extra={"env": "async3pt"},
    )
    return export_policy(state, cfg, path, metadata=meta)


def test_exports_of_one_architecture_share_one_compile(env, tmp_path: Path) -> None:
    """With --npz-forward jax an export's arrays are an argument of the compiled
    evaluation: a second export of the same architecture runs on the first one's compile
    and gives what its own Evaluator gives, bit for bit; an export of another architecture,
    or one run through the host callback, is refused that compile."""
    from mjx_async.eval.policies import npz_policy

    settings = EvalSettings(num_envs=NUM_ENVS, max_steps=40)
    a = npz_policy(_mlp_export(env, tmp_path / "a.npz", 1), forward="jax")
    b = npz_policy(_mlp_export(env, tmp_path / "b.npz", 2), forward="jax")
    ev = Evaluator(env, a, settings)
    rec_a = ev.run()
    assert ev.shares_program(b)
    rec_b = ev.run(policy=b)
    assert ev._chunk_fn._cache_size() == 1  # one compile for both
    assert rec_b.policy == "b" and rec_a.policy == "a"
    own = Evaluator(env, b, settings).run()
    for key, want in own.fields.items():
        np.testing.assert_array_equal(rec_b.fields[key], want, err_msg=key)
    moved = np.abs(rec_a.fields["robot.joint_pos"] - rec_b.fields["robot.joint_pos"]).max()
    assert moved > 1e-4  # b's arrays, not a's, were used
    np.testing.assert_array_equal(
        ev.run().fields["robot.joint_pos"], rec_a.fields["robot.joint_pos"]
    )  # a again
    wider = npz_policy(_mlp_export(env, tmp_path / "c.npz", 3, hidden=(8, 8)), forward="jax")
    host = npz_policy(tmp_path / "b.npz")
    for other in (wider, host):
        assert not ev.shares_program(other)
        with pytest.raises(ConfigError, match="does not share the compiled evaluation"):
            ev.run(policy=other)


def test_progress_says_when_it_compiles_and_after_each_batch(env) -> None:
    """Three clips in batches of two: a compile line on the first run only, then one line
    per batch (the program is the ``hold`` fixture's, a persistent-cache hit)."""
    ev = Evaluator(env, hold_policy(), SETTINGS, clip_ids=[0, 1, 0])
    lines: list[str] = []
    ev.run(progress=lines.append)
    assert lines[0].startswith("compiling the evaluation (2 batch(es) of 2 clips")
    assert [x.split(" (")[0] for x in lines[1:]] == ["batch 1/2 done", "batch 2/2 done"]
    assert "3 of 3 clips" in lines[2]
    again: list[str] = []
    ev.run(progress=again.append)
    assert [x.split(" (")[0] for x in again] == ["batch 1/2 done", "batch 2/2 done"]


def test_the_clips_are_arguments_of_the_compiled_evaluation_not_constants(env, hold) -> None:
    """Closed over, the bank (and any guidance) became constants of the compiled program:
    2.1 GB for the ood suite's 152 clips, which XLA compiled for over 25 min on a CPU."""
    import jax
    import jax.numpy as jnp

    ev, _ = hold
    bank_bytes = sum(np.asarray(x).nbytes for x in jax.tree_util.tree_leaves(env.bank))
    assert bank_bytes > 100_000
    b = ev.batch
    args = (
        ev._keys(ev.clip_ids[:b]),
        jnp.asarray(ev.clip_ids[:b], jnp.int32),
        jnp.zeros(b, jnp.int32),
        ev._period_steps(None),
        jnp.float32(1.0),
        ev._data,
    )
    state = ev._reset_fn(*args)
    traced = [
        ev._reset_fn.trace(*args),
        ev._chunk_fn.trace(state, jnp.float32(1.0), args[3], args[4], ev._params, ev._data),
    ]
    for t in traced:
        consts = sum(getattr(c, "nbytes", 0) for c in t.jaxpr.consts)
        # the model's and the robot's own arrays remain; no clip array is among them
        assert consts < bank_bytes / 4, (consts, bank_bytes)


def test_action_noise_is_seeded_per_clip_and_off_by_default(env, hold) -> None:
    """``action_noise_std`` perturbs every action (hold's zero actions become a random walk
    of PD targets): the same seed gives the same rollouts, another seed others, a clip's
    noise does not depend on its batch companions; bad values are refused by name."""
    import dataclasses

    _, quiet = hold
    ev = Evaluator(env, hold_policy(), dataclasses.replace(SETTINGS, action_noise_std=1.0))
    noisy = ev.run()
    q, q0 = noisy.fields["robot.joint_pos"], quiet.fields["robot.joint_pos"]
    assert np.abs(q[:, 5] - q0[:, 5]).max() > 1e-3  # the noise moved the joints
    again = ev.run()
    np.testing.assert_array_equal(q, again.fields["robot.joint_pos"])
    try:
        ev.clip_ids = np.asarray([1, 1])
        alone = ev.run()
    finally:
        ev.clip_ids = np.asarray([0, 1])
    np.testing.assert_array_equal(q[1, :10], alone.fields["robot.joint_pos"][0, :10])
    ev.settings = dataclasses.replace(ev.settings, seed=1)
    other = ev.run()
    assert np.abs(other.fields["robot.joint_pos"][:, 5] - q[:, 5]).max() > 1e-3
    for bad in (-0.1, float("nan"), float("inf"), True):
        with pytest.raises(ConfigError, match="action_noise_std must be a finite number >= 0"):
            EvalSettings(action_noise_std=bad)
