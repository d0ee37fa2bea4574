"""The notebooks (notebooks/*.ipynb): valid, headless-safe, writing nothing beside themselves.

The default tier reads them: every code cell is valid Python, the first cell sets
``MUJOCO_GL`` before anything that could import mujoco, every output file name is joined
to a folder (the run folder ``OUT``, never a bare name written into the working
directory), that run folder lies outside notebooks/, and they are stored without outputs.
The slow tier executes each one headless with nbclient (the ``notebook`` extra), in
notebooks/ as Jupyter would, and checks that notebooks/ is left as it was.
"""

from __future__ import annotations

import ast
import json
import os
import subprocess
import sys
from pathlib import Path

import pytest

REPO = Path(__file__).resolve().parents[1]
NOTEBOOKS = sorted((REPO / "notebooks").glob("*.ipynb"))
#: Modules a notebook may import before it has set MUJOCO_GL (none of them imports mujoco).
_BEFORE_GL = {"os", "sys", "pathlib", "tempfile"}
_OUTPUT_SUFFIXES = (".png", ".mp4", ".npz", ".csv", ".json", ".md", ".mcap", ".gif")


def _code_cells(path: Path) -> list[str]:
    nb = json.loads(path.read_text())
    assert nb["nbformat"] == 4
    return ["".join(c["source"]) for c in nb["cells"] if c["cell_type"] == "code"]


def _python(source: str) -> str:
    """The cell without IPython-only lines (shell escapes and magics)."""
    lines = source.splitlines()
    return "\n".join("" if line.lstrip().startswith(("!", "%")) else line for line in lines)


def _sets_mujoco_gl(node: ast.stmt) -> bool:
    return any(isinstance(s, ast.Constant) and s.value == "MUJOCO_GL" for s in ast.walk(node))


def test_there_are_notebooks():
    assert len(NOTEBOOKS) >= 2, NOTEBOOKS


@pytest.mark.parametrize("path", NOTEBOOKS, ids=lambda p: p.name)
def test_code_cells_are_valid_python(path):
    for i, source in enumerate(_code_cells(path)):
        try:
            ast.parse(_python(source))
        except SyntaxError as exc:
            pytest.fail(f"{path.name}, code cell {i}: {exc}")


@pytest.mark.parametrize("path", NOTEBOOKS, ids=lambda p: p.name)
def test_mujoco_gl_is_set_before_anything_imports_mujoco(path):
    first = ast.parse(_python(_code_cells(path)[0]))
    for node in first.body:
        if _sets_mujoco_gl(node):
            return
        for sub in ast.walk(node):
            if isinstance(sub, ast.Import):
                names = [a.name.split(".")[0] for a in sub.names]
            elif isinstance(sub, ast.ImportFrom):
                names = [(sub.module or "").split(".")[0]]
            else:
                continue
            extra = set(names) - _BEFORE_GL
            assert not extra, f"{path.name} imports {extra} before it sets MUJOCO_GL"
    pytest.fail(f"{path.name}: the first code cell does not set MUJOCO_GL")


@pytest.mark.parametrize("path", NOTEBOOKS, ids=lambda p: p.name)
def test_output_names_are_joined_to_a_folder(path):
    """A file name literal (``"x.png"``, or the end of an f-string ``f"{name}.png"``) only
    as the right side of ``folder / "x.png"``: nothing is written into the working
    directory (notebooks/ under Jupyter)."""
    for i, source in enumerate(_code_cells(path)):
        tree = ast.parse(_python(source))
        rights = [
            n.right
            for n in ast.walk(tree)
            if isinstance(n, ast.BinOp) and isinstance(n.op, ast.Div)
        ]
        joined = {id(r) for r in rights}
        joined |= {id(c) for r in rights if isinstance(r, ast.JoinedStr) for c in r.values}
        for n in ast.walk(tree):
            if (
                isinstance(n, ast.Constant)
                and isinstance(n.value, str)
                and n.value.endswith(_OUTPUT_SUFFIXES)
                and not any(c in n.value for c in "\n*")  # text, glob patterns
            ):
                assert id(n) in joined, f"{path.name}, cell {i}: bare file name {n.value!r}"


@pytest.mark.parametrize("path", NOTEBOOKS, ids=lambda p: p.name)
def test_run_folder_is_outside_notebooks(path, tmp_path):
    """The first cell, run in a checkout's notebooks/ as Jupyter does (here a stand-in
    checkout, so that nothing is made in this one), sets MUJOCO_GL without importing
    mujoco and puts OUT in the checkout's runs/, outside notebooks/."""
    checkout = tmp_path / "checkout"
    (checkout / "mjx_async").mkdir(parents=True)
    (checkout / "mjx_async" / "cli.py").touch()
    (checkout / "notebooks").mkdir()
    code = _python(_code_cells(path)[0])
    code += "\nimport sys\nprint(os.environ['MUJOCO_GL'], 'mujoco' in sys.modules, OUT.resolve())"
    drop = ("MJX_ASYNC_NOTEBOOK_OUT", "MUJOCO_GL")
    env = {k: v for k, v in os.environ.items() if k not in drop}
    done = subprocess.run(
        [sys.executable, "-c", code],
        cwd=checkout / "notebooks",
        env=env,
        capture_output=True,
        text=True,
        timeout=120,
        check=True,
    )
    gl, imported, out = done.stdout.strip().splitlines()[-1].split(" ", 2)
    assert gl == "egl" and imported == "False"
    assert Path(out) == (checkout / "runs" / "notebooks").resolve() and Path(out).is_dir()
    assert os.listdir(checkout / "notebooks") == []


@pytest.mark.parametrize("path", NOTEBOOKS, ids=lambda p: p.name)
def test_stored_without_outputs(path):
    nb = json.loads(path.read_text())
    for c in nb["cells"]:
        if c["cell_type"] == "code":
            assert c["outputs"] == [] and c["execution_count"] is None, path.name


@pytest.mark.slow
@pytest.mark.parametrize("path", NOTEBOOKS, ids=lambda p: p.name)
def test_notebook_runs_headless(path, tmp_path, monkeypatch):
    nbformat = pytest.importorskip(
        "nbformat", reason="the notebook extra is not installed (pip install -e '.[notebook]')"
    )
    nbclient = pytest.importorskip(
        "nbclient", reason="the notebook extra is not installed (pip install -e '.[notebook]')"
    )
    pytest.importorskip(
        "ipykernel", reason="the notebook extra is not installed (pip install -e '.[notebook]')"
    )
    monkeypatch.setenv("MJX_ASYNC_NOTEBOOK_OUT", str(tmp_path / "out"))
    monkeypatch.setenv("JAX_PLATFORMS", "cpu")
    monkeypatch.delenv("MUJOCO_GL", raising=False)  # the notebook must choose it itself
    monkeypatch.delenv("DISPLAY", raising=False)  # headless
    before = sorted(p.relative_to(path.parent) for p in path.parent.rglob("*"))
    nb = nbformat.read(path, as_version=4)
    client = nbclient.NotebookClient(
        nb,
        timeout=1200,
        kernel_name="python3",
        resources={"metadata": {"path": str(path.parent)}},
    )
    client.execute()
    after = sorted(p.relative_to(path.parent) for p in path.parent.rglob("*"))
    assert after == before, f"{path.name} wrote into notebooks/: {set(after) - set(before)}"
    assert any((tmp_path / "out").iterdir())
