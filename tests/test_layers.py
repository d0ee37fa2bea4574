"""The picture of the house: imports between the layers run one way (DESIGN.md, "Layers").

Every ``import`` / ``from ... import`` statement of the package folders is read with
``ast`` (module level and inside functions alike: a lazy import is still an arrow), and
each arrow between two layers is kept with the file and line that makes it:

* ``core``: the top-level modules of mjx_async/ and mjx_async/motion/;
* ``envs``, ``mpc``, ``train``, ``eval``, ``bench``: the folders of those names;
* ``deploy``: mjx_async/deploy/ (the robot-side runner and sim2sim, which score with eval);
* ``mjx_async/cli.py`` (with its sub-command modules ``mjx_async/cli_*.py``) is the
  composition root and no layer: it may import everything, inside each sub-command. A
  module may import it only inside a function called ``main`` (the ``python -m
  mjx_async.bench.ppo`` style entry points that reuse the CLI's parser).
"""

from __future__ import annotations

import ast
from collections import defaultdict
from itertools import pairwise
from pathlib import Path

import pytest

_REPO = Path(__file__).resolve().parents[1]
#: source folder -> the package it is installed as (pyproject ``package-dir``).
_FOLDERS = {
    "mjx_async": "mjx_async",
    "envs": "mjx_async.envs",
    "mpc": "mjx_async.mpc",
    "train": "mjx_async.train",
    "eval": "mjx_async.eval",
    "bench": "mjx_async.bench",
}
_SUBPACKAGE_LAYERS = ("envs", "mpc", "train", "eval", "bench", "deploy")
_CLI = "mjx_async.cli"


def layer_of(module: str) -> str | None:
    """The layer of a dotted module name; None outside mjx_async; "cli" for the CLI."""
    parts = module.split(".")
    if parts[0] != "mjx_async":
        return None
    if module == _CLI or module.startswith((_CLI + ".", _CLI + "_")):
        return "cli"  # mjx_async.cli and its sub-command modules mjx_async.cli_*
    if len(parts) > 1 and parts[1] in _SUBPACKAGE_LAYERS:
        return parts[1]
    return "core"


def _module_name(folder: str, path: Path) -> tuple[str, bool]:
    parts = list(path.relative_to(_REPO / folder).with_suffix("").parts)
    is_package = parts[-1] == "__init__"
    if is_package:
        parts = parts[:-1]
    return ".".join([_FOLDERS[folder], *parts]), is_package


class _Imports(ast.NodeVisitor):
    """Collects (imported module, line, name of the enclosing function or None)."""

    def __init__(self, package: str) -> None:
        self.package = package
        self.found: list[tuple[str, int, str | None]] = []
        self._function: list[str] = []

    def _visit_function(self, node: ast.FunctionDef | ast.AsyncFunctionDef) -> None:
        self._function.append(node.name)
        self.generic_visit(node)
        self._function.pop()

    visit_FunctionDef = _visit_function  # noqa: N815 (ast.NodeVisitor's names)
    visit_AsyncFunctionDef = _visit_function  # noqa: N815

    def _add(self, module: str, line: int) -> None:
        self.found.append((module, line, self._function[0] if self._function else None))

    def visit_Import(self, node: ast.Import) -> None:
        for alias in node.names:
            self._add(alias.name, node.lineno)

    def visit_ImportFrom(self, node: ast.ImportFrom) -> None:
        if node.level:
            base = self.package.split(".")
            base = base[: len(base) - (node.level - 1)]
            module = ".".join(base + ([node.module] if node.module else []))
        else:
            module = node.module or ""
        self._add(module, node.lineno)
        for alias in node.names:  # `from mjx_async import eval` names a sub-package
            self._add(f"{module}.{alias.name}", node.lineno)


def import_arrows() -> dict[tuple[str, str], list[str]]:
    """(importing layer, imported layer) -> ["file:line", ...] for every cross-layer import."""
    arrows: dict[tuple[str, str], list[str]] = defaultdict(list)
    for folder in _FOLDERS:
        for path in sorted((_REPO / folder).rglob("*.py")):
            module, is_package = _module_name(folder, path)
            source = layer_of(module)
            package = module if is_package else module.rpartition(".")[0]
            visitor = _Imports(package)
            visitor.visit(ast.parse(path.read_text(), filename=str(path)))
            for imported, line, function in visitor.found:
                target = layer_of(imported)
                if target is None or target == source:
                    continue
                where = f"{path.relative_to(_REPO)}:{line}"
                if target == "cli" and function == "main":
                    continue  # an entry point that runs the CLI
                arrows[(source, target)].append(where)
    return dict(arrows)


@pytest.fixture(scope="module")
def arrows() -> dict[tuple[str, str], list[str]]:
    return import_arrows()


def _cycle(edges: set[tuple[str, str]]) -> list[str] | None:
    graph: dict[str, set[str]] = defaultdict(set)
    for a, b in edges:
        graph[a].add(b)
    state: dict[str, int] = {}
    stack: list[str] = []

    def visit(node: str) -> list[str] | None:
        state[node] = 1
        stack.append(node)
        for nxt in sorted(graph[node]):
            if state.get(nxt) == 1:
                return [*stack[stack.index(nxt) :], nxt]
            if nxt not in state and (found := visit(nxt)):
                return found
        stack.pop()
        state[node] = 2
        return None

    for node in sorted(graph):
        if node not in state and (found := visit(node)):
            return found
    return None


def test_the_reader_sees_the_known_arrows(arrows) -> None:
    """The reader is not blind: arrows that must exist are found (envs -> core, bench ->
    train, the CLI -> bench), and a hand-made cycle is reported."""
    assert ("envs", "core") in arrows
    assert ("bench", "train") in arrows
    assert ("cli", "bench") in arrows
    assert _cycle({("a", "b"), ("b", "c"), ("c", "a")}) == ["a", "b", "c", "a"]
    assert _cycle({("a", "b"), ("b", "c")}) is None


def test_no_cycles_between_layers(arrows) -> None:
    edges = {edge for edge in arrows if "cli" not in edge}
    cycle = _cycle(edges)
    where = "; ".join(f"{a}->{b} at {arrows[(a, b)][0]}" for a, b in pairwise(cycle or []))
    assert cycle is None, f"import cycle between layers {' -> '.join(cycle or [])}: {where}"


@pytest.mark.parametrize(
    ("source", "target"),
    [
        *[("core", t) for t in _SUBPACKAGE_LAYERS],
        ("envs", "eval"),
        ("envs", "bench"),
        ("train", "eval"),
        ("train", "bench"),
        ("mpc", "bench"),
        ("eval", "bench"),
        ("deploy", "bench"),
    ],
)
def test_forbidden_arrow(arrows, source: str, target: str) -> None:
    assert (source, target) not in arrows, (
        f"{source} must not import {target} (DESIGN.md, 'Layers'): "
        + ", ".join(arrows[(source, target)])
    )


def test_only_entry_points_import_the_cli(arrows) -> None:
    """The CLI is the composition root: nothing imports it but a module's ``main()``."""
    offenders = {edge: where for edge, where in arrows.items() if edge[1] == "cli"}
    assert not offenders, f"imports of {_CLI} outside a main(): {offenders}"
