"""The bounded motion-pickle reader: real files load as ``pickle`` loads them, and every
attack class (deep nesting, huge declared arrays, codecs chains, disallowed globals and
opcodes, memo tricks, truncated streams) is refused with a ``MotionFormatError`` naming
the file, without allocating more than the file holds."""

from __future__ import annotations

import contextlib
import os
import pickle
import struct
import subprocess
import sys
import tracemalloc

import numpy as np
import pytest

from mjx_async.errors import MotionFormatError
from mjx_async.motion.io import load_gmr_pickle, load_motion
from mjx_async.motion.pickle_reader import PickleLimits, read_motion_pickle

P = pickle  # opcode constants: P.MARK, P.TUPLE1, ...


def _u(s: str) -> bytes:
    """SHORT_BINUNICODE / BINUNICODE of ``s``."""
    b = s.encode()
    return (
        P.SHORT_BINUNICODE + bytes([len(b)])
        if len(b) < 256
        else P.BINUNICODE + struct.pack("<I", len(b))
    ) + b


def _global(module: str, name: str) -> bytes:
    return _u(module) + _u(name) + P.STACK_GLOBAL


def _proto(body: bytes) -> bytes:
    return P.PROTO + b"\x04" + body + P.STOP


def _int(i: int) -> bytes:
    return P.BININT + struct.pack("<i", i)


def _dtype(name: str) -> bytes:
    state = P.MARK + _int(3) + _u("<") + P.NONE * 3 + _int(-1) + _int(-1) + _int(0) + P.TUPLE
    return (
        _global("numpy", "dtype")
        + _u(name)
        + P.NEWFALSE
        + P.NEWTRUE
        + P.TUPLE3
        + P.REDUCE
        + state
        + P.BUILD
    )


def _array(
    shape: tuple[int, ...], data: bytes, dtype: str = "f8", first: tuple[int, ...] = (0,)
) -> bytes:
    """numpy's protocol-4 layout of an ndarray: _reconstruct(ndarray, ``first``, b'b'),
    then BUILD with the state (``shape``, ``dtype``, ``data``)."""
    rec = (
        _global("numpy._core.multiarray", "_reconstruct")
        + _global("numpy", "ndarray")
        + P.MARK
        + b"".join(_int(s) for s in first)
        + P.TUPLE
        + P.SHORT_BINBYTES
        + b"\x01b"
        + P.TUPLE3
        + P.REDUCE
    )
    shape_t = P.MARK + b"".join(_int(s) for s in shape) + P.TUPLE
    data_op = P.BINBYTES + struct.pack("<I", len(data)) + data
    state = P.MARK + _int(1) + shape_t + _dtype(dtype) + P.NEWFALSE + data_op + P.TUPLE
    return rec + state + P.BUILD


def _dict_of(key: str, value: bytes) -> bytes:
    return _proto(P.EMPTY_DICT + _u(key) + value + P.SETITEM)


def _refused(data: bytes, match: str, **limits) -> None:
    lim = PickleLimits(**limits) if limits else None
    with pytest.raises(MotionFormatError, match=match) as info:
        read_motion_pickle(data, "attack.pkl", lim)
    assert str(info.value).startswith("attack.pkl: "), info.value


def _peak_bytes(fn) -> int:
    tracemalloc.start()
    with contextlib.suppress(MotionFormatError):
        fn()
    _, peak = tracemalloc.get_traced_memory()
    tracemalloc.stop()
    return peak


# --------------------------------------------------------------------------- real files


def _same(a, b, where="value"):
    if isinstance(a, dict):
        assert type(b) is dict and list(a) == list(b), where
        for k in a:
            _same(a[k], b[k], f"{where}[{k!r}]")
    elif isinstance(a, list | tuple):
        assert type(a) is type(b) and len(a) == len(b), where
        for i, (x, y) in enumerate(zip(a, b, strict=True)):
            _same(x, y, f"{where}[{i}]")
    elif isinstance(a, np.ndarray):
        assert isinstance(b, np.ndarray) and a.dtype == b.dtype and a.shape == b.shape, where
        assert a.tobytes(order="A") == b.tobytes(order="A"), where
    else:
        assert type(a) is type(b) and (a == b or (a != a and b != b)), where


@pytest.mark.real_data
def test_real_twist2_pickles_read_as_pickle_reads_them(shared_motions):
    paths = sorted((shared_motions / "twist2_walk").glob("*.pkl"))
    assert paths
    for path in paths:
        raw = path.read_bytes()
        _same(read_motion_pickle(raw, str(path)), pickle.loads(raw))  # trusted files only


@pytest.mark.parametrize("protocol", range(6))
def test_every_protocol_reads_as_pickle_reads_it(protocol):
    value = {
        "fps": np.float64(30.0),
        "a": np.arange(12.0).reshape(3, 4),
        "fortran": np.asfortranarray(np.arange(6, dtype=np.float32).reshape(2, 3)),
        "strided": np.arange(6.0)[::2],
        "big_endian": np.arange(3, dtype=">f8"),
        "names": np.array(["pelvis", "torso_link"]),
        "flags": np.array([True, False]),
        "empty": np.zeros((0, 29)),
        "scalar_array": np.array(5),
        "links": ["pelvis", "torso_link"],
        "numbers": [1, -2, 2.5, None, True, 2**70],
        "pair": (1, "x"),
    }
    raw = pickle.dumps(value, protocol=protocol)
    _same(read_motion_pickle(raw, "x.pkl"), pickle.loads(raw))


# --------------------------------------------------------------------------- deep nesting


def test_dict_key_tuple_nested_200000_deep_is_refused(tmp_path):
    # The file of the report: a dict whose key is a tuple nested 200,000 deep (about
    # 200 KB). pickle.load segfaults hashing it; the reader refuses it at depth 33.
    body = P.EMPTY_DICT + P.NONE + P.TUPLE1 * 200_000 + P.NONE + P.SETITEM
    path = tmp_path / "deep.pkl"
    path.write_bytes(_proto(body))
    assert path.stat().st_size > 200_000
    with pytest.raises(MotionFormatError, match=r"deep\.pkl: containers nest deeper than 32"):
        load_gmr_pickle(path)


def test_deep_nesting_of_every_container_is_refused():
    _refused(_proto(P.EMPTY_LIST * 40 + P.APPEND * 39), "nest deeper than 32")
    _refused(_proto(P.NONE + P.TUPLE1 * 33), "nest deeper than 32")
    dicts = (P.EMPTY_DICT + _u("k")) * 40 + P.NONE + P.SETITEM * 40
    _refused(_proto(dicts), "nest deeper than 32")
    _refused(_proto(P.MARK * 40 + P.NONE + P.LIST * 40), "nest deeper than 32")
    # the cap is a parameter; a flat GMR dict has depth 2 (link_body_list)
    _refused(_proto(P.EMPTY_LIST + P.EMPTY_LIST + P.APPEND), "deeper than 1", max_depth=1)


def test_cli_motions_info_on_the_deep_pickle_exits_2_not_139(tmp_path):
    path = tmp_path / "deep.pkl"
    path.write_bytes(_proto(P.EMPTY_DICT + P.NONE + P.TUPLE1 * 200_000 + P.NONE + P.SETITEM))
    run = subprocess.run(
        [sys.executable, "-m", "mjx_async.cli", "motions", "info", str(path)],
        capture_output=True,
        text=True,
        timeout=120,
        env={**os.environ, "JAX_PLATFORMS": "cpu"},
    )
    assert run.returncode == 2, (run.returncode, run.stderr[-2000:])
    assert "deep.pkl: containers nest deeper than 32" in run.stderr
    assert "Traceback" not in run.stderr


# --------------------------------------------------------------------------- huge arrays


def test_huge_declared_array_shape_is_refused_without_allocating():
    # 10^6 x 10^6 float64 (8 TB) declared by a file of a few hundred bytes
    attack = _dict_of("dof_pos", _array((10**6, 10**6), b"\x00" * 8))
    peak = _peak_bytes(lambda: read_motion_pickle(attack, "attack.pkl"))
    assert peak < 4 << 20, peak
    _refused(attack, r"shape \[1000000, 1000000\] float64 is over the size caps")
    # the shape _reconstruct itself is given (numpy always writes (0,)): it would allocate
    huge_first = _dict_of("a", _array((1,), b"\x00" * 8, first=(1 << 30, 1 << 30)))
    peak = _peak_bytes(lambda: read_motion_pickle(huge_first, "attack.pkl"))
    assert peak < 4 << 20, peak
    _refused(huge_first, r"_reconstruct must rebuild a plain numpy.ndarray of shape \(0,\)")
    # within the caps but not what the file holds
    _refused(_dict_of("a", _array((3, 4), b"\x00" * 8)), "needs 96 bytes, the file holds 8")
    _refused(_dict_of("a", _array((2,), b"\x00" * 8, "U1000000")), "needs 8000000 bytes")
    # a legitimate array goes through
    ok = read_motion_pickle(_dict_of("a", _array((2,), struct.pack("<2d", 1.5, -2.0))), "x")
    np.testing.assert_array_equal(ok["a"], [1.5, -2.0])


def test_huge_frombuffer_and_scalar_are_refused():
    frombuffer = (
        _global("numpy._core.numeric", "_frombuffer")
        + P.MARK
        + P.SHORT_BINBYTES
        + b"\x08"
        + b"\x00" * 8
        + _dtype("f8")
        + P.MARK
        + _int(1 << 30)
        + _int(1 << 30)
        + P.TUPLE
        + _u("C")
        + P.TUPLE
        + P.REDUCE
    )
    peak = _peak_bytes(lambda: read_motion_pickle(_dict_of("a", frombuffer), "attack.pkl"))
    assert peak < 4 << 20, peak
    _refused(_dict_of("a", frombuffer), "over the size caps")
    scalar = (
        _global("numpy._core.multiarray", "scalar")
        + _dtype("f8")
        + P.SHORT_BINBYTES
        + b"\x03abc"
        + P.TUPLE2
        + P.REDUCE
    )
    _refused(_dict_of("fps", scalar), "scalar needs 8 bytes")


@pytest.mark.parametrize("name", ["O", "V8", "M8[s]", "f8,f8", "<f8", "U99999999"])
def test_only_plain_dtypes_are_admitted(name):
    _refused(_dict_of("a", _array((1,), b"\x00" * 8, name)), "dtype .* is not admitted")


def test_object_array_state_is_refused():
    value = _array((1,), b"", "f8").replace(P.BINBYTES + struct.pack("<I", 0), P.EMPTY_LIST)
    _refused(_dict_of("a", value), "not bytes")


# --------------------------------------------------------------------------- codecs


def test_codecs_encode_admits_only_latin1_of_a_string():
    enc = _global("_codecs", "encode")
    hex_chain = enc + _u("ab") + _u("latin1") + P.TUPLE2 + P.REDUCE
    for _ in range(30):  # each 'hex' doubles the size: 2^30 bytes from 40 opcodes
        hex_chain = enc + hex_chain + _u("hex") + P.TUPLE2 + P.REDUCE
    peak = _peak_bytes(lambda: read_motion_pickle(_dict_of("a", hex_chain), "attack.pkl"))
    assert peak < 4 << 20, peak
    _refused(_dict_of("a", hex_chain), r"encode\(str, 'latin1'\)")
    for codec in ("utf-16", "rot13", "zlib", "base64", "uu"):
        _refused(_dict_of("a", enc + _u("x" * 100) + _u(codec) + P.TUPLE2 + P.REDUCE), "latin1")
    latin = enc + _u("ab") + _u("latin1") + P.TUPLE2 + P.REDUCE
    twice = enc + latin + _u("latin1") + P.TUPLE2 + P.REDUCE  # bytes in: not a str
    _refused(_dict_of("a", twice), "latin1")
    assert read_motion_pickle(_dict_of("a", latin), "x") == {"a": b"ab"}


# --------------------------------------------------------------------------- globals, opcodes


class _Evil:
    def __init__(self, fn, *args):
        self.fn, self.args = fn, args

    def __reduce__(self):
        return self.fn, self.args


@pytest.mark.parametrize(
    ("fn", "args", "name"),
    [
        (os.system, ("true",), r"(posix|nt)\.system"),
        (eval, ("1",), r"builtins\.eval"),
        (getattr, ("x", "upper"), r"builtins\.getattr"),
        (np.load, ("x",), r"numpy\.load"),
        (subprocess.call, (["true"],), r"subprocess\.call"),
        (np.ones, ((10**12,),), r"numpy\..*ones"),
    ],
)
def test_disallowed_globals_are_refused_before_anything_runs(tmp_path, fn, args, name):
    path = tmp_path / "evil.pkl"
    path.write_bytes(pickle.dumps({"fps": 30.0, "x": _Evil(fn, *args)}))
    with pytest.raises(
        MotionFormatError, match=rf"evil\.pkl: refusing to unpickle the global '{name}'"
    ):
        load_motion(path)


def test_disallowed_opcodes_are_refused():
    _refused(_proto(_u("x") + P.BINPERSID), "persistent ids")
    _refused(_proto(P.EMPTY_SET), "sets are not allowed")
    _refused(_proto(P.EXT1 + b"\x01"), "extension-registry")
    cls = _global("collections", "OrderedDict")
    _refused(_proto(cls + P.EMPTY_TUPLE + P.NEWOBJ), "class instances")
    _refused(_proto(P.NEXT_BUFFER), "out-of-band")
    _refused(P.PROTO + b"\x06" + P.NONE + P.STOP, "pickle protocol 6")
    # a global resolved but used as data, or BUILD on a plain value
    _refused(_proto(P.EMPTY_LIST + _global("numpy", "ndarray") + P.APPEND), "not motion data")
    _refused(_proto(P.EMPTY_DICT + P.EMPTY_DICT + P.BUILD), "BUILD on a dict")
    _refused(_proto(_global("numpy", "ndarray") + P.EMPTY_TUPLE + P.REDUCE), "cannot be called")
    _refused(_proto(P.EMPTY_DICT + P.EMPTY_TUPLE + P.NONE + P.SETITEM), "dict key of type tuple")
    _refused(_proto(P.NONE + P.EMPTY_TUPLE + P.REDUCE), "REDUCE calls a NoneType")


# --------------------------------------------------------------------------- memo tricks


def test_memo_tricks_are_refused():
    _refused(_proto(P.BINGET + b"\x05"), "memo entry 5 is read before it is written")
    # a list stored inside itself, and a list changed after it was stored elsewhere
    _refused(_proto(P.EMPTY_LIST + P.MEMOIZE + P.BINGET + b"\x00" + P.APPEND), "inside itself")
    cycle = (
        P.EMPTY_LIST + P.MEMOIZE  # a
        + P.EMPTY_LIST + P.BINGET + b"\x00" + P.APPEND  # b = [a]
        + P.MEMOIZE + P.POP  # memo[1] = b
        + P.BINGET + b"\x01" + P.APPEND  # a.append(b): a cycle
    )  # fmt: skip
    _refused(_proto(cycle), "changed after it was stored inside another")
    # the array gets its state twice (a second BUILD through the memo)
    arr = _array((1,), b"\x00" * 8)
    twice = arr[: -len(P.BUILD)] + P.BUILD + P.MEMOIZE + P.POP + P.BINGET + b"\x00"
    twice += P.MARK + _int(1) + P.MARK + _int(1) + P.TUPLE + _dtype("f8") + P.NEWFALSE
    twice += P.SHORT_BINBYTES + b"\x08" + b"\x00" * 8 + P.TUPLE + P.BUILD
    _refused(_proto(twice), "state twice")


def test_shared_references_count_toward_the_caps():
    # 4 x 1000 references: a list of 1000 references to a list of 1000 references to
    # a list of 1000 references to a 1000-float array = 10^12 floats when converted.
    arr = _array((1000,), b"\x00" * 8000)
    body = arr + P.MEMOIZE
    for level in range(3):
        body += P.EMPTY_LIST + P.MARK + (P.BINGET + bytes([level])) * 1000 + P.APPENDS + P.MEMOIZE
    peak = _peak_bytes(lambda: read_motion_pickle(_proto(body), "attack.pkl"))
    assert peak < 16 << 20, peak
    _refused(_proto(body), "more than .* elements|more than .* bytes")
    # the opcode cap
    _refused(
        _proto(P.EMPTY_LIST + P.MARK + P.NONE * 50 + P.APPENDS),
        "more than 20 opcodes",
        max_opcodes=20,
    )


# --------------------------------------------------------------------------- truncation


def test_every_truncation_of_a_motion_pickle_is_refused(tmp_path):
    value = {
        "fps": np.float64(30.0),
        "root_pos": np.zeros((2, 3)),
        "root_rot": np.tile([0.0, 0.0, 0.0, 1.0], (2, 1)),
        "dof_pos": np.zeros((2, 29)),
        "link_body_list": ["pelvis"],
    }
    raw = pickle.dumps(value, protocol=4)
    for n in range(len(raw)):
        with pytest.raises(MotionFormatError, match=r"^cut\.pkl: "):
            read_motion_pickle(raw[:n], "cut.pkl")
    path = tmp_path / "cut.pkl"
    path.write_bytes(raw[: len(raw) // 2])
    with pytest.raises(MotionFormatError, match=r"cut\.pkl: not a readable pickle"):
        load_gmr_pickle(path)
    assert read_motion_pickle(raw, "x")["link_body_list"] == ["pelvis"]
    _refused(_proto(P.MARK), "stack is empty")
    _refused(P.PROTO + b"\x04" + P.NONE, "not a readable pickle")
