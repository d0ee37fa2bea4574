"""MCAP episode logs (JSON encoding, Foxglove well-known schemas) for Foxglove Studio.

One episode is a ``McapEpisode`` of per-step NumPy arrays ``[T, ...]`` at the control
rate (50 Hz). ``write_episode_mcap`` writes it atomically (temp file + ``os.replace``),
its chunks zstd-compressed by default (4.3-4.6x smaller than uncompressed for a 10 s
episode; ``compression="none"`` or ``"lz4"`` on request). ``read_mcap`` /
``read_episode_mcap`` read any JSON-encoded MCAP back, compressed or not, and reject a
malformed or truncated file with a ``McapError`` that names the file and the problem.

Channels (topic: schema, when):

* ``/tf``: ``foxglove.FrameTransforms``, every step: ``world -> pelvis`` (root pose) and
  ``world -> plan`` (the robot base at planning time ``b_{t_k}``).
* ``/robot/root_pose``: ``foxglove.PoseInFrame`` in ``world``, every step.
* ``/robot/joint_state``: ``mjx_async.JointState`` (plain JSON: ``name``, ``position``
  in rad), every step.
* ``/robot/keypoints``: ``foxglove.PosesInFrame`` in ``world``, every step, keypoints in
  ``keypoint_names`` order.
* ``/plan``: ``foxglove.SceneUpdate``, at the first step and whenever the cached plan or
  its base pose changes: one entity ``plan`` in frame ``plan`` with ``K x H`` spheres
  (keypoint-major: sphere ``k * H + i`` is waypoint ``i`` of keypoint ``k``), one colour per
  keypoint, and its per-keypoint arrows along the waypoints. Entities persist until
  replaced (lifetime 0).
* ``/metrics``: ``mjx_async.StepMetrics`` (plain JSON: ``timestamp`` and one number per
  metric), every step.

Log and publish times are ``start_time_ns + round(time_s * 1e9)``. Quaternions are w, x,
y, z in the arrays and Foxglove's ``{x, y, z, w}`` objects in the messages. This module
is core: it imports NumPy and ``mcap`` only, never JAX.
"""

from __future__ import annotations

import dataclasses
import importlib.util
import io
import json
import math
import os
import struct
import zlib
from collections.abc import Mapping, Sequence
from pathlib import Path
from typing import Any

import numpy as np
from mcap.records import Channel, DataEnd, Footer, Header, Message, Metadata, Schema, Statistics
from mcap.stream_reader import StreamReader
from mcap.writer import CompressionType, Writer

from mjx_async.errors import McapError, MjxAsyncError

#: Foxglove's well-known schema names this module writes (JSON encoding).
FOXGLOVE_SCHEMAS: frozenset[str] = frozenset(
    {
        "foxglove.FrameTransforms",
        "foxglove.PoseInFrame",
        "foxglove.PosesInFrame",
        "foxglove.SceneUpdate",
    }
)

TOPIC_TF = "/tf"
TOPIC_ROOT_POSE = "/robot/root_pose"
TOPIC_JOINT_STATE = "/robot/joint_state"
TOPIC_KEYPOINTS = "/robot/keypoints"
TOPIC_PLAN = "/plan"
TOPIC_METRICS = "/metrics"

WORLD_FRAME = "world"
ROOT_FRAME = "pelvis"
PLAN_FRAME = "plan"

CONTROL_DT_S = 0.02
#: Chunk compressions ``write_episode_mcap`` accepts: name -> (mcap type, module it needs).
COMPRESSIONS: dict[str, tuple[CompressionType, str | None]] = {
    "zstd": (CompressionType.ZSTD, "zstandard"),
    "lz4": (CompressionType.LZ4, "lz4"),
    "none": (CompressionType.NONE, None),
}
_MAGIC = b"\x89MCAP0\r\n"
_KEYPOINT_COLORS = (
    {"r": 1.0, "g": 0.8, "b": 0.1, "a": 1.0},
    {"r": 0.2, "g": 0.5, "b": 1.0, "a": 1.0},
    {"r": 1.0, "g": 0.3, "b": 0.3, "a": 1.0},
)


class EpisodeLogError(MjxAsyncError, ValueError):
    """An invalid ``McapEpisode`` (names the field, its shape or value)."""


# --------------------------------------------------------------------------- episode


@dataclasses.dataclass(frozen=True)
class McapEpisode:
    """One recorded episode, arrays over ``T`` control steps.

    Attributes:
      time_s: [T] strictly increasing step times (s), usually ``0.02 * arange(T)``.
      joint_pos_rad: [T, J] joint positions (rad).
      root_pose_w: [T, 7] pelvis pose in the world (m, wxyz).
      keypoint_pose_w: [T, K, 7] robot keypoint poses in the world.
      plan_bk: [T, H, K, 7] cached plan waypoints in ``b_{t_k}``.
      plan_base_pose_w: [T, 7] ``b_{t_k}``, the base pose at the plan's planning time.
      metrics: name -> [T] per-step scalar metrics (floats; bools become 0/1).
      joint_names: J joint names. keypoint_names: K keypoint names.
      name: episode name (stored in the file's metadata).
      start_time_ns: log time of ``time_s == 0``.
    """

    time_s: np.ndarray
    joint_pos_rad: np.ndarray
    root_pose_w: np.ndarray
    keypoint_pose_w: np.ndarray
    plan_bk: np.ndarray
    plan_base_pose_w: np.ndarray
    metrics: Mapping[str, np.ndarray]
    joint_names: Sequence[str]
    keypoint_names: Sequence[str]
    name: str = "episode"
    start_time_ns: int = 0

    def __post_init__(self) -> None:
        set_ = object.__setattr__
        t = np.asarray(self.time_s, np.float64)
        if t.ndim != 1 or t.size == 0:
            raise EpisodeLogError(f"time_s: expected a non-empty [T] array, got shape {t.shape}")
        n = t.size
        if not np.all(np.isfinite(t)) or np.any(np.diff(t) <= 0) or t[0] < 0:
            raise EpisodeLogError("time_s: must be finite, >= 0 and strictly increasing")
        set_(self, "time_s", t)
        jn = tuple(str(s) for s in self.joint_names)
        kn = tuple(str(s) for s in self.keypoint_names)
        set_(self, "joint_names", jn)
        set_(self, "keypoint_names", kn)
        shapes = {
            "joint_pos_rad": (n, len(jn)),
            "root_pose_w": (n, 7),
            "keypoint_pose_w": (n, len(kn), 7),
            "plan_base_pose_w": (n, 7),
        }
        for field, shape in shapes.items():
            a = np.asarray(getattr(self, field), np.float64)
            if a.shape != shape:
                raise EpisodeLogError(f"{field}: expected shape {list(shape)}, got {list(a.shape)}")
            if not np.all(np.isfinite(a)):
                raise EpisodeLogError(f"{field}: contains NaN or inf")
            set_(self, field, a)
        plan = np.asarray(self.plan_bk, np.float64)
        if plan.ndim != 4 or plan.shape[0] != n or plan.shape[2:] != (len(kn), 7):
            raise EpisodeLogError(
                f"plan_bk: expected shape [{n}, H, {len(kn)}, 7], got {list(plan.shape)}"
            )
        if not np.all(np.isfinite(plan)):
            raise EpisodeLogError("plan_bk: contains NaN or inf")
        set_(self, "plan_bk", plan)
        mets: dict[str, np.ndarray] = {}
        for key, val in self.metrics.items():
            a = np.asarray(val, np.float64)
            if a.shape != (n,):
                raise EpisodeLogError(
                    f"metrics[{key!r}]: expected shape [{n}], got {list(a.shape)}"
                )
            if key == "timestamp":
                raise EpisodeLogError("metrics: 'timestamp' is a reserved name")
            mets[str(key)] = a
        set_(self, "metrics", mets)
        if int(self.start_time_ns) < 0:
            raise EpisodeLogError(f"start_time_ns: must be >= 0, got {self.start_time_ns}")

    @property
    def num_steps(self) -> int:
        return int(self.time_s.size)

    def time_ns(self) -> np.ndarray:
        """[T] int64 log times (ns)."""
        return int(self.start_time_ns) + np.round(self.time_s * 1e9).astype(np.int64)

    def plan_update_steps(self) -> np.ndarray:
        """Indices of the steps where a ``/plan`` message is written (first + changes)."""
        changed = np.any(self.plan_bk[1:] != self.plan_bk[:-1], axis=(1, 2, 3)) | np.any(
            self.plan_base_pose_w[1:] != self.plan_base_pose_w[:-1], axis=1
        )
        return np.concatenate([[0], 1 + np.flatnonzero(changed)]).astype(np.int64)


# --------------------------------------------------------------------------- JSON schemas


def _obj(props: dict[str, Any]) -> dict[str, Any]:
    return {"type": "object", "properties": props}


_NUM = {"type": "number"}
_STR = {"type": "string"}
_TIME = _obj({"sec": {"type": "integer"}, "nsec": {"type": "integer"}})
_VEC3 = _obj({"x": _NUM, "y": _NUM, "z": _NUM})
_QUAT = _obj({"x": _NUM, "y": _NUM, "z": _NUM, "w": _NUM})
_POSE = _obj({"position": _VEC3, "orientation": _QUAT})
_COLOR = _obj({"r": _NUM, "g": _NUM, "b": _NUM, "a": _NUM})
_FRAME_TRANSFORM = _obj(
    {
        "timestamp": _TIME,
        "parent_frame_id": _STR,
        "child_frame_id": _STR,
        "translation": _VEC3,
        "rotation": _QUAT,
    }
)
_SPHERE = _obj({"pose": _POSE, "size": _VEC3, "color": _COLOR})
_ARROW = _obj(
    {
        "pose": _POSE,
        "shaft_length": _NUM,
        "shaft_diameter": _NUM,
        "head_length": _NUM,
        "head_diameter": _NUM,
        "color": _COLOR,
    }
)
_ENTITY = _obj(
    {
        "timestamp": _TIME,
        "frame_id": _STR,
        "id": _STR,
        "lifetime": _TIME,
        "frame_locked": {"type": "boolean"},
        "metadata": {"type": "array", "items": _obj({"key": _STR, "value": _STR})},
        "spheres": {"type": "array", "items": _SPHERE},
        "arrows": {"type": "array", "items": _ARROW},
        **{
            kind: {"type": "array", "items": {"type": "object"}}
            for kind in ("cubes", "cylinders", "lines", "triangles", "texts", "models")
        },
    }
)

#: schema name -> JSON Schema of the messages on it.
SCHEMAS: dict[str, dict[str, Any]] = {
    "foxglove.FrameTransforms": _obj({"transforms": {"type": "array", "items": _FRAME_TRANSFORM}}),
    "foxglove.PoseInFrame": _obj({"timestamp": _TIME, "frame_id": _STR, "pose": _POSE}),
    "foxglove.PosesInFrame": _obj(
        {"timestamp": _TIME, "frame_id": _STR, "poses": {"type": "array", "items": _POSE}}
    ),
    "foxglove.SceneUpdate": _obj(
        {
            "deletions": {
                "type": "array",
                "items": _obj({"timestamp": _TIME, "type": {"type": "integer"}, "id": _STR}),
            },
            "entities": {"type": "array", "items": _ENTITY},
        }
    ),
    "mjx_async.JointState": _obj(
        {
            "timestamp": _TIME,
            "name": {"type": "array", "items": _STR},
            "position": {"type": "array", "items": _NUM},
        }
    ),
    "mjx_async.StepMetrics": {
        "type": "object",
        "properties": {"timestamp": _TIME},
        "additionalProperties": {"type": ["number", "null"]},
    },
}

#: topic -> schema name.
TOPIC_SCHEMAS: dict[str, str] = {
    TOPIC_TF: "foxglove.FrameTransforms",
    TOPIC_ROOT_POSE: "foxglove.PoseInFrame",
    TOPIC_JOINT_STATE: "mjx_async.JointState",
    TOPIC_KEYPOINTS: "foxglove.PosesInFrame",
    TOPIC_PLAN: "foxglove.SceneUpdate",
    TOPIC_METRICS: "mjx_async.StepMetrics",
}


# --------------------------------------------------------------------------- messages


def _stamp(ns: int) -> dict[str, int]:
    return {"sec": int(ns // 1_000_000_000), "nsec": int(ns % 1_000_000_000)}


def _vec(p: np.ndarray) -> dict[str, float]:
    return {"x": float(p[0]), "y": float(p[1]), "z": float(p[2])}


def _quat(q_wxyz: np.ndarray) -> dict[str, float]:
    return {
        "x": float(q_wxyz[1]),
        "y": float(q_wxyz[2]),
        "z": float(q_wxyz[3]),
        "w": float(q_wxyz[0]),
    }


def _pose(T: np.ndarray) -> dict[str, Any]:
    return {"position": _vec(T[:3]), "orientation": _quat(T[3:7])}


def _transform(ns: int, parent: str, child: str, T: np.ndarray) -> dict[str, Any]:
    return {
        "timestamp": _stamp(ns),
        "parent_frame_id": parent,
        "child_frame_id": child,
        "translation": _vec(T[:3]),
        "rotation": _quat(T[3:7]),
    }


def _arrow_quat(d: np.ndarray) -> np.ndarray:
    """wxyz rotation taking +x to the unit direction of ``d`` (identity for ``d == 0``)."""
    n = float(np.linalg.norm(d))
    if n < 1e-9:
        return np.array([1.0, 0.0, 0.0, 0.0])
    u = d / n
    w = 1.0 + u[0]
    if w < 1e-9:  # opposite to +x: half turn about z
        return np.array([0.0, 0.0, 0.0, 1.0])
    q = np.array([w, 0.0, -u[2], u[1]])
    return q / np.linalg.norm(q)


def _plan_scene(ns: int, plan: np.ndarray, names: Sequence[str]) -> dict[str, Any]:
    """``[H, K, 7]`` plan -> one SceneUpdate entity of K x H spheres plus arrows."""
    h, k = plan.shape[0], plan.shape[1]
    spheres = []
    arrows = []
    for j in range(k):
        color = _KEYPOINT_COLORS[j % len(_KEYPOINT_COLORS)]
        for i in range(h):
            spheres.append(
                {"pose": _pose(plan[i, j]), "size": _vec(np.full(3, 0.03)), "color": color}
            )
        for i in range(h - 1):
            d = plan[i + 1, j, :3] - plan[i, j, :3]
            length = float(np.linalg.norm(d))
            arrows.append(
                {
                    "pose": {
                        "position": _vec(plan[i, j, :3]),
                        "orientation": _quat(_arrow_quat(d)),
                    },
                    "shaft_length": 0.7 * length,
                    "shaft_diameter": 0.005,
                    "head_length": 0.3 * length,
                    "head_diameter": 0.01,
                    "color": color,
                }
            )
    return {
        "deletions": [],
        "entities": [
            {
                "timestamp": _stamp(ns),
                "frame_id": PLAN_FRAME,
                "id": "plan",
                "lifetime": {"sec": 0, "nsec": 0},
                "frame_locked": True,
                "metadata": [
                    {"key": "horizon", "value": str(h)},
                    {"key": "keypoints", "value": ",".join(names)},
                ],
                "arrows": arrows,
                "cubes": [],
                "spheres": spheres,
                "cylinders": [],
                "lines": [],
                "triangles": [],
                "texts": [],
                "models": [],
            }
        ],
    }


def _finite_or_none(x: float) -> float | None:
    return float(x) if math.isfinite(x) else None


def episode_messages(episode: McapEpisode) -> list[tuple[str, int, dict[str, Any]]]:
    """All messages of ``episode`` as ``(topic, time_ns, message)`` in log-time order."""
    times = episode.time_ns()
    plan_steps = set(episode.plan_update_steps().tolist())
    out: list[tuple[str, int, dict[str, Any]]] = []
    for s in range(episode.num_steps):
        ns = int(times[s])
        st = _stamp(ns)
        out.append(
            (
                TOPIC_TF,
                ns,
                {
                    "transforms": [
                        _transform(ns, WORLD_FRAME, ROOT_FRAME, episode.root_pose_w[s]),
                        _transform(ns, WORLD_FRAME, PLAN_FRAME, episode.plan_base_pose_w[s]),
                    ]
                },
            )
        )
        out.append(
            (
                TOPIC_ROOT_POSE,
                ns,
                {"timestamp": st, "frame_id": WORLD_FRAME, "pose": _pose(episode.root_pose_w[s])},
            )
        )
        out.append(
            (
                TOPIC_JOINT_STATE,
                ns,
                {
                    "timestamp": st,
                    "name": list(episode.joint_names),
                    "position": [float(x) for x in episode.joint_pos_rad[s]],
                },
            )
        )
        out.append(
            (
                TOPIC_KEYPOINTS,
                ns,
                {
                    "timestamp": st,
                    "frame_id": WORLD_FRAME,
                    "poses": [_pose(p) for p in episode.keypoint_pose_w[s]],
                },
            )
        )
        if s in plan_steps:
            out.append(
                (TOPIC_PLAN, ns, _plan_scene(ns, episode.plan_bk[s], episode.keypoint_names))
            )
        met: dict[str, Any] = {"timestamp": st}
        met.update({k: _finite_or_none(float(v[s])) for k, v in episode.metrics.items()})
        out.append((TOPIC_METRICS, ns, met))
    return out


# --------------------------------------------------------------------------- write


def default_compression() -> str:
    """``"zstd"`` where ``zstandard`` is installed (a dependency of ``mcap``, so in every
    ``pip install``), else ``"none"`` (e.g. a machine given ``mcap`` with ``--no-deps``)."""
    return "zstd" if importlib.util.find_spec("zstandard") is not None else "none"


def _compression_type(compression: str) -> CompressionType:
    if compression not in COMPRESSIONS:
        raise EpisodeLogError(f"compression: {compression!r} is not one of {sorted(COMPRESSIONS)}")
    kind, module = COMPRESSIONS[compression]
    if module is not None and importlib.util.find_spec(module) is None:
        raise EpisodeLogError(
            f"compression {compression!r} needs the {module!r} package, which is not "
            "installed (pip install it, or write with compression='none')"
        )
    return kind


def write_episode_mcap(
    path: str | os.PathLike[str], episode: McapEpisode, compression: str | None = None
) -> Path:
    """Write ``episode`` to ``path`` (an ``.mcap``) atomically; returns the path.

    The file is chunked, each chunk compressed with ``compression`` (``"zstd"``,
    ``"lz4"`` or ``"none"``; default ``default_compression()``; Foxglove Studio and the
    ``mcap`` reader open all three), with chunk and data-section CRCs, a summary section
    (schemas, channels, statistics) and metadata ``episode`` (``name``, ``num_steps``,
    ``joint_names``, ``keypoint_names`` as JSON).
    """
    if not isinstance(episode, McapEpisode):
        raise EpisodeLogError(f"episode: expected a McapEpisode, got {type(episode).__name__}")
    kind = _compression_type(default_compression() if compression is None else compression)
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    tmp = path.with_name(path.name + ".tmp")
    try:
        with open(tmp, "wb") as f:
            writer = Writer(f, compression=kind, enable_crcs=True, enable_data_crcs=True)
            writer.start(profile="", library="mjx_async")
            channel_ids: dict[str, int] = {}
            for topic, schema_name in TOPIC_SCHEMAS.items():
                sid = writer.register_schema(
                    name=schema_name,
                    encoding="jsonschema",
                    data=json.dumps(SCHEMAS[schema_name]).encode(),
                )
                channel_ids[topic] = writer.register_channel(
                    topic=topic, message_encoding="json", schema_id=sid
                )
            seq: dict[str, int] = dict.fromkeys(TOPIC_SCHEMAS, 0)
            for topic, ns, msg in episode_messages(episode):
                writer.add_message(
                    channel_id=channel_ids[topic],
                    log_time=ns,
                    publish_time=ns,
                    sequence=seq[topic],
                    data=json.dumps(msg, allow_nan=False).encode(),
                )
                seq[topic] += 1
            writer.add_metadata(
                "episode",
                {
                    "name": episode.name,
                    "num_steps": str(episode.num_steps),
                    "joint_names": json.dumps(list(episode.joint_names)),
                    "keypoint_names": json.dumps(list(episode.keypoint_names)),
                },
            )
            writer.finish()
        os.replace(tmp, path)
    except BaseException:
        tmp.unlink(missing_ok=True)
        raise
    return path


# --------------------------------------------------------------------------- read


@dataclasses.dataclass(frozen=True)
class McapSummary:
    """What a file holds.

    Attributes:
      channels: topic -> {"schema": name, "schema_encoding", "message_encoding", "count"}.
      message_count: total messages.
      start_time_ns / end_time_ns: first / last log time (0 / 0 when empty).
      metadata: name -> key/value dict of the file's metadata records.
      profile / library: from the header.
    """

    channels: dict[str, dict[str, Any]]
    message_count: int
    start_time_ns: int
    end_time_ns: int
    metadata: dict[str, dict[str, str]]
    profile: str
    library: str


@dataclasses.dataclass(frozen=True)
class McapLog:
    """``messages``: topic -> [(log_time_ns, decoded JSON message)], in file order."""

    messages: dict[str, list[tuple[int, dict[str, Any]]]]
    summary: McapSummary


def _fail(path: Path, what: str) -> McapError:
    return McapError(f"{path}: {what}")


def _check_summary_crc(path: Path, data: bytes, footer: Footer) -> None:
    if footer.summary_start == 0 or footer.summary_crc == 0:
        return
    # Footer record: opcode (1) + length (8) + summary_start (8) + summary_offset_start (8)
    # + summary_crc (4), then the closing magic (8).
    end = len(data) - len(_MAGIC) - 4
    if not 0 < footer.summary_start <= end:
        raise _fail(path, f"footer summary_start {footer.summary_start} is outside the file")
    if zlib.crc32(data[footer.summary_start : end]) != footer.summary_crc:
        raise _fail(path, "summary section CRC mismatch (corrupted summary)")


def read_mcap(path: str | os.PathLike[str]) -> McapLog:
    """Read and validate a JSON-encoded MCAP file completely.

    Checks: non-empty, magic at both ends, every record parses, data-section, chunk and
    summary CRCs, nothing after the closing magic, every message on a known channel with
    a known schema, JSON message encoding, each message a JSON object, and the per-channel
    counts of the Statistics record (when present). Any failure raises ``McapError``
    naming ``path`` and the problem.
    """
    path = Path(path)
    try:
        data = path.read_bytes()
    except OSError as e:
        raise _fail(path, f"cannot read file ({e.strerror or e})") from e
    if not data:
        raise _fail(path, "empty file (0 bytes), not an MCAP")
    if not data.startswith(_MAGIC):
        raise _fail(path, "not an MCAP file (missing leading magic)")
    if len(data) < 2 * len(_MAGIC) or not data.endswith(_MAGIC):
        raise _fail(path, f"truncated MCAP ({len(data)} bytes, missing closing magic)")
    stream = io.BytesIO(data)
    schemas: dict[int, Schema] = {}
    channels: dict[int, Channel] = {}
    messages: dict[int, list[tuple[int, dict[str, Any]]]] = {}
    metadata: dict[str, dict[str, str]] = {}
    header: Header | None = None
    footer: Footer | None = None
    stats: Statistics | None = None
    data_end = False
    try:
        for record in StreamReader(stream, validate_crcs=True).records:
            if header is None:
                if not isinstance(record, Header):
                    raise _fail(path, f"first record is {type(record).__name__}, expected Header")
                header = record
            elif isinstance(record, Schema):
                schemas[record.id] = record
            elif isinstance(record, Channel):
                channels[record.id] = record
            elif isinstance(record, Message):
                if data_end:
                    raise _fail(path, "message record after DataEnd")
                messages.setdefault(record.channel_id, []).append((record.log_time, record.data))  # type: ignore[arg-type]
            elif isinstance(record, Metadata):
                metadata[record.name] = dict(record.metadata)
            elif isinstance(record, Statistics):
                stats = record
            elif isinstance(record, DataEnd):
                data_end = True
            elif isinstance(record, Footer):
                footer = record
    except McapError:  # ours, already names the file
        raise
    except (struct.error, EOFError, IndexError) as e:
        raise _fail(path, f"truncated or malformed MCAP ({type(e).__name__}: {e})") from e
    except Exception as e:  # any parser failure means a malformed file
        raise _fail(path, f"malformed MCAP ({type(e).__name__}: {e})") from e
    if header is None or footer is None:
        raise _fail(path, "no Header or Footer record")
    if not data_end:
        raise _fail(path, "no DataEnd record")
    if stream.tell() != len(data):
        raise _fail(path, f"{len(data) - stream.tell()} unexpected bytes after the closing magic")
    _check_summary_crc(path, data, footer)

    out: dict[str, list[tuple[int, dict[str, Any]]]] = {}
    summary_channels: dict[str, dict[str, Any]] = {}
    for cid, ch in channels.items():
        if ch.schema_id != 0 and ch.schema_id not in schemas:
            raise _fail(path, f"channel {ch.topic!r} refers to unknown schema id {ch.schema_id}")
        if ch.message_encoding != "json":
            raise _fail(
                path,
                f"channel {ch.topic!r}: message encoding {ch.message_encoding!r}, expected 'json'",
            )
        sch = schemas.get(ch.schema_id)
        decoded = []
        for t, raw in messages.get(cid, []):
            try:
                msg = json.loads(bytes(raw))
            except (UnicodeDecodeError, json.JSONDecodeError) as e:
                raise _fail(
                    path, f"channel {ch.topic!r}: message at {t} ns is not valid JSON ({e})"
                ) from e
            if not isinstance(msg, dict):
                raise _fail(path, f"channel {ch.topic!r}: message at {t} ns is not a JSON object")
            decoded.append((int(t), msg))
        out[ch.topic] = decoded
        summary_channels[ch.topic] = {
            "schema": sch.name if sch else "",
            "schema_encoding": sch.encoding if sch else "",
            "message_encoding": ch.message_encoding,
            "count": len(decoded),
        }
        if stats is not None and stats.channel_message_counts.get(cid, 0) != len(decoded):
            raise _fail(
                path,
                f"channel {ch.topic!r}: {len(decoded)} messages, statistics record says "
                f"{stats.channel_message_counts.get(cid, 0)}",
            )
    unknown = set(messages) - set(channels)
    if unknown:
        raise _fail(path, f"messages on unknown channel ids {sorted(unknown)}")
    times = [t for msgs in out.values() for t, _ in msgs]
    return McapLog(
        messages=out,
        summary=McapSummary(
            channels=summary_channels,
            message_count=len(times),
            start_time_ns=min(times) if times else 0,
            end_time_ns=max(times) if times else 0,
            metadata=metadata,
            profile=header.profile,
            library=header.library,
        ),
    )


def read_episode_mcap(path: str | os.PathLike[str]) -> dict[str, list[tuple[int, dict[str, Any]]]]:
    """``topic -> [(log_time_ns, message dict)]`` of a file (see ``read_mcap``)."""
    return read_mcap(path).messages


def mcap_summary(path: str | os.PathLike[str]) -> McapSummary:
    """Channels, schemas and message counts of a file (see ``read_mcap``)."""
    return read_mcap(path).summary
