"""DESIGN.md's picture holds: imports point one way (core <- synth, models <- eval; the CLI imports the
others lazily), and the modules import each other without cycles."""
from __future__ import annotations

import ast
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[2]
FOLDERS = {"parceldata": ROOT / "parceldata", "parceldata.synth": ROOT / "synth",
           "parceldata.eval": ROOT / "eval", "parceldata.models": ROOT / "models"}
# layer -> the layers it may import (besides itself)
ALLOWED = {"core": {"core"}, "synth": {"core", "synth"}, "models": {"core", "models"},
           "eval": {"core", "synth", "models", "eval"},
           "cli": {"core", "synth", "models", "eval", "cli"}}


def _modules() -> dict[str, Path]:
    out = {}
    for pkg, folder in FOLDERS.items():
        for f in sorted(folder.rglob("*.py")):
            rel = f.relative_to(folder).with_suffix("")
            parts = [p for p in rel.parts if p != "__init__"]
            out[".".join([pkg, *parts])] = f
    return out


def _layer(mod: str) -> str:
    if mod == "parceldata.__main__":  # `python -m parceldata` is the CLI's entry point
        return "cli"
    for name in ("synth", "eval", "models", "cli"):
        if mod == f"parceldata.{name}" or mod.startswith(f"parceldata.{name}."):
            return name
    return "core"


def _imports(mod: str, path: Path, *, top_level_only: bool) -> set[str]:
    tree = ast.parse(path.read_text())
    nodes = tree.body if top_level_only else list(ast.walk(tree))
    pkg = mod if path.name == "__init__.py" else mod.rpartition(".")[0]
    found = set()
    for node in nodes:
        if isinstance(node, ast.Import):
            found |= {a.name for a in node.names}
        elif isinstance(node, ast.ImportFrom):
            base = node.module or ""
            if node.level:
                anchor = pkg.split(".")
                anchor = anchor[: len(anchor) - node.level + 1]
                base = ".".join([*anchor, base]) if base else ".".join(anchor)
            found.add(base)
            found |= {f"{base}.{a.name}" for a in node.names}
    return {m for m in found if m == "parceldata" or m.startswith("parceldata.")}


MODULES = _modules()


@pytest.mark.parametrize("mod", sorted(MODULES))
def test_imports_point_one_way(mod):
    layer = _layer(mod)
    bad = sorted(m for m in _imports(mod, MODULES[mod], top_level_only=False)
                 if m in MODULES and _layer(m) not in ALLOWED[layer])
    assert not bad, f"{mod} ({layer}) imports {bad}"


def test_no_import_cycles():
    graph = {m: {i for i in _imports(m, p, top_level_only=False) if i in MODULES and i != m}
             for m, p in MODULES.items()}
    # a package's own __init__ importing its submodules is not a cycle through them
    for m in graph:
        graph[m] = {i for i in graph[m] if not m.startswith(i + ".")}
    state: dict[str, int] = {}
    stack: list[str] = []

    def visit(m: str) -> None:
        state[m] = 1
        stack.append(m)
        for n in sorted(graph[m]):
            if state.get(n) == 1:
                cycle = stack[stack.index(n):] + [n]
                pytest.fail("import cycle: " + " -> ".join(cycle))
            if n not in state:
                visit(n)
        stack.pop()
        state[m] = 2

    for m in sorted(graph):
        if m not in state:
            visit(m)
