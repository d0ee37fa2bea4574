"""The device-preparation helpers in tools/gpu_runs/ that run here (not on the GPU machine)."""

from __future__ import annotations

import collections
import functools
import importlib.util
import os
import shutil
import subprocess
import sys
import tarfile
import zipfile
from pathlib import Path

import pytest

SCRIPTS = Path(__file__).resolve().parents[1]  # tools/gpu_runs


def _blocks(size: int) -> int:
    """A file's size as the staging scripts count it: rounded up to 4 KiB blocks."""
    return -(-size // 4096) * 4096


def _load(name: str) -> object:
    spec = importlib.util.spec_from_file_location(name, SCRIPTS / f"{name}.py")
    assert spec is not None and spec.loader is not None
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)
    return module


def _wheel(path: Path, files: dict[str, bytes], info: str = "pkg-1.0.dist-info") -> Path:
    record = "".join(f"{name},sha256=x,{len(data)}\n" for name, data in files.items())
    with zipfile.ZipFile(path, "w") as z:
        for name, data in files.items():
            z.writestr(name, data)
        z.writestr(f"{info}/RECORD", record + f"{info}/RECORD,,\n")
    return path


def test_slim_wheel_drops_the_prefixes_and_their_record_lines(tmp_path: Path) -> None:
    slim = _load("slim_wheel").slim_wheel  # type: ignore[attr-defined]
    files = {
        "pkg/__init__.py": b"x = 1\n",
        "pkg/core.so": b"\0" * 100,
        "pkg/studio/viewer.py": b"big\n",
        "pkg/studio/assets/a.bin": b"\1" * 1000,
        "pkg/_render_filament.so": b"\2" * 500,
        "pkg/studio_notes.txt": b"kept: not under the folder prefix\n",
    }
    src = _wheel(tmp_path / "pkg-1.0-py3-none-any.whl", files)
    out = slim(src, tmp_path / "out", ["pkg/studio/", "pkg/_render_filament"])
    assert out.name == src.name and out.parent == tmp_path / "out"
    with zipfile.ZipFile(out) as z:
        names = set(z.namelist())
        record = z.read("pkg-1.0.dist-info/RECORD").decode()
        assert z.read("pkg/core.so") == files["pkg/core.so"]
    assert names == {
        "pkg/__init__.py",
        "pkg/core.so",
        "pkg/studio_notes.txt",
        "pkg-1.0.dist-info/RECORD",
    }
    assert "studio/" not in record and "filament" not in record
    assert "pkg/core.so,sha256=x,100" in record and "pkg/studio_notes.txt" in record
    assert not list((tmp_path / "out").glob("*.tmp"))


def test_slim_wheel_refuses_package_roots_and_prefixes_that_match_nothing(
    tmp_path: Path,
) -> None:
    slim = _load("slim_wheel").slim_wheel  # type: ignore[attr-defined]
    src = _wheel(tmp_path / "pkg-1.0-py3-none-any.whl", {"pkg/__init__.py": b""})
    for bad in (["pkg"], ["pkg/__init__.py"]):
        with pytest.raises(SystemExit, match="refusing prefix"):
            slim(src, tmp_path / "out", bad)
    with pytest.raises(SystemExit, match="no member"):
        slim(src, tmp_path / "out", ["pkg/absent/"])
    assert not list((tmp_path / "out").glob("*"))  # nothing half-written is left


def _bash(script: Path, *args: str | Path) -> str:
    out = subprocess.run(
        ["bash", str(script), *map(str, args)], capture_output=True, text=True, check=True
    )
    return out.stdout


def test_a_device_run_is_unpacked_committed_and_restored(tmp_path: Path) -> None:
    """device_unpack_run.sh keeps the full run in runs/, the slim one in .device_runs/ and
    docs/results/checkpoints/ (committed); restore_runs.sh brings the slim one back into a
    checkout that has neither runs/ nor .device_runs/ (a new session's), keeping what is
    there."""
    import numpy as np

    from mjx_async.train import checkpoint as ckpt

    repo = tmp_path / "repo"
    (repo / "tools/gpu_runs").mkdir(parents=True)
    for name in ("device_unpack_run.sh", "restore_runs.sh", "compact_run.py"):
        shutil.copy(SCRIPTS / name, repo / "tools/gpu_runs" / name)
    run = tmp_path / "packed" / "teacher"
    rng = np.random.default_rng(0)
    moments = rng.normal(size=4096).astype(np.float32)
    # named fields, as in ppo.TrainState: leaf keys like ``opt_state.mu``
    learner = collections.namedtuple("learner", "params opt_state")
    adam = collections.namedtuple("adam", "mu nu step")
    params = collections.namedtuple("params", "w")
    for iteration in (10, 20):
        state = learner(
            params(np.full(4096, iteration, np.float32)),
            adam(moments, moments**2, np.int32(iteration)),
        )
        ckpt.save_checkpoint(
            run, state, iteration=iteration, env_steps=iteration, config={}, keep_last=5
        )
    (run / "checkpoints/ckpt_00000010.npz").unlink()  # the pack keeps only the latest
    shutil.copy(run / "checkpoints/ckpt_00000020.npz", run / "checkpoints/best.npz")
    (run / "metrics.csv").write_text("iteration\n10\n20\n")
    full_size = (run / "checkpoints/ckpt_00000020.npz").stat().st_size
    files = tmp_path / "files"
    files.mkdir()
    with tarfile.open(files / "whole.tgz", "w:gz") as tar:
        tar.add(run, arcname="teacher")
    blob = (files / "whole.tgz").read_bytes()
    (files / "teacher.tgz.part-aa").write_bytes(blob[: len(blob) // 2])
    (files / "teacher.tgz.part-ab").write_bytes(blob[len(blob) // 2 :])
    # the call's compilation cache, while a carried cache is staged (device_stage_cache.sh):
    # merged into the held copy, not into the staged folder that --undo throws away
    (tmp_path / "entry").write_text("compiled")
    with tarfile.open(files / "jax_cache.tgz", "w:gz") as tar:
        tar.add(tmp_path / "entry", arcname="jit_new-cache")
    (repo / ".device_jax_cache").mkdir()
    (repo / ".device_jax_cache/carried_cache.tgz").write_text("staged")
    (repo / ".device_jax_cache.local").mkdir()

    env = {**os.environ, "MJX_ASYNC_PYTHON": sys.executable}
    subprocess.run(
        ["bash", str(repo / "tools/gpu_runs" / "device_unpack_run.sh"), str(files), "teacher"],
        capture_output=True,
        text=True,
        check=True,
        env=env,
    )
    assert (repo / ".device_jax_cache.local/jit_new-cache").read_text() == "compiled"
    assert sorted(p.name for p in (repo / ".device_jax_cache").iterdir()) == ["carried_cache.tgz"]
    full = repo / "runs/teacher/checkpoints/ckpt_00000020.npz"
    assert (repo / "runs/teacher/checkpoints/best.npz").is_file()
    assert full.stat().st_size == full_size  # runs/ keeps the float32 moments
    committed = repo / "docs/results/checkpoints/teacher"
    for slim in (repo / ".device_runs/teacher", committed):
        path = slim / "checkpoints/ckpt_00000020.npz"
        # the moments (2/3 of the file) are stored as bfloat16: about 1/3 smaller
        assert path.stat().st_size < 0.75 * full_size
        arrays, info = ckpt.read_checkpoint(path)
        assert info.iteration == 20 and arrays["opt_state.mu"].dtype == np.float32
        np.testing.assert_array_equal(arrays["params.w"], np.full(4096, 20, np.float32))
        np.testing.assert_allclose(arrays["opt_state.mu"], moments, rtol=2**-8)
        assert not np.array_equal(arrays["opt_state.mu"], moments)
        assert not (slim / "checkpoints/best.npz").exists()
        assert (slim / "metrics.csv").read_text().endswith("20\n")
    compact_bytes = (committed / "checkpoints/ckpt_00000020.npz").read_bytes()

    shutil.rmtree(repo / "runs")
    shutil.rmtree(repo / ".device_runs")
    (repo / "runs/teacher").mkdir(parents=True)  # a local run of that name is kept
    (repo / "runs/teacher/mine.txt").write_text("local")
    out = _bash(repo / "tools/gpu_runs" / "restore_runs.sh")
    assert "runs/teacher exists, kept" in out
    restored = repo / ".device_runs/teacher/checkpoints/ckpt_00000020.npz"
    assert restored.read_bytes() == compact_bytes
    assert sorted(p.name for p in (repo / "runs/teacher").iterdir()) == ["mine.txt"]
    # a part missing from the call's files: the unpack fails and the old copies stay
    (files / "teacher.tgz.part-ab").unlink()
    failed = subprocess.run(
        ["bash", str(repo / "tools/gpu_runs" / "device_unpack_run.sh"), str(files), "teacher"],
        capture_output=True,
        text=True,
        env=env,
    )
    assert failed.returncode != 0
    assert (committed / "checkpoints/ckpt_00000020.npz").read_bytes() == compact_bytes


def _git(repo: Path, *args: str) -> str:
    return subprocess.run(
        ["git", "-c", "user.name=t", "-c", "user.email=t@t", *args],
        cwd=repo,
        capture_output=True,
        text=True,
        check=True,
    ).stdout.strip()


def _snapshot_run(repo: Path, snapshot: Path, command: str) -> str:
    """device_snapshot_run.sh of ``command`` in ``repo``, unpacking into ``snapshot``; its
    stdout."""
    return subprocess.run(
        ["bash", "tools/gpu_runs/device_snapshot_run.sh", command],
        cwd=repo,
        env={**os.environ, "DEVICE_SNAPSHOT_DIR": str(snapshot)},
        capture_output=True,
        text=True,
        check=True,
    ).stdout


def _sent_blocks(repo: Path, shed: set[str], *carried: int) -> int:
    """What the staging scripts count for a call: the tracked files still on disk except
    ``shed`` (repository paths), plus ``carried`` file sizes, each in 4 KiB blocks."""
    tracked = _git(repo, "ls-files").splitlines()
    sizes = [(repo / f).stat().st_size for f in tracked if (repo / f).is_file() and f not in shed]
    return sum(_blocks(size) for size in [*sizes, *carried])


def _commit_then_move_checkpoint_out(repo: Path, run: Path) -> str:
    """A new git repo of ``repo`` whose first commit holds ``run``/checkpoints and whose
    second moves them out of the tree, naming the first in ``run``/checkpoint_commit (as
    a session does after training); returns the first commit."""
    _git(repo, "init", "-q")
    _git(repo, "add", "-A")
    _git(repo, "commit", "-qm", "run with its checkpoint")
    holder = _git(repo, "rev-parse", "HEAD")
    _git(repo, "rm", "-rq", str((run / "checkpoints").relative_to(repo)))
    (run / "checkpoint_commit").write_text(holder + "\n")
    _git(repo, "add", "-A")
    _git(repo, "commit", "-qm", "checkpoint out of the tree")
    return holder


def test_restore_runs_takes_a_finished_runs_checkpoint_from_git_history(tmp_path: Path) -> None:
    """A run whose checkpoints/ left the tree names the commit that holds them in
    `checkpoint_commit`: restore_runs.sh puts them back into runs/RUN (resumable here) and
    leaves .device_runs/RUN without them (the device distils from the exported npz)."""
    if shutil.which("git") is None:
        pytest.skip("no git")
    repo = tmp_path / "repo"
    (repo / "tools/gpu_runs").mkdir(parents=True)
    shutil.copy(SCRIPTS / "restore_runs.sh", repo / "tools/gpu_runs")
    committed = repo / "docs/results/checkpoints/teacher"
    (committed / "checkpoints").mkdir(parents=True)
    (committed / "checkpoints/ckpt_00002431.npz").write_bytes(b"weights 2431")
    (committed / "metrics.csv").write_text("iteration\n2431\n")
    git = functools.partial(_git, repo)
    holder = _commit_then_move_checkpoint_out(repo, committed)
    assert not (committed / "checkpoints").exists()

    out = _bash(repo / "tools/gpu_runs/restore_runs.sh")
    assert f"runs/teacher/checkpoints from commit {holder}" in out
    restored = repo / "runs/teacher/checkpoints/ckpt_00002431.npz"
    assert restored.read_bytes() == b"weights 2431"
    assert (repo / "runs/teacher/metrics.csv").is_file()
    assert not (repo / ".device_runs/teacher/checkpoints").exists()
    assert git("status", "--porcelain", "--untracked-files=no") == ""  # tracked: untouched
    # a commit that does not hold the folder: said on stderr, the rest still restored
    shutil.rmtree(repo / "runs")
    (committed / "checkpoint_commit").write_text(git("rev-parse", "HEAD") + "\n")
    done = subprocess.run(
        ["bash", str(repo / "tools/gpu_runs/restore_runs.sh")], capture_output=True, text=True
    )
    assert done.returncode == 0
    assert "has no docs/results/checkpoints/teacher/checkpoints" in done.stderr
    assert (repo / "runs/teacher/metrics.csv").is_file()


def test_stage_resume_brings_a_checkpoint_back_sheds_exports_and_checks_the_size(
    tmp_path: Path,
) -> None:
    """device_stage_resume.sh puts a run's checkpoints/ back from `checkpoint_commit` into
    the working tree (untracked, so a call sends it), deletes every export but the kept
    ones and the reports (all of docs/results but checkpoints/), counts what the call would
    send against the limit, undoes itself when that is over, and --undo restores what it
    deleted and nothing else (an uncommitted edit under docs/results stays)."""
    if shutil.which("git") is None:
        pytest.skip("no git")
    repo = tmp_path / "repo"
    (repo / "tools/gpu_runs").mkdir(parents=True)
    for script in ("device_stage_resume.sh", "device_stage_lib.sh"):
        shutil.copy(SCRIPTS / script, repo / "tools/gpu_runs")
    run = repo / "docs/results/checkpoints/student_sync"
    (run / "checkpoints").mkdir(parents=True)
    weights = bytes(range(256)) * 40  # 10240 bytes
    (run / "checkpoints/ckpt_00000322.npz").write_bytes(weights)
    (run / "metrics.csv").write_text("iteration\n322\n")
    policies = repo / "docs/results/policies"
    policies.mkdir(parents=True)
    for name in ("teacher.npz", "student.npz", "teacher_2571.npz"):
        (policies / name).write_bytes(name.encode() * 100)
    video = repo / "docs/results/videos_student/videos/procedural__w/walk.mp4"
    video.parent.mkdir(parents=True)
    video.write_bytes(b"v" * 700)
    (repo / "docs/results/videos_student/index.md").write_text("# videos\n")
    (repo / ".gitignore").write_text(".whl/\n")
    (repo / ".whl").mkdir()
    (repo / ".whl/big.whl").write_bytes(b"w" * 5000)
    git = functools.partial(_git, repo)
    holder = _commit_then_move_checkpoint_out(repo, run)
    script = repo / "tools/gpu_runs/device_stage_resume.sh"

    def stage(*args: str, limit: int) -> subprocess.CompletedProcess[str]:
        env = {**os.environ, "DEVICE_CALL_MAX_BYTES": str(limit)}
        return subprocess.run(
            ["bash", str(script), *args], capture_output=True, text=True, env=env, cwd=repo
        )

    shed = {"docs/results/policies/student.npz", "docs/results/policies/teacher_2571.npz"}
    shed |= {"docs/results/videos_student/videos/procedural__w/walk.mp4"}
    shed |= {"docs/results/videos_student/index.md"}
    sent = _sent_blocks(repo, shed, len(weights), 5000)
    done = stage("student_sync", ".whl", limit=sent)
    assert done.returncode == 0, done.stderr
    assert f"the call sends {sent} bytes of {sent}" in done.stdout
    assert (run / "checkpoints/ckpt_00000322.npz").read_bytes() == weights
    assert sorted(p.name for p in policies.iterdir()) == ["teacher.npz"]
    assert not video.exists() and not (repo / "docs/results/videos_student/index.md").exists()
    assert (run / "metrics.csv").is_file()  # the checkpoints folder stays whole
    assert "?? docs/results/checkpoints/student_sync/checkpoints/" in git("status", "--short")
    # staged twice: the same result, not a second copy
    assert stage("student_sync", ".whl", limit=sent).returncode == 0
    assert not video.parent.exists()  # emptied folders go too (git recreates them)
    (repo / "docs/results/videos_student").mkdir()
    (repo / "docs/results/videos_student/index.md").write_text("# edited, not committed\n")
    assert stage("--undo", "student_sync", limit=sent).returncode == 0
    assert git("status", "--porcelain") == "M docs/results/videos_student/index.md"  # stripped
    assert video.read_bytes() == b"v" * 700
    git("checkout", "-q", "HEAD", "--", "docs/results/videos_student/index.md")
    assert not (run / "checkpoints").exists()
    # one byte over: refused, and the tree is as committed again
    over = stage("student_sync", ".whl", limit=sent - 1)
    assert over.returncode == 1
    assert "over the limit; staging undone" in over.stderr
    assert git("status", "--porcelain") == ""
    # an uncommitted change under docs/results: refused before anything is written
    (repo / "docs/results/videos_student/index.md").write_text("# unpacked, not committed\n")
    dirty = stage("student_sync", ".whl", limit=sent)
    assert dirty.returncode == 3 and "docs/results/videos_student/index.md" in dirty.stderr
    assert git("status", "--porcelain") == "M docs/results/videos_student/index.md"
    git("checkout", "-q", "HEAD", "--", "docs/results/videos_student/index.md")
    # STAGE_KEEP keeps the named exports
    env = {**os.environ, "STAGE_KEEP": "teacher.npz student.npz"}
    subprocess.run(["bash", str(script), "student_sync"], env=env, cwd=repo, check=True)
    assert sorted(p.name for p in policies.iterdir()) == ["student.npz", "teacher.npz"]
    assert stage("--undo", "student_sync", limit=sent).returncode == 0
    # a run without checkpoint_commit, or one whose checkpoints are committed: exit 2
    (repo / "docs/results/checkpoints/teacher/checkpoints").mkdir(parents=True)
    (repo / "docs/results/checkpoints/teacher/checkpoints/c.npz").write_bytes(b"c")
    (repo / "docs/results/checkpoints/teacher/checkpoint_commit").write_text(holder)
    git("add", "-A")
    git("commit", "-qm", "teacher committed")
    assert stage("teacher", limit=sent).returncode == 2
    assert stage("nosuchrun", limit=sent).returncode == 2
    assert git("status", "--porcelain") == ""


_FAKE_MUJOCO_OK = b"""
__version__ = "0.0.2"
class MjModel:
    @staticmethod
    def from_xml_string(xml):
        assert "<mujoco>" in xml
        return MjModel()
class MjData:
    def __init__(self, model):
        self.time = 0.0
def mj_step(model, data):
    data.time += 0.002
"""


def _fake_mujoco_wheel(folder: Path, version: str, init: bytes) -> None:
    folder.mkdir(parents=True, exist_ok=True)
    info = f"mujoco-{version}.dist-info"
    files = {
        "mujoco/__init__.py": init,
        "mujoco/mjx.py": b"",
        f"{info}/METADATA": f"Metadata-Version: 2.1\nName: mujoco\nVersion: {version}\n".encode(),
        f"{info}/WHEEL": b"Wheel-Version: 1.0\nGenerator: test\nRoot-Is-Purelib: true\n"
        b"Tag: py3-none-any\n",
    }
    _wheel(folder / f"mujoco-{version}-py3-none-any.whl", files, info)


def test_device_env_falls_back_to_the_full_wheels_when_mujoco_fails(tmp_path: Path) -> None:
    """device_env.sh checks that the installed mujoco builds and steps a model; when the
    slim wheels of $WHEELS fail and .whl was carried, .whl is installed over them, and
    without .whl it stops with a message that says so."""
    repo = tmp_path / "repo"
    (repo / "tools/gpu_runs").mkdir(parents=True)
    (repo / "mjx_async").mkdir()
    shutil.copy(SCRIPTS / "device_env.sh", repo / "tools/gpu_runs" / "device_env.sh")
    _fake_mujoco_wheel(repo / ".whl_train", "0.0.1", b"raise ImportError('slim: broken')\n")
    env = {
        **os.environ,
        "PATH": f"{Path(sys.executable).parent}{os.pathsep}{os.environ['PATH']}",
        "MJX_ASYNC_DEVICE_SITE": str(tmp_path / "site"),
        "MJX_ASYNC_DEVICE_PKG": str(tmp_path / "pkg"),
        "WHEELS": ".whl_train",
        "PIP_DISABLE_PIP_VERSION_CHECK": "1",
    }
    script = "source tools/gpu_runs/device_env.sh && echo READY $PYTHONPATH"

    def source() -> subprocess.CompletedProcess[str]:
        return subprocess.run(
            ["bash", "-c", script], cwd=repo, env=env, capture_output=True, text=True
        )

    failed = source()
    assert failed.returncode != 0 and "READY" not in failed.stdout
    assert "no .whl was carried" in failed.stdout

    _fake_mujoco_wheel(repo / ".whl", "0.0.2", _FAKE_MUJOCO_OK)
    ok = source()
    assert ok.returncode == 0, ok.stderr
    assert "installing .whl over it" in ok.stdout
    assert "mujoco 0.0.2 imports and steps" in ok.stdout
    assert f"READY {tmp_path / 'pkg'}:{tmp_path / 'site'}" in ok.stdout
    for sub in ("envs", "mpc", "train", "eval", "bench"):
        assert (tmp_path / "pkg/mjx_async" / sub).is_symlink(), sub


def test_stage_eval_keeps_the_named_exports_and_report_and_checks_the_size(
    tmp_path: Path,
) -> None:
    """device_stage_eval.sh deletes every committed file under docs/results but the KEEP
    paths (exports, a report to resume), counts what the call would send against the limit
    (undoing itself when that is over), refuses a KEEP or carry path that does not exist,
    and --undo restores what it deleted and nothing else."""
    if shutil.which("git") is None:
        pytest.skip("no git")
    repo = tmp_path / "repo"
    (repo / "tools/gpu_runs").mkdir(parents=True)
    for script in ("device_stage_eval.sh", "device_stage_lib.sh"):
        shutil.copy(SCRIPTS / script, repo / "tools/gpu_runs")
    results = repo / "docs/results"
    files = {
        "policies/teacher_2571.npz": 300,
        "policies/student.npz": 500,
        "policies/student_no_time_index.npz": 700,
        "table1/rows/procedural__teacher.json": 40,
        "table1/index.md": 20,
        "table2/index.md": 30,
        "checkpoints/student/metrics.csv": 90,
    }
    for name, size in files.items():
        (results / name).parent.mkdir(parents=True, exist_ok=True)
        (results / name).write_bytes(b"x" * size)
    (repo / ".gitignore").write_text(".whl/\n")
    (repo / ".whl").mkdir()
    (repo / ".whl/big.whl").write_bytes(b"w" * 5000)
    git = functools.partial(_git, repo)
    git("init", "-q")
    git("add", "-A")
    git("commit", "-qm", "results")
    script = repo / "tools/gpu_runs/device_stage_eval.sh"

    def stage(*args: str, limit: int = 1 << 26) -> subprocess.CompletedProcess[str]:
        env = {**os.environ, "DEVICE_CALL_MAX_BYTES": str(limit)}
        return subprocess.run(
            ["bash", str(script), *args], capture_output=True, text=True, env=env, cwd=repo
        )

    shed = {"policies/student_no_time_index.npz", "table2/index.md"}
    shed |= {"checkpoints/student/metrics.csv"}
    sent = _sent_blocks(repo, {f"docs/results/{name}" for name in shed}, 5000)
    keep = ("policies/teacher_2571.npz", "policies/student.npz", "table1/")
    done = stage(*keep, "--", ".whl", limit=sent)
    assert done.returncode == 0, done.stderr
    assert f"the call sends {sent} bytes of {sent}" in done.stdout
    left = sorted(str(p.relative_to(results)) for p in results.rglob("*") if p.is_file())
    assert left == [
        "policies/student.npz",
        "policies/teacher_2571.npz",
        "table1/index.md",
        "table1/rows/procedural__teacher.json",
    ]
    assert sorted(p.name for p in results.iterdir()) == ["policies", "table1"]  # no husks
    (results / "table1/index.md").write_text("edited, not committed\n")
    assert stage("--undo").returncode == 0
    assert git("status", "--porcelain") == "M docs/results/table1/index.md"
    assert (results / "checkpoints/student/metrics.csv").read_bytes() == b"x" * 90
    git("checkout", "-q", "HEAD", "--", "docs/results/table1/index.md")
    # one byte over: refused, and the tree is as committed again
    over = stage(*keep, "--", ".whl", limit=sent - 1)
    assert over.returncode == 1 and "over the limit; staging undone" in over.stderr
    assert git("status", "--porcelain") == ""
    # an uncommitted change under docs/results is not shed (--undo could not bring it
    # back): refused, nothing deleted
    (results / "table2/index.md").write_text("unpacked, not committed\n")
    dirty = stage(*keep, "--", ".whl")
    assert dirty.returncode == 3 and "docs/results/table2/index.md" in dirty.stderr
    assert git("status", "--porcelain") == "M docs/results/table2/index.md"
    git("checkout", "-q", "HEAD", "--", "docs/results/table2/index.md")
    # a mistyped KEEP or carry path is named, and nothing is deleted
    bad = stage("policies/studnet.npz", "--", ".whl")
    assert bad.returncode == 2 and "docs/results/policies/studnet.npz does not exist" in bad.stderr
    bad = stage("table1", "--", ".whl_train")
    assert bad.returncode == 2 and "carry path .whl_train does not exist" in bad.stderr
    assert stage().returncode == 2
    assert git("status", "--porcelain") == ""


def test_the_snapshot_run_seeds_uncarried_runs_from_the_committed_copies(
    tmp_path: Path,
) -> None:
    """device_snapshot_run.sh runs the command in the unpacked snapshot, with
    .device_runs/RUN seeded from docs/results/checkpoints/RUN when the call did not carry
    that run, and a carried run left as it came."""
    repo = tmp_path / "repo"
    (repo / "tools/gpu_runs").mkdir(parents=True)
    shutil.copy(SCRIPTS / "device_snapshot_run.sh", repo / "tools/gpu_runs")
    payload = tmp_path / "payload"
    payload.mkdir()
    (payload / "code.txt").write_text("snapshot\n")
    with tarfile.open(repo / ".device_src.tar", "w") as tar:
        tar.add(payload / "code.txt", arcname="code.txt")
    for run, data in {"teacher": "committed", "student": "committed"}.items():
        ckpt = repo / "docs/results/checkpoints" / run / "checkpoints"
        ckpt.mkdir(parents=True)
        (ckpt / "ckpt_00000431.npz").write_text(data)
    carried = repo / ".device_runs/student/checkpoints"
    carried.mkdir(parents=True)
    (carried / "ckpt_00000500.npz").write_text("carried")
    (repo / "docs/results/policies").mkdir(parents=True)
    (repo / "docs/results/policies/teacher.npz").write_text("exported")
    (repo / ".ood_motions/ood1").mkdir(parents=True)
    (repo / ".ood_motions/ood1/clip.npz").write_text("ood clip")
    (repo / ".eval_motions.tgz").write_text("unseen pool")

    snapshot = tmp_path / "snapshot"
    out = _snapshot_run(
        repo,
        snapshot,
        "cat code.txt; ls .device_runs/teacher/checkpoints .device_runs/student/checkpoints;"
        " cat .ood_motions/ood1/clip.npz .eval_motions.tgz;"
        " cat docs/results/policies/teacher.npz",
    )
    assert "seeded from docs/results/checkpoints/teacher" in out
    assert "docs/results/checkpoints/student" not in out
    assert out.startswith("device_snapshot_run: .device_runs/teacher seeded")
    assert "snapshot\n" in out and "ckpt_00000431.npz" in out
    assert "ood clip" in out and "unseen pool" in out  # carried motions are linked in
    assert out.endswith("exported")  # the committed exports are linked into the snapshot
    assert sorted(p.name for p in carried.iterdir()) == ["ckpt_00000500.npz"]
    seeded = repo / ".device_runs/teacher/checkpoints/ckpt_00000431.npz"
    assert seeded.read_text() == "committed"


def test_committed_checkpoints_stay_out_of_the_device_snapshot() -> None:
    """`git archive HEAD -o .device_src.tar` leaves docs/results/checkpoints/ and
    docs/results/policies/ out (they reach the device as part of the tree), so a run or an
    export is not carried twice."""
    repo = SCRIPTS.parents[1]
    if not (repo / ".git").exists() or shutil.which("git") is None:
        pytest.skip("not a git checkout")
    for path in ("docs/results/checkpoints/teacher/metrics.csv", "docs/results/policies/x.npz"):
        out = subprocess.run(
            ["git", "check-attr", "export-ignore", path],
            cwd=repo,
            capture_output=True,
            text=True,
            check=True,
        ).stdout
        assert out.strip().endswith("export-ignore: set"), path


def _pack_run(
    repo: Path, out: Path, max_bytes: int | None = None, check: bool = True
) -> subprocess.CompletedProcess[str]:
    """device_pack_run.sh of the run ``student`` in ``repo`` into ``out`` (this Python
    compacts, when the pack needs it)."""
    env = {**os.environ, "OUT": str(out), "MJX_ASYNC_PYTHON": sys.executable}
    if max_bytes is not None:
        env["DEVICE_PACK_MAX_BYTES"] = str(max_bytes)
    return subprocess.run(
        ["bash", str(SCRIPTS / "device_pack_run.sh"), "student"],
        cwd=repo,
        env=env,
        capture_output=True,
        text=True,
        check=check,
    )


def _pack(repo: Path, out: Path, max_bytes: int | None = None) -> str:
    return _pack_run(repo, out, max_bytes).stdout


def _packed_names(out: Path) -> set[str]:
    blob = b"".join(p.read_bytes() for p in sorted(out.glob("student.tgz.part-*")))
    (out.parent / "joined.tgz").write_bytes(blob)
    with tarfile.open(out.parent / "joined.tgz") as tar:
        return {m.name for m in tar.getmembers() if m.isfile()}


def test_a_run_over_the_calls_total_return_limit_is_packed_slim(tmp_path: Path) -> None:
    """A call brings back at most 64 MiB in all (session 34 lost a part of a student whose
    best.npz and latest checkpoint packed to 77 MB in six parts): over the byte limit the
    pack keeps the latest checkpoint, its json, the logs and the config, and drops
    best.npz; under it the whole run comes back."""
    import numpy as np

    run = tmp_path / "repo" / ".device_runs" / "student"
    (run / "checkpoints").mkdir(parents=True)
    rng = np.random.default_rng(0)
    for name in ("best.npz", "ckpt_00000010.npz", "ckpt_00000020.npz"):
        (run / "checkpoints" / name).write_bytes(rng.bytes(200_000))  # incompressible
    (run / "checkpoints" / "ckpt_00000020.json").write_text("{}")
    (run / "config.json").write_text("{}")
    (run / "metrics.csv").write_text("iteration\n10\n20\n")
    whole = tmp_path / "whole"
    whole.mkdir()
    _pack(run.parents[1], whole)
    assert "student/checkpoints/best.npz" in _packed_names(whole)

    slim = tmp_path / "slim"
    slim.mkdir()
    printed = _pack(run.parents[1], slim, max_bytes=500_000)
    assert "packing its latest checkpoint only" in printed
    assert _packed_names(slim) == {
        "student/checkpoints/ckpt_00000020.npz",
        "student/checkpoints/ckpt_00000020.json",
        "student/config.json",
        "student/metrics.csv",
    }


# The fake python3's `-m mjx_async.cli motions ...`: logged, and an import writes one clip
# into its --out (shared by the fake pythons below).
_FAKE_MOTIONS_CMD = r"""if [ "$4" = "motions" ]; then
  echo "motions $*" >> "$OUT/calls.txt"
  while [ $# -gt 0 ]; do  # an import writes one clip into its --out
    if [ "$1" = "--out" ]; then mkdir -p "$2" && echo clip > "$2/$(basename "$2").npz"; fi
    shift
  done
  exit 0
fi
"""


_FAKE_EVAL_PYTHON = (
    r"""#!/usr/bin/env bash
# python3 of the device_eval.sh test: `-c` goes to the real Python; `-m mjx_async.cli
# eval` writes a one-row report and then sleeps for the suite named in $SLOW_SUITE.
if [ "$1" = "-c" ]; then exec "$REAL_PYTHON" "$@"; fi
"""
    + _FAKE_MOTIONS_CMD
    + r"""echo "eval $*" >> "$OUT/calls.txt"
suite=""; out=""
while [ $# -gt 0 ]; do
  case "$1" in --suite) suite=$2; shift;; --out) out=$2; shift;; esac; shift
done
mkdir -p "$out/motions" && echo "row 1 of $suite" > "$out/index.md"
echo "clip" > "$out/motions/clip.npz"
if [ "$suite" = "$SLOW_SUITE" ]; then
  sleep 300 &
  trap 'kill $!; echo "partial: 1 of 2 rows" >> "$out/index.md"; exit 130' INT
  wait
fi
exit 0
"""
)


def _fake_device_repo(
    tmp_path: Path, script: str, fake_python: str
) -> tuple[Path, dict[str, str], Path]:
    """A bare repo holding tools/gpu_runs/``script`` and a stub device_env.sh, with ``fake_python``
    as python3 and a fake nvidia-smi first on PATH; returns ``(repo, env, $OUT)``."""
    repo = tmp_path / "repo"
    (repo / "tools/gpu_runs").mkdir(parents=True)
    shutil.copy(SCRIPTS / script, repo / "tools/gpu_runs")
    shutil.copy(SCRIPTS / "device_motions.sh", repo / "tools/gpu_runs")  # sourced by both
    (repo / "tools/gpu_runs" / "device_env.sh").write_text("echo device_env: stub\n")
    bin_dir = tmp_path / "bin"
    bin_dir.mkdir()
    for name, text in {"python3": fake_python, "nvidia-smi": "#!/bin/sh\necho GPU\n"}.items():
        (bin_dir / name).write_text(text)
        (bin_dir / name).chmod(0o755)
    out = tmp_path / "out"
    out.mkdir()
    env = {
        **os.environ,
        "PATH": f"{bin_dir}{os.pathsep}{os.environ['PATH']}",
        "REAL_PYTHON": sys.executable,
        "OUT": str(out),
    }
    return repo, env, out


_RESUMABLE = '{"complete": false,\n "resume_key": {"suite": "table1"}}'


def _run_device_eval(
    tmp_path: Path,
    minutes: str,
    jobs: str,
    slow_suite: str = "",
    committed_report: str = "",
    committed_json: str = _RESUMABLE,
) -> tuple[subprocess.CompletedProcess[str], Path]:
    """device_eval.sh in a bare repo with a fake python3 (``_FAKE_EVAL_PYTHON``); returns
    the finished process and its $OUT folder. ``committed_report`` names a partial report
    put in the repo's docs/results/ first."""
    repo, env, out = _fake_device_repo(tmp_path, "device_eval.sh", _FAKE_EVAL_PYTHON)
    env["SLOW_SUITE"] = slow_suite
    if committed_report:
        (repo / "docs/results" / committed_report).mkdir(parents=True)
        (repo / "docs/results" / committed_report / "results.json").write_text(committed_json)
    res = subprocess.run(
        ["bash", "tools/gpu_runs/device_eval.sh", minutes, jobs, "--policy", "p.npz"],
        cwd=repo,
        env=env,
        capture_output=True,
        text=True,
        timeout=120,
    )
    return res, out


def test_device_eval_packs_each_suite_and_a_partial_one_at_the_budget(tmp_path: Path) -> None:
    """device_eval.sh runs the suites in order and packs each report as it ends (without
    its motions/ copy); the suite still running when MINUTES are spent gets SIGINT, its
    partial report is packed, the script fails, and the suites after it do not start."""
    jobs = "table2:table2,replan:replan,table1:table1"
    res, out = _run_device_eval(tmp_path, "0.7", jobs, slow_suite="replan")
    assert res.returncode != 0
    log = (out / "eval.log").read_text()
    assert "device_eval: table2 exited with 0" in log
    assert "device_eval: replan exited with 124" in log, log  # timeout(1): timed out
    assert "table1" not in log.split("device_eval: replan exited")[1]
    assert sorted(p.name for p in out.glob("*.tgz")) == ["replan.tgz", "table2.tgz"]
    with tarfile.open(out / "replan.tgz") as tar:
        names = tar.getnames()
        index = tar.extractfile("replan/index.md")
        assert index is not None
        text = index.read().decode()
    assert not any("motions" in n for n in names)
    assert text == "row 1 of replan\npartial: 1 of 2 rows\n"


def test_device_eval_heldout_job_adds_the_seed1_procedural_set_to_that_suite_only(
    tmp_path: Path,
) -> None:
    """`SUITE:REPORT:heldout` generates 120 procedural clips with seed 1 and evaluates that
    suite on them as well (motion set `procedural_seed1`); other jobs keep the training
    sets; an unknown job option stops the script before it evaluates anything."""
    res, out = _run_device_eval(tmp_path, "1", "table2:table2_gpu:heldout,replan:replan")
    assert res.returncode == 0, res.stdout + res.stderr
    calls = (out / "calls.txt").read_text().splitlines()
    evals = [c for c in calls if c.startswith("eval ")]
    assert len(evals) == 2
    heldout = "--motions procedural_seed1=/tmp/motions/procedural_seed1"
    assert "--suite table2" in evals[0] and heldout in evals[0]
    assert "--out .device_reports/table2_gpu " in evals[0]
    assert "--suite replan" in evals[1] and heldout not in evals[1]
    gens = [c for c in calls if c.startswith("motions ")]
    assert any("--out /tmp/motions/procedural_seed1 --num 120 --seed 1" in g for g in gens)
    assert sorted(p.name for p in out.glob("*.tgz")) == ["replan.tgz", "table2_gpu.tgz"]

    res, out = _run_device_eval(tmp_path / "bad", "1", "table2:table2:held")
    assert res.returncode == 2
    assert "unknown job option 'held' in 'table2:table2:held'" in res.stdout
    assert not any(c.startswith("eval ") for c in (out / "calls.txt").read_text().splitlines())


def test_device_eval_resume_works_through_the_snapshot_run(tmp_path: Path) -> None:
    """Run as on the GPU machine, inside device_snapshot_run.sh's snapshot (which holds
    no docs/results: .gitattributes), `:resume` still finds the committed partial report
    and leaves it unchanged; the report goes to the tree's .device_reports, so a later
    call on the same warm machine (a new snapshot) resumes it even with no committed
    copy. Session 41 found both missing: each resume call started afresh."""
    repo, env, out = _fake_device_repo(tmp_path, "device_eval.sh", _FAKE_EVAL_PYTHON)
    shutil.copy(SCRIPTS / "device_snapshot_run.sh", repo / "tools/gpu_runs")
    with tarfile.open(repo / ".device_src.tar", "w") as tar:
        tar.add(repo / "tools/gpu_runs", arcname="tools/gpu_runs")
    committed = repo / "docs/results/table1/results.json"
    committed.parent.mkdir(parents=True)
    committed.write_text(_RESUMABLE)
    env["DEVICE_SNAPSHOT_DIR"] = str(tmp_path / "snapshot")
    command = "bash tools/gpu_runs/device_eval.sh 1 table1:table1:resume --policy p.npz"

    def call() -> list[str]:
        (out / "calls.txt").unlink(missing_ok=True)
        res = subprocess.run(
            ["bash", "tools/gpu_runs/device_snapshot_run.sh", command],
            cwd=repo,
            env=env,
            capture_output=True,
            text=True,
            timeout=120,
        )
        assert res.returncode == 0, res.stdout + res.stderr
        assert "starts afresh" not in res.stdout
        return [c for c in (out / "calls.txt").read_text().splitlines() if c.startswith("eval")]

    evals = call()
    assert len(evals) == 1 and evals[0].endswith("--resume --policy p.npz")
    kept = repo / ".device_reports/table1"
    assert not kept.is_symlink() and (kept / "results.json").read_text() == _RESUMABLE
    assert (kept / "index.md").read_text() == "row 1 of table1\n"
    assert committed.read_text() == _RESUMABLE and sorted(os.listdir(committed.parent)) == [
        "results.json"
    ]
    shutil.rmtree(repo / "docs/results")  # the warm machine's own copy is enough
    evals = call()
    assert len(evals) == 1 and evals[0].endswith("--resume --policy p.npz")


def test_device_eval_resume_job_continues_a_committed_partial_report(tmp_path: Path) -> None:
    """`SUITE:REPORT:resume` copies docs/results/REPORT (a partial report unpacked and
    committed after an earlier call) into .device_reports/ and passes --resume; without
    such a report it starts afresh; options combine with `:heldout`."""
    jobs = "table1:table1:heldout:resume,replan:replan:resume"
    res, out = _run_device_eval(tmp_path, "1", jobs, committed_report="table1")
    assert res.returncode == 0, res.stdout + res.stderr
    evals = [c for c in (out / "calls.txt").read_text().splitlines() if c.startswith("eval ")]
    assert len(evals) == 2
    assert "--suite table1" in evals[0] and evals[0].endswith("--resume --policy p.npz")
    assert "--motions procedural_seed1=/tmp/motions/procedural_seed1" in evals[0]
    assert '"resume_key"' in (tmp_path / "repo/.device_reports/table1/results.json").read_text()
    assert "--suite replan" in evals[1] and "--resume" not in evals[1]  # nothing to resume
    # a committed report without a resume_key (made before --resume): started afresh
    res, out = _run_device_eval(
        tmp_path / "old", "1", "table1:table1:resume", "", "table1", '{"complete": false}'
    )
    assert res.returncode == 0 and "--resume" not in (out / "calls.txt").read_text()
    assert "no resumable report table1; it starts afresh" in res.stdout
    res, _ = _run_device_eval(tmp_path / "noreport", "1", "table1")
    assert res.returncode == 2 and "names no REPORT" in res.stdout


def _run_device_ood_eval(
    tmp_path: Path,
    policies: list[str],
    committed_json: str = "",
    segment_seconds: str = "",
    report_name: str = "",
) -> tuple[subprocess.CompletedProcess[str], list[str], Path]:
    """device_ood_eval.sh in a bare repo with a fake python3 and a carried
    .eval_motions.tgz; returns the process, the fake's calls and $OUT."""
    repo, env, out = _fake_device_repo(tmp_path, "device_ood_eval.sh", _FAKE_EVAL_PYTHON)
    lists = repo / "docs/results/ood_selection"
    lists.mkdir(parents=True)
    for name, rows in {"ood1": ("a,True,ood1", "b,False,"), "ood2": ("c,True,ood2",)}.items():
        (lists / f"{name}.csv").write_text("clip,selected,set\n" + "\n".join(rows) + "\n")
    if segment_seconds:
        env["SEGMENT_SECONDS"] = segment_seconds
    if report_name:
        env["OOD_REPORT"] = report_name
    pool = tmp_path / "pool" / "g1_moves_more"
    pool.mkdir(parents=True)
    (pool / "clip.csv").write_text("0\n")
    with tarfile.open(repo / ".eval_motions.tgz", "w:gz") as tar:
        tar.add(pool, arcname="g1_moves_more")
    if committed_json:
        (repo / "docs/results/ood").mkdir(parents=True)
        (repo / "docs/results/ood/results.json").write_text(committed_json)
    env["DEVICE_MOTIONS_ROOT"] = str(tmp_path / "motions")
    env["SLOW_SUITE"] = "none"
    res = subprocess.run(
        ["bash", "tools/gpu_runs/device_ood_eval.sh", "1", *policies],
        cwd=repo,
        env=env,
        capture_output=True,
        text=True,
        timeout=120,
    )
    calls = (out / "calls.txt").read_text().splitlines() if (out / "calls.txt").exists() else []
    return res, calls, out


def test_device_ood_eval_runs_the_ood_lists_with_guidance_only_for_ca_slots(
    tmp_path: Path,
) -> None:
    """device_ood_eval.sh imports the carried pool, runs the ood suite on the committed
    ood1 / ood2 lists and the procedural set, completes guidance (and passes it per set)
    only when an ASYNC-CA slot is given, resumes a committed resumable report, and packs
    the report without its motions into $OUT/ood.tgz."""
    res, calls, out = _run_device_ood_eval(tmp_path / "3pt", ["--policy", "async3pt=s.npz"])
    assert res.returncode == 0, res.stdout + res.stderr
    evals = [c for c in calls if "--suite ood" in c]
    assert len(evals) == 1 and not any("mpc complete" in c for c in calls)
    assert "--motions-list ood1=docs/results/ood_selection/ood1.csv" in evals[0]
    assert "--motions-list ood2=docs/results/ood_selection/ood2.csv" in evals[0]
    assert f"--motions-pool {tmp_path}/3pt/motions/g1_moves_more" in evals[0]
    assert "--guidance" not in evals[0] and "--resume" not in evals[0]
    assert any(c.startswith("motions") and " import " in c for c in calls)
    with tarfile.open(out / "ood.tgz") as tar:
        names = tar.getnames()
    assert "ood/index.md" in names and not any("motions" in n for n in names)

    res, calls, _ = _run_device_ood_eval(
        tmp_path / "ca", ["--policy", "async_ca=c.npz"], committed_json=_RESUMABLE
    )
    assert res.returncode == 0, res.stdout + res.stderr
    completes = [c for c in calls if "mpc complete" in c]
    assert len(completes) == 2 and all("--update-rate 10" in c for c in completes)
    (ev,) = [c for c in calls if "--suite ood" in c]
    for part in (
        "ood1=/tmp/guidance_eval/ood",
        "ood2=/tmp/guidance_eval/ood",
        "procedural=/tmp/guidance_eval/procedural",
    ):
        assert f"--guidance {part}" in ev
    assert "--resume" in ev


def test_device_ood_eval_cuts_the_ood_clips_into_segments_when_asked(tmp_path: Path) -> None:
    """SEGMENT_SECONDS=10: the selected clips of each list are imported as 10 s segments,
    their guidance is completed once for both sets, the suite runs on the segment folders
    (not the lists) into the report ood_seg10, packed as $OUT/ood_seg10.tgz."""
    res, calls, out = _run_device_ood_eval(
        tmp_path, ["--policy", "async_ca=c.npz"], segment_seconds="10"
    )
    assert res.returncode == 0, res.stdout + res.stderr
    motions = tmp_path / "motions"
    segs = [c for c in calls if "--segment-seconds 10" in c]
    assert len(segs) == 2
    assert f"--out {motions}/seg10_ood1" in segs[0] and f"{motions}/g1_moves_more/a.npz" in segs[0]
    assert "b.npz" not in segs[0]  # not selected
    assert segs[1].endswith(f"{motions}/g1_moves_more/c.npz")
    completes = [c for c in calls if "mpc complete" in c]
    assert any(f"--motions {motions}/seg10_all" in c for c in completes)
    (ev,) = [c for c in calls if "--suite ood" in c]
    assert "--out .device_reports/ood_seg10" in ev and "--motions-list" not in ev
    assert f"--motions ood1={motions}/seg10_ood1" in ev
    assert "--guidance ood2=/tmp/guidance_eval/ood_seg10" in ev
    with tarfile.open(out / "ood_seg10.tgz") as tar:
        assert "ood_seg10/index.md" in tar.getnames()


def test_device_ood_eval_names_its_report_when_asked(tmp_path: Path) -> None:
    """OOD_REPORT=NAME: the suite writes and packs the report NAME (one per group of
    policies or seed on one machine), the guidance keeps its folder; a name that is not a
    plain folder name is refused before anything runs."""
    res, calls, out = _run_device_ood_eval(
        tmp_path / "named",
        ["--policy", "async_ca=c.npz"],
        segment_seconds="10",
        report_name="ood_seg10_ca_s2",
    )
    assert res.returncode == 0, res.stdout + res.stderr
    (ev,) = [c for c in calls if "--suite ood" in c]
    assert "--out .device_reports/ood_seg10_ca_s2" in ev
    assert "--guidance ood1=/tmp/guidance_eval/ood_seg10" in ev
    with tarfile.open(out / "ood_seg10_ca_s2.tgz") as tar:
        assert "ood_seg10_ca_s2/index.md" in tar.getnames()
    assert not (out / "ood_seg10.tgz").exists()
    res, calls, _ = _run_device_ood_eval(
        tmp_path / "bad", ["--policy", "async3pt=s.npz"], report_name="../x"
    )
    assert res.returncode == 2 and "not a plain folder name" in res.stderr
    assert calls == []  # refused before the set-up


def _pack_cache(cache: Path, out: Path, start: int, max_bytes: int) -> tuple[str, Path]:
    out.mkdir(parents=True)
    env = {
        **os.environ,
        "OUT": str(out),
        "JAX_COMPILATION_CACHE_DIR": str(cache),
        "DEVICE_CACHE_MAX_BYTES": str(max_bytes),
    }
    done = subprocess.run(
        ["bash", str(SCRIPTS / "device_pack_cache.sh"), str(start)],
        env=env,
        capture_output=True,
        text=True,
        check=True,
    )
    return done.stdout, out / "jax_cache.tgz"


def test_pack_cache_brings_back_what_fits_and_skips_raw_entries_far_over_the_limit(
    tmp_path: Path,
) -> None:
    """The whole XLA cache comes back when it packs under the limit; otherwise only the
    entries written since START; entries whose raw size is over twice the limit are never
    packed (they do not compress), and nothing comes back when even the new ones are too
    large."""
    import numpy as np

    rng = np.random.default_rng(0)
    cache = tmp_path / "cache"
    cache.mkdir()
    old = cache / "old_entry"
    old.write_bytes(bytes(300_000))  # packs to ~300 bytes: only its raw size is large
    os.utime(old, (1_000_000_000, 1_000_000_000))
    start = 1_500_000_000
    (cache / "new_entry").write_bytes(rng.bytes(20_000))

    printed, tgz = _pack_cache(cache, tmp_path / "a", start, max_bytes=1_000_000)
    with tarfile.open(tgz) as tar:
        assert {m.name for m in tar.getmembers() if m.isfile()} == {"./old_entry", "./new_entry"}
    assert "left out" not in printed

    # the whole cache would pack to ~20 kB, under the limit, but its raw size is over
    # twice the limit, so it is not packed: only this call's entry comes back
    printed, tgz = _pack_cache(cache, tmp_path / "b", start, max_bytes=100_000)
    with tarfile.open(tgz) as tar:
        assert {m.name for m in tar.getmembers() if m.isfile()} == {"./new_entry"}

    printed, tgz = _pack_cache(cache, tmp_path / "c", start, max_bytes=8_000)
    assert "entries 20000 bytes" in printed and "too large, left out" in printed, printed
    assert not tgz.exists()


_FAKE_REPEAT_PYTHON = (
    r"""#!/usr/bin/env bash
# python3 of the device_repeat_check.sh test: `-c` goes to the real Python; motion
# generation is logged; repeat_check logs its arguments, writes its --out, and finds the
# run with --no-gpu-deterministic DIFFERENT (exit 1), the one with --gpu-deterministic
# IDENTICAL (exit 0), or, with $CRASH set, fails with exit 3.
if [ "$1" = "-c" ]; then exec "$REAL_PYTHON" "$@"; fi
"""
    + _FAKE_MOTIONS_CMD
    + r"""echo "repeat $*" >> "$OUT/calls.txt"
[ -n "${CRASH:-}" ] && exit 3
out=""; det=0
while [ $# -gt 0 ]; do
  case "$1" in
    --out) out=$2; shift;; --gpu-deterministic) det=1;; --no-gpu-deterministic) det=0;;
  esac; shift
done
echo "{\"identical\": $([ $det = 1 ] && echo true || echo false)}" > "$out"
[ $det = 1 ]
"""
)


def _run_repeat_check(tmp_path: Path, crash: bool = False) -> tuple[int, Path]:
    repo, env, out = _fake_device_repo(tmp_path, "device_repeat_check.sh", _FAKE_REPEAT_PYTHON)
    env["CRASH"] = "1" if crash else ""
    res = subprocess.run(
        ["bash", "tools/gpu_runs/device_repeat_check.sh", "0.5", "--policy", "async3pt=p.npz"],
        cwd=repo,
        env=env,
        capture_output=True,
        text=True,
        timeout=120,
    )
    return res.returncode, out


def test_device_repeat_check_runs_both_modes_and_keeps_each_verdict(tmp_path: Path) -> None:
    """device_repeat_check.sh runs repeat_check with --no-gpu-deterministic and then with
    --gpu-deterministic (eval's default), on the procedural set made there and the carried
    g1_moves; a DIFFERENT verdict (exit 1) is a result, not a failure; a crash fails the
    script."""
    rc, out = _run_repeat_check(tmp_path)
    assert rc == 0
    calls = (out / "calls.txt").read_text().splitlines()
    assert calls[0].startswith("motions ") and "--seed 0" in calls[0]
    repeats = [c for c in calls if c.startswith("repeat ")]
    assert len(repeats) == 2
    assert repeats[0].endswith(" --no-gpu-deterministic --policy async3pt=p.npz")
    assert repeats[1].endswith(" --gpu-deterministic --policy async3pt=p.npz")
    for c in repeats:
        assert "procedural=/tmp/motions/procedural" in c and "g1_moves=.train_motions" in c
    assert '"identical": false' in (out / "repeat_off.json").read_text()
    assert '"identical": true' in (out / "repeat_on.json").read_text()
    log = (out / "repeat_check.log").read_text()
    assert "off exited with 1" in log and "on exited with 0" in log
    crashed, _ = _run_repeat_check(tmp_path / "crash", crash=True)
    assert crashed == 3


def _learner_run(run: Path, size: int, iteration: int = 20) -> None:
    """A run folder with one real checkpoint of ``size`` float32 parameters and Adam
    moments of that size (random, so incompressible), its config and metrics."""
    import numpy as np

    from mjx_async.train import checkpoint as ckpt

    rng = np.random.default_rng(iteration)
    learner = collections.namedtuple("learner", "params opt_state")
    adam = collections.namedtuple("adam", "mu nu step")
    params = collections.namedtuple("params", "w")
    moments = rng.normal(size=size).astype(np.float32)
    state = learner(
        params(rng.normal(size=size).astype(np.float32)),
        adam(moments, moments**2, np.int32(iteration)),
    )
    ckpt.save_checkpoint(
        run, state, iteration=iteration, env_steps=iteration, config={}, keep_last=1
    )
    (run / "config.json").write_text("{}")
    (run / "metrics.csv").write_text(f"iteration\n{iteration}\n")


def test_a_latest_checkpoint_over_the_return_limit_comes_back_compact(tmp_path: Path) -> None:
    """The Decoupled student's latest checkpoint alone (85 MB) is over what a call brings
    back: the pack then holds a copy with Adam's moments as bfloat16 (exact parameters,
    resumable), the machine's copy keeps float32; a checkpoint over the limit even so is
    refused with nothing packed."""
    import numpy as np

    from mjx_async.train import checkpoint as ckpt

    repo = tmp_path / "repo"
    run = repo / ".device_runs" / "student"
    _learner_run(run, 60_000)
    path = run / "checkpoints/ckpt_00000020.npz"
    full_size = path.stat().st_size  # ~720 kB: params + two moments, float32
    machine_copy = path.read_bytes()
    out = tmp_path / "out"
    out.mkdir()
    done = _pack_run(repo, out, max_bytes=int(0.8 * full_size))  # the compact copy is ~2/3
    assert "packing a copy with its Adam moments as bfloat16" in done.stdout
    assert _packed_names(out) == {
        "student/checkpoints/ckpt_00000020.npz",
        "student/checkpoints/ckpt_00000020.json",
        "student/config.json",
        "student/metrics.csv",
    }
    back = tmp_path / "back/student/checkpoints/ckpt_00000020.npz"
    back.parent.mkdir(parents=True)
    with tarfile.open(out.parent / "joined.tgz") as tar:
        for name in ("ckpt_00000020.npz", "ckpt_00000020.json"):
            member = tar.extractfile(f"student/checkpoints/{name}")
            assert member is not None
            (back.parent / name).write_bytes(member.read())
    assert back.stat().st_size < 0.75 * full_size
    arrays, info = ckpt.read_checkpoint(back)
    want, _ = ckpt.read_checkpoint(path)
    assert info.iteration == 20
    np.testing.assert_array_equal(arrays["params.w"], want["params.w"])
    np.testing.assert_allclose(arrays["opt_state.mu"], want["opt_state.mu"], rtol=2**-8)
    assert path.read_bytes() == machine_copy  # the machine's copy is untouched

    failed = _pack_run(repo, out, max_bytes=int(0.5 * full_size), check=False)  # under it too
    assert failed.returncode == 1
    assert "cannot come back whole; nothing packed" in failed.stderr
    assert not list(out.glob("student.tgz.part-*"))


def test_a_run_too_big_for_one_call_goes_up_in_two_and_is_joined(tmp_path: Path) -> None:
    """device_stage_upload.sh shares a run's parts between two carried folders under the
    per-folder limit; device_join_upload.sh, on the machine that kept the first call's
    folder, checks the sha256 and rebuilds .device_runs/RUN exactly; a part from another
    staging, or a first folder that is gone, is refused naming what is wrong."""
    here = tmp_path / "here"
    (here / "tools/gpu_runs").mkdir(parents=True)
    shutil.copy(SCRIPTS / "device_stage_upload.sh", here / "tools/gpu_runs")
    run = here / ".device_runs" / "decoupled"
    _learner_run(run, 50_000)

    def _stage(part_bytes: str, folder_bytes: str) -> subprocess.CompletedProcess[str]:
        env = {**os.environ, "UPLOAD_PART_BYTES": part_bytes, "UPLOAD_FOLDER_BYTES": folder_bytes}
        return subprocess.run(
            ["bash", "tools/gpu_runs/device_stage_upload.sh", "decoupled"],
            cwd=here,
            env=env,
            capture_output=True,
            text=True,
        )

    staged = _stage("100k", "400000")
    assert staged.returncode == 0
    assert staged.stdout.count("device_stage_upload: .device_upload_") == 2
    for folder in (".device_upload_a", ".device_upload_b"):
        parts = sorted((here / folder).glob("decoupled.tgz.part-*"))
        assert parts and sum(p.stat().st_size for p in parts) <= 400_000

    a_bytes = sum(p.stat().st_size for p in (here / ".device_upload_a").iterdir())
    for part_bytes, folder_bytes, code, said in (
        ("10m", "400000", 2, "packs to one part"),  # small enough for one call
        ("100k", "150000", 1, "needs more than two folders"),
    ):
        refused = _stage(part_bytes, folder_bytes)
        assert refused.returncode == code and said in refused.stderr
        assert not (here / ".device_upload_a").exists()
    assert _stage("100k", "400000").returncode == 0
    assert sum(p.stat().st_size for p in (here / ".device_upload_a").iterdir()) == a_bytes

    device = tmp_path / "device"
    (device / "tools/gpu_runs").mkdir(parents=True)
    shutil.copy(SCRIPTS / "device_join_upload.sh", device / "tools/gpu_runs")
    join = ["bash", "tools/gpu_runs/device_join_upload.sh"]

    def _run(*args: str) -> subprocess.CompletedProcess[str]:
        return subprocess.run([*join, *args], cwd=device, capture_output=True, text=True)

    shutil.copytree(here / ".device_upload_b", device / ".device_upload_b")
    gone = _run("decoupled")  # call 1's folder never arrived (or the machine went back)
    assert gone.returncode == 1 and "no part of decoupled in .device_upload_a" in gone.stderr
    shutil.copytree(here / ".device_upload_a", device / ".device_upload_a")
    assert "holds decoupled's first half" in _run("--check", "decoupled").stdout
    (device / ".device_runs/decoupled").mkdir(parents=True)  # an older copy is replaced
    (device / ".device_runs/decoupled/stale.txt").write_text("old")
    assert _run("decoupled").returncode == 0
    for f in run.rglob("*"):
        if f.is_file():
            rel = f.relative_to(run)
            assert (device / ".device_runs/decoupled" / rel).read_bytes() == f.read_bytes()
    assert not (device / ".device_runs/decoupled/stale.txt").exists()

    last = sorted((device / ".device_upload_b").glob("decoupled.tgz.part-*"))[-1]
    last.write_bytes(last.read_bytes()[:-1] + b"x")  # a part of another staging
    bad = _run("decoupled")
    assert bad.returncode == 1 and "have sha256" in bad.stderr


def test_a_staged_compilation_cache_travels_as_one_archive_and_unpacks_on_the_device(
    tmp_path: Path,
) -> None:
    """device_stage_cache.sh holds this machine's merged cache aside and puts the named
    archive in .device_jax_cache (one file, not a thousand tiny ones); device_snapshot_run.sh
    unpacks it there once; --undo brings the merged cache back; a second staging while one
    is held, or an archive that is not one, is refused with nothing moved."""
    repo = tmp_path / "repo"
    (repo / "tools/gpu_runs").mkdir(parents=True)
    for script in ("device_stage_cache.sh", "device_snapshot_run.sh"):
        shutil.copy(SCRIPTS / script, repo / "tools/gpu_runs")
    merged = repo / ".device_jax_cache"
    (merged / "autotune_dir").mkdir(parents=True)
    (merged / "jit_old-cache").write_text("merged entry")
    entries = tmp_path / "entries"
    (entries / "xla_autotune").mkdir(parents=True)
    for i in range(30):
        (entries / "xla_autotune" / f"e{i}").write_text(f"tune {i}")
    (entries / "jit_decoupled-cache").write_text("program")
    archive = tmp_path / "decoupled.tgz"
    with tarfile.open(archive, "w:gz") as tar:
        tar.add(entries / "xla_autotune", arcname="xla_autotune")
        tar.add(entries / "jit_decoupled-cache", arcname="jit_decoupled-cache")

    def stage(*args: str) -> subprocess.CompletedProcess[str]:
        return subprocess.run(
            ["bash", "tools/gpu_runs/device_stage_cache.sh", *args],
            cwd=repo,
            capture_output=True,
            text=True,
        )

    bad = tmp_path / "bad.tgz"
    bad.write_text("not an archive")
    refused = stage(str(bad))
    assert refused.returncode == 2 and "not a readable .tgz" in refused.stderr
    assert (merged / "jit_old-cache").read_text() == "merged entry"  # nothing moved

    done = stage(str(archive))
    assert done.returncode == 0, done.stderr
    assert "31 entries" in done.stdout
    assert sorted(p.name for p in merged.iterdir()) == ["carried_cache.tgz"]
    held = repo / ".device_jax_cache.local"
    assert (held / "jit_old-cache").read_text() == "merged entry"
    again = stage(str(archive))
    assert again.returncode == 3 and "run --undo first" in again.stderr
    assert (held / "jit_old-cache").read_text() == "merged entry"

    # on the device: the snapshot run unpacks the archive into the cache folder, once
    tarfile.open(repo / ".device_src.tar", "w").close()  # an empty snapshot
    snapshot = tmp_path / "snapshot"
    out = _snapshot_run(repo, snapshot, 'ls "$JAX_COMPILATION_CACHE_DIR"')
    assert "the carried compilation cache unpacked (31 entries)" in out
    assert out.split("\n", 1)[1].split() == ["jit_decoupled-cache", "xla_autotune"]
    assert (merged / "xla_autotune/e29").read_text() == "tune 29"

    undone = stage("--undo")
    assert undone.returncode == 0, undone.stderr
    assert not held.exists()
    assert sorted(p.name for p in merged.iterdir()) == ["autotune_dir", "jit_old-cache"]
