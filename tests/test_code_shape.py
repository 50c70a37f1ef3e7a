"""Functions short enough to read and signatures small enough to call (issue 38): no function of
scl_framework/ (linked folders included) over 80 lines, and no public function with more than 8
parameters (a constructor is public) but those listed in WIDE, which are not to grow in number."""
from __future__ import annotations

import ast
import os
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
MAX_LINES, MAX_PARAMETERS = 80, 8
WIDE = {# options of a class built by name (predictor_options, --detector-options): keyword options by design
        "predictors/attention.py:__init__", "detectors/error_drift.py:__init__"}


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


def test_no_new_public_function_takes_more_than_8_parameters():
    wide = set()
    for where, node in _functions():
        args = node.args
        names = [a.arg for a in (*args.posonlyargs, *args.args, *args.kwonlyargs) if a.arg not in ("self", "cls")]
        public = not node.name.startswith("_") or (node.name.startswith("__") and node.name.endswith("__"))
        if public and len(names) > MAX_PARAMETERS:
            wide.add(where)
    assert not wide - WIDE, f"group the parameters of {', '.join(sorted(wide - WIDE))} into a typed spec"
    assert not WIDE - wide, f"{', '.join(sorted(WIDE - wide))} no longer wide: take it off WIDE"
