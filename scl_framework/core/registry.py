"""Name -> factory registries, filled from entry points.

Built-ins register in this project's ``pyproject.toml`` exactly as a third-party
package registers its own, under the groups below; discovery uses pluggy's
``load_setuptools_entrypoints``. The core never imports a built-in by name.
"""
from __future__ import annotations

import inspect
from functools import lru_cache
from typing import Any, Mapping

import pluggy

from scl_framework.core.errors import UnknownNameError, UserError

PROJECT = "scl_framework"
GROUPS = {
    "strategies": "scl_framework.strategies",
    "predictors": "scl_framework.predictors",
    "environments": "scl_framework.environments",
    "plugins": "scl_framework.plugins",
}
_SINGULAR = {"strategies": "strategy", "predictors": "predictor",
             "environments": "environment", "plugins": "plugin"}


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


def construct(kind: str, name: str, factory: Any, options: Mapping[str, Any]) -> Any:
    """``factory(**options)``, or a one-line error naming the object if the options do not fit."""
    try:
        inspect.signature(factory).bind(**options)
    except TypeError as exc:
        raise UserError(f"bad options for {kind} '{name}': {exc}") from None
    return factory(**options)


def create(kind: str, name: str, options: Mapping[str, Any] | None = None) -> Any:
    """The registered ``name`` of ``kind`` built with ``options`` (clear errors for a bad name or option)."""
    return construct(_SINGULAR[kind], name, get(kind, name), dict(options or {}))


def refresh() -> None:
    """Forget cached discoveries (after installing a distribution at run time)."""
    _discover.cache_clear()
    import importlib

    importlib.invalidate_caches()
