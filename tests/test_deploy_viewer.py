"""``deploy sim2sim --viewer``: the passive viewer closes before the program ends.

MuJoCo's passive viewer renders in a thread of its own, and its handle reports it stopped
as soon as it is asked to stop. ``PassiveViewer.close`` waits for that thread: without
that, the interpreter's exit handlers terminated GLFW under it (a segmentation fault at
exit, under Xvfb on every run).
"""

from __future__ import annotations

import os
import shutil
import subprocess
import sys
import threading
import time
import types

import pytest
from deploy_helpers import STUDENT

from mjx_async.deploy import view


class _FakeHandle:
    """A passive-viewer handle whose thread, like MuJoCo's, outlives ``close()``."""

    def __init__(self, linger_s: float) -> None:
        self._stop = threading.Event()
        self.finished = threading.Event()
        self.user_scn = types.SimpleNamespace(ngeom=0)
        self.thread = threading.Thread(target=self._run, args=(linger_s,), daemon=True)
        self.thread.start()

    def _run(self, linger_s: float) -> None:
        self._stop.wait()
        time.sleep(linger_s)  # the window and GL context are destroyed after the request
        self.finished.set()

    def close(self) -> None:
        self._stop.set()

    def is_running(self) -> bool:
        return not self._stop.is_set()  # as MuJoCo's: False at once, thread still alive

    def lock(self):
        return threading.Lock()

    def sync(self) -> None:
        pass


def _fake_viewer(monkeypatch: pytest.MonkeyPatch, linger_s: float) -> list[_FakeHandle]:
    import mujoco.viewer

    import mjx_async.render

    handles: list[_FakeHandle] = []

    def launch_passive(model, data):
        handles.append(_FakeHandle(linger_s))
        return handles[-1]

    monkeypatch.setattr(mujoco.viewer, "launch_passive", launch_passive)
    monkeypatch.setattr(mjx_async.render, "add_markers", lambda scene, pts: None)
    monkeypatch.setenv("DISPLAY", ":99")
    return handles


def _runner(robot: object) -> types.SimpleNamespace:
    return types.SimpleNamespace(robot=robot, plan_points_w=lambda: [])


def test_close_waits_for_the_viewer_thread(monkeypatch) -> None:
    handles = _fake_viewer(monkeypatch, linger_s=0.3)
    robot = types.SimpleNamespace(model=object(), data=object())
    with view.PassiveViewer() as hook:
        hook(_runner(robot), 0.0)
        assert hook.model is robot.model and hook.data is robot.data
    (handle,) = handles
    assert handle.finished.is_set() and not handle.thread.is_alive()
    assert hook.model is None and hook.data is None  # released only once the thread is done


def test_next_clip_waits_for_the_previous_window(monkeypatch) -> None:
    handles = _fake_viewer(monkeypatch, linger_s=0.2)
    first = types.SimpleNamespace(model=object(), data=object())
    second = types.SimpleNamespace(model=object(), data=object())
    with view.PassiveViewer() as hook:
        hook(_runner(first), 0.0)
        hook(_runner(second), 0.0)  # a new robot: the first window closes first
        assert handles[0].finished.is_set() and hook.data is second.data
    assert len(handles) == 2 and handles[1].finished.is_set()


def test_close_refuses_to_release_a_viewer_that_does_not_stop(monkeypatch) -> None:
    import mjx_async.render

    monkeypatch.setattr(mjx_async.render, "add_markers", lambda scene, pts: None)
    monkeypatch.setattr(view, "CLOSE_TIMEOUT_S", 0.05)
    handles = _fake_viewer(monkeypatch, linger_s=1.0)
    robot = types.SimpleNamespace(model=object(), data=object())
    hook = view.PassiveViewer()
    hook(_runner(robot), 0.0)
    with pytest.raises(view.DeployError, match="did not close"):
        hook.close()
    assert hook.data is robot.data  # kept: the thread may still read it
    handles[0].thread.join()


@pytest.mark.skipif(
    shutil.which("xvfb-run") is None,
    reason="xvfb-run is not installed (apt-get install xvfb): no virtual display to open "
    "the MuJoCo viewer in",
)
def test_sim2sim_viewer_exits_cleanly_under_xvfb(tmp_path) -> None:
    """docs/deploying.md's ``deploy sim2sim --viewer`` on a virtual display: two short clips
    (a window each), then exit status 0 (it was a segmentation fault, -11 / 139)."""
    cmd = ["xvfb-run", "-a", sys.executable, "-X", "faulthandler", "-m", "mjx_async.cli"]
    cmd += ["deploy", "sim2sim", "--clip", "wave:0:1", "--clip", "reach:0:1", "--viewer"]
    cmd += ["--policy", str(STUDENT)]
    env = {k: v for k, v in os.environ.items() if k not in ("DISPLAY", "MUJOCO_GL")}
    done = subprocess.run(
        cmd, capture_output=True, text=True, timeout=600, env=env, cwd=tmp_path, check=False
    )
    assert done.returncode == 0, done.stdout[-2000:] + done.stderr[-4000:]
    assert "wave_000: 51 steps" in done.stdout and "reach_000: 51 steps" in done.stdout
    assert "success" in done.stdout
