"""MCAP episode logs (mjx_async/mcap_io.py) and the rollout glue (eval/episode_log.py)."""

from __future__ import annotations

import json
from pathlib import Path
from types import SimpleNamespace

import numpy as np
import pytest
from mcap.reader import make_reader
from mcap.writer import CompressionType, Writer

from mjx_async import mcap_io
from mjx_async.errors import McapError
from mjx_async.eval import episode_log
from mjx_async.eval import metrics as mt
from mjx_async.mcap_io import EpisodeLogError
from mjx_async.robot import JOINT_NAMES, KEYPOINT_NAMES

# Foxglove's well-known message schemas (docs.foxglove.dev, "Message schemas").
FOXGLOVE_WELL_KNOWN = {
    "foxglove.ArrowPrimitive",
    "foxglove.CameraCalibration",
    "foxglove.CircleAnnotation",
    "foxglove.Color",
    "foxglove.CompressedImage",
    "foxglove.CompressedVideo",
    "foxglove.CubePrimitive",
    "foxglove.CylinderPrimitive",
    "foxglove.FrameTransform",
    "foxglove.FrameTransforms",
    "foxglove.GeoJSON",
    "foxglove.Grid",
    "foxglove.ImageAnnotations",
    "foxglove.KeyValuePair",
    "foxglove.LaserScan",
    "foxglove.LinePrimitive",
    "foxglove.LocationFix",
    "foxglove.Log",
    "foxglove.ModelPrimitive",
    "foxglove.PackedElementField",
    "foxglove.Point2",
    "foxglove.Point3",
    "foxglove.PointCloud",
    "foxglove.PointsAnnotation",
    "foxglove.Pose",
    "foxglove.PoseInFrame",
    "foxglove.PosesInFrame",
    "foxglove.Quaternion",
    "foxglove.RawImage",
    "foxglove.SceneEntity",
    "foxglove.SceneEntityDeletion",
    "foxglove.SceneUpdate",
    "foxglove.SpherePrimitive",
    "foxglove.TextAnnotation",
    "foxglove.TextPrimitive",
    "foxglove.TriangleListPrimitive",
    "foxglove.Vector2",
    "foxglove.Vector3",
}

T, H, K, J = 12, 4, 3, 29
UPDATES = (0, 5, 10)  # plan updates every 5 steps


def _quat(angle: np.ndarray) -> np.ndarray:
    """[n, 4] wxyz rotation about z."""
    return np.stack([np.cos(angle / 2), 0 * angle, 0 * angle, np.sin(angle / 2)], -1)


def _episode(t: int = T, **kw: object) -> mcap_io.McapEpisode:
    rng = np.random.default_rng(0)
    s = np.arange(t)
    root = np.concatenate([np.stack([0.01 * s, 0 * s, 0.75 + 0 * s], -1), _quat(0.1 * s)], -1)
    kp = np.concatenate(
        [rng.normal(size=(t, K, 3)), np.broadcast_to(_quat(0.2 * s)[:, None], (t, K, 4))], -1
    )
    plan_start = np.maximum.accumulate(np.where(np.isin(s, UPDATES), s, 0))
    plan = np.zeros((t, H, K, 7))
    plan[..., 0] = plan_start[:, None, None] + np.arange(H)[None, :, None]
    plan[..., 1] = np.arange(K)[None, None, :]
    plan[..., 3] = 1.0
    base = root[plan_start]
    args: dict[str, object] = dict(
        time_s=0.02 * s,
        joint_pos_rad=rng.uniform(-1, 1, size=(t, J)),
        root_pose_w=root,
        keypoint_pose_w=kp,
        plan_bk=plan,
        plan_base_pose_w=base,
        metrics={"planning_pos_err_m": 0.01 * s, "fallen": np.zeros(t, bool)},
        joint_names=JOINT_NAMES,
        keypoint_names=KEYPOINT_NAMES,
        name="unit",
    )
    args.update(kw)
    return mcap_io.McapEpisode(**args)  # type: ignore[arg-type]


@pytest.fixture(scope="module", params=["zstd", "lz4", "none"])
def written(
    request: pytest.FixtureRequest, tmp_path_factory: pytest.TempPathFactory
) -> tuple[Path, mcap_io.McapEpisode]:
    """The unit episode written with each chunk compression: every reader test (contents,
    truncation, flipped bytes) runs on all three."""
    ep = _episode()
    path = tmp_path_factory.mktemp(f"mcap_{request.param}") / "ep.mcap"
    return mcap_io.write_episode_mcap(path, ep, compression=request.param), ep


def test_compression_is_zstd_by_default_and_changes_only_the_size(tmp_path):
    ep = _episode(t=200)
    assert mcap_io.default_compression() == "zstd"  # zstandard is a dependency of mcap
    default = mcap_io.write_episode_mcap(tmp_path / "default.mcap", ep)
    plain = mcap_io.write_episode_mcap(tmp_path / "plain.mcap", ep, compression="none")
    assert default.stat().st_size < 0.5 * plain.stat().st_size
    with open(default, "rb") as f:
        chunks = {c.compression for c in make_reader(f).get_summary().chunk_indexes}
    assert chunks == {"zstd"}
    assert mcap_io.read_mcap(default) == mcap_io.read_mcap(plain)


def test_bad_or_unavailable_compression(tmp_path, monkeypatch):
    with pytest.raises(EpisodeLogError, match="'brotli' is not one of"):
        mcap_io.write_episode_mcap(tmp_path / "a.mcap", _episode(), compression="brotli")
    real = mcap_io.importlib.util.find_spec
    monkeypatch.setattr(
        mcap_io.importlib.util,
        "find_spec",
        lambda name, *a: None if name == "zstandard" else real(name, *a),
    )
    with pytest.raises(EpisodeLogError, match="needs the 'zstandard' package"):
        mcap_io.write_episode_mcap(tmp_path / "b.mcap", _episode(), compression="zstd")
    assert not (tmp_path / "b.mcap").exists() and not list(tmp_path.iterdir())
    assert mcap_io.default_compression() == "none"  # a --no-deps install writes plain chunks
    path = mcap_io.write_episode_mcap(tmp_path / "c.mcap", _episode())
    assert mcap_io.read_mcap(path).summary.channels["/plan"]["count"] == len(UPDATES)


def test_roundtrip_counts_and_schemas(written):
    path, _ = written
    log = mcap_io.read_mcap(path)
    counts = {topic: info["count"] for topic, info in log.summary.channels.items()}
    assert counts == {
        "/tf": T,
        "/robot/root_pose": T,
        "/robot/joint_state": T,
        "/robot/keypoints": T,
        "/plan": len(UPDATES),
        "/metrics": T,
    }
    assert log.summary.message_count == 5 * T + len(UPDATES)
    assert log.summary.start_time_ns == 0 and log.summary.end_time_ns == 20_000_000 * (T - 1)
    assert log.summary.metadata["episode"]["name"] == "unit"
    assert json.loads(log.summary.metadata["episode"]["joint_names"]) == list(JOINT_NAMES)
    for topic, info in log.summary.channels.items():
        assert info["message_encoding"] == "json" and info["schema_encoding"] == "jsonschema"
        if info["schema"].startswith("foxglove."):
            assert info["schema"] in FOXGLOVE_WELL_KNOWN, topic
    assert mcap_io.FOXGLOVE_SCHEMAS <= FOXGLOVE_WELL_KNOWN
    assert log.summary.channels["/plan"]["schema"] == "foxglove.SceneUpdate"
    assert log.summary.channels["/tf"]["schema"] == "foxglove.FrameTransforms"
    assert log.messages == mcap_io.read_episode_mcap(path)
    assert mcap_io.mcap_summary(path) == log.summary
    assert [t for t, _ in log.messages["/plan"]] == [20_000_000 * u for u in UPDATES]


def test_readable_by_the_mcap_library(written):
    path, _ = written
    with open(path, "rb") as f:
        reader = make_reader(f, validate_crcs=True)
        summary = reader.get_summary()
        assert summary is not None and summary.statistics is not None
        names = {s.name for s in summary.schemas.values()}
        assert names == set(mcap_io.TOPIC_SCHEMAS.values())
        topics: dict[str, int] = {}
        for schema, channel, message in reader.iter_messages():
            assert schema is not None and schema.encoding == "jsonschema"
            json.loads(schema.data)  # each schema is valid JSON (a JSON Schema)
            assert isinstance(json.loads(message.data), dict)
            topics[channel.topic] = topics.get(channel.topic, 0) + 1
    assert topics["/plan"] == len(UPDATES) and topics["/robot/joint_state"] == T


def test_message_contents(written):
    path, ep = written
    msgs = mcap_io.read_episode_mcap(path)
    s = 7
    t_ns, js = msgs["/robot/joint_state"][s]
    assert t_ns == 140_000_000 and js["timestamp"] == {"sec": 0, "nsec": 140_000_000}
    assert js["name"] == list(JOINT_NAMES)
    np.testing.assert_allclose(js["position"], ep.joint_pos_rad[s])
    # Root pose: wxyz in the arrays, {x, y, z, w} in Foxglove messages.
    pose = msgs["/robot/root_pose"][s][1]
    assert pose["frame_id"] == "world"
    q = ep.root_pose_w[s, 3:]
    o = pose["pose"]["orientation"]
    np.testing.assert_allclose([o["w"], o["x"], o["y"], o["z"]], q)
    np.testing.assert_allclose(pose["pose"]["position"]["x"], 0.07)
    tf = msgs["/tf"][s][1]["transforms"]
    assert [(x["parent_frame_id"], x["child_frame_id"]) for x in tf] == [
        ("world", "pelvis"),
        ("world", "plan"),
    ]
    np.testing.assert_allclose(tf[1]["translation"]["x"], ep.root_pose_w[5, 0])  # b_tk = step 5
    kps = msgs["/robot/keypoints"][s][1]["poses"]
    assert len(kps) == K
    np.testing.assert_allclose(
        [[p["position"][a] for a in "xyz"] for p in kps], ep.keypoint_pose_w[s, :, :3]
    )
    # Plan at update 5: one entity in frame "plan", K x H spheres, keypoint-major.
    scene = msgs["/plan"][1][1]
    (ent,) = scene["entities"]
    assert ent["frame_id"] == "plan" and ent["id"] == "plan"
    assert len(ent["spheres"]) == K * H and len(ent["arrows"]) == K * (H - 1)
    sph = ent["spheres"]
    xs = [sp["pose"]["position"]["x"] for sp in sph]
    ys = [sp["pose"]["position"]["y"] for sp in sph]
    assert xs == [5.0 + i for _ in range(K) for i in range(H)]
    assert ys == [float(k) for k in range(K) for _ in range(H)]
    m = msgs["/metrics"][s][1]
    assert m["fallen"] == 0.0
    np.testing.assert_allclose(m["planning_pos_err_m"], 0.07)


def test_nan_metric_is_written_as_null(tmp_path):
    ep = _episode(metrics={"x": np.array([np.nan] + [1.0] * (T - 1))})
    msgs = mcap_io.read_episode_mcap(mcap_io.write_episode_mcap(tmp_path / "n.mcap", ep))
    assert msgs["/metrics"][0][1]["x"] is None and msgs["/metrics"][1][1]["x"] == 1.0


def test_write_is_atomic(tmp_path, monkeypatch):
    path = mcap_io.write_episode_mcap(tmp_path / "a.mcap", _episode())
    before = path.read_bytes()

    def boom(episode: object) -> list[object]:
        raise RuntimeError("disk full")

    monkeypatch.setattr(mcap_io, "episode_messages", boom)
    with pytest.raises(RuntimeError, match="disk full"):
        mcap_io.write_episode_mcap(path, _episode(t=3))
    assert path.read_bytes() == before
    assert sorted(p.name for p in tmp_path.iterdir()) == ["a.mcap"]


@pytest.mark.parametrize(
    "kw, match",
    [
        (dict(time_s=np.zeros(T)), "time_s"),
        (dict(joint_pos_rad=np.zeros((T, 28))), "joint_pos_rad: expected shape"),
        (dict(root_pose_w=np.full((T, 7), np.nan)), "root_pose_w: contains NaN"),
        (dict(plan_bk=np.zeros((T, H, 2, 7))), "plan_bk"),
        (dict(metrics={"m": np.zeros(T + 1)}), r"metrics\['m'\]"),
        (dict(keypoint_pose_w=np.zeros((T, 2, 7))), "keypoint_pose_w"),
    ],
)
def test_bad_episode(kw, match):
    with pytest.raises(mcap_io.EpisodeLogError, match=match):
        _episode(**kw)


# --------------------------------------------------------------------------- bad files


def _expect_mcap_error(path: Path, match: str | None = None) -> McapError:
    with pytest.raises(McapError) as info:
        mcap_io.read_mcap(path)
    assert str(path) in str(info.value)
    if match is not None:
        assert match in str(info.value), str(info.value)
    return info.value


def test_empty_missing_and_non_mcap(tmp_path):
    empty = tmp_path / "empty.mcap"
    empty.write_bytes(b"")
    _expect_mcap_error(empty, "empty file")
    _expect_mcap_error(tmp_path / "missing.mcap", "cannot read")
    text = tmp_path / "notes.mcap"
    text.write_text("hello, this is not an mcap file\n" * 10)
    _expect_mcap_error(text, "not an MCAP")
    npz = tmp_path / "x.mcap"
    with open(npz, "wb") as f:
        np.savez(f, a=np.zeros(3))
    _expect_mcap_error(npz, "not an MCAP")


def test_truncated_at_many_offsets(written, tmp_path):
    path, _ = written
    data = path.read_bytes()
    n = len(data)
    offsets = sorted(
        {1, 7, 8, 9, 16, 40, 100, n // 3, n // 2, n - 200, n - 40, n - 9, n - 8, n - 1}
    )
    offsets += list(range(8, n, max(1, n // 40)))
    for off in offsets:
        bad = tmp_path / f"trunc_{off}.mcap"
        bad.write_bytes(data[:off])
        _expect_mcap_error(bad)


def test_flipped_bytes_are_detected(written, tmp_path):
    path, _ = written
    data = path.read_bytes()
    n = len(data)
    positions = sorted(
        {0, 3, 8, 9, 20, n // 2, n - 30, n - 10, n - 1, *range(10, n, max(1, n // 60))}
    )
    for pos in positions:
        buf = bytearray(data)
        buf[pos] ^= 0xFF
        bad = tmp_path / "flip.mcap"
        bad.write_bytes(bytes(buf))
        _expect_mcap_error(bad)


def test_trailing_garbage(written, tmp_path):
    path, _ = written
    bad = tmp_path / "trail.mcap"
    bad.write_bytes(path.read_bytes() + b"junk\x89MCAP0\r\n")
    _expect_mcap_error(bad, "unexpected bytes after the closing magic")


def test_non_json_message_is_rejected(tmp_path):
    bad = tmp_path / "bad_json.mcap"
    with open(bad, "wb") as f:
        w = Writer(f, compression=CompressionType.NONE)
        w.start()
        sid = w.register_schema("mjx_async.StepMetrics", "jsonschema", b"{}")
        cid = w.register_channel("/metrics", "json", sid)
        w.add_message(cid, log_time=0, publish_time=0, data=b"{not json")
        w.finish()
    _expect_mcap_error(bad, "not valid JSON")
    arr = tmp_path / "array.mcap"
    with open(arr, "wb") as f:
        w = Writer(f, compression=CompressionType.NONE)
        w.start()
        cid = w.register_channel("/x", "json", 0)
        w.add_message(cid, log_time=0, publish_time=0, data=b"[1, 2]")
        w.finish()
    _expect_mcap_error(arr, "not a JSON object")


# --------------------------------------------------------------------------- glue


def _record(t: int = T, n: int = 2) -> SimpleNamespace:
    """A fake stacked EnvState ``[T, N, ...]`` (attribute paths as in envs.state)."""
    ep = _episode(t)
    tile = lambda a: np.repeat(np.asarray(a)[:, None], n, axis=1)  # noqa: E731
    s = np.arange(t)
    ssu = s - np.maximum.accumulate(np.where(np.isin(s, UPDATES), s, 0))
    terminated = np.zeros((t, n), bool)
    terminated[7, 1] = True  # env 1 falls at step 7
    fallen = terminated.copy()
    return SimpleNamespace(
        robot=SimpleNamespace(
            joint_pos=tile(ep.joint_pos_rad),
            root_pose_w=tile(ep.root_pose_w),
            keypoint_pose_w=tile(ep.keypoint_pose_w),
        ),
        cache=SimpleNamespace(
            plan_bk=tile(ep.plan_bk),
            base_pose_w=tile(ep.plan_base_pose_w),
            steps_since_update=tile(ssu),
            index_rate=None,
        ),
        metrics=SimpleNamespace(
            planning_pos_err_m=tile(0.01 * np.ones(t)),
            planning_rot_err_rad=tile(np.zeros(t)),
            local_pos_err_m=tile(0.02 * np.ones(t)),
            local_rot_err_rad=tile(np.zeros(t)),
            joint_limit_margin=tile(0.3 * np.ones(t)),
            fallen=fallen,
        ),
        reward=tile(np.ones(t)),
        terminated=terminated,
        truncated=np.zeros((t, n), bool),
        clip_idx=np.tile(np.array([4, 9]), (t, 1)),
    )


def test_episode_log_from_record(tmp_path):
    rec = _record()
    ep0 = episode_log.episode_from_record(rec, env_index=0, name="env0")
    assert ep0.num_steps == T
    ep1 = episode_log.episode_from_record(rec, env_index=1)
    assert ep1.num_steps == 8  # cut after the fall at step 7
    assert set(ep1.metrics) == {
        "steps_since_update",
        *episode_log.METRIC_FIELDS,
        *episode_log.EXTRA_SCALARS,
    }
    path = episode_log.write_episode_log(tmp_path / "e.mcap", rec, env_index=1)
    msgs = mcap_io.read_episode_mcap(path)
    assert len(msgs["/robot/joint_state"]) == 8
    assert len(msgs["/plan"]) == 2  # updates at 0 and 5
    assert msgs["/metrics"][7][1]["terminated"] == 1.0
    np.testing.assert_allclose(
        msgs["/robot/joint_state"][3][1]["position"], rec.robot.joint_pos[3, 1]
    )
    # A flat mapping of dotted paths for one env works too.
    flat = {
        "robot.joint_pos": rec.robot.joint_pos[:, 0],
        "robot.root_pose_w": rec.robot.root_pose_w[:, 0],
        "robot.keypoint_pose_w": rec.robot.keypoint_pose_w[:, 0],
        "cache.plan_bk": rec.cache.plan_bk[:, 0],
        "cache.base_pose_w": rec.cache.base_pose_w[:, 0],
        "cache.steps_since_update": rec.cache.steps_since_update[:, 0],
        **{f"metrics.{f}": getattr(rec.metrics, f)[:, 0] for f in episode_log.METRIC_FIELDS},
    }
    ep = episode_log.episode_from_record(flat)
    assert ep.num_steps == T and "reward" not in ep.metrics


def test_episode_log_bad_record():
    rec = _record()
    with pytest.raises(mcap_io.EpisodeLogError, match="pass env_index"):
        episode_log.episode_from_record(rec)
    with pytest.raises(mcap_io.EpisodeLogError, match="env_index 5 out of range"):
        episode_log.episode_from_record(rec, env_index=5)
    del rec.cache.plan_bk
    with pytest.raises(mcap_io.EpisodeLogError, match=r"missing field 'cache\.plan_bk'"):
        episode_log.episode_from_record(rec, env_index=0)


def test_rollout_batch_from_record():
    rec = _record()
    agg = mt.evaluate(episode_log.rollout_batch_from_record(rec))
    assert agg["success_rate"] == 0.5
    np.testing.assert_allclose(agg["pos_1s_cm"], 1.0)
    np.testing.assert_allclose(agg["pos_loc_cm"], 2.0)
    np.testing.assert_allclose(agg["joint_limit_margin"], 0.3)
    rows = mt.per_clip_table(mt.evaluate_rollouts(episode_log.rollout_batch_from_record(rec)))
    assert [r["clip_idx"] for r in rows] == [4, 9]
    rng = np.array([[-1.0, 1.0]] * J)
    b = episode_log.rollout_batch_from_record(rec, rng)
    assert b.joint_pos_rad is not None and b.joint_pos_rad.shape == (2, T, J)
    assert b.valid is not None and b.valid[1].sum() == 8 and b.valid[0].all()


def test_record_paths_match_env_state_fields():
    """The dotted paths episode_log reads exist on envs.state's pytrees (imports JAX only)."""
    import dataclasses

    from mjx_async.envs.plan_cache import PlanCache
    from mjx_async.envs.state import EnvState, Metrics, RobotState

    def names(cls: type) -> set[str]:
        return {f.name for f in dataclasses.fields(cls)}

    assert set(episode_log.METRIC_FIELDS) <= names(Metrics)
    assert {"joint_pos", "root_pose_w", "keypoint_pose_w"} <= names(RobotState)
    assert {"plan_bk", "base_pose_w", "steps_since_update"} <= names(PlanCache)
    assert {"robot", "cache", "metrics", "clip_idx", *episode_log.EXTRA_SCALARS} <= names(EnvState)


# Top-level fields of the Foxglove schemas (docs.foxglove.dev message schemas).
FOXGLOVE_FIELDS = {
    "foxglove.FrameTransforms": {"transforms"},
    "foxglove.PoseInFrame": {"timestamp", "frame_id", "pose"},
    "foxglove.PosesInFrame": {"timestamp", "frame_id", "poses"},
    "foxglove.SceneUpdate": {"deletions", "entities"},
}


def test_messages_follow_their_schemas(written):
    path, _ = written
    log = mcap_io.read_mcap(path)
    for topic, msgs in log.messages.items():
        name = log.summary.channels[topic]["schema"]
        schema = mcap_io.SCHEMAS[name]
        for _, msg in msgs:
            if name in FOXGLOVE_FIELDS:
                assert set(msg) == FOXGLOVE_FIELDS[name], (topic, set(msg))
            if "additionalProperties" not in schema:
                assert set(msg) <= set(schema["properties"]), topic
    frame = log.messages["/tf"][0][1]["transforms"][0]
    assert set(frame) == {
        "timestamp",
        "parent_frame_id",
        "child_frame_id",
        "translation",
        "rotation",
    }
    ent = log.messages["/plan"][0][1]["entities"][0]
    assert set(ent) <= set(
        mcap_io.SCHEMAS["foxglove.SceneUpdate"]["properties"]["entities"]["items"]["properties"]
    )
    assert set(ent["spheres"][0]) == {"pose", "size", "color"}
