"""The package graph of psfa/ (docs/architecture.md): only the listed edges, no cycles, imports at the top.

Every ``import`` of every module under ``psfa/`` counts, also those inside functions and under
``if TYPE_CHECKING:``. A unit is a sub-package (``psfa.audio``) or a top-level module (``psfa.pipeline``);
``psfa`` itself is the package's ``__init__`` (its version). Point ``PSFA_DAG_ROOT`` at another checkout
to check its tree instead of this one.
"""

from __future__ import annotations

import ast
import os
import re
from collections import defaultdict
from pathlib import Path

import pytest

REPO = Path(__file__).resolve().parents[1]
ROOT = Path(os.environ.get("PSFA_DAG_ROOT", REPO)).resolve()

#: Modules any unit may import: errors, atomic file writes, a statistics helper, mesh geometry, the version.
FOUNDATION = {"psfa", "errors", "files", "stats", "geometry"}

#: unit -> the units it may import (besides FOUNDATION), bottom to top. Keep docs/architecture.md in step.
ALLOWED: dict[str, set[str]] = {
    "psfa": set(),
    "errors": set(),
    "files": set(),
    "stats": set(),
    "geometry": set(),
    "settings": set(),
    "progress": set(),
    "streaming": set(),
    "audio": set(),
    "topology": set(),
    "data": {"audio", "topology"},
    "models": set(),
    "inference": {"audio", "models"},
    "training": {"audio", "data", "inference", "models", "progress", "topology"},
    "tracking": {"audio", "data", "progress", "topology"},
    "export": {"topology"},
    "render": {"export", "progress", "topology"},
    "pipeline": {"audio", "data", "export", "inference", "progress", "settings", "topology", "tracking", "training"},
    "doctor": {"audio", "settings"},
    "bench": {"audio", "data", "export", "inference", "models", "pipeline", "progress", "render", "settings",
              "topology", "tracking", "training"},
    "commands": {"audio", "bench", "data", "doctor", "export", "inference", "pipeline", "progress", "render",
                 "settings", "streaming", "topology", "tracking", "training"},
    "cli": {"commands"},
}


def _modules(root: Path) -> dict[str, Path]:
    out = {}
    for path in sorted((root / "psfa").rglob("*.py")):
        parts = path.relative_to(root).with_suffix("").parts
        out[".".join(parts[:-1] if parts[-1] == "__init__" else parts)] = path
    return out


def _type_checking_nodes(tree: ast.Module) -> set[int]:
    ids = set()
    for node in ast.walk(tree):
        if isinstance(node, ast.If) and "TYPE_CHECKING" in ast.unparse(node.test):
            ids |= {id(n) for stmt in node.body for n in ast.walk(stmt)}
    return ids


def _imports(module: str, path: Path, modules: dict[str, Path]) -> list[tuple[int, str, bool]]:
    """``(line, imported psfa module, under TYPE_CHECKING)``; ``from pkg import sub`` names ``pkg.sub``."""
    tree = ast.parse(path.read_text(), filename=str(path))
    typing_only = _type_checking_nodes(tree)
    package = module if path.name == "__init__.py" else module.rpartition(".")[0]
    out = []
    for node in ast.walk(tree):
        if isinstance(node, ast.Import):
            targets = [a.name for a in node.names]
        elif isinstance(node, ast.ImportFrom):
            if node.level:
                base = package.split(".")[: len(package.split(".")) - (node.level - 1)]
                name = ".".join(base + ([node.module] if node.module else []))
            else:
                name = node.module or ""
            subs = [f"{name}.{a.name}" for a in node.names if f"{name}.{a.name}" in modules]
            targets = subs if subs and len(subs) == len(node.names) else [name]
        else:
            continue
        out += [(node.lineno, t, id(node) in typing_only) for t in targets if t == "psfa" or t.startswith("psfa.")]
    return out


def _unit(module: str) -> str:
    parts = module.split(".")
    return parts[1] if len(parts) > 1 else "psfa"


def _edges(root: Path) -> dict[tuple[str, str], list[str]]:
    """``(unit, imported unit) -> ["psfa/x.py:12 psfa.y.z", ...]`` over every import in ``root/psfa``."""
    modules = _modules(root)
    edges: dict[tuple[str, str], list[str]] = defaultdict(list)
    for module, path in modules.items():
        for line, target, _ in _imports(module, path, modules):
            a, b = _unit(module), _unit(target)
            if a != b:
                edges[(a, b)].append(f"{path.relative_to(root)}:{line} {target}")
    return edges


def _cycle(graph: dict[str, set[str]]) -> list[str] | None:
    """One cycle of ``graph`` as ``[a, b, ..., a]``, or ``None``."""
    state: dict[str, int] = {}
    stack: list[str] = []

    def visit(node: str) -> list[str] | None:
        state[node] = 1
        stack.append(node)
        for nxt in sorted(graph.get(node, ())):
            if state.get(nxt) == 1:
                return stack[stack.index(nxt):] + [nxt]
            if nxt not in state and (found := visit(nxt)):
                return found
        stack.pop()
        state[node] = 2
        return None

    for node in sorted(graph):
        if node not in state and (found := visit(node)):
            return found
    return None


def test_every_unit_has_a_place_in_the_table() -> None:
    units = {_unit(m) for m in _modules(ROOT)}
    assert units <= set(ALLOWED), f"place {sorted(units - set(ALLOWED))} in ALLOWED and docs/architecture.md"


def test_the_allowed_table_is_a_dag() -> None:
    assert _cycle(ALLOWED) is None, _cycle(ALLOWED)
    assert all(deps <= set(ALLOWED) for deps in ALLOWED.values())


def test_only_allowed_edges() -> None:
    bad = [f"{a} -> {b}: {where}" for (a, b), sites in sorted(_edges(ROOT).items())
           if b not in FOUNDATION and b not in ALLOWED.get(a, set()) for where in sites]
    assert not bad, "imports outside the package DAG (docs/architecture.md):\n" + "\n".join(bad)


def test_no_package_cycle() -> None:
    graph: dict[str, set[str]] = defaultdict(set)
    for a, b in _edges(ROOT):
        graph[a].add(b)
    assert _cycle(graph) is None, f"package cycle: {' -> '.join(_cycle(graph))}"


def test_no_module_cycle() -> None:
    """Within packages too, at run time (``TYPE_CHECKING`` imports aside; a submodule reaching its own
    package's ``__init__`` is not an edge, Python runs that first)."""
    modules = _modules(ROOT)
    graph: dict[str, set[str]] = defaultdict(set)
    for module, path in modules.items():
        for _, target, typing_only in _imports(module, path, modules):
            if not typing_only and target in modules and target != module and not module.startswith(target + "."):
                graph[module].add(target)
    assert _cycle(graph) is None, f"module cycle: {' -> '.join(_cycle(graph))}"


def test_every_allowed_edge_is_used() -> None:
    """The table is the graph itself, not a looser bound: drop an edge when its last import goes."""
    used = set(_edges(ROOT))
    unused = [f"{a} -> {b}" for a, deps in ALLOWED.items() for b in sorted(deps) if (a, b) not in used]
    assert not unused, unused


#: First-party imports kept inside functions on purpose (docs/architecture.md, "Imports at the top").
DEFERRED_FILES = {"psfa/commands/"}  # the CLI imports every command module to build its parser
DEFERRED = {("psfa/export/__init__.py", "psfa.export.arkit")}  # scipy's optimiser, for ARKit exports only


def test_first_party_imports_at_the_top() -> None:
    late = []
    for path in _modules(ROOT).values():
        rel = path.relative_to(ROOT).as_posix()
        if any(rel.startswith(prefix) for prefix in DEFERRED_FILES):
            continue
        tree = ast.parse(path.read_text())
        for fn in ast.walk(tree):
            if isinstance(fn, (ast.FunctionDef, ast.AsyncFunctionDef)):
                for node in ast.walk(fn):
                    if isinstance(node, ast.ImportFrom) and (node.level or (node.module or "").startswith("psfa")):
                        if (rel, node.module) not in DEFERRED:
                            late.append(f"{rel}:{node.lineno} from {node.module} import ...")
                    elif isinstance(node, ast.Import):
                        late += [f"{rel}:{node.lineno} import {a.name}" for a in node.names if a.name.startswith("psfa")]
    assert not late, "move these to the top of the file, or defer on purpose (docs/architecture.md):\n" + \
        "\n".join(sorted(set(late)))


@pytest.mark.skipif(ROOT != REPO, reason="the document belongs to this checkout")
def test_the_document_lists_the_same_edges() -> None:
    text = (REPO / "docs" / "architecture.md").read_text().split("## Allowed edges", 1)[1].split("\n## ", 1)[0]
    rows = dict(re.findall(r"^\| `(\w+)` \| (.*?) \|", text, flags=re.M))
    documented = {unit: set(re.findall(r"`(\w+)`", deps)) for unit, deps in rows.items()}
    assert documented == ALLOWED
