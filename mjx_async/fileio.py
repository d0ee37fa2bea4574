"""Atomic file writes: a reader never sees a half-written file, a crash leaves none."""

from __future__ import annotations

import os
from pathlib import Path

import numpy as np


def atomic_savez(path: str | os.PathLike[str], arrays: dict[str, np.ndarray]) -> Path:
    """Write ``arrays`` to an npz at ``path`` via a temp file and ``os.replace``.

    On any error (including KeyboardInterrupt) the temp file is removed and an existing
    file at ``path`` is left as it was.
    """
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    tmp = path.with_name(path.name + ".tmp")
    try:
        with open(tmp, "wb") as f:
            np.savez(f, **arrays)
        os.replace(tmp, path)
    except BaseException:
        tmp.unlink(missing_ok=True)
        raise
    return path
