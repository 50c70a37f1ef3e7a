"""Building the objects of a run from names: strategies, plugins, predictors, environments.

A strategy name is one registered strategy or a ``+``-joined combination of
them (``si+coreset``). A registered strategy may itself be a named combination:
its class sets ``composed_of = "ewc+coreset"`` and has no code of its own.
A combination is the set of its parts registered side by side in one plugin
manager: their penalties add (``scl_loss_penalty`` results are summed) and
their rehearsal data join (``scl_train_data`` results are concatenated), so
no combination needs code of its own.

Every strategy satisfies :class:`~scl_framework.learning.strategy.Strategy`
(``state_dict`` / ``load_state_dict``, for checkpoints). In the plugin manager
of :func:`plugin_manager`, every method whose name starts with ``scl_`` is a
hook implementation, marked with ``@hookimpl`` or not (as ``pytest_`` methods
are for pytest); one whose name is no hook, or that asks for an argument its
hook does not have, is a :class:`~scl_framework.core.errors.UserError` naming the
plugin and the hook, before anything runs: a misspelled hook is never silently
dead.
"""
from __future__ import annotations

import difflib
import inspect
import types
from typing import Any, Iterable, Iterator, Mapping

import pluggy

from scl_framework.core import registry
from scl_framework.core.errors import UserError
from scl_framework.core.method_spec import parse_method
from scl_framework.learning import hookspecs
from scl_framework.learning.strategy import Strategy

HOOKS_DOC = "docs/hooks.md"


def strategy_parts(name: str) -> list[str]:
    """``"scl+si"`` -> ``["ewc", "coreset", "si"]``: registered parts, aliases expanded, in order
    (options written with the name, ``lwf[lam=10]``, are left out: :func:`strategy_options_of`)."""
    name = parse_method(name).strategy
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
    """Instantiate every part of ``name``; each gets ``options[part]`` (updated by the options written
    with the name, ``lwf[lam=10]``) and, if it takes one, ``seed``."""
    options = strategy_options_of(name, options)
    unknown = sorted(set(options) - set(registry.names("strategies")))
    if unknown:
        raise UserError(f"options given for unknown strategy '{unknown[0]}'; known: "
                        f"{', '.join(registry.names('strategies'))}")
    strategies = []
    for part in strategy_parts(name):
        cls = registry.get("strategies", part)
        part_options = dict(options.get(part, {}))
        if "seed" in registry.parameters(cls):
            part_options.setdefault("seed", seed)
        strategy = registry.construct("strategy", part, cls, part_options)
        if not isinstance(strategy, Strategy):
            missing = [m for m in ("state_dict", "load_state_dict") if not callable(getattr(strategy, m, None))]
            raise UserError(f"strategy '{part}' ({plugin_label(strategy)}) is not a Strategy: it has no "
                            f"{' and no '.join(f'{m}()' for m in missing)} (what a checkpoint keeps of it; "
                            "see scl_framework.learning.strategy)")
        strategies.append(strategy)
    return strategies


def strategy_options_of(name: str, options: Mapping[str, Mapping[str, Any]] | None = None
                        ) -> dict[str, dict[str, Any]]:
    """``options`` (per part) updated by the options written with ``name`` (``scl[ewc.lam=500]``)."""
    merged = {part: dict(values) for part, values in (options or {}).items()}
    written = parse_method(name)
    for part, values in written.for_parts(strategy_parts(name)).items():
        merged.setdefault(part, {}).update(values)
    return merged


def effective_options(name: str, options: Mapping[str, Mapping[str, Any]] | None = None
                      ) -> dict[str, dict[str, Any]]:
    """Every option of every part of ``name`` that runs, defaults included: what a record keeps."""
    from scl_framework.learning.strategy_options import own_options

    given = strategy_options_of(name, options)
    return {part: {**own_options(registry.get("strategies", part)), **given.get(part, {})}
            for part in strategy_parts(name)}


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


def plugin_label(plugin: Any) -> str:
    """How errors name a plugin: its class (a module or a class: its own name)."""
    if inspect.ismodule(plugin) or inspect.isclass(plugin):
        return plugin.__name__
    return type(plugin).__name__


def _hookable(plugin: Any, name: str) -> bool | None:
    """Whether attribute ``name`` of ``plugin`` is a function pluggy can call as a hook.

    True for functions and methods (static, class or bound), None where the attribute is
    not callable (a constant, a property: not meant as a hook), False for another callable.
    Looked up statically, as pluggy does: no property or ``__getattr__`` is run."""
    value = None
    if not (inspect.isclass(plugin) or inspect.ismodule(plugin)):
        value = getattr(plugin, "__dict__", {}).get(name)
    if value is None:
        value = inspect.getattr_static(plugin, name, None)
    if isinstance(value, (types.FunctionType, types.MethodType, staticmethod, classmethod)):
        return True
    return False if callable(value) else None


_IMPL_DEFAULTS = dict(tryfirst=False, trylast=False, wrapper=False, hookwrapper=False, optionalhook=False,
                      specname=None)
"""What ``@hookimpl`` with no options means (pluggy fills these in at registration)."""


class HookManager(pluggy.PluginManager):
    """A plugin manager for which every ``scl_*`` method is a hook implementation, marked or not."""

    def parse_hookimpl_opts(self, plugin: Any, name: str):
        opts = super().parse_hookimpl_opts(plugin, name)
        if opts is not None or not name.startswith(hookspecs.PREFIX):
            return opts
        hookable = _hookable(plugin, name)
        if hookable is False:
            raise UserError(f"plugin {plugin_label(plugin)}: '{name}' is not a method; a hook "
                            f"implementation is a method or a function (hooks are listed in {HOOKS_DOC})")
        return {} if hookable else None  # unmarked: the marker's defaults

    def hook_implementations(self, plugin: Any) -> Iterator[tuple[str, pluggy.HookImpl]]:
        """(hook name, implementation) of every hook method of ``plugin`` (registered or not)."""
        for attr in dir(plugin):
            opts = self.parse_hookimpl_opts(plugin, attr)
            if opts is not None:
                opts = {**_IMPL_DEFAULTS, **opts}
                yield opts["specname"] or attr, pluggy.HookImpl(plugin, "", getattr(plugin, attr), opts)

    def register_checked(self, plugin: Any) -> None:
        """``register``, with a one-line :class:`UserError` for a hook that does not fit its spec."""
        try:
            self.register(plugin)
        except pluggy.PluginValidationError as error:
            raise UserError(self._explain(plugin, error)) from None

    def check(self) -> None:
        """``check_pending``, with a one-line :class:`UserError` for a hook that has no spec."""
        try:
            self.check_pending()
        except pluggy.PluginValidationError as error:
            raise UserError(self._explain(error.plugin, error)) from None

    def _explain(self, plugin: Any, error: pluggy.PluginValidationError) -> str:
        label = f"plugin {plugin_label(plugin)}"
        for name, impl in self.hook_implementations(plugin):
            caller = getattr(self.hook, name, None)
            if caller is None or not caller.has_spec():
                if impl.optionalhook:
                    continue
                close = difflib.get_close_matches(name, self._spec_names(), n=1)
                hint = f"; did you mean '{close[0]}'?" if close else ""
                return f"{label}: unknown hook '{name}' (hooks are listed in {HOOKS_DOC}){hint}"
            spec = caller.spec
            extra = [a for a in impl.argnames if a not in (*spec.argnames, *spec.kwargnames)]
            if extra:
                return (f"{label}: hook '{name}' has no argument '{extra[0]}' (its arguments: "
                        f"{', '.join(spec.argnames) or 'none'}; see {HOOKS_DOC})")
        first_line = str(error).strip().splitlines()[0] if str(error).strip() else type(error).__name__
        return f"{label}: {first_line}"

    def _spec_names(self) -> list[str]:
        return [name for name, caller in vars(self.hook).items()
                if not name.startswith("_") and caller.has_spec()]


def plugin_manager(objects: Iterable[Any]) -> HookManager:
    """A plugin manager with every hookspec, and ``objects`` registered in order.

    Raises a one-line :class:`UserError` naming the plugin and the hook for a method ``scl_*``
    that is no hook, or that asks for an argument its hook does not have."""
    manager = HookManager(hookspecs.PROJECT)
    manager.add_hookspecs(hookspecs)
    for obj in objects:
        manager.register_checked(obj)
    manager.check()
    return manager

