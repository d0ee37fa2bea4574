"""All-or-nothing writes of a set of files into one folder: stage, then rename.

``write_files_all_or_nothing(out_dir, writers, overwrite=...)`` first checks the folder
(``outputs.check_output_dir``) and the files it would replace (refused unless
``overwrite``, a folder in the way always), then writes every file into a hidden staging
folder inside ``out_dir`` (``.staging-*``: same file system, so each rename is atomic)
and only when all of them are written renames them into place. A file being replaced is
hard-linked (else copied) into the staging folder first; if any step fails, the files put
in place are removed again and the replaced ones restored, so ``out_dir`` ends as it was
(a folder this call created is removed again). A ``kill -9`` during the renames can leave
the staging folder behind, with the replaced files in ``.staging-*/replaced``: nothing
is lost.
"""

from __future__ import annotations

import dataclasses
import os
import shutil
import tempfile
from collections.abc import Callable, Mapping
from pathlib import Path

from mjx_async.errors import OutputError
from mjx_async.outputs import check_output_dir

#: Name prefix of the staging folders (hidden; ``*.npz`` globs of ``out_dir`` skip them).
STAGING_PREFIX = ".staging-"


@dataclasses.dataclass(frozen=True)
class StagedWrite:
    """What ``write_files_all_or_nothing`` did.

    Attributes:
      written: every file written, in the order of ``writers``.
      replaced: those of them that replaced an existing file.
    """

    written: tuple[Path, ...]
    replaced: tuple[Path, ...]


def existing_targets(out_dir: Path, names: list[str]) -> list[Path]:
    """The files of ``names`` in ``out_dir`` that exist (``OutputError`` for a non-file)."""
    found = []
    for name in names:
        target = out_dir / name
        if os.path.lexists(target):
            if not target.is_file():
                raise OutputError(f"{target} is in the way (not a regular file); move it away")
            found.append(target)
    return found


def _link_or_copy(src: Path, dst: Path) -> None:
    try:
        os.link(src, dst)
    except OSError:
        shutil.copy2(src, dst)


def write_files_all_or_nothing(
    out_dir: str | os.PathLike[str],
    writers: Mapping[str, Callable[[Path], object]],
    *,
    overwrite: bool = False,
    flag: str = "--overwrite",
) -> StagedWrite:
    """Write ``{file name: writer(path)}`` into ``out_dir``, all or nothing.

    Args:
      out_dir: the destination folder (created if needed; removed again on failure if it
        was created here).
      writers: for each file name, a function that writes that file to the path it is
        given (a path in the staging folder).
      overwrite: replace existing files of those names; without it they are refused
        (``OutputError`` naming them and ``flag``) before anything is written.
      flag: how the refusal names the option that allows replacing.
    Returns:
      a ``StagedWrite``.
    """
    out = check_output_dir(out_dir)
    names = list(writers)
    existing = existing_targets(out, names) if out.is_dir() else []
    if existing and not overwrite:
        shown = ", ".join(p.name for p in existing[:5])
        more = f" and {len(existing) - 5} more" if len(existing) > 5 else ""
        raise OutputError(
            f"{out} already holds {len(existing)} of the files to write ({shown}{more}); "
            f"pass {flag} to replace them, or choose another folder"
        )
    created: list[Path] = []
    p = out
    while not p.exists():
        created.append(p)
        p = p.parent
    out.mkdir(parents=True, exist_ok=True)
    stage = Path(tempfile.mkdtemp(prefix=STAGING_PREFIX, dir=out))
    placed: list[Path] = []
    backups: list[tuple[Path, Path]] = []
    try:
        for name, write in writers.items():
            write(stage / name)
            if not (stage / name).is_file():
                raise OutputError(f"internal: the writer of {name} wrote no file")
        (stage / "replaced").mkdir()
        for name in names:
            target = out / name
            if os.path.lexists(target):
                backup = stage / "replaced" / name
                _link_or_copy(target, backup)
                backups.append((target, backup))
            os.replace(stage / name, target)
            placed.append(target)
    except BaseException:
        restored = {t for t, _ in backups}
        for target in placed:
            if target not in restored:
                target.unlink(missing_ok=True)
        for target, backup in backups:
            os.replace(backup, target)
        shutil.rmtree(stage, ignore_errors=True)
        for folder in created:  # innermost first
            try:
                folder.rmdir()
            except OSError:
                break
        raise
    shutil.rmtree(stage, ignore_errors=True)
    return StagedWrite(written=tuple(out / n for n in names), replaced=tuple(t for t, _ in backups))
