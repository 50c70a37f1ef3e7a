"""Name -> factory registries, filled from entry points.

Built-ins register in this project's ``pyproject.toml`` exactly as a third-party
package registers its own, under the groups below; discovery uses pluggy's
``load_setuptools_entrypoints``. The core never imports a built-in by name.

:func:`names` reads the entry points' names from the installed distributions'
metadata and imports nothing (``scl list`` and building the command line stay
fast); :func:`get` loads the group's objects on first use.
"""
from __future__ import annotations

import dataclasses
import importlib.metadata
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
    "detectors": "scl_framework.detectors",
}
_SINGULAR = {"strategies": "strategy", "predictors": "predictor",
             "environments": "environment", "plugins": "plugin",
            "detectors": "boundary detector"}


@lru_cache(maxsize=None)
def _discover(kind: str) -> dict[str, Any]:
    """Load every entry point of one group; returns {name: loaded object}.

    A separate PluginManager per group is used only for discovery: it has no
    hookspecs and its hooks are never called.
    """
    manager = pluggy.PluginManager(f"{PROJECT}.{kind}")
    manager.load_setuptools_entrypoints(GROUPS[kind])
    return dict(sorted(manager.list_name_plugin()))


@lru_cache(maxsize=None)
def _entry_point_names() -> dict[str, tuple[str, ...]]:
    """{kind: sorted entry-point names}, from the distributions' metadata alone (nothing imported).

    Every distribution is read, as ``load_setuptools_entrypoints`` reads them; a name registered
    twice is listed once (the loaded registry keeps the first)."""
    found: dict[str, set[str]] = {kind: set() for kind in GROUPS}
    kinds = {group: kind for kind, group in GROUPS.items()}
    for dist in importlib.metadata.distributions():
        for ep in dist.entry_points:
            if ep.group in kinds:
                found[kinds[ep.group]].add(ep.name)
    return {kind: tuple(sorted(names)) for kind, names in found.items()}


@lru_cache(maxsize=None)
def entry_points(kind: str) -> dict[str, str]:
    """``{name: "module:attribute"}`` of one group, from the metadata alone (nothing imported; the
    first registration of a name wins, as in :func:`get`)."""
    found: dict[str, str] = {}
    for dist in importlib.metadata.distributions():
        for ep in dist.entry_points:
            if ep.group == GROUPS[kind]:
                found.setdefault(ep.name, ep.value)
    return dict(sorted(found.items()))


def names(kind: str) -> list[str]:
    """Registered names of one kind ('strategies', 'predictors', 'environments', 'plugins'), sorted.

    Read from the entry points' metadata: no registered object is imported."""
    return list(_entry_point_names()[kind])


def get(kind: str, name: str) -> Any:
    """The registered object (usually a class) for ``name``; a clear error if unknown."""
    found = _discover(kind)
    if name not in found:
        known = ", ".join(found) or "none"
        raise UnknownNameError(f"unknown {_SINGULAR[kind]} '{name}'; known: {known}")
    return found[name]


def options_type(factory: Any) -> type | None:
    """The frozen dataclass a class with many options takes them as (its constructor's one parameter,
    defaulting to an instance), or None: the options are the constructor's keyword arguments."""
    parameters = list(inspect.signature(factory).parameters.values())
    if len(parameters) == 1 and dataclasses.is_dataclass(parameters[0].default):
        return type(parameters[0].default)
    return None


def parameters(factory: Any) -> Mapping[str, inspect.Parameter]:
    """What ``factory`` is told by name: its options dataclass's fields, else its own parameters."""
    return inspect.signature(options_type(factory) or factory).parameters


def construct(kind: str, name: str, factory: Any, options: Mapping[str, Any]) -> Any:
    """``factory(**options)`` (``factory(Options(**options))``: :func:`options_type`), or a one-line
    error naming the object if the options do not fit."""
    grouped = options_type(factory)
    try:
        signature = inspect.signature(grouped or factory)
        signature.bind(**options)
    except TypeError as exc:
        valid = [n for n, p in signature.parameters.items()
                 if p.kind not in (p.VAR_POSITIONAL, p.VAR_KEYWORD) and not (kind == "strategy" and n == "seed")]
        raise UserError(f"bad options for {kind} '{name}': {exc}; its options: {', '.join(valid) or 'none'}") from None
    return factory(grouped(**options)) if grouped else factory(**options)


def create(kind: str, name: str, options: Mapping[str, Any] | None = None) -> Any:
    """The registered ``name`` of ``kind`` built with ``options`` (clear errors for a bad name or option)."""
    return construct(_SINGULAR[kind], name, get(kind, name), dict(options or {}))
