"""The layering, checked at run time: import a module in a fresh interpreter, inspect sys.modules.

import-linter (``make layering``) checks the static imports; this checks what really loads,
including imports done inside functions at import time.
"""

from __future__ import annotations

import ast
import json
import subprocess
import sys
from pathlib import Path

import pytest

HEAVY = ("asyncio", "pymavlink", "zenoh", "textual")

PURE = [
    "coordinator.law.saturation",
    "coordinator.law.frames",
    "coordinator.law.graph",
    "coordinator.law.topologies",
    "coordinator.law.formation",
    "coordinator.law.reference",
    "coordinator.law.gains",
    "coordinator.law.swarm",
    "coordinator.law.law_a",
    "coordinator.law.law_b",
    "coordinator.law.outer",
    "vehiclesim.params",
    "vehiclesim.dynamics",
    "vehiclesim.attitude",
    "vehiclesim.position",
    "vehiclesim.control",
    "vehiclesim.autopilot_types",
    "vehiclesim.estimator",
]


def loaded_after_import(module: str) -> set[str]:
    """Top-level package names in sys.modules after ``import module`` in a fresh interpreter."""
    code = (
        "import importlib, json, sys; importlib.import_module(sys.argv[1]); "
        "print(json.dumps(sorted({m.split('.')[0] for m in sys.modules})))"
    )
    out = subprocess.run(
        [sys.executable, "-c", code, module], check=True, capture_output=True, text=True
    )
    return set(json.loads(out.stdout))


@pytest.mark.parametrize("module", PURE)
def test_pure_modules_load_no_io_frameworks(module: str) -> None:
    loaded = loaded_after_import(module)
    assert not loaded & set(HEAVY), f"{module} loads {sorted(loaded & set(HEAVY))}"


def test_cli_parser_loads_neither_textual_nor_zenoh() -> None:
    loaded = loaded_after_import("coordinator.cli")
    assert "textual" not in loaded
    assert "zenoh" not in loaded


# ---------------------------------------------------------------------------------------------
# no import cycles: every import statement of coordinator/ and vehiclesim/ (at module level and
# inside functions; not under ``if TYPE_CHECKING:``), resolved to the tree's modules, makes a
# graph with no strongly connected component larger than one module

ROOT = Path(__file__).resolve().parents[1]
PACKAGES = ("coordinator", "vehiclesim", "mavcodec")


def _modules() -> dict[str, Path]:
    out: dict[str, Path] = {}
    for pkg in PACKAGES:
        for p in sorted((ROOT / pkg).rglob("*.py")):
            parts = list(p.relative_to(ROOT).with_suffix("").parts)
            if parts[-1] == "__init__":
                parts = parts[:-1]
            out[".".join(parts)] = p
    return out


def _type_checking_lines(tree: ast.AST) -> set[int]:
    """Line numbers inside ``if TYPE_CHECKING:`` blocks (imports for annotations only)."""
    lines: set[int] = set()
    for node in ast.walk(tree):
        if isinstance(node, ast.If) and "TYPE_CHECKING" in ast.unparse(node.test):
            for sub in node.body:
                lines.update(range(sub.lineno, (sub.end_lineno or sub.lineno) + 1))
    return lines


def import_graph() -> dict[str, set[str]]:
    """Module -> the tree's modules it imports (``from pkg import name`` names the submodule
    ``pkg.name`` when there is one, else ``pkg``)."""
    mods = _modules()

    def resolve(name: str) -> str | None:
        while name and name not in mods:
            name = name.rpartition(".")[0]
        return name or None

    graph: dict[str, set[str]] = {}
    for mod, path in mods.items():
        tree = ast.parse(path.read_text(encoding="utf-8"))
        skip = _type_checking_lines(tree)
        edges: set[str] = set()
        for node in ast.walk(tree):
            if not isinstance(node, ast.Import | ast.ImportFrom) or node.lineno in skip:
                continue
            if isinstance(node, ast.Import):
                targets = [resolve(a.name) for a in node.names]
            else:
                base = node.module or ""
                if node.level:
                    here = mod.split(".") if path.name == "__init__.py" else mod.split(".")[:-1]
                    here = here[: len(here) - (node.level - 1)]
                    base = ".".join([*here, *([node.module] if node.module else [])])
                targets = [resolve(f"{base}.{a.name}") for a in node.names]
            edges.update(t for t in targets if t is not None and t != mod)
        graph[mod] = edges
    return graph


def import_cycles(graph: dict[str, set[str]]) -> list[frozenset[str]]:
    """The strongly connected components of more than one module (Tarjan, iterative)."""
    index: dict[str, int] = {}
    low: dict[str, int] = {}
    stack: list[str] = []
    on_stack: set[str] = set()
    out: list[frozenset[str]] = []
    for root in graph:
        if root in index:
            continue
        work = [(root, iter(sorted(graph[root])))]
        index[root] = low[root] = len(index)
        stack.append(root)
        on_stack.add(root)
        while work:
            v, it = work[-1]
            w = next(it, None)
            if w is not None:
                if w not in index:
                    index[w] = low[w] = len(index)
                    stack.append(w)
                    on_stack.add(w)
                    work.append((w, iter(sorted(graph[w]))))
                elif w in on_stack:
                    low[v] = min(low[v], index[w])
                continue
            work.pop()
            if work:
                low[work[-1][0]] = min(low[work[-1][0]], low[v])
            if low[v] == index[v]:
                comp = set()
                while True:
                    w = stack.pop()
                    on_stack.discard(w)
                    comp.add(w)
                    if w == v:
                        break
                if len(comp) > 1:
                    out.append(frozenset(comp))
    return out


def test_the_cycle_finder_finds_a_cycle_and_only_it() -> None:
    g = {"a": {"b"}, "b": {"c"}, "c": {"a"}, "d": {"a"}, "e": set()}
    assert import_cycles(g) == [frozenset({"a", "b", "c"})]
    assert import_cycles({"a": {"b"}, "b": set()}) == []


def test_the_tree_has_no_import_cycle() -> None:
    cycles = import_cycles(import_graph())
    assert not cycles, f"import cycles: {[sorted(c) for c in cycles]}"
