"""Offscreen rendering of G1 motions with MuJoCo's renderer (EGL or OSMesa).

Rendering needs an OpenGL context without a display. ``MUJOCO_GL`` is read by mujoco when
its rendering module is first imported; this module never sets it at import: callers (the
CLI) choose it with ``select_gl_backend`` before the first render. Where no backend works,
``RenderUnavailableError`` says so and nothing is written.
"""

from __future__ import annotations

import os
from collections.abc import Iterable, Iterator, Sequence
from pathlib import Path
from typing import Any

import numpy as np

from mjx_async.errors import MjxAsyncError


class RenderUnavailableError(MjxAsyncError):
    """No offscreen OpenGL context could be created on this machine."""


def select_gl_backend() -> str:
    """Pick ``MUJOCO_GL`` (keeps the user's choice; else EGL) and return it."""
    backend = os.environ.get("MUJOCO_GL") or "egl"
    os.environ["MUJOCO_GL"] = backend
    return backend


def check_gl_backend(mujoco: object) -> None:
    """Raise ``RenderUnavailableError`` when the imported ``mujoco`` settled on GLFW (it
    reads ``MUJOCO_GL`` once, at import) and there is no display: GLFW would then abort
    the whole process instead of failing. Call ``select_gl_backend`` before anything
    imports mujoco to get EGL."""
    context = getattr(mujoco, "GLContext", None)
    module = getattr(context, "__module__", "")
    if module.endswith(".glfw") and not os.environ.get("DISPLAY"):
        raise RenderUnavailableError(
            "offscreen rendering is not available: mujoco was imported with MUJOCO_GL="
            f"{os.environ.get('MUJOCO_GL', '') or '(unset)'} at that time, so it uses GLFW, "
            "which needs a display; set MUJOCO_GL=egl (or osmesa) before starting Python"
        )


def render_qpos_frames(
    qpos: np.ndarray,
    *,
    width: int = 480,
    height: int = 360,
    distance_m: float = 3.0,
    azimuth_deg: float = 140.0,
    elevation_deg: float = -15.0,
    markers_w: np.ndarray | Sequence[np.ndarray] | None = None,
) -> Iterable[np.ndarray]:
    """Yield RGB frames ``[height, width, 3]`` (uint8) of the G1 at each qpos.

    Args:
      qpos: [T, nq] MuJoCo qpos per frame.
      markers_w: optional world points drawn as small red spheres, ``[T, K, 3]`` or one
        ``[K_t, 3]`` array per frame (for example the reference keypoints beside the
        robot's own, or a plan's waypoints).
    The camera follows the pelvis at a fixed distance and angle.
    """
    panels = render_qpos_panels(
        [qpos],
        width=width,
        height=height,
        distance_m=distance_m,
        azimuth_deg=azimuth_deg,
        elevation_deg=elevation_deg,
        markers_w=[markers_w],
    )
    for (frame,) in panels:
        if frame is not None:
            yield frame


def render_qpos_panels(
    qposes: Sequence[np.ndarray],
    *,
    width: int = 480,
    height: int = 360,
    distance_m: float = 3.0,
    azimuth_deg: float = 140.0,
    elevation_deg: float = -15.0,
    markers_w: Sequence[np.ndarray | Sequence[np.ndarray] | None] | None = None,
) -> Iterator[list[np.ndarray | None]]:
    """Frames of several qpos sequences in step, all from one renderer (one GL context):
    per step a list with each sequence's RGB frame ``[height, width, 3]``, ``None`` for a
    sequence that has ended, until the longest ends.

    One renderer per sequence, interleaved, goes wrong when one of them is closed before
    the others: under EGL the frames of the others then came out upside down.

    Args:
      qposes: ``[T_i, nq]`` MuJoCo qpos per frame of each sequence.
      markers_w: ``None``, or one entry per sequence as ``render_qpos_frames``' markers
        (``None`` for none).
    The camera follows each pelvis at a fixed distance and angle.
    """
    import mujoco

    from mjx_async.robot import load_render_model

    markers = list(markers_w) if markers_w is not None else [None] * len(qposes)
    if len(markers) != len(qposes):
        raise ValueError(f"{len(markers)} marker sequences for {len(qposes)} qpos sequences")
    check_gl_backend(mujoco)
    model = load_render_model()
    data = mujoco.MjData(model)
    try:
        renderer = mujoco.Renderer(model, height=height, width=width)
    except Exception as exc:  # no GL context: EGL/OSMesa missing or broken
        raise RenderUnavailableError(
            f"offscreen rendering is not available (MUJOCO_GL={os.environ.get('MUJOCO_GL')}): {exc}"
        ) from exc
    camera = mujoco.MjvCamera()
    camera.distance = distance_m
    camera.azimuth = azimuth_deg
    camera.elevation = elevation_deg
    steps = max((q.shape[0] for q in qposes), default=0)
    try:
        for t in range(steps):
            frames: list[np.ndarray | None] = []
            for qpos, marks in zip(qposes, markers, strict=True):
                if t >= qpos.shape[0]:
                    frames.append(None)
                    continue
                data.qpos[:] = qpos[t]
                mujoco.mj_kinematics(model, data)
                camera.lookat[:] = [data.qpos[0], data.qpos[1], 0.8]
                renderer.update_scene(data, camera)
                if marks is not None:
                    add_markers(renderer.scene, marks[t])
                frames.append(renderer.render().copy())
            yield frames
    finally:
        renderer.close()


def add_markers(
    scene: Any,
    points_w: np.ndarray,
    *,
    radius_m: float = 0.025,
    rgba: tuple[float, float, float, float] = (1.0, 0.1, 0.1, 0.8),
) -> int:
    """Append small spheres at the world points ``[K, 3]`` to a ``mujoco.MjvScene`` (an
    offscreen renderer's scene or a passive viewer's ``user_scn``), as many as it has room
    for; returns how many were added."""
    import mujoco

    added = 0
    for p in np.asarray(points_w, np.float64).reshape(-1, 3):
        if scene.ngeom >= scene.maxgeom:
            break
        mujoco.mjv_initGeom(
            scene.geoms[scene.ngeom],
            mujoco.mjtGeom.mjGEOM_SPHERE,
            np.array([radius_m, 0.0, 0.0]),
            p,
            np.eye(3).ravel(),
            np.asarray(rgba, dtype=np.float32),
        )
        scene.ngeom += 1
        added += 1
    return added


def write_video(frames: Iterable[np.ndarray], path: str | os.PathLike[str], fps: float) -> Path:
    """Encode RGB frames to an mp4 (H.264 via imageio-ffmpeg), atomically."""
    import imageio.v2 as imageio

    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    tmp = path.with_name(path.stem + ".tmp" + path.suffix)
    writer = imageio.get_writer(tmp, fps=fps, codec="libx264", quality=7, macro_block_size=8)
    try:
        for frame in frames:
            writer.append_data(frame)
    except BaseException:
        writer.close()
        tmp.unlink(missing_ok=True)
        raise
    writer.close()
    os.replace(tmp, path)
    return path
