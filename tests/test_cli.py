"""The command line: help everywhere, clear errors."""

from __future__ import annotations

import subprocess
import sys

import pytest

from mjx_async.cli import build_parser, main

COMMANDS = [
    [],
    ["quickstart"],
    ["motions"],
    ["motions", "generate"],
    ["motions", "import"],
    ["motions", "info"],
    ["motions", "plot"],
    ["motions", "render"],
    ["mpc"],
    ["mpc", "complete"],
    ["mpc", "accuracy"],
    ["mpc", "plot"],
    ["bench"],
    ["bench", "mpc"],
    ["bench", "env"],
    ["train"],
    ["export"],
]


@pytest.mark.parametrize("cmd", COMMANDS, ids=lambda c: " ".join(c) or "top")
def test_help_everywhere(cmd, capsys):
    with pytest.raises(SystemExit) as exc:
        main([*cmd, "--help"])
    assert exc.value.code == 0
    assert "usage: mjx-async" in capsys.readouterr().out


def test_console_entry_point_help_is_fast_and_light():
    # --help must not import jax or mujoco (a CPU-only user pays for what they run).
    code = (
        "import sys; from mjx_async.cli import build_parser; build_parser();"
        "print(any(m in sys.modules for m in ('jax', 'mujoco')))"
    )
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True)
    assert out.stdout.strip() == "False"


def test_bad_input_is_one_line_error(tmp_path, capsys):
    missing = tmp_path / "nope.csv"
    assert main(["motions", "info", str(missing)]) == 2
    err = capsys.readouterr().err
    assert "nope.csv" in err and "error" in err


def test_parser_builds():
    assert build_parser().prog == "mjx-async"
