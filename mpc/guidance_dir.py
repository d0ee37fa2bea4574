"""Which files of a guidance folder ``mpc complete`` may replace: only its own.

A guidance folder holds guidance files (``guidance_file.FORMAT``), any files that are not npz
(plots, videos, notes) and ``MANIFEST_NAME``, the list of file names ``mpc complete`` has
written there. Before any work ``check_guidance_folder`` refuses, with ``OutputError``
naming the file:

* an npz file that is not a guidance file (a motion clip, a policy, an npz it cannot
  read that it did not write): a folder of motions is never used for guidance;
* a folder (or other non-file) where a guidance file would go.

A file this command wrote (it carries the guidance format tag, or it is no readable npz
and its name is in the manifest) that cannot be read any more is recomputed; every other
existing file is left as it is. ``record_written`` adds names to the manifest before their
files are written, so a file that a crash or a full disk leaves unreadable is still known
as this command's own.
"""

from __future__ import annotations

import json
import os
import zipfile
from collections.abc import Iterable
from pathlib import Path

import numpy as np

from mjx_async.errors import OutputError

#: The manifest of the files ``mpc complete`` wrote into a folder.
MANIFEST_NAME = "mpc_complete.json"
#: Format tag of the manifest.
MANIFEST_FORMAT = "mjx_async.mpc_complete_files/1"


def read_manifest(folder: str | os.PathLike[str]) -> set[str]:
    """File names recorded in ``folder``'s manifest (empty when there is none, or when it
    cannot be read: then only files with the guidance format tag count as this
    command's own)."""
    path = Path(folder) / MANIFEST_NAME
    try:
        data = json.loads(path.read_text(encoding="utf-8"))
    except (OSError, UnicodeDecodeError, json.JSONDecodeError):
        return set()
    if not isinstance(data, dict) or data.get("format") != MANIFEST_FORMAT:
        return set()
    files = data.get("files")
    return {str(f) for f in files} if isinstance(files, list) else set()


def record_written(folder: str | os.PathLike[str], names: Iterable[str]) -> None:
    """Add ``names`` to ``folder``'s manifest (written atomically)."""
    folder = Path(folder)
    names = set(names)
    known = read_manifest(folder)
    if names <= known and (folder / MANIFEST_NAME).is_file():
        return
    path = folder / MANIFEST_NAME
    tmp = path.with_name(path.name + ".tmp")
    text = json.dumps({"format": MANIFEST_FORMAT, "files": sorted(known | names)}, indent=1)
    try:
        tmp.write_text(text, encoding="utf-8")
        os.replace(tmp, path)
    except BaseException:
        tmp.unlink(missing_ok=True)
        raise


def npz_format_tag(path: Path) -> str | None:
    """The ``format`` entry of an npz file, ``""`` for an npz without one, ``None`` when
    the file cannot be read as an npz."""
    try:
        with np.load(path, allow_pickle=False) as z:
            if "format" not in z.files:
                return ""
            return str(z["format"])
    except (zipfile.BadZipFile, OSError, ValueError, EOFError, KeyError, RuntimeError):
        return None


def check_guidance_folder(
    folder: str | os.PathLike[str], targets: Iterable[Path], guidance_format: str
) -> None:
    """Refuse (``OutputError``) a folder that holds npz files other than guidance files
    or files ``mpc complete`` wrote, or a non-file where a target would go. Writes nothing.

    Args:
      folder: the output folder (need not exist).
      targets: the guidance files this run would write into it.
      guidance_format: the format tag of guidance files.
    """
    folder = Path(folder)
    if not folder.is_dir():
        return
    owned = read_manifest(folder)
    for target in targets:
        if os.path.lexists(target) and not target.is_file():
            raise OutputError(
                f"{target} is in the way of a guidance file (not a regular file); move it "
                "away or choose another --out"
            )
    for path in sorted(folder.iterdir()):
        if path.suffix.lower() != ".npz" or not path.is_file():
            continue
        if written_by_us(path, owned, guidance_format):
            continue
        tag = npz_format_tag(path)
        what = "an npz file it cannot read" if tag is None else "an npz file"
        if tag:
            what += f" of format {tag!r}"
        raise OutputError(
            f"--out {folder} holds {path.name}, {what} that mpc complete did not write "
            "(guidance files are written only into a folder of their own, never over other "
            f"files); choose another --out, e.g. a new folder such as {folder / 'guidance'}"
        )


def written_by_us(path: Path, folder_manifest: set[str], guidance_format: str) -> bool:
    """Whether an existing file is one ``mpc complete`` wrote, so that it may be
    recomputed when it cannot be read: it carries the guidance format tag, or it is no
    readable npz at all and the manifest lists its name (a readable npz of another kind
    under a listed name was put there since: not ours)."""
    tag = npz_format_tag(path)
    return tag == guidance_format or (tag is None and path.name in folder_manifest)


def check_inputs_apart(
    inputs: Iterable[str | os.PathLike[str]], folder: str | os.PathLike[str]
) -> None:
    """Refuse (``OutputError``) an output folder that holds one of the input motion files
    (``--motions D --out D``), and check that it can be written, before anything is read."""
    from mjx_async.outputs import check_output_dir

    folder = Path(folder)
    check_output_dir(folder, "--out")
    if not folder.is_dir():
        return
    for f in inputs:
        parent = Path(f).parent
        if parent.is_dir() and os.path.samefile(parent, folder):
            raise OutputError(
                f"--out {folder} is the folder of the input motion {f}: the guidance files "
                "must go into a folder of their own (e.g. a new folder "
                f"{folder / 'guidance'}), never among the motions"
            )
