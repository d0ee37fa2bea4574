"""Pinned versions of the simulator stack and the run-time check that they match."""

from __future__ import annotations

from importlib import metadata

from mjx_async.errors import VersionMismatchError

#: The mujoco / mujoco-mjx release this project is pinned to (pyproject.toml).
MUJOCO_VERSION = "3.17.0"


def check_versions() -> None:
    """Raise ``VersionMismatchError`` unless mujoco and mujoco-mjx are the same release.

    MJX is built against one exact MuJoCo release; a mismatch gives wrong physics or
    import errors deep inside a trace, so it is checked where MJX is first used.
    """
    import mujoco

    try:
        mjx_version = metadata.version("mujoco-mjx")
    except metadata.PackageNotFoundError as exc:
        raise VersionMismatchError("mujoco-mjx is not installed (pip install -e .)") from exc
    if mujoco.__version__ != mjx_version:
        raise VersionMismatchError(
            f"mujoco {mujoco.__version__} does not match mujoco-mjx {mjx_version}: "
            f"install the pinned pair mujoco=={MUJOCO_VERSION} mujoco-mjx=={MUJOCO_VERSION}"
        )
