"""Fuzz tier: random truncations and byte flips of every file type the project reads.

Each case writes a corrupted copy of a good file and hands it to the loader the commands
use; only success or the project's typed errors (``errors.MjxAsyncError``, message naming
the file) may come out: never a raw exception, a crash or a hang (each case has a
deadline). Seeded, so every run draws the same cases.

Not in the default run (``-m "not fuzz"`` in pyproject's addopts); run it with
``.venv/bin/python -m pytest -q -m fuzz tests/test_fuzz_loaders.py`` (cases per file
type: ``MJX_ASYNC_FUZZ_CASES``, default 300). The number of cases run is printed at the
end.
"""

from __future__ import annotations

import os
import pickle
import signal
from collections.abc import Callable, Iterator
from contextlib import contextmanager
from pathlib import Path

import numpy as np
import pytest

from mjx_async.errors import MjxAsyncError

pytestmark = pytest.mark.fuzz

CASES = int(os.environ.get("MJX_ASYNC_FUZZ_CASES", "300"))
SEED = 55
DEADLINE_S = 30
_REPO = Path(__file__).resolve().parents[1]
#: cases run, by file type (printed at the end of the module)
COUNTS: dict[str, int] = {}
#: cases whose outcome was not typed, by file type
UNTYPED: dict[str, int] = {}


class _HangError(Exception):
    pass


@contextmanager
def _deadline(seconds: int) -> Iterator[None]:
    def on_alarm(signum, frame):
        raise _HangError(f"no answer within {seconds} s")

    old = signal.signal(signal.SIGALRM, on_alarm)
    signal.alarm(seconds)
    try:
        yield
    finally:
        signal.alarm(0)
        signal.signal(signal.SIGALRM, old)


def corruptions(raw: bytes, n: int, seed: int) -> Iterator[tuple[str, bytes]]:
    """``n`` corrupted copies of ``raw``: truncations, byte flips anywhere, byte flips in
    the first and last 512 bytes (zip / npy / pickle headers, zip directory, MCAP footer),
    and zeroed runs."""
    rng = np.random.default_rng(seed)
    size = len(raw)
    for i in range(n):
        kind = i % 4
        if kind == 0:
            cut = int(rng.integers(0, size))
            yield f"truncated to {cut} of {size} bytes", raw[:cut]
            continue
        data = bytearray(raw)
        if kind == 3:
            start = int(rng.integers(0, size))
            length = int(rng.integers(1, 64))
            data[start : start + length] = bytes(len(data[start : start + length]))
            yield f"zeroed {length} bytes at {start}", bytes(data)
            continue
        count = int(rng.integers(1, 9))
        if kind == 1:
            where = rng.integers(0, size, count)
        else:
            edge = min(512, size)
            where = rng.integers(0, edge, count)
            if rng.random() < 0.5:
                where = size - 1 - where
        for w in where:
            data[int(w)] ^= int(rng.integers(1, 256))
        yield f"flipped bytes at {sorted(int(w) for w in where)}", bytes(data)


def _fuzz(
    kind: str,
    good: Path,
    load: Callable[[Path], object],
    tmp_path: Path,
    n: int = CASES,
    seed: int = SEED,
) -> None:
    load(good)  # the uncorrupted file loads
    raw = good.read_bytes()
    path = tmp_path / f"fuzzed_{kind.replace(' ', '_')}{good.suffix}"
    bad: list[str] = []
    for label, data in corruptions(raw, n, seed):
        path.write_bytes(data)
        try:
            with _deadline(DEADLINE_S):
                load(path)
        except MjxAsyncError as e:
            if path.name not in str(e):
                bad.append(f"{label}: {type(e).__name__} does not name the file: {e}")
        except Exception as e:
            bad.append(f"{label}: raw {type(e).__name__}: {str(e)[:200]}")
    COUNTS[kind] = COUNTS.get(kind, 0) + n
    UNTYPED[kind] = UNTYPED.get(kind, 0) + len(bad)
    assert not bad, f"{kind}: {len(bad)} of {n} cases not typed:\n" + "\n".join(bad[:20])


@pytest.fixture(scope="module", autouse=True)
def _print_counts(request):
    yield
    total = sum(COUNTS.values())
    untyped = sum(UNTYPED.values())
    lines = [f"fuzz: {total} cases over {len(COUNTS)} file types, {untyped} not typed"]
    lines += [f"  {k}: {v} cases, {UNTYPED.get(k, 0)} not typed" for k, v in COUNTS.items()]
    capture = request.config.pluginmanager.getplugin("capturemanager")
    with capture.global_and_fixture_disabled():
        print("\n" + "\n".join(lines))


# --------------------------------------------------------------------------- inputs


@pytest.fixture(scope="module")
def clip():
    from mjx_async.motion.procedural import MOTION_KINDS, generate_clip
    from mjx_async.motion.resample import resample

    return resample(generate_clip(MOTION_KINDS[0], 0, 1.5), 30.0)


def test_fuzz_motion_clip_npz(tmp_path, clip):
    from mjx_async.motion.clip import save_clip
    from mjx_async.motion.io import load_motion

    good = save_clip(clip, tmp_path / "clip.npz")
    _fuzz("motion clip npz", good, load_motion, tmp_path)


def test_fuzz_mjlab_npz(tmp_path, clip):
    from mjx_async.motion.io import load_motion, save_mjlab_npz

    good = save_mjlab_npz(clip, tmp_path / "mjlab.npz")
    _fuzz("mjlab motion npz", good, load_motion, tmp_path)


def test_fuzz_motion_csv(tmp_path, clip):
    from mjx_async.motion.io import load_motion, quat_wxyz_to_xyzw

    rows = np.concatenate([clip.root_pos_w, quat_wxyz_to_xyzw(clip.root_quat_w), clip.joint_pos], 1)
    good = tmp_path / "clip.csv"
    good.write_text("\n".join(",".join(f"{v:.6f}" for v in r) for r in rows) + "\n")
    _fuzz("motion csv", good, lambda p: load_motion(p, fps=30.0), tmp_path)


def test_fuzz_gmr_pickle(tmp_path, clip):
    from mjx_async.motion.io import load_motion, quat_wxyz_to_xyzw

    real = _REPO.parent / "shared" / "motions" / "twist2_walk" / "walk_001.pkl"
    good = tmp_path / "gmr.pkl"
    if real.is_file():
        good.write_bytes(real.read_bytes())
    else:
        value = {
            "fps": np.float64(clip.fps),
            "root_pos": clip.root_pos_w,
            "root_rot": quat_wxyz_to_xyzw(clip.root_quat_w),
            "dof_pos": clip.joint_pos,
            "local_body_pos": np.zeros((clip.num_frames, 2, 3), np.float32),
            "link_body_list": ["pelvis", "torso_link"],
        }
        good.write_bytes(pickle.dumps(value, protocol=4))
    _fuzz("GMR motion pickle", good, load_motion, tmp_path)
    for protocol in (2, 5):  # the other array layouts of numpy's pickling
        other = tmp_path / f"gmr_p{protocol}.pkl"
        other.write_bytes(pickle.dumps(pickle.loads(good.read_bytes()), protocol=protocol))
        _fuzz("GMR motion pickle", other, load_motion, tmp_path, n=CASES // 3, seed=protocol)


def test_fuzz_guidance_npz(tmp_path):
    from mjx_async.mpc.batches import BatchSettings, complete_jobs, load_guidance
    from mjx_async.mpc.config import MpcConfig
    from mjx_async.mpc.synthetic import synthetic_clip_job

    job = synthetic_clip_job(0, 1.0, tmp_path / "guidance" / "synthetic_000.npz")
    complete_jobs([job], BatchSettings(MpcConfig(), 2.0), workers=1, progress=False)
    _fuzz("guidance npz", job.out_path, load_guidance, tmp_path)


@pytest.mark.parametrize("name", ["teacher.npz", "student.npz"])
def test_fuzz_policy_export_npz(tmp_path, name):
    from mjx_async.numpy_policy import NumpyPolicy

    good = _REPO / "docs" / "results" / "policies" / name
    if not good.is_file():
        pytest.skip(f"no committed policy export {good}")
    _fuzz("policy export npz", good, NumpyPolicy.load, tmp_path, n=CASES // 2)


def test_fuzz_checkpoint_npz(tmp_path):
    import jax

    from mjx_async.train.checkpoint import load_checkpoint, read_checkpoint, save_checkpoint

    state = {
        "params": {"w": np.arange(256, dtype=np.float32).reshape(16, 16), "b": np.zeros(16)},
        "key": jax.random.key(3),
        "step": np.int32(7),
    }
    good = save_checkpoint(
        tmp_path / "run", state, iteration=5, env_steps=100, config={"a": 1}, metrics={"r": 1.0}
    )

    def load(p: Path) -> object:
        read_checkpoint(p)
        return load_checkpoint(p, state)

    _fuzz("checkpoint npz", good, load, tmp_path)


def test_fuzz_mcap(tmp_path):
    from mjx_async import mcap_io
    from mjx_async.robot import JOINT_NAMES, KEYPOINT_NAMES

    t, k, h = 12, len(KEYPOINT_NAMES), 4
    pose = np.tile([0.0, 0.0, 0.75, 1.0, 0.0, 0.0, 0.0], (t, 1))
    episode = mcap_io.McapEpisode(
        time_s=0.02 * np.arange(t),
        joint_pos_rad=np.zeros((t, len(JOINT_NAMES))),
        root_pose_w=pose,
        keypoint_pose_w=np.tile(pose[:, None], (1, k, 1)),
        plan_bk=np.tile(pose[:, None, None], (1, h, k, 1)),
        plan_base_pose_w=pose,
        metrics={"planning_pos_err_m": np.linspace(0, 0.1, t)},
        joint_names=JOINT_NAMES,
        keypoint_names=KEYPOINT_NAMES,
    )
    for compression in ("none", "zstd"):
        good = mcap_io.write_episode_mcap(tmp_path / f"ep_{compression}.mcap", episode, compression)
        _fuzz("MCAP episode log", good, mcap_io.read_episode_mcap, tmp_path, n=CASES // 2)


def test_fuzz_report_json(tmp_path):
    from test_eval_report import _record

    from mjx_async.eval import report
    from mjx_async.eval.command import _check_resumable
    from mjx_async.eval.rollout import EvalSettings
    from mjx_async.eval.suites import RowResult, SuiteResult, get_suite, summarize_record

    rec = _record()
    per, agg, rows = summarize_record(rec)
    suite = get_suite("table1")
    ok = RowResult(
        suite.rows[4], "m", True, policy="p", env_name="async3pt", record=rec,
        per_rollout=per, aggregate=agg, per_clip=rows, seconds=1.5,
    )  # fmt: skip
    key = {"suite": "table1", "policies": ["async3pt=p"]}
    out = tmp_path / "rep"
    writer = report.ReportWriter(out)
    writer.resume_key = key
    writer.update(SuiteResult(suite, [ok], {"m": "/x"}, EvalSettings()))
    row_file = out / "rows" / "m__async_3pt.json"
    summary = out / "results.json"
    row_good, summary_good = row_file.read_bytes(), summary.read_bytes()

    def load_row(p: Path) -> object:
        row_file.write_bytes(p.read_bytes())
        try:
            reader = report.ReportWriter(out)
            reader.resume_key = key
            return reader.load_finished(suite)
        except MjxAsyncError as e:  # the loader names the row file, not the fuzz copy
            if row_file.name in str(e):
                raise MjxAsyncError(f"{p.name}: {e}") from None
            raise
        finally:
            row_file.write_bytes(row_good)

    def load_summary(p: Path) -> object:
        summary.write_bytes(p.read_bytes())
        try:
            return _check_resumable(out, key)
        except MjxAsyncError as e:
            if str(summary) in str(e):
                raise MjxAsyncError(f"{p.name}: {e}") from None
            raise
        finally:
            summary.write_bytes(summary_good)

    fuzz_dir = tmp_path / "fuzz"
    fuzz_dir.mkdir()
    (fuzz_dir / "row.json").write_bytes(row_good)
    (fuzz_dir / "results.json").write_bytes(summary_good)
    _fuzz("report json", fuzz_dir / "row.json", load_row, fuzz_dir, n=CASES // 2)
    _fuzz("report json", fuzz_dir / "results.json", load_summary, fuzz_dir, n=CASES // 2)
