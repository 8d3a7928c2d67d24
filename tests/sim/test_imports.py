"""sim/ never imports torch, services or planner_client (docs/CONVENTIONS.md)."""

from __future__ import annotations

import ast
from pathlib import Path

FORBIDDEN = ("torch", "services", "planner_client")
ROOT = Path(__file__).resolve().parents[2] / "sim"


def test_sim_has_no_forbidden_imports() -> None:
    bad = []
    for path in ROOT.rglob("*.py"):
        for node in ast.walk(ast.parse(path.read_text())):
            names = []
            if isinstance(node, ast.Import):
                names = [a.name for a in node.names]
            elif isinstance(node, ast.ImportFrom) and node.module:
                names = [node.module]
            bad += [f"{path}: {n}" for n in names if n.split(".")[0] in FORBIDDEN]
    assert not bad, bad
