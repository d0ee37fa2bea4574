"""Plan sources behind one interface, each running in its own thread.

A ``PlanSource`` delivers ``Plan`` s into a queue that the runner drains at every
control step (``poll``); ``on_state`` hands it each new robot state (a planner needs the
robot's keypoints at planning time). Sources:

* ``PlannerSimulator``: the env's planner model over a motion clip (``planner_sim``):
  updates at ``update_rate_hz`` (0.5-10 Hz) with uniform jitter, dropped updates and a
  latency; plans built from the reference at ``t_k`` and the robot's keypoints at arrival
  (``frame="arrival"``, the env's model) or at ``t_k`` (``frame="planning"``); with a
  ``pace`` the clip's clock runs at the pace while plans keep the wall-clock schedule;
* ``McapPlanReplay``: the ``/deploy/plan`` messages of an MCAP file (a runner log, or a
  teleoperation recording in the same layout), re-timed to the run's clock;
* ``ZmqPlanSource``: plans published by another program over ZeroMQ (JSON layout of
  ``messages.plan_to_json``); it also publishes the robot state for that program.

The runner's clock (``clock``) paces every source thread; with a ``SimClock`` (fast mode)
the runner waits for the threads before it reads their plans, so fast runs are
deterministic.
"""

from __future__ import annotations

import json
import os
import queue
import threading
from collections.abc import Callable
from pathlib import Path

import numpy as np

from mjx_async.deploy.clock import Clock
from mjx_async.deploy.kinematics import KeypointKinematics
from mjx_async.deploy.messages import (
    Plan,
    RobotState,
    check_pace,
    plan_from_json,
    state_to_json,
)
from mjx_async.deploy.planner_sim import ClipReference, make_plan, make_plan_at_time
from mjx_async.errors import DeployError
from mjx_async.planner_timing import UPDATE_RATE_HZ
from mjx_async.robot import G1

#: Topic of the plans in a runner log (schema ``mjx_async.DeployPlan``).
TOPIC_DEPLOY_PLAN = "/deploy/plan"


class PlanSource:
    """Base class: a thread that puts ``(plan or rejection reason, sent_s)`` in a queue."""

    name = "source"

    def __init__(self) -> None:
        self._queue: queue.Queue[tuple[Plan | str, float]] = queue.Queue()
        self._thread: threading.Thread | None = None
        self._clock: Clock | None = None
        self._token = 0
        self.error: BaseException | None = None

    def start(self, clock: Clock) -> None:
        self._clock = clock
        self._token = clock.register()
        self._thread = threading.Thread(target=self._main, name=f"plan-{self.name}", daemon=True)
        self._thread.start()

    def _main(self) -> None:
        assert self._clock is not None
        try:
            self.run(self._clock, self._token)
        except BaseException as e:  # reported by the runner through .error
            self.error = e
        finally:
            self._clock.unregister(self._token)

    def run(self, clock: Clock, token: int) -> None:
        raise NotImplementedError

    def publish(self, item: Plan | str) -> None:
        assert self._clock is not None
        self._queue.put((item, self._clock.now()))

    def poll(self) -> list[tuple[Plan | str, float]]:
        """Everything delivered since the last call (plans, or unreadable-message reasons)."""
        out = []
        while True:
            try:
                out.append(self._queue.get_nowait())
            except queue.Empty:
                return out

    def on_state(self, state: RobotState) -> None:
        """The runner's newest robot state (default: ignored)."""

    def stop(self) -> None:
        if self._thread is not None:
            self._thread.join(timeout=2.0)


class PlannerSimulator(PlanSource):
    """The env's planner over ``clip`` (see the module docstring).

    Args:
      clip_ref: the clip's reference poses (``ClipReference``).
      robot: the G1 constants (keypoint FK of the robot state).
      horizon / tau_s: plan waypoints and spacing (the policy's).
      update_rate_hz: nominal plan updates per second, in [0.5, 10] Hz (default
        ``planner_timing.UPDATE_RATE_HZ``).
      control_dt_s: the update interval is a whole number of these (as in the env).
      jitter_s: each interval is ``1 / rate + U(-jitter, jitter)``, rounded to control
        steps, at least one step.
      drop_prob: probability that an update is lost (the robot keeps its stale plan).
      latency_s: planning time to arrival.
      frame: ``"arrival"`` (the env: robot keypoints at arrival) or ``"planning"``.
      clip_start_s: clip time at robot time 0.
      prime: deliver the plan the env's reset has (reference at ``max(-latency, 0)``,
        already ``latency`` old) at robot time 0, so a run starts like an env episode.
      seed: jitter / drop random stream.
      pace: reference seconds per robot second, in [0.25, 2]: the clip time at robot time
        ``t`` is ``clip_start_s + pace t`` (``clip_time``). Each plan is made from that
        clock (planning time ``t_k`` on the robot's clock, reference at ``clip_time(t_k)``,
        waypoints ``tau`` apart in clip time, between frames interpolated: the env's
        ``new_cache`` with a ``PaceState``) and carries ``index_rate = pace``; the updates
        keep the robot clock's schedule (rate, jitter, drops, latency). 1: the unpaced
        planner (plans at the reference's frames, ``make_plan``).
    """

    name = "planner_sim"

    def __init__(
        self,
        clip_ref: ClipReference,
        robot: G1,
        *,
        horizon: int,
        tau_s: float,
        update_rate_hz: float = UPDATE_RATE_HZ,
        control_dt_s: float = 0.02,
        jitter_s: float = 0.0,
        drop_prob: float = 0.0,
        latency_s: float = 0.0,
        frame: str = "arrival",
        clip_start_s: float = 0.0,
        prime: bool = True,
        seed: int = 0,
        pace: float = 1.0,
    ) -> None:
        super().__init__()
        self.pace = check_pace(pace, "PlannerSimulator.pace")
        if not 0.5 <= update_rate_hz <= 10.0:
            raise DeployError(
                f"PlannerSimulator.update_rate_hz must be in [0.5, 10], got {update_rate_hz}"
            )
        if frame not in ("arrival", "planning"):
            raise DeployError(
                f"PlannerSimulator.frame must be 'arrival' or 'planning', got {frame!r}"
            )
        if not 0.0 <= drop_prob <= 1.0 or jitter_s < 0 or latency_s < 0:
            raise DeployError(
                f"PlannerSimulator: drop_prob {drop_prob} must be in [0, 1], jitter_s "
                f"{jitter_s} and latency_s {latency_s} >= 0"
            )
        self.ref = clip_ref
        self.kin = KeypointKinematics(robot)
        self.horizon, self.tau_s, self.dt = horizon, tau_s, control_dt_s
        self.period_steps = max(1, round(1.0 / (update_rate_hz * control_dt_s)))
        self.jitter_steps = jitter_s / control_dt_s
        self.drop_prob, self.latency_s, self.frame = drop_prob, latency_s, frame
        self.clip_start_s, self.prime = clip_start_s, prime
        self.rng = np.random.default_rng(seed)
        self._states: list[RobotState] = []
        self._lock = threading.Lock()
        self.sent = 0
        self.dropped = 0

    def clip_time(self, t_s: float) -> float:
        """The clip's time (s) at robot time ``t_s``: ``clip_start_s + pace t_s``."""
        return self.clip_start_s + self.pace * t_s

    def on_state(self, state: RobotState) -> None:
        with self._lock:
            self._states.append(state)
            if len(self._states) > 512:
                del self._states[:256]

    def _state_at(self, t_s: float) -> RobotState | None:
        """The newest state at or before ``t_s``."""
        with self._lock:
            for s in reversed(self._states):
                if s.time_s <= t_s + 1e-9:
                    return s
        return None

    def _interval_steps(self) -> int:
        if self.jitter_steps <= 0:
            return self.period_steps
        noise = self.rng.uniform(-self.jitter_steps, self.jitter_steps)
        return max(1, int(np.round(self.period_steps + noise)))

    def _plan(self, t_k: float, arrival: float, seq: int) -> Plan | None:
        want = arrival if self.frame == "arrival" else t_k
        state = self._state_at(want)
        if state is None and self._clock is not None and self._clock.realtime:
            # wall-clock runs: the runner's first state may still be on its way
            import time

            for _ in range(100):
                time.sleep(0.002)
                with self._lock:
                    state = self._states[-1] if self._states else None
                if state is not None:
                    break
        if state is None:
            return None
        kp_b = self.kin.keypoints_b(state.joint_pos_rad)
        if self.pace != 1.0:
            return make_plan_at_time(
                self.ref,
                self.clip_time(t_k),
                kp_b,
                horizon=self.horizon,
                tau_s=self.tau_s,
                t_k_s=t_k,
                index_rate=self.pace,
                frame_time_s=state.time_s,
                seq=seq,
                source=self.name,
            )
        frame_k = self.ref.frame_at(t_k + self.clip_start_s)
        return make_plan(
            self.ref,
            frame_k,
            kp_b,
            horizon=self.horizon,
            tau_s=self.tau_s,
            t_k_s=t_k,
            frame_time_s=state.time_s,
            seq=seq,
            source=self.name,
        )

    def run(self, clock: Clock, token: int) -> None:
        latency = self.latency_s
        arrival = 0.0 if self.prime else latency
        seq = 0
        first = True
        while True:
            if not first:
                arrival += self._interval_steps() * self.dt
            if not clock.wait_until(arrival, token):
                return
            t_k = arrival - latency
            if self.clip_time(t_k) > self.ref.duration_s + 1e-9:
                return  # the clip is over: no more plans
            primed = first and self.prime
            first = False
            if not primed and self.rng.uniform() < self.drop_prob:
                self.dropped += 1
                continue
            plan = self._plan(t_k, arrival, seq)
            seq += 1
            if plan is not None:
                self.publish(plan)
                self.sent += 1


class McapPlanReplay(PlanSource):
    """Replays the accepted plans of an MCAP file's ``/deploy/plan`` channel.

    Each plan is delivered at its recorded arrival time and keeps its recorded age
    (``t_k_s`` and ``frame_time_s`` shift with it), re-timed so the first plan arrives at
    ``start_s`` on the run's clock.
    """

    name = "mcap_replay"

    def __init__(self, path: str | os.PathLike[str], start_s: float = 0.0) -> None:
        super().__init__()
        from mjx_async.mcap_io import read_mcap

        self.path = Path(path)
        log = read_mcap(self.path)
        msgs = log.messages.get(TOPIC_DEPLOY_PLAN)
        if not msgs:
            raise DeployError(f"{self.path}: no {TOPIC_DEPLOY_PLAN} messages to replay")
        items: list[tuple[float, Plan]] = []
        for _, m in msgs:
            if not m.get("accepted", True):
                continue
            p = plan_from_json(m.get("plan", m))
            if isinstance(p, str):
                raise DeployError(f"{self.path}: {TOPIC_DEPLOY_PLAN} message: {p}")
            items.append((float(m.get("arrival_s", p.t_k_s)), p))
        if not items:
            raise DeployError(f"{self.path}: every {TOPIC_DEPLOY_PLAN} message was a rejected plan")
        t0 = items[0][0]
        self.items = [(a - t0 + start_s, self._shift(p, start_s - t0)) for a, p in items]

    @staticmethod
    def _shift(p: Plan, dt: float) -> Plan:
        import dataclasses

        ft = None if p.frame_time_s is None else p.frame_time_s + dt
        return dataclasses.replace(p, t_k_s=p.t_k_s + dt, frame_time_s=ft)

    def run(self, clock: Clock, token: int) -> None:
        for arrival, plan in self.items:
            if not clock.wait_until(arrival, token):
                return
            self.publish(plan)


class ZmqPlanSource(PlanSource):
    """Plans from another program over ZeroMQ (needs ``pyzmq``: ``pip install
    'mjx-async[deploy]'``).

    The runner binds a SUB socket at ``plan_address`` (default ``tcp://*:5601``); each
    message is one UTF-8 JSON object in the layout of ``messages.plan_to_json``. With
    ``state_address`` (default ``tcp://*:5602``) it binds a PUB socket and publishes every
    robot state (``messages.state_to_json``) on topic ``state`` so the planner can stamp
    its plans with the robot clock (``t_k_s``) and plan from the robot's joints. See
    ``examples/deploy_zmq_publisher.py``.
    """

    name = "zmq"

    def __init__(
        self, plan_address: str = "tcp://*:5601", state_address: str | None = "tcp://*:5602"
    ) -> None:
        super().__init__()
        try:
            import zmq
        except ImportError as e:
            raise DeployError(
                "the ZeroMQ plan source needs pyzmq: pip install 'mjx-async[deploy]'"
            ) from e
        self._zmq = zmq
        self._ctx = zmq.Context.instance()
        self._sub = self._ctx.socket(zmq.SUB)
        self._sub.setsockopt(zmq.SUBSCRIBE, b"")
        self._sub.setsockopt(zmq.RCVTIMEO, 50)
        try:
            self._sub.bind(plan_address)
            self._pub = None
            if state_address:
                self._pub = self._ctx.socket(zmq.PUB)
                self._pub.bind(state_address)
        except zmq.ZMQError as e:
            raise DeployError(
                f"ZmqPlanSource: cannot bind {plan_address} / {state_address}: {e}"
            ) from e
        self._pub_lock = threading.Lock()

    def on_state(self, state: RobotState) -> None:
        if self._pub is not None:
            data = json.dumps(state_to_json(state)).encode()
            with self._pub_lock:
                self._pub.send_multipart([b"state", data])

    def run(self, clock: Clock, token: int) -> None:
        zmq = self._zmq
        while not clock.stopped:
            try:
                raw = self._sub.recv()
            except zmq.Again:
                continue
            try:
                msg = json.loads(raw.decode())
            except (UnicodeDecodeError, json.JSONDecodeError) as e:
                self.publish(f"unreadable message ({e})")
                continue
            self.publish(plan_from_json(msg))
        self._sub.close(0)
        if self._pub is not None:
            self._pub.close(0)


SourceFactory = Callable[[], PlanSource]
