"""Checkpoints of a training-state pytree: atomic npz files, last-K and best retention.

A checkpoint is ONE plain npz (no pickles) in ``<run_dir>/checkpoints/``:

* every array leaf of the state, keyed by its tree path (``jax.tree_util.keystr`` without
  the leading dot, e.g. ``params.policy.mean[0].w``, ``env_state.pos_m``); typed PRNG keys
  are stored as their key data and re-wrapped on load;
* ``__meta__``: UTF-8 JSON (as ``uint8 [bytes]``) with the format version, iteration,
  env-step count, wall time, the iteration's metrics and the resolved config of every
  component involved.

Beside it, ``ckpt_<iteration>.json`` repeats the metadata for humans (never read back).
Files are written to a temp name and renamed (``mjx_async.fileio.atomic_savez``), so a
crash mid-write leaves the previous checkpoints untouched; older ones are pruned only
after the new one is on disk. ``best.npz`` is a hard link (or copy) of the checkpoint with
the best metric so far.

``compact_copy`` writes a resumable copy whose float32 leaves under given prefixes (Adam's
moments, two thirds of a PPO learner) are stored as bfloat16 bit patterns (``uint16``);
``read_checkpoint`` widens them back to float32, so every reader sees the usual dtypes.

``load_checkpoint(path, like=template)`` checks every leaf's path, shape and dtype against
the template and raises ``CheckpointError`` naming the first mismatch; unreadable,
truncated or foreign files raise ``CheckpointError`` naming the file. ``ignore=`` drops
stored subtrees the template leaves out (``train.runner`` stores the learner without the
batched env state by default, and reads older checkpoints that hold it).
"""

from __future__ import annotations

import dataclasses
import json
import math
import os
import re
import shutil
from collections.abc import Mapping
from pathlib import Path
from typing import Any, Literal

import jax
import jax.numpy as jnp
import numpy as np

from mjx_async.errors import MjxAsyncError
from mjx_async.fileio import atomic_savez

PyTree = Any

CHECKPOINT_FORMAT_VERSION = 1
CHECKPOINT_DIR = "checkpoints"
BEST_NAME = "best.npz"
_META_KEY = "__meta__"
_CKPT_RE = re.compile(r"^ckpt_(\d+)\.npz$")


class CheckpointError(MjxAsyncError, ValueError):
    """A checkpoint that cannot be read or does not match the expected state."""


@dataclasses.dataclass(frozen=True)
class CheckpointInfo:
    """Metadata of one checkpoint.

    Attributes:
      path: the npz file.
      iteration: completed training iterations.
      env_steps: environment steps taken so far (all envs together).
      wall_time_s: training wall time so far (seconds, summed over resumed runs).
      metrics: the metrics of the checkpoint's iteration (floats).
      config: the resolved configs of the run (JSON-compatible).
      format_version: ``CHECKPOINT_FORMAT_VERSION`` of the writer.
    """

    path: Path
    iteration: int
    env_steps: int
    wall_time_s: float
    metrics: dict[str, float]
    config: dict[str, Any]
    format_version: int


# ----------------------------------------------------------------------------- configs


def config_to_json(obj: Any) -> Any:
    """A JSON-compatible view of a (nested) config: dataclasses become dicts with a
    ``__class__`` entry, tuples become lists, small arrays become lists; objects that are
    none of these are recorded by type name only (e.g. an MJX model inside an env)."""
    if dataclasses.is_dataclass(obj) and not isinstance(obj, type):
        out: dict[str, Any] = {"__class__": f"{type(obj).__module__}.{type(obj).__qualname__}"}
        for f in dataclasses.fields(obj):
            out[f.name] = config_to_json(getattr(obj, f.name))
        return out
    if isinstance(obj, Mapping):
        return {str(k): config_to_json(v) for k, v in obj.items()}
    if isinstance(obj, list | tuple):
        return [config_to_json(v) for v in obj]
    if obj is None or isinstance(obj, bool | int | str):
        return obj
    if isinstance(obj, float):
        return obj if math.isfinite(obj) else repr(obj)
    if isinstance(obj, np.generic):
        return config_to_json(obj.item())
    if isinstance(obj, np.ndarray | jax.Array) and np.size(obj) <= 64:
        return np.asarray(obj).tolist()
    if isinstance(obj, Path):
        return str(obj)
    return f"<{type(obj).__module__}.{type(obj).__qualname__}>"


def config_diff(saved: Any, current: Any, prefix: str = "") -> list[str]:
    """Dotted paths where two ``config_to_json`` views differ (empty when equal)."""
    if isinstance(saved, dict) and isinstance(current, dict):
        out: list[str] = []
        for k in sorted(set(saved) | set(current)):
            name = f"{prefix}.{k}" if prefix else k
            if k not in saved or k not in current:
                out.append(name)
            else:
                out.extend(config_diff(saved[k], current[k], name))
        return out
    return [] if saved == current else [prefix or "<root>"]


# ----------------------------------------------------------------------------- flattening


def _is_prng_key(x: Any) -> bool:
    dtype = getattr(x, "dtype", None)
    return dtype is not None and jax.dtypes.issubdtype(dtype, jax.dtypes.prng_key)


def leaf_key(path: tuple[Any, ...]) -> str:
    """The npz key of a tree path: ``keystr`` without the leading dot (``params.w``)."""
    key = jax.tree_util.keystr(path)
    return key[1:] if key.startswith(".") else key


def flatten_state(tree: PyTree) -> tuple[dict[str, np.ndarray], dict[str, str]]:
    """Host copies of every leaf keyed by path, and ``{key: impl}`` of typed PRNG keys.

    Raises ``CheckpointError`` on two leaves with the same key or a reserved key.
    """
    arrays: dict[str, np.ndarray] = {}
    prng: dict[str, str] = {}
    for path, leaf in jax.tree_util.tree_flatten_with_path(tree)[0]:
        key = leaf_key(path)
        if key in arrays or key.startswith("__"):
            raise CheckpointError(f"state leaf key {key!r} is duplicated or reserved")
        if _is_prng_key(leaf):
            prng[key] = str(jax.random.key_impl(leaf))
            leaf = jax.random.key_data(leaf)
        arrays[key] = np.array(jax.device_get(leaf))
    return arrays, prng


# ----------------------------------------------------------------------------- paths


def checkpoint_dir(run_dir: str | os.PathLike[str]) -> Path:
    """``<run_dir>/checkpoints`` (or ``run_dir`` itself if it is that folder)."""
    run_dir = Path(run_dir)
    return run_dir if run_dir.name == CHECKPOINT_DIR else run_dir / CHECKPOINT_DIR


def checkpoint_path(run_dir: str | os.PathLike[str], iteration: int) -> Path:
    """Where the checkpoint of ``iteration`` lives."""
    return checkpoint_dir(run_dir) / f"ckpt_{iteration:08d}.npz"


def list_checkpoints(run_dir: str | os.PathLike[str]) -> list[Path]:
    """The run's ``ckpt_*.npz`` files, oldest iteration first (temp files excluded)."""
    folder = checkpoint_dir(run_dir)
    if not folder.is_dir():
        return []
    found = [(int(m.group(1)), p) for p in folder.iterdir() if (m := _CKPT_RE.match(p.name))]
    return [p for _, p in sorted(found)]


def latest_checkpoint(run_dir: str | os.PathLike[str]) -> Path | None:
    """The checkpoint with the highest iteration, or ``None`` if there is none."""
    paths = list_checkpoints(run_dir)
    return paths[-1] if paths else None


def best_checkpoint(run_dir: str | os.PathLike[str]) -> Path | None:
    """``best.npz`` of the run, or ``None`` if none was written."""
    path = checkpoint_dir(run_dir) / BEST_NAME
    return path if path.is_file() else None


# ----------------------------------------------------------------------------- save


def _atomic_write_text(path: Path, text: str) -> None:
    tmp = path.with_name(path.name + ".tmp")
    try:
        tmp.write_text(text)
        os.replace(tmp, path)
    except BaseException:
        tmp.unlink(missing_ok=True)
        raise


def _atomic_link(src: Path, dst: Path) -> None:
    """Make ``dst`` the same file as ``src`` (hard link, else copy) via a temp + rename."""
    tmp = dst.with_name(dst.name + ".tmp")
    tmp.unlink(missing_ok=True)
    try:
        try:
            os.link(src, tmp)
        except OSError:
            shutil.copyfile(src, tmp)
        os.replace(tmp, dst)
    except BaseException:
        tmp.unlink(missing_ok=True)
        raise


def _is_better(value: float, best: float | None, mode: str) -> bool:
    if not math.isfinite(value):
        return False
    if best is None:
        return True
    return value > best if mode == "max" else value < best


def save_checkpoint(
    run_dir: str | os.PathLike[str],
    state: PyTree,
    *,
    iteration: int,
    env_steps: int,
    config: Mapping[str, Any],
    metrics: Mapping[str, float] | None = None,
    wall_time_s: float = 0.0,
    keep_last: int = 3,
    best_metric: str | None = None,
    best_mode: Literal["max", "min"] = "max",
) -> Path:
    """Write ``state`` as ``ckpt_<iteration>.npz``, prune to the last ``keep_last`` and
    update ``best.npz`` when ``metrics[best_metric]`` improves on the previous best.

    Args:
      run_dir: the run folder (checkpoints go to ``<run_dir>/checkpoints``).
      state: any pytree of arrays (e.g. ``ppo.TrainState``); copied to the host first, so
        the caller may donate it afterwards.
      iteration: completed iterations (names the file).
      env_steps: env steps so far.
      config: resolved configs (``config_to_json`` is applied).
      metrics: this iteration's scalar metrics.
      wall_time_s: training wall time so far.
      keep_last: how many ``ckpt_*.npz`` to keep (>= 1); ``best.npz`` is kept separately.
      best_metric: metric that ranks checkpoints for ``best.npz`` (``None``: no best).
      best_mode: ``max`` or ``min``.

    Returns:
      The new checkpoint's path.
    """
    if not isinstance(keep_last, int) or keep_last < 1:
        raise CheckpointError(f"keep_last must be an integer >= 1, got {keep_last!r}")
    if best_mode not in ("max", "min"):
        raise CheckpointError(f"best_mode must be 'max' or 'min', got {best_mode!r}")
    metrics = {k: float(v) for k, v in (metrics or {}).items()}
    arrays, prng = flatten_state(state)
    meta = {
        "format_version": CHECKPOINT_FORMAT_VERSION,
        "iteration": int(iteration),
        "env_steps": int(env_steps),
        "wall_time_s": float(wall_time_s),
        "metrics": {k: (v if math.isfinite(v) else repr(v)) for k, v in metrics.items()},
        "config": config_to_json(config),
        "prng_keys": prng,
        "best_metric": best_metric,
        "best_mode": best_mode,
    }
    text = json.dumps(meta, indent=1, sort_keys=True)
    arrays[_META_KEY] = np.frombuffer(text.encode("utf-8"), np.uint8)
    path = checkpoint_path(run_dir, iteration)
    path.parent.mkdir(parents=True, exist_ok=True)
    atomic_savez(path, arrays)
    _atomic_write_text(path.with_suffix(".json"), text)

    if best_metric is not None and best_metric in metrics:
        best_path = path.parent / BEST_NAME
        previous: float | None = None
        if best_path.is_file():
            try:
                prev = read_info(best_path).metrics.get(best_metric)
                previous = prev if isinstance(prev, float) else None
            except CheckpointError:
                previous = None  # an unreadable best is replaced
        if _is_better(metrics[best_metric], previous, best_mode):
            _atomic_link(path, best_path)

    for old in list_checkpoints(run_dir)[:-keep_last]:
        old.unlink(missing_ok=True)
        old.with_suffix(".json").unlink(missing_ok=True)
    return path


def save_subset(
    src: str | os.PathLike[str], run_dir: str | os.PathLike[str], keep: tuple[str, ...]
) -> Path:
    """Copy checkpoint ``src`` into ``run_dir`` with only the leaves under ``keep``.

    For shipping what a reader needs and no more: a frozen distillation teacher needs
    ``("params.policy", "normalizer")`` of a PPO checkpoint, 3 MB of the G1 teacher's
    19 MB (the value network and Adam's moments are the rest), so that a student run
    ships with a small copy of its teacher. The copy keeps the name
    (``ckpt_<iteration>.npz``) and the metadata of ``src``, plus ``subset_of`` and
    ``subset``; it cannot be resumed (``load_checkpoint`` names the first missing leaf).

    Raises:
      CheckpointError: ``src`` unreadable, or a prefix in ``keep`` that matches no leaf.
    """
    src, arrays, info, meta = _read_for_copy(src, "save_subset")
    keep = tuple(keep)
    for prefix in keep:
        if not any(_under(k, (prefix,)) for k in arrays):
            raise CheckpointError(f"checkpoint {src}: no leaf under {prefix!r}")
    kept = {k: v for k, v in arrays.items() if _under(k, keep)}
    meta["prng_keys"] = {k: v for k, v in meta.get("prng_keys", {}).items() if _under(k, keep)}
    meta["subset_of"] = str(src.resolve())
    meta["subset"] = list(keep)
    return _write_copy(src, run_dir, info.iteration, kept, meta, "save_subset")


def _read_for_copy(
    src: str | os.PathLike[str], what: str
) -> tuple[Path, dict[str, np.ndarray], CheckpointInfo, dict[str, Any]]:
    """``src`` of a copy (a ``ckpt_*.npz``): its stored leaves (float32 where they were
    stored as bfloat16; no ``__prng__`` entries: the metadata carries those), its info and
    its raw metadata, without ``bf16_leaves`` (the leaves are widened)."""
    src = Path(src)
    if not _CKPT_RE.match(src.name):
        raise CheckpointError(f"checkpoint {src}: {what} copies ckpt_<iteration>.npz files")
    arrays, info = read_checkpoint(src)
    meta = _parse_meta(src, _read_ckpt_npz(src, keys=(_META_KEY,))[_META_KEY])
    meta.pop("bf16_leaves", None)
    arrays = {k: v for k, v in arrays.items() if not k.startswith("__prng__")}
    return src, arrays, info, meta


def _write_copy(
    src: Path,
    run_dir: str | os.PathLike[str],
    iteration: int,
    arrays: dict[str, np.ndarray],
    meta: dict[str, Any],
    what: str,
) -> Path:
    """Write a copy of ``src`` as ``run_dir``'s ``ckpt_<iteration>.npz`` (+ ``.json``)."""
    text = json.dumps(meta, indent=1, sort_keys=True)
    out = checkpoint_path(run_dir, iteration)
    if out.resolve() == src.resolve():
        raise CheckpointError(f"checkpoint {src}: {what} would overwrite its source")
    atomic_savez(out, {**arrays, _META_KEY: np.frombuffer(text.encode("utf-8"), np.uint8)})
    _atomic_write_text(out.with_suffix(".json"), text)
    return out


# ----------------------------------------------------------------------------- bfloat16


def float32_to_bf16_bits(x: np.ndarray) -> np.ndarray:
    """The bfloat16 bit patterns (``uint16``) of a float32 array, rounded to nearest even.

    bfloat16 keeps float32's exponent range (no under- or overflow of Adam's second
    moments, unlike float16) and 8 significant bits (relative rounding error <= 2**-8 for
    normal numbers). NaN stays NaN; infinities stay infinite.
    """
    x = np.ascontiguousarray(x, np.float32)
    bits = x.view(np.uint32).astype(np.uint64)
    rounded = (bits + 0x7FFF + ((bits >> 16) & 1)) >> 16
    nan = np.isnan(x)
    out = rounded.astype(np.uint16)
    out[nan] = ((bits[nan] >> 16) | 0x40).astype(np.uint16)  # a quiet NaN, sign kept
    return out


def bf16_bits_to_float32(bits: np.ndarray) -> np.ndarray:
    """Float32 values of bfloat16 bit patterns (``uint16``): exact widening."""
    return (np.asarray(bits, np.uint16).astype(np.uint32) << 16).view(np.float32)


def compact_copy(
    src: str | os.PathLike[str],
    run_dir: str | os.PathLike[str],
    bf16: tuple[str, ...] = ("opt_state",),
) -> Path:
    """Copy checkpoint ``src`` into ``run_dir`` with its float32 leaves under ``bf16``
    stored as bfloat16, and every other leaf as it is.

    For the copies that travel or are committed: Adam's moments (``opt_state.mu`` /
    ``.nu``) are two thirds of a PPO learner and lose nothing that matters to a resume at
    bfloat16's 8 significant bits, while the parameters, normaliser, sampler and keys
    stay exact (a policy read from the copy acts exactly like one read from ``src``). The
    copy is resumable: ``read_checkpoint`` / ``load_checkpoint`` return float32 again.
    It keeps the name ``ckpt_<iteration>.npz`` and the metadata of ``src``, plus
    ``compact_of`` and ``bf16_leaves``.

    Raises:
      CheckpointError: ``src`` unreadable or not a ``ckpt_*.npz``, a prefix in ``bf16``
        that matches no float32 leaf, or ``run_dir`` holding ``src`` itself.
    """
    src, arrays, info, meta = _read_for_copy(src, "compact_copy")
    narrowed = sorted(
        k for k, v in arrays.items() if _under(k, tuple(bf16)) and v.dtype == np.float32
    )
    for prefix in bf16:
        if not any(_under(k, (prefix,)) for k in narrowed):
            raise CheckpointError(f"checkpoint {src}: no float32 leaf under {prefix!r}")
    out = {k: (float32_to_bf16_bits(v) if k in narrowed else v) for k, v in arrays.items()}
    meta["bf16_leaves"] = narrowed
    meta["compact_of"] = str(src.resolve())
    return _write_copy(src, run_dir, info.iteration, out, meta, "compact_copy")


# ----------------------------------------------------------------------------- load


def _parse_meta(path: Path, raw: np.ndarray) -> dict[str, Any]:
    try:
        if raw.dtype != np.uint8 or raw.ndim != 1:
            raise ValueError(f"stored as {raw.dtype} {list(raw.shape)}, not 1-D uint8")
        meta = json.loads(raw.tobytes().decode("utf-8"))
    except (ValueError, RecursionError) as e:  # UnicodeDecodeError, JSONDecodeError
        raise CheckpointError(f"checkpoint {path}: metadata is not valid JSON ({e})") from e
    if not isinstance(meta, dict):
        raise CheckpointError(f"checkpoint {path}: metadata is a {type(meta).__name__}")
    version = meta.get("format_version")
    if version != CHECKPOINT_FORMAT_VERSION:
        raise CheckpointError(
            f"checkpoint {path}: format_version {version!r}, this code reads "
            f"{CHECKPOINT_FORMAT_VERSION}"
        )
    return meta


def _read_ckpt_npz(path: Path, keys: tuple[str, ...] | None = None) -> dict[str, np.ndarray]:
    from mjx_async.readers import read_npz

    return read_npz(
        path,
        error=CheckpointError,
        what="checkpoint",
        hint="corrupt or truncated; an earlier checkpoint of the run may still be good",
        keys=keys,
    )


def read_checkpoint(path: str | os.PathLike[str]) -> tuple[dict[str, np.ndarray], CheckpointInfo]:
    """Every stored leaf (``{tree path: array}``, PRNG keys as key data) and the metadata,
    without a template. Raises ``CheckpointError`` on a missing, truncated or foreign file.
    """
    path = Path(path)
    if not path.is_file():
        raise CheckpointError(f"checkpoint {path} does not exist")
    arrays = _read_ckpt_npz(path)
    if _META_KEY not in arrays:
        raise CheckpointError(f"checkpoint {path} has no {_META_KEY!r} entry: not a checkpoint")
    meta = _parse_meta(path, arrays.pop(_META_KEY))
    for key in meta.get("bf16_leaves", []):
        stored = arrays.get(key)
        if stored is None or stored.dtype != np.uint16:
            raise CheckpointError(
                f"checkpoint {path}: leaf {key!r} is listed as bfloat16 but is "
                f"{'missing' if stored is None else 'stored as ' + stored.dtype.name}"
            )
        arrays[key] = bf16_bits_to_float32(stored)
    try:
        metrics = {k: float(v) for k, v in meta.get("metrics", {}).items()}
        info = CheckpointInfo(
            path=path,
            iteration=int(meta["iteration"]),
            env_steps=int(meta["env_steps"]),
            wall_time_s=float(meta.get("wall_time_s", 0.0)),
            metrics=metrics,
            config=meta.get("config", {}),
            format_version=int(meta["format_version"]),
        )
        if meta.get("prng_keys"):
            prng = {f"__prng__{k}": np.array(v) for k, v in meta["prng_keys"].items()}
            arrays = {**arrays, **prng}
    except (KeyError, TypeError, ValueError, AttributeError) as e:
        raise CheckpointError(
            f"checkpoint {path}: metadata field {e} is missing or malformed"
        ) from e
    return arrays, info


def read_info(path: str | os.PathLike[str]) -> CheckpointInfo:
    """Only the metadata of a checkpoint (still validates the file)."""
    return read_checkpoint(path)[1]


def _describe(shape: tuple[int, ...], dtype: Any) -> str:
    return f"shape {tuple(shape)} dtype {np.dtype(dtype).name}"


def stored_leaf_names(path: str | os.PathLike[str]) -> list[str]:
    """The leaf keys a checkpoint holds (from the zip directory: no array is read).

    Raises ``CheckpointError`` on a missing or unreadable file.
    """
    from mjx_async.readers import npz_keys

    names = npz_keys(Path(path), error=CheckpointError, what="checkpoint")
    return [n for n in names if n != _META_KEY]


def _under(key: str, prefixes: tuple[str, ...]) -> bool:
    return any(key == p or key.startswith((f"{p}.", f"{p}[")) for p in prefixes)


def load_checkpoint(
    path: str | os.PathLike[str], like: PyTree, *, ignore: tuple[str, ...] = ()
) -> tuple[PyTree, CheckpointInfo]:
    """Load a checkpoint into the structure of ``like``.

    Args:
      path: a ``ckpt_*.npz`` or ``best.npz``.
      like: a template state with the expected tree structure, shapes and dtypes (real
        arrays or ``jax.ShapeDtypeStruct``s, e.g. from ``jax.eval_shape(ppo.init, ...)``).
      ignore: top-level paths (``"env_state"``) whose stored leaves are skipped, for a
        template that leaves those subtrees out (``None``); absent ones are fine too.

    Returns:
      ``(state, info)``: the state as device arrays in ``like``'s structure.

    Raises:
      CheckpointError: unreadable file, or a leaf that is missing, unexpected, or differs
        in shape or dtype (the message names the leaf).
    """
    arrays, info = read_checkpoint(path)
    prng = {k[len("__prng__") :]: str(v) for k, v in arrays.items() if k.startswith("__prng__")}
    arrays = {k: v for k, v in arrays.items() if not k.startswith("__prng__")}
    arrays = {k: v for k, v in arrays.items() if not _under(k, tuple(ignore))}
    flat, treedef = jax.tree_util.tree_flatten_with_path(like)
    expected = [leaf_key(p) for p, _ in flat]
    missing = [k for k in expected if k not in arrays]
    if missing:
        raise CheckpointError(
            f"checkpoint {info.path}: leaf {missing[0]!r} of the template is missing "
            f"({len(missing)} missing in all)"
        )
    extra = sorted(set(arrays) - set(expected))
    if extra:
        raise CheckpointError(
            f"checkpoint {info.path}: leaf {extra[0]!r} is not in the template "
            f"({len(extra)} unexpected in all); the state structure changed"
        )
    leaves = []
    for (_, tmpl), key in zip(flat, expected, strict=True):
        stored = arrays[key]
        if _is_prng_key(tmpl):
            if key not in prng:
                raise CheckpointError(
                    f"checkpoint {info.path}: leaf {key!r} is a typed PRNG key in the "
                    "template but raw data in the file"
                )
            data_like = jax.eval_shape(jax.random.key_data, tmpl)
            t_shape, t_dtype = data_like.shape, data_like.dtype
        else:
            t_shape, t_dtype = tuple(jnp.shape(tmpl)), np.dtype(tmpl.dtype)
        if tuple(stored.shape) != tuple(t_shape) or stored.dtype != np.dtype(t_dtype):
            raise CheckpointError(
                f"checkpoint {info.path}: leaf {key!r} has "
                f"{_describe(stored.shape, stored.dtype)}, the template expects "
                f"{_describe(t_shape, t_dtype)}"
            )
        leaf = jax.device_put(stored)
        if key in prng:
            leaf = jax.random.wrap_key_data(leaf, impl=prng[key])
        leaves.append(leaf)
    return jax.tree_util.tree_unflatten(treedef, leaves), info
