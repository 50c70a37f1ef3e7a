"""Name -> factory registries, filled from entry points.

Built-ins register in this project's ``pyproject.toml`` exactly as a third-party
package registers its own, under the groups below; discovery uses pluggy's
``load_setuptools_entrypoints``. The core never imports a built-in by name.
"""
from __future__ import annotations

from functools import lru_cache
from typing import Any

import pluggy

PROJECT = "scl_framework"
GROUPS = {
    "strategies": "scl_framework.strategies",
    "predictors": "scl_framework.predictors",
    "environments": "scl_framework.environments",
    "plugins": "scl_framework.plugins",
}
_SINGULAR = {"strategies": "strategy", "predictors": "predictor",
             "environments": "environment", "plugins": "plugin"}


class UnknownNameError(LookupError):
    """An unknown strategy / predictor / environment / plugin name."""

    def __str__(self) -> str:  # LookupError would quote the message
        return str(self.args[0])


@lru_cache(maxsize=None)
def _discover(kind: str) -> dict[str, Any]:
    """Load every entry point of one group; returns {name: loaded object}.

    A separate PluginManager per group is used only for discovery: it has no
    hookspecs and its hooks are never called.
    """
    manager = pluggy.PluginManager(f"{PROJECT}.{kind}")
    manager.load_setuptools_entrypoints(GROUPS[kind])
    return dict(sorted(manager.list_name_plugin()))


def names(kind: str) -> list[str]:
    """Registered names of one kind ('strategies', 'predictors', 'environments', 'plugins')."""
    return list(_discover(kind))


def get(kind: str, name: str) -> Any:
    """The registered object (usually a class) for ``name``; a clear error if unknown."""
    found = _discover(kind)
    if name not in found:
        known = ", ".join(found) or "none"
        raise UnknownNameError(f"unknown {_SINGULAR[kind]} '{name}'; known: {known}")
    return found[name]


def refresh() -> None:
    """Forget cached discoveries (after installing a distribution at run time)."""
    _discover.cache_clear()
    import importlib

    importlib.invalidate_caches()
