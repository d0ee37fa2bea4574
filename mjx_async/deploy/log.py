"""The runner's MCAP log: everything, streamed while it runs (JSON, opens in Foxglove).

Channels (topic: schema): the episode channels of ``mjx_async.mcap_io`` with its schemas
(``/tf`` ``world -> pelvis`` and ``world -> plan`` (``b_{t_k}``), ``/robot/root_pose``,
``/robot/joint_state``, ``/robot/keypoints``, ``/plan`` as a ``foxglove.SceneUpdate``
whenever a plan is accepted, ``/metrics`` with the per-step numbers: mode, time index,
timing, errors) where the robot's world pose is known, plus:

* ``/deploy/plan``: ``mjx_async.DeployPlan``: every plan as received: ``arrival_s``,
  ``accepted``, ``reason`` (why it was rejected) and ``plan`` (``messages.plan_to_json``);
  this is what ``McapPlanReplay`` replays;
* ``/deploy/observation``: ``mjx_async.Vector`` (``timestamp``, ``data``): the flat policy
  observation of each policy step;
* ``/deploy/action``: ``mjx_async.Vector``: ``data`` = the clipped action, ``target`` = the
  joint targets sent (rad), ``mode``;
* ``/deploy/log``: ``foxglove.Log``: mode changes, rejected plans, faults.

Messages are queued and written by a background thread; ``close`` finishes the file
(written to ``<path>.tmp`` and renamed, so an interrupted run leaves no half file under
the final name; the ``.tmp`` keeps what was written).
"""

from __future__ import annotations

import json
import os
import queue
import threading
from pathlib import Path
from typing import Any

import numpy as np
from mcap.writer import Writer

from mjx_async import mcap_io as mio

TOPIC_DEPLOY_PLAN = "/deploy/plan"
TOPIC_OBSERVATION = "/deploy/observation"
TOPIC_ACTION = "/deploy/action"
TOPIC_LOG = "/deploy/log"

_NUM = {"type": "number"}
_ARR = {"type": "array", "items": _NUM}
_TIME = mio.SCHEMAS["foxglove.PoseInFrame"]["properties"]["timestamp"]

SCHEMAS: dict[str, dict[str, Any]] = {
    **mio.SCHEMAS,
    "mjx_async.DeployPlan": {
        "type": "object",
        "properties": {
            "timestamp": _TIME,
            "arrival_s": _NUM,
            "accepted": {"type": "boolean"},
            "reason": {"type": "string"},
            "plan": {"type": ["object", "null"]},
        },
    },
    "mjx_async.Vector": {
        "type": "object",
        "properties": {
            "timestamp": _TIME,
            "data": _ARR,
            "target": _ARR,
            "mode": {"type": "string"},
        },
    },
    "foxglove.Log": {
        "type": "object",
        "properties": {
            "timestamp": _TIME,
            "level": {"type": "integer"},
            "message": {"type": "string"},
            "name": {"type": "string"},
            "file": {"type": "string"},
            "line": {"type": "integer"},
        },
    },
}
TOPIC_SCHEMAS: dict[str, str] = {
    **mio.TOPIC_SCHEMAS,
    TOPIC_DEPLOY_PLAN: "mjx_async.DeployPlan",
    TOPIC_OBSERVATION: "mjx_async.Vector",
    TOPIC_ACTION: "mjx_async.Vector",
    TOPIC_LOG: "foxglove.Log",
}
#: foxglove.Log levels.
INFO, WARNING, ERROR = 2, 3, 4


def _ns(t_s: float) -> int:
    return max(0, round(t_s * 1e9))


def _floats(a: np.ndarray) -> list[float]:
    return [float(x) for x in np.asarray(a, np.float64).reshape(-1)]


class DeployLog:
    """Streaming MCAP writer of a run (see the module docstring).

    Args:
      path: the ``.mcap`` file.
      joint_names / keypoint_names: for the joint-state and keypoint messages.
      observations: also log the flat observation of every policy step.
    """

    def __init__(
        self,
        path: str | os.PathLike[str],
        joint_names: tuple[str, ...],
        keypoint_names: tuple[str, ...] = ("head", "left_hand", "right_hand"),
        observations: bool = True,
    ) -> None:
        self.path = Path(path)
        self.path.parent.mkdir(parents=True, exist_ok=True)
        self.tmp = self.path.with_name(self.path.name + ".tmp")
        self.joint_names = tuple(joint_names)
        self.keypoint_names = tuple(keypoint_names)
        self.observations = observations
        self._f = open(self.tmp, "wb")  # noqa: SIM115 (closed in close())
        kind = mio._compression_type(mio.default_compression())
        self._w = Writer(self._f, compression=kind, enable_crcs=True, enable_data_crcs=True)
        self._w.start(profile="", library="mjx_async.deploy")
        self._ch: dict[str, int] = {}
        for topic, schema in TOPIC_SCHEMAS.items():
            sid = self._w.register_schema(
                name=schema, encoding="jsonschema", data=json.dumps(SCHEMAS[schema]).encode()
            )
            self._ch[topic] = self._w.register_channel(
                topic=topic, message_encoding="json", schema_id=sid
            )
        self._seq = dict.fromkeys(TOPIC_SCHEMAS, 0)
        self._q: queue.Queue[tuple[str, int, dict[str, Any]] | None] = queue.Queue()
        self._thread = threading.Thread(target=self._drain, name="deploy-log", daemon=True)
        self._thread.start()
        self.closed = False

    def _drain(self) -> None:
        while True:
            item = self._q.get()
            if item is None:
                return
            topic, ns, msg = item
            self._w.add_message(
                channel_id=self._ch[topic],
                log_time=ns,
                publish_time=ns,
                sequence=self._seq[topic],
                data=json.dumps(msg, allow_nan=False).encode(),
            )
            self._seq[topic] += 1

    def _put(self, topic: str, t_s: float, msg: dict[str, Any]) -> None:
        self._q.put((topic, _ns(t_s), msg))

    # ------------------------------------------------------------------ messages

    def state(
        self,
        t_s: float,
        joint_pos_rad: np.ndarray,
        root_pose_w: np.ndarray | None,
        keypoint_pose_w: np.ndarray | None,
        plan_base_pose_w: np.ndarray | None,
    ) -> None:
        ns = _ns(t_s)
        st = mio._stamp(ns)
        self._put(
            mio.TOPIC_JOINT_STATE,
            t_s,
            {"timestamp": st, "name": list(self.joint_names), "position": _floats(joint_pos_rad)},
        )
        if root_pose_w is None:
            return
        tfs = [mio._transform(ns, mio.WORLD_FRAME, mio.ROOT_FRAME, root_pose_w)]
        if plan_base_pose_w is not None:
            tfs.append(mio._transform(ns, mio.WORLD_FRAME, mio.PLAN_FRAME, plan_base_pose_w))
        self._put(mio.TOPIC_TF, t_s, {"transforms": tfs})
        self._put(
            mio.TOPIC_ROOT_POSE,
            t_s,
            {"timestamp": st, "frame_id": mio.WORLD_FRAME, "pose": mio._pose(root_pose_w)},
        )
        if keypoint_pose_w is not None:
            self._put(
                mio.TOPIC_KEYPOINTS,
                t_s,
                {
                    "timestamp": st,
                    "frame_id": mio.WORLD_FRAME,
                    "poses": [mio._pose(p) for p in keypoint_pose_w],
                },
            )

    def plan(
        self, t_s: float, plan_json: dict[str, Any] | None, accepted: bool, reason: str
    ) -> None:
        self._put(
            TOPIC_DEPLOY_PLAN,
            t_s,
            {
                "timestamp": mio._stamp(_ns(t_s)),
                "arrival_s": float(t_s),
                "accepted": bool(accepted),
                "reason": reason,
                "plan": plan_json,
            },
        )
        if accepted and plan_json is not None:
            h = int(plan_json["horizon"])
            bk = np.asarray(plan_json["plan_bk"]).reshape(h, 3, 7)
            self._put(mio.TOPIC_PLAN, t_s, mio._plan_scene(_ns(t_s), bk, self.keypoint_names))

    def step(
        self,
        t_s: float,
        obs: np.ndarray | None,
        action: np.ndarray | None,
        target: np.ndarray,
        mode: str,
        metrics: dict[str, float],
    ) -> None:
        st = mio._stamp(_ns(t_s))
        if obs is not None and self.observations:
            self._put(TOPIC_OBSERVATION, t_s, {"timestamp": st, "data": _floats(obs)})
        self._put(
            TOPIC_ACTION,
            t_s,
            {
                "timestamp": st,
                "data": [] if action is None else _floats(action),
                "target": _floats(target),
                "mode": mode,
            },
        )
        met: dict[str, Any] = {"timestamp": st}
        met.update({k: mio._finite_or_none(float(v)) for k, v in metrics.items()})
        self._put(mio.TOPIC_METRICS, t_s, met)

    def event(self, t_s: float, level: int, message: str) -> None:
        self._put(
            TOPIC_LOG,
            t_s,
            {
                "timestamp": mio._stamp(_ns(t_s)),
                "level": level,
                "message": message,
                "name": "mjx_async.deploy",
                "file": "",
                "line": 0,
            },
        )

    def close(self, metadata: dict[str, str] | None = None) -> Path:
        """Finish the file (after the queued messages) and move it to ``path``."""
        if self.closed:
            return self.path
        self.closed = True
        self._q.put(None)
        self._thread.join()
        if metadata:
            self._w.add_metadata("deploy", {k: str(v) for k, v in metadata.items()})
        self._w.finish()
        self._f.close()
        os.replace(self.tmp, self.path)
        return self.path
