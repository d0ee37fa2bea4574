"""Watching the runner: the MuJoCo passive viewer with the cached plan drawn in it.

``PassiveViewer`` is an ``on_step`` hook of ``deploy.runner.Runner`` for an in-process
C MuJoCo robot (``robots.SimRobot``): it opens ``mujoco.viewer.launch_passive`` on the
robot's own model and data at the first step, draws the cached plan's waypoints (where
the runner places them: in the base frame the robot had at the plan's ``t_k``) as red
spheres in the viewer's user scene, and syncs every control step. Closing the window
stops the run as Ctrl-C does. Without a display, use the offscreen video instead
(``mjx-async deploy sim2sim --video``).
"""

from __future__ import annotations

import os
import time
from typing import Any

from mjx_async.errors import DeployError


def has_display() -> bool:
    """Whether a window can open here (an X11 or Wayland display is set)."""
    return bool(os.environ.get("DISPLAY") or os.environ.get("WAYLAND_DISPLAY"))


class PassiveViewer:
    """``on_step`` hook: the passive viewer of a ``SimRobot`` with the plan drawn."""

    def __init__(self) -> None:
        if not has_display():
            raise DeployError(
                "--viewer needs a display (DISPLAY or WAYLAND_DISPLAY is unset); render the "
                "run offscreen with --video PATH instead"
            )
        self.viewer: Any = None
        # The viewer's thread reads these: they must outlive it (a robot of a finished
        # clip is otherwise freed under it).
        self.model: Any = None
        self.data: Any = None

    def __call__(self, runner: Any, t: float) -> None:
        import mujoco.viewer

        from mjx_async.render import add_markers

        robot = runner.robot
        if self.viewer is not None and self.data is not getattr(robot, "data", None):
            self.close()  # a new robot (the next clip): a new window
        if self.viewer is None:
            if not (hasattr(robot, "model") and hasattr(robot, "data")):
                raise DeployError("--viewer shows an in-process MuJoCo robot (--robot sim)")
            self.model, self.data = robot.model, robot.data
            self.viewer = mujoco.viewer.launch_passive(self.model, self.data)
        if not self.viewer.is_running():
            raise KeyboardInterrupt  # the window was closed: stop as Ctrl-C does
        with self.viewer.lock():
            scene = self.viewer.user_scn
            scene.ngeom = 0
            add_markers(scene, runner.plan_points_w())
        self.viewer.sync()

    def close(self) -> None:
        if self.viewer is not None:
            self.viewer.close()
            deadline = time.monotonic() + 5.0
            while self.viewer.is_running() and time.monotonic() < deadline:
                time.sleep(0.02)  # let the viewer's thread finish with the model and data
            self.viewer = None
        self.model = self.data = None
