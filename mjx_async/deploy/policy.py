"""Which exported policies the runner can run, and the refusal of any other.

The runner builds the student observation sets of ``envs.observations`` (``student`` with
or without the time index, and ``async_ca``); a policy file must match the robot (joint
names and order, ``metadata.robot``), the 50 Hz control period, and an observation layout
whose every segment the runner knows, with the sizes the runner would build.
"""

from __future__ import annotations

import dataclasses
import os
from pathlib import Path

from mjx_async.errors import DeployError
from mjx_async.numpy_policy import NumpyPolicy, PolicyFormatError

POSE_FEATURES = 9
#: The observation segments the runner builds (``envs.observations`` term names).
KNOWN_SEGMENTS: tuple[str, ...] = (
    "proprio",
    "history",
    "time_index",
    "task_plan",
    "task_error",
    "guidance_base",
    "guidance_joints",
)
ROBOT_NAME = "unitree_g1"


@dataclasses.dataclass(frozen=True)
class PolicySpec:
    """What the runner needs to know of a checked policy.

    Attributes:
      segments: observation segment names in order.
      history_len: ``L_h``.
      horizon: plan waypoints ``H``.
      tau_s: waypoint spacing. control_dt_s: the policy period.
      action_clip: actions are clipped to +-this before ``action_scale`` (the env's).
      uses_time_index / uses_guidance: which optional parts the observation has.
    """

    segments: tuple[str, ...]
    history_len: int
    horizon: int
    tau_s: float
    control_dt_s: float
    action_clip: float
    uses_time_index: bool
    uses_guidance: bool


def check_policy(
    policy: NumpyPolicy,
    joint_names: tuple[str, ...],
    *,
    control_dt_s: float = 0.02,
    num_upper_joints: int = 17,
    source: str = "<policy>",
) -> PolicySpec:
    """The runner's view of ``policy``, or ``DeployError`` naming the mismatch.

    Raises:
      DeployError: another robot (joint names / order, ``metadata.robot``), another
        control period, a teacher or other layout (unknown segments), or segment sizes
        that do not follow from the joints, history and horizon.
    """

    def fail(msg: str) -> DeployError:
        return DeployError(f"policy {source}: {msg}")

    if tuple(policy.joint_names) != tuple(joint_names):
        diff = [
            (i, a, b)
            for i, (a, b) in enumerate(zip(policy.joint_names, joint_names, strict=False))
            if a != b
        ]
        raise fail(
            f"joint_names do not match the robot's {len(joint_names)} joints "
            f"(policy has {len(policy.joint_names)}; first differences {diff[:3]}): a policy "
            "of another robot"
        )
    robot = policy.metadata.get("robot")
    if robot is not None and robot != ROBOT_NAME:
        raise fail(f"metadata robot={robot!r}, this runner drives {ROBOT_NAME!r}")
    if abs(policy.control_dt_s - control_dt_s) > 1e-9:
        raise fail(f"control_dt_s={policy.control_dt_s}, the runner's period is {control_dt_s}")
    names = tuple(n for n, _ in policy.obs_segments)
    unknown = [n for n in names if n not in KNOWN_SEGMENTS]
    if unknown:
        raise fail(
            f"observation segments {unknown} are not built by the runner (known: "
            f"{list(KNOWN_SEGMENTS)}); a teacher needs the whole-body reference and does not "
            "run on a robot"
        )
    for req in ("proprio", "history", "task_plan", "task_error"):
        if req not in names:
            raise fail(f"observation has no {req!r} segment (segments {list(names)})")
    student = policy.student
    if student is None and policy.parts:  # a decoupled policy: its parts read one history
        student = policy.parts[0].policy.student
    if student is None:
        raise fail(
            "policy_kind is not 'student' or 'decoupled' (the runner needs the history layout)"
        )
    J = len(joint_names)
    H = int(policy.horizon)
    L = student.layout.history_len
    want = {
        "proprio": 2 * J + 6,
        "history": L * (3 * J + 6),
        "time_index": 1,
        "task_plan": H * 3 * POSE_FEATURES,
        "task_error": 3 * 6,
        "guidance_base": H * POSE_FEATURES,
        "guidance_joints": H * num_upper_joints,
    }
    for name, size in policy.obs_segments:
        if size != want[name]:
            raise fail(f"segment {name!r} has size {size}, the runner builds {want[name]}")
    blocks = student.layout.block_sizes
    if blocks != (2 * J + 6, J):
        raise fail(f"history blocks {blocks}, expected proprio {2 * J + 6} then actions {J}")
    if names.index("history") != 1 or names[0] != "proprio":
        raise fail(f"segment order {list(names)}: expected proprio, history first")
    clip = float(policy.metadata.get("action_clip", 10.0))
    return PolicySpec(
        segments=names,
        history_len=L,
        horizon=H,
        tau_s=float(policy.tau_s),
        control_dt_s=float(policy.control_dt_s),
        action_clip=clip,
        uses_time_index="time_index" in names,
        uses_guidance="guidance_base" in names or "guidance_joints" in names,
    )


def load_checked_policy(
    path: str | os.PathLike[str], joint_names: tuple[str, ...]
) -> tuple[NumpyPolicy, PolicySpec]:
    """``NumpyPolicy.load`` + ``check_policy``; every failure is a ``DeployError``."""
    try:
        policy = NumpyPolicy.load(path)
    except PolicyFormatError as e:
        raise DeployError(str(e)) from e
    return policy, check_policy(policy, joint_names, source=str(Path(path)))
