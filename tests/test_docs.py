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
