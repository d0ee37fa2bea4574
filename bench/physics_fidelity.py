"""Fidelity of a physics preset: the same PD target sequences in MJX and in C MuJoCo.

The check does not trust the fast model: it replays identical open-loop PD target
sequences from identical initial states in the MJX model of a preset (float32, batched)
and in the full-contact C MuJoCo model of the ``faithful`` preset (float64, the scene as
shipped), and reports how far the two trajectories drift apart over a window (1 s by
default).

Windows: ``num_windows`` (clip, start frame) pairs drawn with a seed from a motion bank,
each starting on the reference state at its start frame (root pose and velocity, joint
positions and velocities) and driven by the reference's own joint positions of the
following frames as PD targets (open-loop reference tracking at 50 Hz; each target is
held for the control period's substeps). Without a policy some windows fall: the fall
counts are reported beside the divergences so a divergence is not mistaken for noise.

Divergences per window and control step, between MJX and C MuJoCo: keypoint position
(mean over head / left hand / right hand, cm), base (pelvis) position (cm), base heading
(world yaw, deg). Reported over windows: the mean over the window's steps, and the mean
and 95th percentile at the window's last step. The ``faithful`` preset in MJX gives the
floor of the comparison (float32 vs float64 and MJX's solver vs MuJoCo's on the same
model).

    python3 -P -m mjx_async.bench.physics_fidelity --presets faithful fast --windows 64
"""

from __future__ import annotations

import argparse
import dataclasses
from collections.abc import Sequence
from typing import Any

import numpy as np

from mjx_async import geometry_np as gnp


@dataclasses.dataclass(frozen=True)
class Windows:
    """Initial states and PD targets of the replay windows (host arrays).

    Attributes:
      clip_idx, frame_idx: [W] where each window starts.
      qpos: [W, nq] initial positions (free root: xyz + wxyz quat, then the 29 joints).
      qvel: [W, nv] initial velocities (root linear world, angular body, joints).
      targets: [W, S, 29] PD joint targets of each control step (rad).
    """

    clip_idx: np.ndarray
    frame_idx: np.ndarray
    qpos: np.ndarray
    qvel: np.ndarray
    targets: np.ndarray


@dataclasses.dataclass(frozen=True)
class Trajectory:
    """Recorded after each control step: [W, S, 3, 3] keypoints, [W, S, 3] base
    position, [W, S] base yaw (rad)."""

    keypoint_pos_w: np.ndarray
    base_pos_w: np.ndarray
    base_yaw_rad: np.ndarray


def make_windows(bank: Any, robot: Any, num_windows: int, steps: int, seed: int = 0) -> Windows:
    """``num_windows`` windows of ``steps`` control steps from ``bank`` (see module doc)."""
    rng = np.random.default_rng(seed)
    lengths = np.asarray(bank.lengths)
    ok = np.nonzero(lengths > steps + 1)[0]
    if ok.size == 0:
        raise ValueError(f"no clip of the bank is longer than {steps + 1} frames")
    clips = rng.choice(ok, size=num_windows)
    frames = np.array([rng.integers(0, lengths[c] - steps - 1) for c in clips])
    model = robot.model
    nq, nv = model.nq, model.nv
    qpos = np.tile(np.asarray(robot.default_qpos, np.float64), (num_windows, 1))
    qvel = np.zeros((num_windows, nv))
    root_pos = np.asarray(bank.root_pos_w)[clips, frames]
    root_quat = np.asarray(bank.root_quat_w)[clips, frames]
    qpos[:, 0:3] = root_pos
    qpos[:, 3:7] = root_quat
    qpos[:, robot.joint_qpos_adr] = np.asarray(bank.joint_pos)[clips, frames]
    qvel[:, 0:3] = np.asarray(bank.root_linvel_w)[clips, frames]
    ang_w = np.asarray(bank.root_angvel_w)[clips, frames]
    qvel[:, 3:6] = gnp.quat_rotate(gnp.quat_conj(root_quat), ang_w)
    qvel[:, robot.joint_dof_adr] = np.asarray(bank.joint_vel)[clips, frames]
    idx = frames[:, None] + 1 + np.arange(steps)[None]
    targets = np.asarray(bank.joint_pos)[clips[:, None], idx]
    assert qpos.shape[1] == nq
    return Windows(clips, frames, qpos, qvel, targets.astype(np.float64))


def run_c_mujoco(physics: Any, windows: Windows) -> Trajectory:
    """Replay ``windows`` in C MuJoCo (float64) on the model of ``physics``."""
    import mujoco

    from mjx_async.envs import physics as physics_lib

    robot = physics_lib.load_robot(physics)
    model = robot.model
    substeps = physics_lib.substeps(physics, robot.control_dt_s)
    data = mujoco.MjData(model)
    w_count, steps = windows.targets.shape[:2]
    kp = np.zeros((w_count, steps, 3, 3))
    base = np.zeros((w_count, steps, 3))
    yaw = np.zeros((w_count, steps))
    sites = np.asarray(robot.keypoint_site_ids)
    act = np.asarray(robot.actuator_ids)
    for w in range(w_count):
        mujoco.mj_resetData(model, data)
        data.qpos[:] = windows.qpos[w]
        data.qvel[:] = windows.qvel[w]
        for s in range(steps):
            data.ctrl[act] = windows.targets[w, s]
            for _ in range(substeps):
                mujoco.mj_step(model, data)
            kp[w, s] = data.site_xpos[sites]
            base[w, s] = data.qpos[0:3]
            yaw[w, s] = gnp.yaw_from_quat(data.qpos[3:7])
    return Trajectory(kp, base, yaw)


def run_mjx(physics: Any, windows: Windows) -> Trajectory:
    """Replay ``windows`` in MJX (batched over windows, jitted) on ``physics``'s model."""
    import jax
    import jax.numpy as jnp

    from mjx_async.envs import physics as physics_lib
    from mjx_async.versions import import_mjx

    mjx = import_mjx()

    robot = physics_lib.load_robot(physics)
    mx = physics_lib.put_model(robot.model, physics)
    substeps = physics_lib.substeps(physics, robot.control_dt_s)
    sites = np.asarray(robot.keypoint_site_ids)
    act = np.asarray(robot.actuator_ids)

    def one(qpos, qvel, targets):
        d = mjx.make_data(mx).replace(qpos=qpos, qvel=qvel)

        def control(d, target):
            d = d.replace(ctrl=d.ctrl.at[act].set(target))
            d = jax.lax.fori_loop(0, substeps, lambda _, x: mjx.step(mx, x), d)
            return d, (d.site_xpos[sites], d.qpos[0:7])

        _, (kp, root) = jax.lax.scan(control, d, targets)
        return kp, root

    f32 = jnp.float32
    kp, root = jax.jit(jax.vmap(one))(
        jnp.asarray(windows.qpos, f32),
        jnp.asarray(windows.qvel, f32),
        jnp.asarray(windows.targets, f32),
    )
    kp, root = np.asarray(kp, np.float64), np.asarray(root, np.float64)
    return Trajectory(kp, root[..., 0:3], gnp.yaw_from_quat(root[..., 3:7]))


@dataclasses.dataclass(frozen=True)
class Divergence:
    """MJX vs C MuJoCo over the windows (cm, deg; see the module docstring)."""

    keypoint_mean_cm: float
    keypoint_end_cm: float
    keypoint_end_p95_cm: float
    base_mean_cm: float
    base_end_cm: float
    base_end_p95_cm: float
    heading_end_deg: float
    falls_mjx: int
    falls_c: int
    windows: int


def divergence(mjx_traj: Trajectory, c_traj: Trajectory, fall_height_m: float = 0.5) -> Divergence:
    """Summary of how far ``mjx_traj`` drifts from ``c_traj``."""
    kp = 100.0 * np.linalg.norm(mjx_traj.keypoint_pos_w - c_traj.keypoint_pos_w, axis=-1).mean(-1)
    base = 100.0 * np.linalg.norm(mjx_traj.base_pos_w - c_traj.base_pos_w, axis=-1)
    dyaw = np.angle(np.exp(1j * (mjx_traj.base_yaw_rad - c_traj.base_yaw_rad)))
    return Divergence(
        keypoint_mean_cm=float(kp.mean()),
        keypoint_end_cm=float(kp[:, -1].mean()),
        keypoint_end_p95_cm=float(np.percentile(kp[:, -1], 95)),
        base_mean_cm=float(base.mean()),
        base_end_cm=float(base[:, -1].mean()),
        base_end_p95_cm=float(np.percentile(base[:, -1], 95)),
        heading_end_deg=float(np.degrees(np.abs(dyaw[:, -1])).mean()),
        falls_mjx=int((mjx_traj.base_pos_w[..., 2].min(-1) < fall_height_m).sum()),
        falls_c=int((c_traj.base_pos_w[..., 2].min(-1) < fall_height_m).sum()),
        windows=int(kp.shape[0]),
    )


def format_table(rows: Sequence[tuple[str, Divergence]], window_s: float) -> str:
    """A markdown table of ``(preset label, divergence)`` rows."""
    lines = [
        f"| MJX preset vs C MuJoCo faithful | windows | kp mean (cm) | kp @{window_s:g}s (cm) "
        f"| kp @{window_s:g}s p95 (cm) | base mean (cm) | base @{window_s:g}s (cm) "
        f"| base @{window_s:g}s p95 (cm) | heading @{window_s:g}s (deg) | falls MJX / C |",
        "|---|---|---|---|---|---|---|---|---|---|",
    ]
    for label, d in rows:
        lines.append(
            f"| {label} | {d.windows} | {d.keypoint_mean_cm:.2f} | {d.keypoint_end_cm:.2f} | "
            f"{d.keypoint_end_p95_cm:.2f} | {d.base_mean_cm:.2f} | {d.base_end_cm:.2f} | "
            f"{d.base_end_p95_cm:.2f} | {d.heading_end_deg:.2f} | {d.falls_mjx} / {d.falls_c} |"
        )
    return "\n".join(lines)


def fidelity(
    presets: Sequence[Any], bank: Any, *, num_windows: int = 64, steps: int = 50, seed: int = 0
) -> list[tuple[str, Divergence]]:
    """Divergence of each ``(label, PhysicsConfig)`` in ``presets`` from C MuJoCo faithful."""
    from mjx_async.envs import physics as physics_lib

    faithful = physics_lib.physics_preset("faithful")
    robot = physics_lib.load_robot(faithful)
    windows = make_windows(bank, robot, num_windows, steps, seed)
    reference = run_c_mujoco(faithful, windows)
    return [(label, divergence(run_mjx(p, windows), reference)) for label, p in presets]


def main(argv: Sequence[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--presets", nargs="*", default=["faithful", "fast"])
    parser.add_argument(
        "--variants",
        type=int,
        nargs="*",
        default=[],
        help="also these rows of bench.physics_study.VARIANTS (0-based)",
    )
    parser.add_argument("--windows", type=int, default=64)
    parser.add_argument("--steps", type=int, default=50, help="control steps per window")
    parser.add_argument("--seed", type=int, default=0)
    args = parser.parse_args(argv)
    from mjx_async.bench.env import bench_bank
    from mjx_async.bench.physics_study import VARIANTS
    from mjx_async.envs.physics import physics_preset

    bank = bench_bank(num_clips=13, duration_s=8.0)
    chosen = [(n, physics_preset(n)) for n in args.presets]
    chosen += [VARIANTS[i] for i in args.variants]
    rows = fidelity(
        chosen,
        bank,
        num_windows=args.windows,
        steps=args.steps,
        seed=args.seed,
    )
    print(format_table(rows, args.steps * 0.02))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
