"""Safe readers of the files the project reads: npz archives and JSON objects.

``read_npz`` is the one npz reader of the project (motion clips, mjlab motions, MPC
guidance, policy exports, checkpoints). Unlike ``numpy.load`` it checks everything before
it allocates: the zip directory (member names, compression, encryption, where the data
lies), each member's ``.npy`` header (version, length, a plain dtype, the shape) and the
byte size the header declares, against the member's real size and a cap. Object, void,
structured and datetime dtypes are refused. Every failure, whatever zipfile or the header
parser raised, becomes the caller's typed error (a subclass of ``errors.MjxAsyncError``)
with a message naming the file and the member, so a truncated or bit-flipped file never
surfaces as a raw ``BadZipFile`` / ``EOFError`` / ``MemoryError``.

``read_json_object`` does the same for JSON files whose top level is an object.
"""

from __future__ import annotations

import ast
import json
import math
import os
import re
import zipfile
from collections.abc import Collection, Mapping
from pathlib import Path
from typing import Any

import numpy as np

from mjx_async.errors import FileFormatError

#: Largest sum of the array bytes one npz file may declare (checked before reading).
MAX_NPZ_BYTES = 8 << 30
#: Most members one npz file may hold.
MAX_NPZ_MEMBERS = 100_000
#: Longest ``.npy`` header read (numpy's own limit for untrusted files).
MAX_NPY_HEADER_BYTES = 10_000
#: Largest JSON file read by ``read_json_object``.
MAX_JSON_BYTES = 256 << 20

_NPY_MAGIC = b"\x93NUMPY"
#: dtypes a project npz may hold: bool, integers, floats, complex, fixed-width strings.
_DESCR_RE = re.compile(r"^[<>|=]?(b1|\?|[iu][1248]|f[248]|c(8|16)|[US][0-9]{1,9})$")
_MAX_NDIM = 32
_READ_CHUNK = 16 << 20
#: deflate expands at most about 1032 times; a member declaring more is corrupt
_MAX_DEFLATE_RATIO = 1100


class _BadMemberError(Exception):
    """Internal: a member is refused (message without the file name)."""


def _fail(
    error: type[Exception], path: Path, what: str, detail: str, member: str | None, hint: str
) -> Exception:
    where = f"member '{member}': " if member is not None else ""
    tail = f"; {hint}" if hint else ""
    return error(f"{path}: not a readable npz {what} ({where}{detail}){tail}")


def _parse_header(text: str) -> tuple[np.dtype, bool, tuple[int, ...]]:
    try:
        d = ast.literal_eval(text)
    except (SyntaxError, ValueError, TypeError, MemoryError, RecursionError) as exc:
        raise _BadMemberError(f"the .npy header is not a Python literal ({exc})") from None
    if not isinstance(d, dict) or set(d) != {"descr", "fortran_order", "shape"}:
        raise _BadMemberError(f"the .npy header {text.strip()[:80]!r} is not a numpy header")
    descr, fortran, shape = d["descr"], d["fortran_order"], d["shape"]
    if not isinstance(descr, str) or not _DESCR_RE.match(descr):
        raise _BadMemberError(
            f"dtype {str(descr)[:40]!r} is refused (only bool, integer, float, complex and "
            "fixed-width string arrays; no object or structured arrays)"
        )
    if not isinstance(fortran, bool):
        raise _BadMemberError(f"fortran_order {fortran!r} is not a bool")
    if (
        not isinstance(shape, tuple)
        or len(shape) > _MAX_NDIM
        or not all(type(s) is int and s >= 0 for s in shape)
    ):
        raise _BadMemberError(f"shape {str(shape)[:60]} is not a tuple of sizes")
    try:
        dtype = np.dtype(descr)
    except (TypeError, ValueError) as exc:
        raise _BadMemberError(f"dtype {descr!r}: {exc}") from None
    return dtype, fortran, shape


def _read_exact(f: Any, n: int, what: str) -> bytes:
    data = f.read(n)
    if len(data) != n:
        raise _BadMemberError(f"truncated {what} ({len(data)} of {n} bytes)")
    return data


def _read_member(
    zf: zipfile.ZipFile, info: zipfile.ZipInfo, budget: int, archive_bytes: int
) -> np.ndarray:
    """One member's array; ``budget``: bytes it may still declare."""
    if info.flag_bits & 0x1:
        raise _BadMemberError("encrypted members are refused")
    if info.compress_type not in (zipfile.ZIP_STORED, zipfile.ZIP_DEFLATED):
        raise _BadMemberError(f"compression method {info.compress_type} is refused")
    if info.header_offset + info.compress_size > archive_bytes:
        raise _BadMemberError(
            f"its data would end at byte {info.header_offset + info.compress_size}, the file "
            f"has {archive_bytes} (truncated)"
        )
    if info.compress_type == zipfile.ZIP_STORED and info.compress_size != info.file_size:
        raise _BadMemberError("a stored member whose sizes disagree")
    if info.file_size > _MAX_DEFLATE_RATIO * info.compress_size + 1024:
        raise _BadMemberError(
            f"declares {info.file_size} bytes uncompressed from {info.compress_size} "
            "compressed, more than deflate can hold"
        )
    with zf.open(info) as f:
        magic = _read_exact(f, 8, ".npy magic")
        if magic[:6] != _NPY_MAGIC:
            raise _BadMemberError("not a .npy array (bad magic)")
        major = magic[6]
        if major == 1:
            header_len = int.from_bytes(_read_exact(f, 2, ".npy header length"), "little")
            prefix = 10
        elif major in (2, 3):
            header_len = int.from_bytes(_read_exact(f, 4, ".npy header length"), "little")
            prefix = 12
        else:
            raise _BadMemberError(f".npy format version {major}.{magic[7]} is unknown")
        if header_len > MAX_NPY_HEADER_BYTES:
            raise _BadMemberError(f".npy header of {header_len} bytes (cap {MAX_NPY_HEADER_BYTES})")
        raw_header = _read_exact(f, header_len, ".npy header")
        try:
            text = raw_header.decode("utf-8" if major == 3 else "latin-1")
        except UnicodeDecodeError as exc:
            raise _BadMemberError(f"the .npy header is not text ({exc})") from None
        dtype, fortran, shape = _parse_header(text)
        count = math.prod(shape)
        nbytes = count * dtype.itemsize
        if nbytes > budget:
            raise _BadMemberError(
                f"declares shape {list(shape)} {dtype} = {nbytes} bytes, over the cap of "
                f"{budget} bytes left for this file"
            )
        if prefix + header_len + nbytes != info.file_size:
            raise _BadMemberError(
                f"declares shape {list(shape)} {dtype} = {nbytes} bytes of data, but the member "
                f"holds {info.file_size - prefix - header_len}"
            )
        flat = np.empty(count, dtype=dtype)
        if nbytes:
            view = memoryview(flat.view(np.uint8))
            done = 0
            while done < nbytes:
                chunk = f.read(min(_READ_CHUNK, nbytes - done))
                if not chunk:
                    raise _BadMemberError(f"truncated data ({done} of {nbytes} bytes)")
                view[done : done + len(chunk)] = chunk
                done += len(chunk)
        if f.read(1):  # also makes zipfile check the CRC at the member's end
            raise _BadMemberError("more data than its header declares")
    return flat.reshape(shape, order="F" if fortran else "C")


def _open_members(
    path: Path, error: type[Exception], what: str, hint: str
) -> tuple[zipfile.ZipFile, dict[str, zipfile.ZipInfo]]:
    """The open archive and its members by key (``name`` without ``.npy``), validated."""
    if not path.is_file():
        raise error(f"{path}: not a readable {what}: the file does not exist")
    try:
        zf = zipfile.ZipFile(path)
    except Exception as exc:  # BadZipFile, OSError, EOFError, ValueError, struct.error, ...
        raise _fail(
            error, path, what, f"corrupt or truncated: {type(exc).__name__}: {exc}", None, hint
        ) from None
    try:
        infos = zf.infolist()
        if len(infos) > MAX_NPZ_MEMBERS:
            raise _BadMemberError(f"{len(infos)} members (cap {MAX_NPZ_MEMBERS})")
        members: dict[str, zipfile.ZipInfo] = {}
        for info in infos:
            if not info.filename.endswith(".npy") or info.is_dir():
                raise _fail(error, path, what, "not a .npy member", info.filename, hint)
            key = info.filename[: -len(".npy")]
            if key in members:
                raise _fail(error, path, what, "the name appears twice", info.filename, hint)
            members[key] = info
    except _BadMemberError as exc:
        zf.close()
        raise _fail(error, path, what, str(exc), None, hint) from None
    except BaseException:
        zf.close()
        raise
    return zf, members


def npz_keys(
    path: str | os.PathLike[str],
    *,
    error: type[Exception] = FileFormatError,
    what: str = "file",
    hint: str = "",
) -> list[str]:
    """The array names of an npz file, from its zip directory (no array is read)."""
    path = Path(path)
    zf, members = _open_members(path, error, what, hint)
    zf.close()
    return list(members)


def _shown(a: np.ndarray) -> str:
    return repr(a.tolist()) if a.size <= 8 else f"{a.dtype} {list(a.shape)}"


def _renamed_key_conflict(old: str, current: str, old_value: Any, value: Any) -> str | None:
    """Why a format holding a key under both its old name ``old`` and its current name
    ``current`` cannot be read (the two values differ), or ``None`` (they are equal: the
    current one is read)."""
    a, b = np.asarray(old_value), np.asarray(value)
    if a.shape == b.shape and np.array_equal(a, b):
        return None
    return (
        f"holds both '{old}' (the older name of '{current}') and '{current}', with different "
        f"values ({_shown(a)} and {_shown(b)}); keep one of them"
    )


def current_keys(
    arrays: Mapping[str, np.ndarray],
    renamed: Mapping[str, str],
    *,
    error: type[Exception] = FileFormatError,
    where: str = "arrays",
) -> dict[str, np.ndarray]:
    """``arrays`` with every old key of ``renamed`` (``{old key: current key}``) under its
    current key, in order: what ``read_npz(renamed=...)`` does for a file, for arrays already
    in memory. Both keys with equal values keep the current one.

    Raises:
      error: both keys with different values (``where`` starts the message)."""
    out: dict[str, np.ndarray] = {}
    for key, value in arrays.items():
        current = renamed.get(key, key)
        if current != key and current in arrays:
            why = _renamed_key_conflict(key, current, value, arrays[current])
            if why is not None:
                raise error(f"{where}: {why}")
            continue
        out[current] = value
    return out


def _current_keys(
    members: dict[str, zipfile.ZipInfo], renamed: Mapping[str, str]
) -> tuple[dict[str, zipfile.ZipInfo], dict[str, tuple[str, zipfile.ZipInfo]]]:
    """``members`` with every old key of ``renamed`` replaced by its current key, in the
    archive's order, and ``{current key: (old key, its member)}`` of the old keys whose
    current key is also a member (left out of the first; read to compare)."""
    out: dict[str, zipfile.ZipInfo] = {}
    shadowed: dict[str, tuple[str, zipfile.ZipInfo]] = {}
    for key, info in members.items():
        current = renamed.get(key, key)
        if current != key and current in members:
            shadowed[current] = (key, info)
            continue
        out[current] = info
    return out, shadowed


def read_npz(
    path: str | os.PathLike[str],
    *,
    error: type[Exception] = FileFormatError,
    what: str = "file",
    hint: str = "",
    keys: Collection[str] | None = None,
    max_bytes: int = MAX_NPZ_BYTES,
    renamed: Mapping[str, str] | None = None,
) -> dict[str, np.ndarray]:
    """Every array of an npz file (``{name: array}``), checked before it is allocated.

    Args:
      path: the file.
      error: the exception type raised on any failure (the caller's typed error).
      what: what the file is, for messages ("guidance file", "checkpoint", ...).
      hint: what the user can do, appended to messages.
      keys: read only these members (others are left unread); a missing one is an error.
      max_bytes: cap on the array bytes the read members may declare in all.
      renamed: ``{old key: current key}`` of a format whose keys were renamed: a member
        stored under an old key is read (and ``keys`` finds it) under its current key; a
        file that holds both keys reads the current one if the two are equal.
    Returns:
      the arrays, in the archive's order, writable, in native layout.
    Raises:
      error: missing file, corrupt or truncated archive (bad zip structure, CRC mismatch),
        a member that is not a ``.npy`` of a plain dtype, a header whose declared size
        does not match the member or exceeds ``max_bytes``, an old and a current key of
        ``renamed`` with different values. The message names the file and the member.
    """
    path = Path(path)
    zf, members = _open_members(path, error, what, hint)
    shadowed: dict[str, tuple[str, zipfile.ZipInfo]] = {}
    if renamed:
        members, shadowed = _current_keys(members, renamed)
    with zf:
        if keys is not None:
            missing = [k for k in keys if k not in members]
            if missing:
                raise error(f"{path}: {what} has no entry {missing[0]!r}")
            members = {k: members[k] for k in keys}
        try:
            archive_bytes = path.stat().st_size
        except OSError as exc:
            raise _fail(error, path, what, f"cannot stat ({exc})", None, hint) from None
        budget = max_bytes

        def read(info: zipfile.ZipInfo) -> np.ndarray:
            nonlocal budget
            try:
                arr = _read_member(zf, info, budget, archive_bytes)
            except _BadMemberError as exc:
                raise _fail(error, path, what, str(exc), info.filename, hint) from None
            except Exception as exc:  # zipfile on corrupt data: BadZipFile (CRC), zlib.error, ...
                raise _fail(
                    error,
                    path,
                    what,
                    f"corrupt or truncated: {type(exc).__name__}: {exc}",
                    info.filename,
                    hint,
                ) from None
            budget -= arr.nbytes
            return arr

        out: dict[str, np.ndarray] = {}
        for key, info in members.items():
            out[key] = read(info)
            if key in shadowed:
                old, old_info = shadowed[key]
                why = _renamed_key_conflict(old, key, read(old_info), out[key])
                if why is not None:
                    raise error(f"{path}: {what} {why}")
    return out


def read_json_object(
    path: str | os.PathLike[str],
    *,
    error: type[Exception] = FileFormatError,
    what: str = "JSON file",
    hint: str = "",
) -> dict[str, Any]:
    """The JSON object a file holds, or ``error`` naming the file (missing, too large,
    not UTF-8, not JSON, nested too deep, or not an object at the top)."""
    path = Path(path)
    tail = f"; {hint}" if hint else ""
    try:
        size = path.stat().st_size
        if size > MAX_JSON_BYTES:
            raise error(f"{path}: {what} of {size} bytes is over the cap of {MAX_JSON_BYTES}")
        text = path.read_bytes().decode("utf-8")
    except FileNotFoundError:
        raise error(f"{path}: {what} does not exist{tail}") from None
    except (OSError, UnicodeDecodeError) as exc:
        raise error(f"{path}: cannot read the {what} ({exc}){tail}") from None
    try:
        value = json.loads(text)
    except (ValueError, RecursionError) as exc:
        raise error(f"{path}: the {what} is not valid JSON ({exc}){tail}") from None
    if not isinstance(value, dict):
        raise error(f"{path}: the {what} holds a JSON {type(value).__name__}, not an object{tail}")
    return value
