"""Docs that cannot drift: the hook reference is generated, the architecture page names every module."""
from __future__ import annotations

import re
from pathlib import Path

from scl_framework.learning import hook_reference

ROOT = Path(__file__).resolve().parents[1]


def test_the_hook_reference_is_generated_from_the_hookspecs():
    assert hook_reference.main(["--check"]) == 0, "docs/hooks.md is stale: python -m scl_framework.learning.hook_reference"
    assert hook_reference.PAGE.read_text() == hook_reference.render()


def test_the_generated_page_changes_with_a_hookspec(monkeypatch):
    from scl_framework.learning import hookspecs

    before = hook_reference.render()
    monkeypatch.setattr(hookspecs.scl_task_end, "__doc__", "A changed docstring.")
    assert hook_reference.render() != before and "A changed docstring." in hook_reference.render()


def test_the_architecture_page_names_every_module_of_every_layer():
    package = ROOT / "scl_framework"
    modules = sorted(p.relative_to(package).as_posix() for p in package.rglob("*.py") if p.name != "__init__.py")
    for folder in ("strategies", "predictors", "plugins", "environments", "detectors"):  # linked in, rglob skips
        modules += sorted(f"{folder}/{p.name}" for p in (ROOT / folder).glob("*.py") if p.name != "__init__.py")
    assert len(modules) > 100
    page = (ROOT / "docs" / "architecture.md").read_text()
    named = set(re.findall(r"`([\w/]+\.py)`", page))
    missing = [m for m in modules if m not in named]
    assert not missing, f"docs/architecture.md does not name {', '.join(missing)}"
    gone = sorted(n for n in named if "/" in n and n.split("/")[0] in {m.split("/")[0] for m in modules}
                  and n not in modules)
    assert not gone, f"docs/architecture.md names modules that do not exist: {', '.join(gone)}"


def test_every_schema_key_is_defined_once_in_core_schema():
    """No module spells a key ``("obs", "grid")`` of its own: one written twice can drift (they were three times)."""
    import ast
    import os

    from scl_framework.core import schema

    groups = {schema.OBS, schema.TARGET, schema.META, schema.PRED}
    defined = [value for value in vars(schema).values() if isinstance(value, tuple)]
    assert len(defined) == len(set(defined)), "a key is defined twice in core/schema.py"
    spelled = []
    for folder, _, files in os.walk(ROOT / "scl_framework", followlinks=True):
        for name in files:
            path = Path(folder) / name
            if not name.endswith(".py") or path.resolve() == Path(schema.__file__).resolve():
                continue
            for node in ast.walk(ast.parse(path.read_text())):
                if (isinstance(node, ast.Tuple) and len(node.elts) == 2
                        and all(isinstance(e, ast.Constant) and isinstance(e.value, str) for e in node.elts)
                        and node.elts[0].value in groups):
                    spelled.append(f"{path.relative_to(ROOT)}:{node.lineno}")
    assert not spelled, "use the keys of scl_framework/core/schema.py: " + ", ".join(spelled)
