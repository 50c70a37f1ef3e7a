"""The plugins of one command: built once, each adds its own flags once and receives their values.

As pytest keeps one plugin manager and one ``Config`` per process, a command
builds one :class:`PluginSet`: the installed plugins (or those named), each
instantiated once. While the parser is built, every plugin adds its flags
(``scl_add_options``) and the set records which flags are whose; once the
command line is parsed, :meth:`PluginSet.configure_from` hands each plugin the
values of its own flags (``scl_configure``), never the rest of the command
line. The set's one plugin manager is the command's: every session of the command joins its own
objects (strategies, a driver's recorders) to it for the session's time (:meth:`PluginSet.join`,
:meth:`PluginSet.leave`), so that the plugins that added the flags are the ones that run. A caller of
the Python API passes a plain options dict instead (:meth:`PluginSet.configure`):
every plugin sees all of it.

Options every plugin may read, whoever added them, are listed in
:data:`COMMON`.
"""
from __future__ import annotations

from typing import Any, Iterable, Mapping

from scl_framework.learning import factories

COMMON = {"own_progress": "the caller draws its own progress (an epoch bar, a grid of cells): plugins that draw "
                          "progress stay quiet"}
"""Options the framework itself may pass to every plugin, and what they mean."""


class PluginSet:
    """Plugin objects (default: one of every installed plugin), their flags and their configuration."""

    def __init__(self, plugins: Iterable[Any] | None = None, names: Iterable[str] | None = None) -> None:
        self.plugins = list(plugins) if plugins is not None else factories.build_plugins(names)
        self.flags: dict[int, list[str]] = {id(plugin): [] for plugin in self.plugins}
        """The ``argparse`` destinations each plugin added, by ``id`` of the plugin."""
        self.options: dict[str, Any] = {}
        """The values the plugins were configured with: what a worker process configures its own with."""
        self.configured = False
        self._manager = factories.plugin_manager(self.plugins)

    @classmethod
    def given(cls, plugins: "PluginSet | None", names: Iterable[str] | None = None,
              options: Mapping[str, Any] | None = None) -> "PluginSet":
        """``plugins`` (a command's), or a set of the plugins ``names`` names (None: every installed
        one); configured, with ``options`` where it was not yet."""
        plugins = plugins if plugins is not None else cls(names=names)
        if not plugins.configured:
            plugins.configure(options)
        return plugins

    @property
    def hooks(self) -> Any:
        """The hooks of the plugins and of every object joined to them."""
        return self._manager.hook

    def join(self, objects: Iterable[Any]) -> Any:
        """Register ``objects`` after the plugins (their hooks checked), configured with the plugins'
        options (:attr:`options`); returns :attr:`hooks`. :meth:`leave` unregisters them."""
        objects = list(objects)
        for obj in objects:
            self._manager.register_checked(obj)
        self._manager.check()
        if objects:
            others = [p for p in self._manager.get_plugins() if not any(p is o for o in objects)]
            self._manager.subset_hook_caller("scl_configure", remove_plugins=others)(options=dict(self.options))
        return self.hooks

    def leave(self, objects: Iterable[Any]) -> None:
        """Unregister ``objects`` joined with :meth:`join` (those still registered)."""
        for obj in objects:
            if self._manager.is_registered(obj):
                self._manager.unregister(obj)

    def add_options(self, parser: Any, command: str) -> None:
        """Every plugin's flags for ``scl COMMAND`` on ``parser`` (an argument group), recorded per plugin."""
        for plugin in self.plugins:
            before = {id(action) for action in parser._group_actions}
            self._only(plugin, "scl_add_options")(parser=parser, command=command)
            added = [a.dest for a in parser._group_actions if id(a) not in before]
            self.flags[id(plugin)].extend(d for d in added if d not in self.flags[id(plugin)])

    def configure_from(self, values: Mapping[str, Any], common: Mapping[str, Any] | None = None) -> None:
        """``scl_configure`` with the parsed command line ``values``: each plugin gets its own flags'
        values and ``common`` (:data:`COMMON`)."""
        common = dict(common or {})
        self._check(common)
        for plugin in self.plugins:
            own = {dest: values[dest] for dest in self.flags[id(plugin)] if dest in values}
            self.options.update(own)
            self._only(plugin, "scl_configure")(options={**own, **common})
        self.options.update(common)
        self.configured = True

    def configure(self, options: Mapping[str, Any] | None = None) -> None:
        """``scl_configure`` with ``options`` for every plugin (the Python API; a worker process)."""
        self.options = dict(options or {})
        self._manager.hook.scl_configure(options=dict(self.options))
        self.configured = True

    def _only(self, plugin: Any, hook: str):
        """The hook ``hook`` of ``plugin`` alone."""
        others = [p for p in self.plugins if p is not plugin]
        return self._manager.subset_hook_caller(hook, remove_plugins=others)

    @staticmethod
    def _check(common: Mapping[str, Any]) -> None:
        unknown = sorted(set(common) - set(COMMON))
        if unknown:
            raise ValueError(f"not a common plugin option: {unknown[0]} (known: {', '.join(COMMON)})")
