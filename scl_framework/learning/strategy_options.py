"""What a strategy can be told: its options with their defaults and its one-line summary.

A strategy's options are its constructor's keyword arguments (``seed`` is the
run's, not an option). A named combination (``composed_of = "ewc+coreset"``) has
the options of its parts, named ``part.option`` (``scl``: ``ewc.lam``,
``coreset.size``, ...), as ``NAME[part.option=value]`` sets them. ``scl list``
shows them; an option a strategy does not have is an error that lists the valid ones.

:func:`describe` reads them from each strategy's source (its class's ``__init__``
and docstring, with :mod:`ast`), so that ``scl list`` imports no strategy and no
torch; a class whose constructor it cannot read that way (inherited, or with a
default that is no literal) is imported and inspected instead.
"""
from __future__ import annotations

import ast
import importlib
import importlib.util
import inspect
from typing import Any

from scl_framework.core import registry

RUN_ARGUMENTS = ("seed",)
"""Constructor arguments the run fills in: not options a user sets."""


def own_options(factory: Any) -> dict[str, Any]:
    """``{option: default}`` of a strategy class (None where an option has no default)."""
    options = {}
    for name, parameter in registry.parameters(factory).items():
        if name in RUN_ARGUMENTS or parameter.kind in (parameter.VAR_POSITIONAL, parameter.VAR_KEYWORD):
            continue
        options[name] = None if parameter.default is parameter.empty else parameter.default
    return options


def summary(factory: Any) -> str:
    """The first line of the class's docstring."""
    doc = (inspect.getdoc(factory) or "").strip()
    return doc.splitlines()[0] if doc else ""


def _from_source(target: str) -> dict[str, Any] | None:
    """``{"options", "summary", "composed_of"}`` of the class ``module:Class`` read from its source,
    or None where the source does not say (no ``__init__`` and bases other than ``object``, ...)."""
    module, _, attribute = target.partition(":")
    try:
        spec = importlib.util.find_spec(module)
        tree = ast.parse(open(spec.origin, encoding="utf-8").read()) if spec and spec.origin else None
    except (ImportError, OSError, SyntaxError, ValueError):
        return None
    found = [n for n in (tree.body if tree else []) if isinstance(n, ast.ClassDef) and n.name == attribute]
    if not found:
        return None
    cls = found[0]
    doc = (ast.get_docstring(cls) or "").strip()
    composed = None
    init = None
    for node in cls.body:
        if isinstance(node, ast.FunctionDef) and node.name == "__init__":
            init = node
        if isinstance(node, ast.Assign) and any(isinstance(t, ast.Name) and t.id == "composed_of" for t in node.targets):
            composed = ast.literal_eval(node.value)
    if init is None and (cls.bases or cls.keywords) and composed is None:
        return None
    options: dict[str, Any] = {}
    if init is not None:
        arguments = init.args
        positional = arguments.posonlyargs + arguments.args
        defaults = [None] * (len(positional) - len(arguments.defaults)) + list(arguments.defaults)
        pairs = list(zip(positional, defaults))[1:] + list(zip(arguments.kwonlyargs, arguments.kw_defaults))
        try:
            options = {a.arg: (None if d is None else ast.literal_eval(d)) for a, d in pairs
                       if a.arg not in RUN_ARGUMENTS}
        except ValueError:
            return None
    return {"options": options, "summary": doc.splitlines()[0] if doc else "", "composed_of": composed}


def _read(name: str) -> dict[str, Any]:
    read = _from_source(registry.entry_points("strategies").get(name, ""))
    if read is None:
        factory = registry.get("strategies", name)
        read = {"options": own_options(factory), "summary": summary(factory),
                "composed_of": getattr(factory, "composed_of", None)}
    return read


def options_of(name: str) -> dict[str, Any]:
    """``{option: default}`` of a registered strategy; a combination's as ``part.option``."""
    read = _read(name)
    if not read["composed_of"]:
        return read["options"]
    return {f"{part.strip()}.{option}": default for part in read["composed_of"].split("+")
            for option, default in options_of(part.strip()).items()}


def describe() -> dict[str, dict[str, Any]]:
    """``{name: {"options": {option: default}, "summary": line}}`` of every registered strategy."""
    return {name: {"options": options_of(name), "summary": _read(name)["summary"]}
            for name in registry.names("strategies")}
