"""Pinned versions of the simulator stack and the run-time check that they match."""

from __future__ import annotations

import contextlib
import io
import sys
from importlib import metadata
from types import ModuleType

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


#: Lines that ``mujoco.mjx`` prints to stdout on import when MJX's optional Warp backend
#: is not installed. This project runs MJX's JAX backend, so they are noise, and on stdout
#: they corrupt the output of CLI commands that scripts read (``mjx-async export`` prints
#: the written path).
_WARP_IMPORT_NOISE = ("Failed to import warp:", "Failed to import mujoco_warp:")


def import_mjx() -> ModuleType:
    """Return ``mujoco.mjx``, imported without its Warp-backend notices on stdout.

    The first import of ``mujoco.mjx`` prints "Failed to import warp: ..." when the
    optional ``warp`` package is missing. Every other line the import prints still reaches
    stdout. Later calls return the already-imported module.
    """
    if "mujoco.mjx" in sys.modules:
        return sys.modules["mujoco.mjx"]
    captured = io.StringIO()
    try:
        with contextlib.redirect_stdout(captured):
            from mujoco import mjx
    finally:
        kept = [
            line
            for line in captured.getvalue().splitlines(keepends=True)
            if not line.startswith(_WARP_IMPORT_NOISE)
        ]
        sys.stdout.write("".join(kept))
    return mjx
