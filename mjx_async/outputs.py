"""Output paths checked before a command starts its work.

Every command that writes (``train``, ``eval``, ``export``, ``mpc complete``, ``motions
import`` / ``generate`` / ``plot``, ``replot``, ...) calls ``check_output_dir`` or
``check_output_file`` on its outputs first, so that an unwritable folder is an
``OutputError`` naming it at once instead of a ``PermissionError`` traceback after minutes
of work. The checks write nothing: a folder that does not exist yet is not created, only
the nearest folder above it that exists is checked (it must be a folder, and writable and
searchable by this process).
"""

from __future__ import annotations

import os
from pathlib import Path

from mjx_async.errors import OutputError


def _nearest_existing(path: Path) -> Path:
    """``path`` or the nearest of its parents that exists (``lexists``: a dangling link
    counts as existing)."""
    p = path
    while not os.path.lexists(p):
        if p.parent == p:
            break
        p = p.parent
    return p


def _writable(folder: Path) -> bool:
    mode = os.W_OK | os.X_OK
    if os.access in os.supports_effective_ids:
        return os.access(folder, mode, effective_ids=True)
    return os.access(folder, mode)


def _folder_problem(folder: Path) -> str | None:
    """Why files cannot be written into ``folder`` (created if need be), or ``None``."""
    found = _nearest_existing(folder)
    if not found.is_dir():
        if found == folder:
            return "is a file, not a folder"
        return f"cannot be created: {found} is a file, not a folder"
    if not _writable(found):
        if found == folder:
            return "is not writable"
        return f"cannot be created: {found} is not writable"
    return None


def check_output_dir(path: str | os.PathLike[str], what: str = "output folder") -> Path:
    """Raise ``OutputError`` unless ``path`` is a writable folder or can be created as one.

    Args:
      path: the folder a command will write into.
      what: how the message names it (``"--out"``, ``"run folder"``, ...).
    Returns:
      ``path`` as a ``Path`` (nothing is created).
    """
    path = Path(path)
    problem = _folder_problem(path)
    if problem is not None:
        raise OutputError(
            f"{what} {path} {problem}; choose a folder you can write to (or change its permissions)"
        )
    return path


def check_output_file(path: str | os.PathLike[str], what: str = "output file") -> Path:
    """Raise ``OutputError`` unless the file ``path`` can be written (replaced): it is
    not a folder, and its folder is writable or can be created (see ``check_output_dir``).
    """
    path = Path(path)
    if path.is_dir():
        raise OutputError(f"{what} {path} is a folder; give a file name")
    problem = _folder_problem(path.parent)
    if problem is not None:
        raise OutputError(
            f"{what} {path} cannot be written: its folder {path.parent} {problem}; choose "
            "another path (or change the folder's permissions)"
        )
    return path
