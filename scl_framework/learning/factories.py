"""Building the objects of a run from names: strategies, plugins, predictors, environments.

A strategy name is one registered strategy or a ``+``-joined combination of
them (``si+coreset``). A registered strategy may itself be a named combination:
its class sets ``composed_of = "ewc+coreset"`` and has no code of its own.
A combination is the set of its parts registered side by side in one plugin
manager: their penalties add (``scl_loss_penalty`` results are summed) and
their rehearsal data join (``scl_train_data`` results are concatenated), so
no combination needs code of its own.
"""
from __future__ import annotations

import inspect
from contextlib import contextmanager
from typing import Any, Iterable, Iterator, Mapping

import pluggy

from scl_framework.learning import hookspecs

from scl_framework.core import registry
from scl_framework.core.errors import UserError


def strategy_parts(name: str) -> list[str]:
    """``"scl+si"`` -> ``["ewc", "coreset", "si"]``: registered parts, aliases expanded, in order."""
    parts: list[str] = []
    for part in (p.strip() for p in name.split("+")):
        if not part:
            raise UserError(f"bad strategy name '{name}': empty part")
        cls = registry.get("strategies", part)
        composed = getattr(cls, "composed_of", None)
        expanded = strategy_parts(composed) if composed else [part]
        parts.extend(p for p in expanded if p not in parts)
    return parts


def build_strategies(name: str, options: Mapping[str, Mapping[str, Any]] | None = None, seed: int = 0
                     ) -> list[Any]:
    """Instantiate every part of ``name``; each gets ``options[part]`` and, if it takes one, ``seed``."""
    options = options or {}
    unknown = sorted(set(options) - set(registry.names("strategies")))
    if unknown:
        raise UserError(f"options given for unknown strategy '{unknown[0]}'; known: "
                        f"{', '.join(registry.names('strategies'))}")
    strategies = []
    for part in strategy_parts(name):
        cls = registry.get("strategies", part)
        part_options = dict(options.get(part, {}))
        if "seed" in inspect.signature(cls).parameters:
            part_options.setdefault("seed", seed)
        strategies.append(registry.construct("strategy", part, cls, part_options))
    return strategies


def build_predictor(name: str, options: Mapping[str, Any] | None = None) -> Any:
    return registry.create("predictors", name, options)


def build_plugins(selected: Iterable[str] | None = None) -> list[Any]:
    """Instances of the installed plugins (all of them, or those named in ``selected``)."""
    names = registry.names("plugins") if selected is None else list(selected)
    plugins = []
    for name in names:
        factory = registry.get("plugins", name)
        plugins.append(factory() if inspect.isclass(factory) else factory)
    return plugins


def plugin_manager(objects: Iterable[Any]) -> pluggy.PluginManager:
    """A plugin manager with every hookspec, and ``objects`` registered in order."""
    manager = pluggy.PluginManager(hookspecs.PROJECT)
    manager.add_hookspecs(hookspecs)
    for obj in objects:
        manager.register(obj)
    return manager


@contextmanager
def tracked_run(hooks, config: dict[str, Any], run_name: str) -> Iterator[dict[str, Any]]:
    """``scl_run_start``, yielding the plugins' merged run info (e.g. ``{"mlflow_run_id": ...}``);
    if the body raises, ``scl_run_failed`` before the exception propagates. The body ends a
    successful run itself with ``scl_run_end(result=...)``."""
    info: dict[str, Any] = {}
    for part in hooks.scl_run_start(config=config, run_name=run_name):
        info.update(part or {})
    try:
        yield info
    except BaseException as error:
        hooks.scl_run_failed(error=error)
        raise
