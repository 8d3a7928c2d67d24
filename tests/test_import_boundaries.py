"""The architecture's import rules, checked statically (every import statement, including ones
inside functions) and at runtime (importing a package must not drag torch in)."""

from __future__ import annotations

import ast
import subprocess
import sys
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]

# package -> import roots it must never use
FORBIDDEN: dict[str, set[str]] = {
    "planner_client": {"torch", "services", "safetensors"},
    "sim": {"torch", "services", "planner_client", "safetensors"},
    "services": {"planner_client"},
    "shared_schemas": {"torch", "services", "planner_client", "sim", "experiments", "dimsam_cli"},
}
# shared_schemas may import only the standard library, numpy and pydantic.
SCHEMA_ALLOWED = set(sys.stdlib_module_names) | {"numpy", "pydantic", "shared_schemas"}


def imported_roots(path: Path) -> list[tuple[int, str]]:
    tree = ast.parse(path.read_text(), filename=str(path))
    found: list[tuple[int, str]] = []
    for node in ast.walk(tree):
        if isinstance(node, ast.Import):
            found += [(node.lineno, a.name.split(".")[0]) for a in node.names]
        elif isinstance(node, ast.ImportFrom) and node.level == 0 and node.module:
            found.append((node.lineno, node.module.split(".")[0]))
        elif (
            isinstance(node, ast.Call)
            and isinstance(node.func, ast.Attribute | ast.Name)
            and getattr(node.func, "attr", getattr(node.func, "id", "")) == "import_module"
            and node.args
            and isinstance(node.args[0], ast.Constant)
            and isinstance(node.args[0].value, str)
        ):
            found.append((node.lineno, node.args[0].value.split(".")[0]))
    return found


def violations(
    package_dir: Path, forbidden: set[str], allowed: set[str] | None = None
) -> list[str]:
    bad = []
    for path in sorted(package_dir.rglob("*.py")):
        for lineno, root in imported_roots(path):
            if root in forbidden or (allowed is not None and root not in allowed):
                bad.append(f"{path.relative_to(package_dir.parent)}:{lineno} imports {root}")
    return bad


@pytest.mark.parametrize("package", sorted(FORBIDDEN))
def test_static_import_rules(package: str) -> None:
    allowed = SCHEMA_ALLOWED if package == "shared_schemas" else None
    assert violations(ROOT / package, FORBIDDEN[package], allowed) == []


def test_checker_catches_a_violation(tmp_path: Path) -> None:
    pkg = tmp_path / "planner_client"
    (pkg / "deep").mkdir(parents=True)
    (pkg / "ok.py").write_text("import numpy\n")
    (pkg / "deep" / "bad.py").write_text("def f():\n    import torch.nn as nn\n    return nn\n")
    (pkg / "worse.py").write_text("from services.models import x\n")
    found = violations(pkg, FORBIDDEN["planner_client"])
    assert len(found) == 2
    assert any("bad.py:2 imports torch" in v for v in found)
    schemas = tmp_path / "shared_schemas"
    schemas.mkdir()
    (schemas / "m.py").write_text("import httpx\n")
    assert violations(schemas, FORBIDDEN["shared_schemas"], SCHEMA_ALLOWED) != []


@pytest.mark.parametrize("package", ["planner_client", "sim", "shared_schemas"])
def test_runtime_import_does_not_load_torch(package: str) -> None:
    code = (
        "import importlib, pkgutil, sys\n"
        f"import {package} as pkg\n"
        "for m in pkgutil.walk_packages(pkg.__path__, pkg.__name__ + '.'):\n"
        "    importlib.import_module(m.name)\n"
        "bad = sorted(k for k in sys.modules if k.split('.')[0] in ('torch', 'services'))\n"
        "print(','.join(bad[:5]))\n"
        "sys.exit(1 if bad else 0)\n"
    )
    proc = subprocess.run(
        [sys.executable, "-c", code], cwd=ROOT, capture_output=True, text=True, timeout=120
    )
    assert proc.returncode == 0, f"{package} pulled in: {proc.stdout} {proc.stderr[-2000:]}"
