"""Watching the runner: the MuJoCo passive viewer with the cached plan drawn in it.

``PassiveViewer`` is an ``on_step`` hook of ``deploy.runner.Runner`` for an in-process
C MuJoCo robot (``robots.SimRobot``): it opens ``mujoco.viewer.launch_passive`` on the
robot's own model and data at the first step, draws the cached plan's waypoints (where
the runner places them: in the base frame the robot had at the plan's ``t_k``) as red
spheres in the viewer's user scene, and syncs every control step. Closing the window
stops the run as Ctrl-C does. Without a display, use the offscreen video instead
(``mjx-async deploy sim2sim --video``).

``close`` must run before the program ends (``with PassiveViewer() as hook: ...``). The
viewer renders in a thread of its own, and its handle reports it stopped as soon as it is
asked to stop, while that thread still draws and then destroys its window and GL
context. ``close`` therefore waits for the thread itself: otherwise the interpreter's exit
handlers terminate GLFW (``glfw.terminate``) under the running thread, a segmentation
fault at exit, and a finished clip's model and data could be freed under it.
"""

from __future__ import annotations

import os
import threading
from types import TracebackType
from typing import Any

from mjx_async.errors import DeployError


def has_display() -> bool:
    """Whether a window can open here (an X11 or Wayland display is set)."""
    return bool(os.environ.get("DISPLAY") or os.environ.get("WAYLAND_DISPLAY"))


#: Seconds ``PassiveViewer.close`` waits for the viewer's thread to finish.
CLOSE_TIMEOUT_S = 10.0


class PassiveViewer:
    """``on_step`` hook: the passive viewer of a ``SimRobot`` with the plan drawn; a
    context manager that closes it (``close``) on the way out."""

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
        # The threads launch_passive started (the one that renders, and its helper).
        self._threads: list[threading.Thread] = []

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
            before = set(threading.enumerate())
            self.viewer = mujoco.viewer.launch_passive(self.model, self.data)
            self._threads = [t for t in threading.enumerate() if t not in before]
        if not self.viewer.is_running():
            raise KeyboardInterrupt  # the window was closed: stop as Ctrl-C does
        with self.viewer.lock():
            scene = self.viewer.user_scn
            scene.ngeom = 0
            add_markers(scene, runner.plan_points_w())
        self.viewer.sync()

    def close(self) -> None:
        """Close the window and wait until the viewer's thread has destroyed it.

        Raises:
          DeployError: if that thread is still running after ``CLOSE_TIMEOUT_S``.
        """
        if self.viewer is not None:
            self.viewer.close()
            self.viewer = None
        threads, self._threads = self._threads, []
        for t in threads:
            t.join(CLOSE_TIMEOUT_S)
        if any(t.is_alive() for t in threads):
            raise DeployError(
                f"the MuJoCo viewer did not close within {CLOSE_TIMEOUT_S:g} s; its window "
                "is still open"
            )  # the model and data are kept: the viewer's thread may still read them
        self.model = self.data = None

    def __enter__(self) -> PassiveViewer:
        return self

    def __exit__(
        self,
        exc_type: type[BaseException] | None,
        exc: BaseException | None,
        tb: TracebackType | None,
    ) -> None:
        self.close()
