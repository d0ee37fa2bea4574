"""Output checks and all-or-nothing writes as functions: the error types and what they
name (issue 55; the commands that use them are tested in tests/test_reliability_*.py)."""

from __future__ import annotations

from pathlib import Path

import pytest
from reliability_common import tree_digest, unwritable

from mjx_async.errors import ConfigError, MjxAsyncError, OutputError, RunFolderError
from mjx_async.outputs import check_output_dir, check_output_file
from mjx_async.staged_write import write_files_all_or_nothing


def test_check_output_dir_writes_nothing_and_names_the_folder(tmp_path: Path) -> None:
    target = tmp_path / "a" / "b"
    assert check_output_dir(target) == target
    assert not (tmp_path / "a").exists()
    (tmp_path / "f").write_text("x")
    with pytest.raises(OutputError, match=r"output folder .*/f is a file, not a folder"):
        check_output_dir(tmp_path / "f")
    with pytest.raises(OutputError, match=r"/f/sub cannot be created: .*/f is a file"):
        check_output_dir(tmp_path / "f" / "sub")
    with pytest.raises(OutputError, match=r"output file .* is a folder"):
        check_output_file(tmp_path)
    assert issubclass(OutputError, MjxAsyncError)


def test_check_output_of_an_unwritable_folder(tmp_path: Path) -> None:
    with unwritable(tmp_path / "locked") as locked:
        with pytest.raises(OutputError, match=rf"--out {locked} is not writable"):
            check_output_dir(locked, "--out")
        with pytest.raises(OutputError, match=rf"its folder {locked} is not writable"):
            check_output_file(locked / "x.npz")
        with pytest.raises(OutputError, match=rf"cannot be created: {locked} is not writable"):
            check_output_dir(locked / "new" / "deeper")


def test_staged_write_refuses_existing_files_naming_them_and_the_flag(tmp_path: Path) -> None:
    (tmp_path / "a.txt").write_text("mine")
    before = tree_digest(tmp_path)
    writers = {n: (lambda p, n=n: p.write_text(n)) for n in ("a.txt", "b.txt")}
    with pytest.raises(OutputError, match=r"holds 1 of the files to write \(a\.txt\); pass --x"):
        write_files_all_or_nothing(tmp_path, writers, flag="--x")
    assert tree_digest(tmp_path) == before
    done = write_files_all_or_nothing(tmp_path, writers, overwrite=True)
    assert done.replaced == (tmp_path / "a.txt",)
    assert (tmp_path / "a.txt").read_text() == "a.txt" and (tmp_path / "b.txt").is_file()
    assert sorted(p.name for p in tmp_path.iterdir()) == ["a.txt", "b.txt"]  # no staging left


def test_staged_write_failing_writer_leaves_nothing(tmp_path: Path) -> None:
    (tmp_path / "keep.txt").write_text("mine")
    before = tree_digest(tmp_path)

    def boom(path: Path) -> None:
        path.write_text("half")
        raise RuntimeError("writer failed")

    with pytest.raises(RuntimeError, match="writer failed"):
        write_files_all_or_nothing(
            tmp_path, {"new.txt": lambda p: p.write_text("ok"), "keep.txt": boom}, overwrite=True
        )
    assert tree_digest(tmp_path) == before


def test_error_types_of_run_files_and_eval_sets(tmp_path: Path) -> None:
    from mjx_async.cli import _read_train_record
    from mjx_async.eval.suites import check_env_sets, get_suite

    bad = tmp_path / "train.json"
    bad.write_text("{")
    with pytest.raises(RunFolderError, match=r"train\.json cannot be read"):
        _read_train_record(bad)
    assert issubclass(RunFolderError, MjxAsyncError)
    with pytest.raises(ConfigError, match=r"--set env\.bogus=1: unknown field 'bogus'"):
        check_env_sets(["env.bogus=1"], get_suite("table1"))
    check_env_sets(["env.planner.drop_prob=0.1"], get_suite("table1"))
