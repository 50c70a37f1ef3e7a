"""Methods with options: ``NAME[key=value,...]``, as ``--methods``, ``--strategy`` and study files take them.

``lwf[lam=10]`` is strategy ``lwf`` with option ``lam = 10``; ``scl[ewc.lam=500]``
sets option ``lam`` of the part ``ewc`` of the combination ``scl``; a key
without a part names an option of the strategy itself (a single strategy) and,
for a combination, needs its part (``derpp+ewc[derpp.alpha=0.2,ewc.lam=10]``).
Values are read as JSON where they parse (``10``, ``0.3``, ``true``, ``null``,
``"x"``) and as text otherwise (``mode=online``). The method is named as written
everywhere a result is shown (tables, tags, ``scl compare``).
"""
from __future__ import annotations

import json
import re
from dataclasses import dataclass, field
from typing import Any

from scl_framework.core.errors import UserError

_FORM = re.compile(r"^\s*([^\[\]]+?)\s*(?:\[(.*)\])?\s*$", re.S)


@dataclass(frozen=True)
class MethodSpec:
    """A method as written, its strategy name and its options per part."""

    text: str
    strategy: str
    options: dict[str, dict[str, Any]] = field(default_factory=dict)
    """``{part: {option: value}}``; a key without a part is under ``""`` until :meth:`for_parts`."""

    def for_parts(self, parts: list[str]) -> dict[str, dict[str, Any]]:
        """The options keyed by part: unqualified keys go to the one part a single strategy has."""
        out = {part: dict(values) for part, values in self.options.items() if part}
        if self.options.get(""):
            if len(parts) != 1:
                raise UserError(f"method '{self.text}': name the part of each option "
                                f"({', '.join(f'{p}.OPTION' for p in parts)})")
            out.setdefault(parts[0], {}).update(self.options[""])
        unknown = sorted(set(out) - set(parts))
        if unknown:
            raise UserError(f"method '{self.text}': '{unknown[0]}' is not a part of {self.strategy} "
                            f"(its parts: {', '.join(parts)})")
        return out


def parse_value(text: str) -> Any:
    try:
        return json.loads(text)
    except json.JSONDecodeError:
        return text


def parse_method(text: str) -> MethodSpec:
    """``"lwf[lam=10]"`` -> ``MethodSpec("lwf[lam=10]", "lwf", {"": {"lam": 10}})``."""
    match = _FORM.match(text)
    if not match or "[" in match.group(1) or "]" in match.group(1):
        raise UserError(f"bad method '{text}': write NAME or NAME[key=value,...]")
    name, inside = match.group(1).strip(), match.group(2)
    options: dict[str, dict[str, Any]] = {}
    for item in split_top(inside or ""):
        key, equals, value = item.partition("=")
        key = key.strip()
        if not equals or not key:
            raise UserError(f"bad method '{text}': option '{item.strip()}' is not key=value")
        part, _, option = key.rpartition(".")
        options.setdefault(part, {})[option] = parse_value(value.strip())
    return MethodSpec(text.strip(), name, options)


def split_top(text: str, separator: str = ",") -> list[str]:
    """``text`` split at ``separator`` outside brackets, items stripped, empty ones left out."""
    items, depth, current = [], 0, []
    for char in text:
        depth += (char == "[") - (char == "]")
        if char == separator and depth == 0:
            items.append("".join(current))
            current = []
        else:
            current.append(char)
    items.append("".join(current))
    return [item.strip() for item in items if item.strip()]
