"""The package's layers: every import (module level or inside a function) goes down the stack
of the README's layout section, never up or sideways between siblings, and no two modules
import each other, directly or round a circle.

Imports under ``if TYPE_CHECKING:`` are annotations only (never executed) and are not counted.
"""

from __future__ import annotations

import ast
from pathlib import Path

import pytest

ROOT = Path(__file__).parents[2] / "src" / "starcal"

#: Each top-level module or package of starcal and its layer, bottom up (README, "Layout").
#: Modules of one layer are siblings: neither imports the other.
LAYERS = {
    "errors": 0, "_version": 0, "metrics": 0,
    "_early": 0,  # the command's first signal handler: os and signal only
    "model": 1,
    "solvers": 2,
    "core": 3,
    "lab": 4, "sky": 4,
    "sessions": 5,
    "io": 6,
    # The error budget: on the calibration's interface (duck-typed), below the Calibration
    # class so that Calibration.budget() delegates to it downwards.
    "budget": 6.5,
    "calibration": 7,
    "calibration_diff": 8, "compare": 8, "imaging": 8, "experiments": 8,
    "workflows": 9, "warmup": 9,
    "plots": 10,
    "reports": 11,
    "cli": 12,
    "__main__": 13, "__init__": 13,
}
#: Siblings that may import each other's modules (none today).
ALLOWED_SIDEWAYS: set[tuple[str, str]] = set()


def _modules() -> dict[str, Path]:
    out = {}
    for p in ROOT.rglob("*.py"):
        parts = p.relative_to(ROOT.parent).with_suffix("").parts
        if parts[-1] == "__init__" and len(parts) > 1:
            parts = parts[:-1]
        out[".".join(parts)] = p
    return out


MODULES = _modules()


def _type_checking_lines(tree: ast.AST) -> set[int]:
    lines: set[int] = set()
    for node in ast.walk(tree):
        if isinstance(node, ast.If) and "TYPE_CHECKING" in ast.unparse(node.test):
            for sub in node.body:
                lines.update(range(sub.lineno, (sub.end_lineno or sub.lineno) + 1))
    return lines


def _imports(name: str, path: Path) -> set[str]:
    """The starcal modules ``name`` imports, resolved to modules of the tree."""
    tree = ast.parse(path.read_text(encoding="utf-8"))
    skip = _type_checking_lines(tree)
    is_pkg = path.name == "__init__.py"
    found: set[str] = set()
    for node in ast.walk(tree):
        if getattr(node, "lineno", None) in skip:
            continue
        targets: list[str] = []
        if isinstance(node, ast.Import):
            targets = [a.name for a in node.names]
        elif isinstance(node, ast.ImportFrom):
            if node.level:
                base = name.split(".")
                base = base[:len(base) - node.level + (1 if is_pkg else 0)]
                mod = ".".join(base + ([node.module] if node.module else []))
            else:
                mod = node.module or ""
            targets = [f"{mod}.{a.name}" if f"{mod}.{a.name}" in MODULES else mod
                       for a in node.names]
        for t in targets:
            if not t.startswith("starcal"):
                continue
            while t not in MODULES and "." in t:
                t = t.rsplit(".", 1)[0]
            if t != name:
                found.add(t)
    return found


GRAPH = {name: _imports(name, path) for name, path in MODULES.items()}


def _top(name: str) -> str:
    parts = name.split(".")
    return parts[1] if len(parts) > 1 else "__init__"


def test_every_top_level_module_has_a_layer():
    assert {_top(m) for m in MODULES} <= set(LAYERS), \
        f"give these a layer: {sorted({_top(m) for m in MODULES} - set(LAYERS))}"


def test_imports_go_down_the_layers():
    bad = []
    for m, deps in GRAPH.items():
        a = _top(m)
        for d in deps:
            b = _top(d)
            if a == b:
                continue
            if LAYERS[b] > LAYERS[a] or (LAYERS[b] == LAYERS[a] and (a, b) not in ALLOWED_SIDEWAYS):
                bad.append(f"{m} -> {d}")
    assert not bad, "imports from a higher layer or a sibling:\n  " + "\n  ".join(sorted(bad))


def test_no_import_circles():
    # Tarjan's strongly connected components over the module graph.
    index: dict[str, int] = {}
    low: dict[str, int] = {}
    stack: list[str] = []
    on: set[str] = set()
    circles: list[list[str]] = []
    counter = [0]

    def visit(v: str) -> None:
        index[v] = low[v] = counter[0]
        counter[0] += 1
        stack.append(v)
        on.add(v)
        for w in GRAPH[v]:
            if w not in index:
                visit(w)
                low[v] = min(low[v], low[w])
            elif w in on:
                low[v] = min(low[v], index[w])
        if low[v] == index[v]:
            comp = []
            while True:
                w = stack.pop()
                on.discard(w)
                comp.append(w)
                if w == v:
                    break
            if len(comp) > 1:
                circles.append(sorted(comp))

    for v in GRAPH:
        if v not in index:
            visit(v)
    assert not circles, f"import circles: {circles}"


@pytest.mark.parametrize("source, expect", [
    ("from ..sky.fit import fit_sky\n", "starcal.sky.fit"),
    ("def f():\n    from ..calibration import Calibration\n", "starcal.calibration"),
    ("import starcal.io.corr\n", "starcal.io.corr"),
])
def test_the_checker_sees_every_form_of_import(tmp_path, source, expect):
    # The parser is what the two tests above rest on: it must see module-level, local and
    # absolute imports, or a circle could hide from it.
    p = tmp_path / "m.py"
    p.write_text(source)
    assert expect in _imports("starcal.core.m", p)


def test_the_checker_skips_type_checking_imports(tmp_path):
    p = tmp_path / "m.py"
    p.write_text("from typing import TYPE_CHECKING\nif TYPE_CHECKING:\n"
                 "    from ..calibration import Calibration\n")
    assert _imports("starcal.io.m", p) == set()
