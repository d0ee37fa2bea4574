"""The one npz reader (``mjx_async.readers``): the arrays ``numpy.load`` gives, checks
before allocation, and a typed error naming the file and the member from every loader
that uses it; a half-written guidance file is recomputed by ``mpc complete``."""

from __future__ import annotations

import json
import struct
import tracemalloc
import zipfile
from pathlib import Path

import numpy as np
import pytest

from mjx_async.errors import FileFormatError, MjxAsyncError, MotionFormatError
from mjx_async.readers import current_keys, npz_keys, read_json_object, read_npz

ARRAYS = {
    "a": np.arange(12.0).reshape(3, 4),
    "fortran": np.asfortranarray(np.arange(6, dtype=np.float32).reshape(2, 3)),
    "names": np.array(["pelvis", "torso_link"]),
    "raw": np.array([b"x", b"yz"]),
    "flag": np.array(True),
    "big_endian": np.arange(3, dtype=">f8"),
    "empty": np.zeros((0, 29)),
    "c": np.array([1 + 2j], np.complex64),
    "bits": np.arange(3, dtype=np.uint16),
}


@pytest.mark.parametrize("save", [np.savez, np.savez_compressed])
def test_reads_what_numpy_load_reads(tmp_path, save):
    path = tmp_path / "a.npz"
    save(path, **ARRAYS)
    got = read_npz(path)
    with np.load(path, allow_pickle=False) as z:
        want = {k: z[k] for k in z.files}
    assert list(got) == list(want) == npz_keys(path)
    for k, w in want.items():
        g = got[k]
        assert g.dtype == w.dtype and g.shape == w.shape, k
        assert g.flags.f_contiguous == w.flags.f_contiguous and g.flags.writeable, k
        np.testing.assert_array_equal(g, w)
    assert list(read_npz(path, keys=["names"])) == ["names"]


def _npz_with_header(path: Path, header: str, data: bytes) -> Path:
    """An npz whose one member ``x.npy`` has the given header dict text and data."""
    text = header.encode("latin-1")
    pad = 64 - (10 + len(text) + 1) % 64
    text += b" " * pad + b"\n"
    npy = b"\x93NUMPY\x01\x00" + struct.pack("<H", len(text)) + text + data
    with zipfile.ZipFile(path, "w") as zf:
        zf.writestr("x.npy", npy)
    return path


def test_a_header_declaring_10e11_floats_is_refused_without_allocating(tmp_path):
    path = _npz_with_header(
        tmp_path / "huge.npz",
        "{'descr': '<f8', 'fortran_order': False, 'shape': (100000000000,), }",
        b"\0" * 64,
    )
    tracemalloc.start()
    with pytest.raises(FileFormatError, match=r"huge\.npz: .*member 'x\.npy'.*800000000000 bytes"):
        read_npz(path)
    _, peak = tracemalloc.get_traced_memory()
    tracemalloc.stop()
    assert peak < 4 << 20, peak
    # and a size that matches the member but is over the caller's cap
    np.savez(tmp_path / "ok.npz", x=np.zeros(1000))
    with pytest.raises(FileFormatError, match=r"over the cap of 100 bytes"):
        read_npz(tmp_path / "ok.npz", max_bytes=100)


@pytest.mark.parametrize(
    ("header", "match"),
    [
        ("{'descr': '|O', 'fortran_order': False, 'shape': (1,), }", "dtype '|O' is refused"),
        ("{'descr': [('a', '<f8')], 'fortran_order': False, 'shape': (1,), }", "is refused"),
        ("{'descr': '<f8', 'fortran_order': False, 'shape': (-1,), }", "not a tuple of sizes"),
        ("{'descr': '<f8', 'fortran_order': 0, 'shape': (1,), }", "not a bool"),
        ("{'descr': '<f8', 'shape': (1,), }", "not a numpy header"),
        ("{'descr': '<f8', 'fortran_order': False, 'shape': (2,), }", "but the member holds 8"),
        ("[" * 5000, "not a Python literal"),
    ],
)
def test_bad_headers_are_refused(tmp_path, header, match):
    path = _npz_with_header(tmp_path / "bad.npz", header, b"\0" * 8)
    with pytest.raises(
        FileFormatError, match=rf"bad\.npz: not a readable npz file \(member 'x\.npy': .*{match}"
    ):
        read_npz(path)


def test_object_arrays_written_by_numpy_are_refused(tmp_path):
    np.savez(tmp_path / "obj.npz", x=np.array([{"a": 1}], dtype=object))
    with pytest.raises(FileFormatError, match=r"obj\.npz.*member 'x\.npy'.*refused"):
        read_npz(tmp_path / "obj.npz")


def test_truncated_flipped_and_foreign_archives(tmp_path):
    good = tmp_path / "good.npz"
    np.savez(good, a=np.arange(100.0), b=np.ones(3))
    raw = good.read_bytes()
    cut = tmp_path / "cut.npz"
    for n in (0, 10, len(raw) // 2, len(raw) - 1):
        cut.write_bytes(raw[:n])
        with pytest.raises(FileFormatError, match=r"cut\.npz: not a readable npz file"):
            read_npz(cut)
    flipped = bytearray(raw)
    flipped[raw.index(np.arange(100.0).tobytes()) + 17] ^= 0x40  # inside a's data
    (tmp_path / "flip.npz").write_bytes(bytes(flipped))
    with pytest.raises(FileFormatError, match=r"flip\.npz.*member 'a\.npy'.*CRC"):
        read_npz(tmp_path / "flip.npz")
    with zipfile.ZipFile(tmp_path / "other.npz", "w") as zf:
        zf.writestr("readme.txt", "hello")
    with pytest.raises(FileFormatError, match=r"other\.npz.*member 'readme\.txt': not a \.npy"):
        read_npz(tmp_path / "other.npz")
    with pytest.raises(FileFormatError, match=r"missing\.npz: not a readable file: the file does"):
        read_npz(tmp_path / "missing.npz")


def _flipped_copy(src: Path, dst: Path) -> Path:
    raw = src.read_bytes()
    dst.write_bytes(raw[: len(raw) // 2])
    return dst


def test_every_npz_loader_raises_its_typed_error_naming_the_file(tmp_path):
    from mjx_async.motion.clip import MotionClip, load_clip, save_clip
    from mjx_async.motion.io import load_motion
    from mjx_async.mpc.batches import load_guidance
    from mjx_async.mpc.config import GuidanceReadError
    from mjx_async.numpy_policy import NumpyPolicy, PolicyFormatError
    from mjx_async.train.checkpoint import CheckpointError, read_checkpoint, save_checkpoint

    clip = MotionClip(
        "c",
        30.0,
        np.tile([0.0, 0.0, 0.7], (3, 1)),
        np.tile([1.0, 0, 0, 0], (3, 1)),
        np.zeros((3, 29)),
    )
    clip_file = _flipped_copy(save_clip(clip, tmp_path / "c.npz"), tmp_path / "half_clip.npz")
    with pytest.raises(MotionFormatError, match=r"half_clip\.npz: not a readable npz"):
        load_clip(clip_file)
    with pytest.raises(MotionFormatError, match=r"half_clip\.npz: not a readable npz"):
        load_motion(clip_file)
    np.savez(tmp_path / "g.npz", format=np.array("x"), q=np.zeros(100))
    with pytest.raises(GuidanceReadError, match=r"half_g\.npz: not a readable npz guidance"):
        load_guidance(_flipped_copy(tmp_path / "g.npz", tmp_path / "half_g.npz"))
    with pytest.raises(PolicyFormatError, match=r"half_p\.npz: not a readable npz policy file"):
        NumpyPolicy.load(_flipped_copy(tmp_path / "g.npz", tmp_path / "half_p.npz"))
    ckpt = save_checkpoint(
        tmp_path / "run", {"w": np.ones(64)}, iteration=1, env_steps=1, config={}
    )
    assert read_checkpoint(ckpt)[1].iteration == 1
    half = _flipped_copy(ckpt, tmp_path / "run" / "checkpoints" / "ckpt_00000002.npz")
    with pytest.raises(
        CheckpointError,
        match=r"ckpt_00000002\.npz: not a readable npz checkpoint.*earlier checkpoint",
    ):
        read_checkpoint(half)
    assert issubclass(GuidanceReadError, FileFormatError) and issubclass(
        MotionFormatError, FileFormatError
    )


def test_a_half_written_guidance_file_is_recomputed_on_resume(tmp_path):
    from mjx_async.mpc.batches import BatchSettings, complete_jobs, load_guidance
    from mjx_async.mpc.config import MpcConfig
    from mjx_async.mpc.synthetic import synthetic_clip_job

    settings = BatchSettings(MpcConfig(), 2.0)
    jobs = [synthetic_clip_job(0, 1.0, tmp_path / "synthetic_000.npz")]
    assert len(complete_jobs(jobs, settings, workers=1, progress=False)) == 1
    good = load_guidance(jobs[0].out_path)
    raw = jobs[0].out_path.read_bytes()
    jobs[0].out_path.write_bytes(raw[: len(raw) // 2])  # a crash mid-write (no atomic rename)
    assert len(complete_jobs(jobs, settings, workers=1, progress=False)) == 1
    again = load_guidance(jobs[0].out_path)
    np.testing.assert_array_equal(again["q_up"], good["q_up"])


def test_renamed_keys_are_read_under_their_current_name(tmp_path):
    old, same, both = tmp_path / "old.npz", tmp_path / "same.npz", tmp_path / "both.npz"
    np.savez(old, a=np.arange(3), before=np.array(1.0))
    np.savez(same, before=np.array(2), after=np.array(2.0))
    np.savez(both, before=np.array(1.0), after=np.array(2.0))
    renamed = {"before": "after"}
    got = read_npz(old, renamed=renamed)
    assert list(got) == ["a", "after"] and float(got["after"]) == 1.0
    assert list(read_npz(old, keys=["after"], renamed=renamed)) == ["after"]
    got = read_npz(same, renamed=renamed)
    assert list(got) == ["after"] and got["after"].dtype == np.float64  # equal: the current
    assert list(read_npz(old)) == ["a", "before"]  # without ``renamed``: as stored
    with pytest.raises(FileFormatError, match="no entry 'before'"):
        read_npz(old, keys=["before"], renamed=renamed)
    conflict = r"both 'before' \(the older name of 'after'\) and 'after', with different values"
    for keys in (None, ["after"]):
        with pytest.raises(FileFormatError, match=rf"both\.npz: file holds {conflict} \(1\.0 and"):
            read_npz(both, renamed=renamed, keys=keys)
    assert list(read_npz(both, renamed=renamed, keys=[])) == []  # not read: not compared


def test_current_keys_renames_arrays_in_memory():
    renamed = {"before": "after"}
    got = current_keys({"a": np.arange(2), "before": np.array(1.0)}, renamed)
    assert list(got) == ["a", "after"] and float(got["after"]) == 1.0
    same = {"after": np.array(2.0), "before": np.array(2.0)}
    assert list(current_keys(same, renamed)) == ["after"]
    with pytest.raises(ValueError, match=r"^here: holds both 'before' .* \(1\.0 and 2\.0\)"):
        current_keys(
            {"before": np.array(1.0), "after": np.array(2.0)},
            renamed,
            error=ValueError,
            where="here",
        )


def test_read_json_object(tmp_path):
    p = tmp_path / "r.json"
    for text, match in (
        ("[" * 100_000, "not valid JSON"),
        ("[1, 2]", "holds a JSON list, not an object"),
        ('{"a": ', "not valid JSON"),
    ):
        p.write_text(text)
        with pytest.raises(FileFormatError, match=rf"r\.json: .*{match}"):
            read_json_object(p)
    p.write_bytes(b'{"a": "\xff"}')
    with pytest.raises(FileFormatError, match=r"r\.json: cannot read"):
        read_json_object(p)
    p.write_text(json.dumps({"a": 1}))
    assert read_json_object(p) == {"a": 1}
    with pytest.raises(MjxAsyncError, match=r"nope\.json: .*does not exist"):
        read_json_object(tmp_path / "nope.json")


def _folder_digest(folder: Path) -> dict[str, str]:
    import hashlib

    return {
        str(p.relative_to(folder)): hashlib.sha256(p.read_bytes()).hexdigest()
        for p in sorted(folder.rglob("*"))
        if p.is_file()
    }


def test_cli_commands_on_corrupt_files_exit_2_naming_the_file_and_change_nothing(tmp_path, capsys):
    from mjx_async.cli import main
    from mjx_async.motion.clip import MotionClip, save_clip
    from mjx_async.mpc.batches import BatchSettings, complete_jobs
    from mjx_async.mpc.config import MpcConfig
    from mjx_async.mpc.synthetic import synthetic_clip_job

    clip = MotionClip(
        "c",
        30.0,
        np.tile([0.0, 0.0, 0.7], (30, 1)),
        np.tile([1.0, 0, 0, 0], (30, 1)),
        np.zeros((30, 29)),
    )
    motions = tmp_path / "motions"
    raw = save_clip(clip, motions / "c.npz").read_bytes()
    (motions / "c.npz").write_bytes(raw[: len(raw) - 40])  # the zip directory cut off
    guidance = tmp_path / "guidance"
    job = synthetic_clip_job(0, 1.0, guidance / "synthetic_000.npz")
    complete_jobs([job], BatchSettings(MpcConfig(), 2.0), workers=1, progress=False)
    flipped = bytearray(job.out_path.read_bytes())
    flipped[len(flipped) // 3] ^= 0xFF  # inside an array: the CRC no longer matches
    job.out_path.write_bytes(bytes(flipped))
    before = _folder_digest(tmp_path)
    for args, name in (
        (["motions", "info", str(motions / "c.npz")], "c.npz"),
        (["motions", "plot", str(motions / "c.npz"), "--out", str(tmp_path / "c.png")], "c.npz"),
        (["mpc", "accuracy", str(guidance)], "synthetic_000.npz"),
    ):
        assert main(args) == 2, args
        err = capsys.readouterr().err
        assert f"{name}: not a readable npz" in err and "Traceback" not in err, (args, err)
    assert _folder_digest(tmp_path) == before


def test_a_member_declaring_more_than_deflate_can_hold_is_refused(tmp_path):
    path = tmp_path / "bomb.npz"
    np.savez_compressed(path, x=np.zeros(1000))
    raw = bytearray(path.read_bytes())
    central = raw.index(b"PK\x01\x02")
    raw[central + 24 : central + 28] = struct.pack("<I", 4_000_000_000)  # uncompressed size
    path.write_bytes(bytes(raw))
    with pytest.raises(FileFormatError, match=r"bomb\.npz.*'x\.npy'.*more than deflate can hold"):
        read_npz(path)
