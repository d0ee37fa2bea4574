"""A bounded, opcode-level reader for motion pickles (GMR / TWIST): never ``pickle.load``.

A GMR / TWIST motion pickle is a dict of numpy arrays, lists, strings and numbers. This
module interprets the pickle opcodes itself (``pickletools.genops``) and builds exactly
those values, nothing else:

- containers: ``dict`` (keys ``str`` or ``int``), ``list``, ``tuple``
  (``collections.OrderedDict()`` is read as a plain dict);
- leaves: ``str``, ``bytes``, ``int``, ``float``, ``bool``, ``None``;
- numpy arrays and numpy scalars of bool, integer, unsigned, float, complex or fixed-width
  string dtypes, written by numpy's own pickling (``_reconstruct`` + state,
  ``_frombuffer``, ``scalar``, ``dtype``, and protocol 2's ``_codecs.encode(s, 'latin1')``).

Nothing named in the file is ever called: the admitted globals are recognised by name and
their effect is rebuilt here, after the declared shape, dtype and byte size have been
checked against the bytes the file really holds. So a file cannot allocate more than it
holds, run code, or build a reference cycle.

Hard caps (``PickleLimits``), all checked before anything is allocated:

- nesting depth of containers (a tuple nested 200,000 deep is refused at depth 33, before
  anything recursive, such as hashing a dict key, can touch it);
- opcodes in the stream (every value pushed, fetched from the memo or built counts once);
- logical elements and logical bytes of every container, counted through shared
  references (a list of 1,000 references to a list of 1,000 references to an array counts
  that array a million times), so converting the result with ``np.asarray`` stays bounded.

A container can be changed only while it is not stored inside another one; with that rule
no reference cycle can be built. Every refusal is a ``MotionFormatError`` naming the file,
the byte position and what was refused.
"""

from __future__ import annotations

import dataclasses
import math
import pickletools
import re
from typing import Any

import numpy as np

from mjx_async.errors import MotionFormatError

#: Largest pickle file read at all (bytes).
MAX_PICKLE_FILE_BYTES = 1 << 30


@dataclasses.dataclass(frozen=True)
class PickleLimits:
    """Caps of ``read_motion_pickle`` (see the module docstring).

    Attributes:
      max_depth: deepest container nesting (a flat dict of arrays has depth 1; the
        ``link_body_list`` of a GMR file makes it 2).
      max_opcodes: opcodes the stream may hold.
      max_elements: logical leaf elements of any container (array elements count one by
        one), counted through shared references.
      max_bytes: logical bytes of any container (arrays: their data, str: 4 per character,
        numbers: 8), counted through shared references.
    """

    max_depth: int = 32
    max_opcodes: int = 10_000_000
    max_elements: int = 200_000_000
    max_bytes: int = 1 << 30


#: dtype names a motion pickle may use (no object, void, structured or datetime dtypes).
_DTYPE_NAME_RE = re.compile(r"^(b1|\?|[iu][1248]|f[248]|c(8|16)|[US][0-9]{1,7})$")
_MAX_NDIM = 32

_GLOBALS: dict[tuple[str, str], str] = {
    **{
        (mod, name): name
        for mod in ("numpy.core.multiarray", "numpy._core.multiarray")
        for name in ("_reconstruct", "scalar")
    },
    ("numpy.core.numeric", "_frombuffer"): "_frombuffer",
    ("numpy._core.numeric", "_frombuffer"): "_frombuffer",
    ("numpy", "ndarray"): "ndarray",
    ("numpy", "dtype"): "dtype",
    ("_codecs", "encode"): "encode",
    ("collections", "OrderedDict"): "OrderedDict",
    # protocols 0-2 write an empty bytes object (the data of an empty array) as bytes()
    ("builtins", "bytes"): "bytes",
    ("__builtin__", "bytes"): "bytes",
}

_REFUSED_OPS: dict[str, str] = {
    "PERSID": "persistent ids are not allowed in motion pickles",
    "BINPERSID": "persistent ids are not allowed in motion pickles",
    "EXT1": "extension-registry references are not allowed in motion pickles",
    "EXT2": "extension-registry references are not allowed in motion pickles",
    "EXT4": "extension-registry references are not allowed in motion pickles",
    "INST": "building class instances is not allowed in motion pickles",
    "OBJ": "building class instances is not allowed in motion pickles",
    "NEWOBJ": "building class instances is not allowed in motion pickles",
    "NEWOBJ_EX": "building class instances is not allowed in motion pickles",
    "EMPTY_SET": "sets are not allowed in motion pickles",
    "ADDITEMS": "sets are not allowed in motion pickles",
    "FROZENSET": "sets are not allowed in motion pickles",
    "NEXT_BUFFER": "out-of-band buffers are not allowed in motion pickles",
    "READONLY_BUFFER": "out-of-band buffers are not allowed in motion pickles",
}


class _RefusedError(Exception):
    """Internal: what was refused (turned into ``MotionFormatError`` with the position)."""


@dataclasses.dataclass(eq=False)
class _Global:
    """An admitted global, recognised by name; never called."""

    kind: str


@dataclasses.dataclass(eq=False)
class _DtypeBox:
    """``numpy.dtype(name)`` waiting for its state (byte order); sealed once used."""

    dtype: np.dtype
    built: bool = False
    sealed: bool = False


@dataclasses.dataclass(eq=False)
class _ArrayBox:
    """``_reconstruct(ndarray, ...)`` waiting for its state (shape, dtype, bytes)."""

    array: np.ndarray | None = None


@dataclasses.dataclass
class _Meta:
    """Size bookkeeping of one list, dict or tuple."""

    obj: Any  # keeps the object alive, so that its id stays its own
    depth: int
    elements: int
    nbytes: int
    sealed: bool = False
    internal: bool = False  # a tuple holding dtypes or globals: only an argument or state


class _Reader:
    def __init__(self, limits: PickleLimits) -> None:
        self.limits = limits
        self.meta: dict[int, _Meta] = {}

    # ------------------------------------------------------------------ sizes

    def size(self, v: Any) -> tuple[int, int, int]:
        """``(depth, elements, bytes)`` of a value (containers: from their bookkeeping)."""
        if isinstance(v, list | dict | tuple):
            m = self.meta[id(v)]
            return m.depth, m.elements, m.nbytes
        if isinstance(v, np.ndarray):
            return 0, int(v.size), int(v.nbytes)
        if isinstance(v, str):
            return 0, 1, 4 * len(v)
        if isinstance(v, bytes | bytearray):
            return 0, 1, len(v)
        if isinstance(v, np.generic):
            return 0, 1, int(v.itemsize)
        return 0, 1, 8

    def check(self, depth: int, elements: int, nbytes: int) -> None:
        lim = self.limits
        if depth > lim.max_depth:
            raise _RefusedError(f"containers nest deeper than {lim.max_depth} levels")
        if elements > lim.max_elements:
            raise _RefusedError(
                f"a container holds more than {lim.max_elements} elements "
                "(counted through shared references)"
            )
        if nbytes > lim.max_bytes:
            raise _RefusedError(
                f"a container holds more than {lim.max_bytes} bytes of data "
                "(counted through shared references)"
            )

    def new_container(self, obj: Any) -> Any:
        self.meta[id(obj)] = _Meta(obj, 1, 0, 0)
        return obj

    # ------------------------------------------------------------------ values

    def data_value(self, v: Any, what: str) -> Any:
        """``v`` as a value that may be stored in a list or dict (sealing containers)."""
        if isinstance(v, _ArrayBox):
            if v.array is None:
                raise _RefusedError(f"{what}: an array without its state (shape, dtype, data)")
            return v.array
        if isinstance(v, _Global | _DtypeBox | np.dtype):
            raise _RefusedError(f"{what}: a {_describe(v)} is not motion data")
        if isinstance(v, list | dict | tuple):
            m = self.meta[id(v)]
            if m.internal:
                raise _RefusedError(f"{what}: a tuple of numpy internals is not motion data")
            m.sealed = True
        return v

    def tuple_item(self, v: Any) -> tuple[Any, bool]:
        """``(item, internal)`` for a tuple: dtypes unwrapped, containers sealed."""
        if isinstance(v, _DtypeBox):
            v.sealed = True
            return v.dtype, True
        if isinstance(v, _Global | np.dtype):
            return v, True
        if isinstance(v, _ArrayBox) and v.array is None:
            raise _RefusedError("a tuple holds an array without its state")
        if isinstance(v, list | dict | tuple):
            m = self.meta[id(v)]
            m.sealed = True
            return v, m.internal
        return self.data_value(v, "tuple item"), False

    def make_tuple(self, items: list[Any]) -> tuple:
        out, internal, depth, elements, nbytes = [], False, 0, 0, 0
        for v in items:
            item, inner = self.tuple_item(v)
            out.append(item)
            internal = internal or inner
            d, e, b = self.size(item)
            depth, elements, nbytes = max(depth, d), elements + e, nbytes + b
        t = tuple(out)
        self.check(depth + 1, elements, nbytes)
        self.meta[id(t)] = _Meta(t, depth + 1, elements, nbytes, sealed=True, internal=internal)
        return t

    @staticmethod
    def _not_itself(container: Any, values: list[Any]) -> None:
        if any(v is container for v in values):
            raise _RefusedError("a container is stored inside itself")

    def _grow(self, container: Any, values: list[Any]) -> _Meta:
        m = self.meta[id(container)]
        if m.sealed:
            raise _RefusedError(
                "a container is changed after it was stored inside another one "
                "(a reference cycle or a shared-object trick)"
            )
        depth, elements, nbytes = m.depth, m.elements, m.nbytes
        for v in values:
            d, e, b = self.size(v)
            depth, elements, nbytes = max(depth, d + 1), elements + e, nbytes + b
        self.check(depth, elements, nbytes)
        m.depth, m.elements, m.nbytes = depth, elements, nbytes
        return m

    def append(self, target: Any, values: list[Any]) -> None:
        if not isinstance(target, list):
            raise _RefusedError(f"APPEND to a {_describe(target)} (only lists are admitted)")
        self._not_itself(target, values)
        values = [self.data_value(v, "list item") for v in values]
        self._grow(target, values)
        target.extend(values)

    def setitems(self, target: Any, flat: list[Any]) -> None:
        if not isinstance(target, dict):
            raise _RefusedError(f"SETITEM on a {_describe(target)} (only dicts are admitted)")
        if len(flat) % 2:
            raise _RefusedError("SETITEMS with an odd number of keys and values")
        self._not_itself(target, flat)
        keys, values = flat[0::2], flat[1::2]
        for k in keys:
            if type(k) not in (str, int, bool):
                raise _RefusedError(f"a dict key of type {_describe(k)} (only str and int keys)")
        values = [
            self.data_value(v, f"dict value of {k!r}") for k, v in zip(keys, values, strict=True)
        ]
        self._grow(target, [*keys, *values])
        for k, v in zip(keys, values, strict=True):
            target[k] = v

    # ------------------------------------------------------------------ numpy

    def reduce(self, func: Any, args: Any) -> Any:
        if not isinstance(func, _Global):
            raise _RefusedError(f"REDUCE calls a {_describe(func)} (only admitted numpy globals)")
        if not isinstance(args, tuple):
            raise _RefusedError(f"REDUCE of {func.kind} with a {_describe(args)}, not a tuple")
        kind = func.kind
        if kind == "_reconstruct":
            ok = (
                len(args) == 3
                and isinstance(args[0], _Global)
                and args[0].kind == "ndarray"
                and args[1] == (0,)
                and args[2] in (b"b", "b")
            )
            if not ok:  # numpy writes _reconstruct(ndarray, (0,), b'b'), then the state
                raise _RefusedError(
                    "_reconstruct must rebuild a plain numpy.ndarray of shape (0,), got "
                    f"shape and typecode {_short(args[1:])}"
                )
            return _ArrayBox()
        if kind == "dtype":
            if not 1 <= len(args) <= 3 or not isinstance(args[0], str):
                raise _RefusedError(f"numpy.dtype arguments {_short(args)}")
            return _DtypeBox(_admitted_dtype(args[0]))
        if kind == "scalar":
            if len(args) != 2 or not isinstance(args[0], np.dtype):
                raise _RefusedError(f"numpy scalar arguments {_short(args)}")
            dtype, raw = args
            if not isinstance(raw, bytes | bytearray) or len(raw) != dtype.itemsize:
                raise _RefusedError(f"a numpy {dtype} scalar needs {dtype.itemsize} bytes of data")
            return np.frombuffer(bytes(raw), dtype=dtype)[0]
        if kind == "_frombuffer":
            if len(args) != 4 or not isinstance(args[1], np.dtype):
                raise _RefusedError(f"_frombuffer arguments {_short(args)}")
            buf, dtype, shape, order = args
            if order not in ("C", "F"):
                raise _RefusedError(f"_frombuffer order {order!r}")
            return _array(buf, dtype, shape, order == "F", self.limits)
        if kind == "encode":
            text, encoding = args if len(args) == 2 else (None, None)
            if not isinstance(text, str) or encoding not in ("latin1", "latin-1"):
                raise _RefusedError(
                    "_codecs.encode is admitted only as encode(str, 'latin1') (array bytes of "
                    "protocol 2 pickles)"
                )
            try:
                return text.encode("latin-1")
            except UnicodeEncodeError as exc:
                raise _RefusedError(f"_codecs.encode: {exc}") from None
        if kind == "bytes":
            if args:
                raise _RefusedError("bytes() with arguments")
            return b""
        if kind == "OrderedDict":
            if args:
                raise _RefusedError("collections.OrderedDict with arguments")
            return self.new_container({})
        raise _RefusedError(f"{kind} cannot be called")

    def build(self, obj: Any, state: Any) -> None:
        if isinstance(obj, _DtypeBox):
            if obj.built or obj.sealed:
                raise _RefusedError("a numpy dtype is given its state twice or after use")
            obj.dtype = _dtype_state(obj.dtype, state)
            obj.built = True
            return
        if isinstance(obj, _ArrayBox):
            if obj.array is not None:
                raise _RefusedError("a numpy array is given its state twice")
            if not isinstance(state, tuple) or len(state) not in (4, 5):
                raise _RefusedError(f"numpy array state {_short(state)}")
            if len(state) == 5:
                version, *rest = state
                if version != 1:
                    raise _RefusedError(f"numpy array state version {version!r}")
                state = tuple(rest)
            shape, dtype, fortran, raw = state
            if not isinstance(dtype, np.dtype) or not isinstance(fortran, bool):
                raise _RefusedError(f"numpy array state {_short(state)}")
            array = _array(raw, dtype, shape, fortran, self.limits)
            if not array.dtype.isnative:  # as ndarray.__setstate__: native byte order
                array = array.astype(array.dtype.newbyteorder("="))
            obj.array = array
            return
        raise _RefusedError(f"BUILD on a {_describe(obj)} (only numpy arrays and dtypes)")


def _admitted_dtype(name: str) -> np.dtype:
    if len(name) > 16 or not _DTYPE_NAME_RE.match(name):
        raise _RefusedError(
            f"numpy dtype {name!r} is not admitted (bool, int, uint, float, complex or "
            "fixed-width strings only)"
        )
    try:
        return np.dtype(name)
    except (TypeError, ValueError) as exc:
        raise _RefusedError(f"numpy dtype {name!r}: {exc}") from None


def _dtype_state(dtype: np.dtype, state: Any) -> np.dtype:
    ok = (
        isinstance(state, tuple)
        and len(state) == 8
        and state[0] == 3
        and state[1] in ("<", ">", "|", "=")
        and state[2:5] == (None, None, None)
        and all(type(x) is int for x in state[5:8])
    )
    if not ok:
        raise _RefusedError(f"numpy dtype state {_short(state)} (only plain scalar dtypes)")
    endian, elsize = state[1], state[5]
    if elsize != -1 and elsize != dtype.itemsize:
        raise _RefusedError(f"numpy dtype {dtype} declares {elsize} bytes per item")
    if endian in "<>" and dtype.byteorder != "|":
        dtype = dtype.newbyteorder(endian)
    return dtype


def _array(
    raw: Any, dtype: np.dtype, shape: Any, fortran: bool, limits: PickleLimits
) -> np.ndarray:
    """An array of ``shape`` / ``dtype`` from ``raw``, after checking the byte count."""
    if (
        not isinstance(shape, tuple)
        or len(shape) > _MAX_NDIM
        or not all(type(s) is int and s >= 0 for s in shape)
    ):
        raise _RefusedError(f"numpy array shape {_short(shape)}")
    if not isinstance(raw, bytes | bytearray):
        raise _RefusedError(
            f"numpy array data is a {_describe(raw)}, not bytes (object arrays are refused)"
        )
    count = math.prod(shape)
    need = count * dtype.itemsize
    if need > limits.max_bytes or count > limits.max_elements:
        raise _RefusedError(f"numpy array of shape {list(shape)} {dtype} is over the size caps")
    if need != len(raw):
        raise _RefusedError(
            f"numpy array of shape {list(shape)} {dtype} needs {need} bytes, the file holds "
            f"{len(raw)}"
        )
    flat = np.frombuffer(raw, dtype=dtype, count=count)
    order = "F" if fortran else "C"
    return flat.reshape(shape, order=order).copy(order=order)


def _describe(v: Any) -> str:
    if isinstance(v, _Global):
        return f"numpy global {v.kind}"
    if isinstance(v, _DtypeBox | np.dtype):
        return "numpy dtype"
    if isinstance(v, _ArrayBox):
        return "numpy array"
    return type(v).__name__


def _short(v: Any) -> str:
    text = repr(v)
    return text if len(text) <= 80 else text[:77] + "..."


def read_motion_pickle(data: bytes, where: str, limits: PickleLimits | None = None) -> Any:
    """The value a motion pickle holds, read by the bounded reader (module docstring).

    Args:
      data: the pickle bytes.
      where: the file, for messages.
      limits: the caps (default ``PickleLimits()``).
    Returns:
      the top-level value (dicts, lists, tuples, strings, numbers, numpy arrays).
    Raises:
      MotionFormatError: a refused global, opcode, dtype or shape; a cap exceeded; a
        truncated or corrupt stream. The message names ``where`` and the byte position.
    """
    lim = PickleLimits() if limits is None else limits
    r = _Reader(lim)
    stack: list[Any] = []
    marks: list[int] = []
    memo: dict[int, Any] = {}
    pos = 0
    name = "?"

    def pop() -> Any:
        if len(stack) <= (marks[-1] if marks else 0):
            raise _RefusedError("the stack is empty")
        return stack.pop()

    def pop_mark() -> list[Any]:
        if not marks:
            raise _RefusedError("no MARK to pop to")
        base = marks.pop()
        items = stack[base:]
        del stack[base:]
        return items

    def top() -> Any:
        if len(stack) <= (marks[-1] if marks else 0):
            raise _RefusedError("the stack is empty")
        return stack[-1]

    try:
        for n_ops, (op, arg, at) in enumerate(pickletools.genops(data), start=1):
            pos, name = at if at is not None else -1, op.name
            if n_ops > lim.max_opcodes:
                raise _RefusedError(f"more than {lim.max_opcodes} opcodes")
            if name in _REFUSED_OPS:
                raise _RefusedError(_REFUSED_OPS[name])
            if name == "PROTO":
                if arg > 5:
                    raise _RefusedError(f"pickle protocol {arg}")
            elif name == "FRAME":
                pass
            elif name == "STOP":
                result = pop()
                if isinstance(result, _ArrayBox | _DtypeBox | _Global | np.dtype):
                    return r.data_value(result, "the pickled value")
                if isinstance(result, list | dict | tuple) and r.meta[id(result)].internal:
                    raise _RefusedError("the pickled value is a tuple of numpy internals")
                return result
            elif name == "MARK":
                marks.append(len(stack))
            elif name == "POP":
                pop()
            elif name == "POP_MARK":
                pop_mark()
            elif name == "DUP":
                stack.append(top())
            elif name in ("NONE", "NEWTRUE", "NEWFALSE"):
                stack.append({"NONE": None, "NEWTRUE": True, "NEWFALSE": False}[name])
            elif name in (
                "INT", "BININT", "BININT1", "BININT2", "LONG", "LONG1", "LONG4",
                "FLOAT", "BINFLOAT", "UNICODE", "SHORT_BINUNICODE", "BINUNICODE",
                "BINUNICODE8", "BINBYTES", "SHORT_BINBYTES", "BINBYTES8",
            ):  # fmt: skip
                stack.append(arg)
            elif name in ("STRING", "BINSTRING", "SHORT_BINSTRING"):
                try:  # what pickle.Unpickler does with its default encoding="ASCII"
                    stack.append(arg.encode("latin-1").decode("ascii"))
                except UnicodeError:
                    raise _RefusedError("a protocol-0/1 string that is not ASCII") from None
            elif name == "BYTEARRAY8":
                stack.append(bytearray(arg))
            elif name == "EMPTY_TUPLE":
                stack.append(r.make_tuple([]))
            elif name in ("TUPLE1", "TUPLE2", "TUPLE3"):
                k = int(name[-1])
                items = [pop() for _ in range(k)][::-1]
                stack.append(r.make_tuple(items))
            elif name == "TUPLE":
                stack.append(r.make_tuple(pop_mark()))
            elif name == "EMPTY_LIST":
                stack.append(r.new_container([]))
            elif name == "LIST":
                items = pop_mark()
                stack.append(r.new_container([]))
                r.append(stack[-1], items)
            elif name == "APPEND":
                value = pop()
                r.append(top(), [value])
            elif name == "APPENDS":
                items = pop_mark()
                r.append(top(), items)
            elif name == "EMPTY_DICT":
                stack.append(r.new_container({}))
            elif name == "DICT":
                items = pop_mark()
                stack.append(r.new_container({}))
                r.setitems(stack[-1], items)
            elif name == "SETITEM":
                value = pop()
                key = pop()
                r.setitems(top(), [key, value])
            elif name == "SETITEMS":
                items = pop_mark()
                r.setitems(top(), items)
            elif name in ("GLOBAL", "STACK_GLOBAL"):
                if name == "GLOBAL":
                    module, _, gname = str(arg).partition(" ")
                else:
                    gname, module = pop(), pop()
                    if not isinstance(module, str) or not isinstance(gname, str):
                        raise _RefusedError("STACK_GLOBAL of non-string names")
                kind = _GLOBALS.get((module, gname))
                if kind is None:
                    raise _RefusedError(
                        f"refusing to unpickle the global '{module[:60]}.{gname[:60]}' "
                        "(motion pickles may hold only numpy arrays and plain containers)"
                    )
                stack.append(_Global(kind))
            elif name == "REDUCE":
                args = pop()
                func = pop()
                stack.append(r.reduce(func, args))
            elif name == "BUILD":
                state = pop()
                r.build(top(), state)
            elif name in ("PUT", "BINPUT", "LONG_BINPUT"):
                memo[int(arg)] = top()
            elif name == "MEMOIZE":
                memo[len(memo)] = top()
            elif name in ("GET", "BINGET", "LONG_BINGET"):
                key = int(arg)
                if key not in memo:
                    raise _RefusedError(f"memo entry {key} is read before it is written")
                stack.append(memo[key])
            else:
                raise _RefusedError(f"opcode {name} is not admitted in motion pickles")
        raise _RefusedError("not a readable pickle: the stream ends without STOP")
    except _RefusedError as exc:
        raise MotionFormatError(f"{where}: {exc} (opcode {name} at byte {pos})") from None
    except MotionFormatError:
        raise
    except Exception as exc:  # genops on a corrupt stream: ValueError, EOFError, ...
        raise MotionFormatError(
            f"{where}: not a readable pickle ({type(exc).__name__}: {exc}; near byte {pos})"
        ) from None
