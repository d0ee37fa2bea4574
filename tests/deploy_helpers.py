"""Shared set-up of the deploy tests: the committed student, the faithful C MuJoCo G1."""

from __future__ import annotations

from pathlib import Path

import numpy as np

from mjx_async.deploy.messages import Plan
from mjx_async.deploy.sources import PlanSource

REPO = Path(__file__).resolve().parents[1]
STUDENT = REPO / "docs" / "results" / "policies" / "student.npz"
TEACHER = REPO / "docs" / "results" / "policies" / "teacher.npz"


class ManualSource(PlanSource):
    """A plan source whose plans the test publishes itself (``send``); its thread only
    waits for the clock to stop, so settle never waits on it."""

    name = "manual"

    def run(self, clock, token) -> None:
        clock.wait_until(float("inf"), token)

    def send(self, item: Plan | str) -> None:
        self.publish(item)


def identity_plan(horizon: int, t_k_s: float, seq: int = 0) -> Plan:
    plan = np.zeros((horizon, 3, 7))
    plan[..., 3] = 1.0
    plan[:, 0, :3] = [0.0, 0.0, 0.45]
    plan[:, 1, :3] = [0.2, 0.2, 0.1]
    plan[:, 2, :3] = [0.2, -0.2, 0.1]
    return Plan(t_k_s=t_k_s, plan_bk=plan, plan_error=np.zeros((3, 6)), seq=seq)
