"""Functions short enough to read and signatures small enough to call (issue 38): no function of
scl_framework/ (linked folders included) over 80 lines, and no public function with more than 8
parameters (a constructor is public): group them into a typed spec, as ``SessionSpec`` and
``TaskFreeSpec`` do, or, for a class built by name, its options into a frozen dataclass
(``registry.options_type``)."""
from __future__ import annotations

import ast
import os
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
MAX_LINES, MAX_PARAMETERS = 80, 8


def _functions():
    package = ROOT / "scl_framework"
    for folder, _, files in os.walk(package, followlinks=True):
        for name in files:
            if name.endswith(".py"):
                path = Path(folder) / name
                for node in ast.walk(ast.parse(path.read_text())):
                    if isinstance(node, (ast.FunctionDef, ast.AsyncFunctionDef)):
                        yield f"{path.relative_to(package).as_posix()}:{node.name}", node


def test_no_function_is_over_80_lines():
    long = [f"{where} ({node.end_lineno - node.lineno + 1} lines)" for where, node in _functions()
            if node.end_lineno - node.lineno + 1 > MAX_LINES]
    assert not long, "split these: " + ", ".join(long)


def test_no_public_function_takes_more_than_8_parameters():
    wide = []
    for where, node in _functions():
        args = node.args
        names = [a.arg for a in (*args.posonlyargs, *args.args, *args.kwonlyargs) if a.arg not in ("self", "cls")]
        public = not node.name.startswith("_") or (node.name.startswith("__") and node.name.endswith("__"))
        if public and len(names) > MAX_PARAMETERS:
            wide.append(f"{where} ({len(names)})")
    assert not wide, f"group the parameters of {', '.join(sorted(wide))} into a typed spec"
