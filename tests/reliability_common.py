"""Helpers of the reliability tests: a folder's content digest and an unwritable folder."""

from __future__ import annotations

import contextlib
import hashlib
import os
import shutil
import subprocess
from collections.abc import Iterator
from pathlib import Path

import pytest


def tree_digest(folder: Path) -> dict[str, str]:
    """``{relative path: sha256 of the content}`` of every file under ``folder`` (folders
    appear as ``"<dir>"``), so that a test can assert nothing changed."""
    out: dict[str, str] = {}
    if not folder.exists():
        return out
    for p in sorted(folder.rglob("*")):
        rel = str(p.relative_to(folder))
        out[rel] = "<dir>" if p.is_dir() else hashlib.sha256(p.read_bytes()).hexdigest()
    return out


@contextlib.contextmanager
def unwritable(folder: Path) -> Iterator[Path]:
    """``folder`` (created) made unwritable for this process: mode 0o555 for a normal user;
    for root, which ignores modes, the immutable attribute (``chattr +i``). Skips the test
    when neither works here."""
    folder.mkdir(parents=True, exist_ok=True)
    if os.geteuid() != 0:
        folder.chmod(0o555)
        try:
            yield folder
        finally:
            folder.chmod(0o755)
        return
    chattr = shutil.which("chattr")
    if (
        chattr is None
        or subprocess.run([chattr, "+i", str(folder)], capture_output=True).returncode
    ):
        pytest.skip("running as root without chattr +i: cannot make a folder unwritable")
    try:
        yield folder
    finally:
        subprocess.run([chattr, "-i", str(folder)], check=True)
