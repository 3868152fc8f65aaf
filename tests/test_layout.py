"""The ML core stays independent of the service and the workers; the workers of the service's HTTP layer."""

from __future__ import annotations

import ast
import subprocess
import sys
from pathlib import Path

REPO = Path(__file__).resolve().parents[1]


def _imports(package: str):
    """``(path, module name)`` of every import statement in the package's files (inside functions too)."""
    for path in (REPO / package).rglob("*.py"):
        for node in ast.walk(ast.parse(path.read_text())):
            if isinstance(node, ast.Import):
                yield from ((path, a.name) for a in node.names)
            elif isinstance(node, ast.ImportFrom) and node.module:
                yield path, node.module


def test_psfa_imports_nothing_from_service_or_worker() -> None:
    offenders = [f"{path}: {n}" for path, n in _imports("psfa") if n.split(".")[0] in ("service", "worker")]
    assert not offenders, offenders


#: the service's HTTP layer: routers, the app, its dependencies and the dashboard (the worker shares
#: service/domain/, the registry and the storage with it instead)
HTTP_MODULES = ("service.routes", "service.app", "service.deps", "service.dashboard", "fastapi", "starlette")


def test_worker_imports_no_http_code() -> None:
    offenders = [f"{path}: {n}" for path, n in _imports("worker")
                 if any(n == m or n.startswith(m + ".") for m in HTTP_MODULES)]
    assert not offenders, offenders


def test_the_worker_loads_no_web_framework() -> None:
    """Not even through the service modules it shares (service/domain, the registry, the storage)."""
    modules = sorted(f"worker.{p.stem}" for p in (REPO / "worker").glob("*.py") if p.stem != "__init__")
    code = (f"import sys; import {', '.join(modules)}; "
            "print(sorted(m for m in sys.modules if m.split('.')[0] in ('fastapi', 'starlette')))")
    out = subprocess.run([sys.executable, "-c", code], cwd=REPO, capture_output=True, text=True, check=True)
    assert out.stdout.strip() == "[]", out.stdout


def test_fixed_top_level() -> None:
    for name in ("README.md", "pyproject.toml", "Makefile", ".ci/run", "psfa", "service", "worker", "deploy", "tests", "openapi", "docs"):
        assert (REPO / name).exists(), name
