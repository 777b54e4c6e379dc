"""The package's size rule: no module over 800 lines, no class over 500 (a module or class
that grows past them holds more than one job; split it by responsibility, with
collaborator objects, not mixins)."""
from __future__ import annotations

import ast
from pathlib import Path

PACKAGE = Path(__file__).resolve().parent.parent / "tachyon2mi"
MAX_MODULE, MAX_CLASS = 800, 500
EXEMPT: set = set()          # none: every module and class keeps to the rule


def _sources():
    files = sorted(p for p in PACKAGE.rglob("*.py") if p.relative_to(PACKAGE).as_posix() not in EXEMPT)
    assert len(files) > 40, "the package's modules were not found"
    return files


def test_no_module_over_800_lines():
    big = {p.relative_to(PACKAGE).as_posix(): n for p in _sources()
           if (n := len(p.read_text(encoding="utf-8").splitlines())) > MAX_MODULE}
    assert not big, f"modules over {MAX_MODULE} lines: {big}"


def test_no_class_over_500_lines():
    big = {}
    for p in _sources():
        for node in ast.walk(ast.parse(p.read_text(encoding="utf-8"))):
            if isinstance(node, ast.ClassDef) and node.end_lineno - node.lineno + 1 > MAX_CLASS:
                big[f"{p.relative_to(PACKAGE).as_posix()}:{node.name}"] = node.end_lineno - node.lineno + 1
    assert not big, f"classes over {MAX_CLASS} lines: {big}"
