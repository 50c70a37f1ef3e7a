"""``docs/hooks.md``, generated from the hookspecs' docstrings and the installed built-ins.

The page is the module docstring of :mod:`scl_framework.learning.hookspecs`
(rules, call order, types), then every hook of it in source order, grouped by
the module's ``# --- section ---`` comments, with its signature and docstring,
then which hooks each installed strategy and plugin implements. Nothing on
the page is written by hand, so it cannot drift from the code; a test fails
when the committed page differs from :func:`render`::

    python -m scl_framework.learning.hook_reference            # rewrite docs/hooks.md
    python -m scl_framework.learning.hook_reference --check    # exit 1 if it is stale
"""
from __future__ import annotations

import argparse
import ast
import inspect
import re
import sys
from pathlib import Path

from scl_framework.core.atomic import write_atomic
from scl_framework.core import registry
from scl_framework.learning import hookspecs

PAGE = Path(__file__).resolve().parents[2] / "docs" / "hooks.md"


def markdown(text: str, headings: bool = False) -> str:
    """A docstring as markdown: ````x```` -> ```x```, ``:func:`x``` -> ```x```, ``::`` blocks fenced;
    with ``headings``, a short line of its own ending in ``:`` becomes a ``##`` heading."""
    text = re.sub(r":(?:func|class|mod|data|meth|attr):`~?([^`]+)`", r"`\1`", text)
    text = text.replace("``", "`")
    out: list[str] = []
    fence = False
    lines = text.split("\n")
    for number, line in enumerate(lines):
        alone = (number == 0 or not lines[number - 1].strip()) and (number + 1 == len(lines)
                                                                      or not lines[number + 1].strip())
        if headings and not fence and alone and line.endswith(":") and len(line) < 40:
            out.append(f"## {line.rstrip(':')}")
            if line.endswith("::"):
                out += ["", "```text"]
                fence = True
            continue
        if fence and line.strip() and not line.startswith("    "):
            while out[-1] == "":
                out.pop()
            out += ["```", ""]
            fence = False
        if fence:
            if line.strip() or out[-1] != "```text":
                out.append(line[4:])
            continue
        if line.endswith("::"):
            out += [line[:-1], "", "```text"]
            fence = True
            continue
        out.append(line)
    if fence:
        while out[-1] == "":
            out.pop()
        out.append("```")
    return "\n".join(out)


def _sections() -> list[tuple[str, list[ast.FunctionDef]]]:
    """(section title, hookspec functions) in source order."""
    source = inspect.getsource(hookspecs)
    tree = ast.parse(source)
    titles = {number: match.group(1).strip() for number, line in enumerate(source.split("\n"), 1)
              if (match := re.match(r"# --- (.+?) -+$", line))}
    sections: list[tuple[str, list[ast.FunctionDef]]] = []
    for node in tree.body:
        if not (isinstance(node, ast.FunctionDef) and node.name.startswith(hookspecs.PREFIX)):
            continue
        above = [n for n in titles if n < node.lineno]
        title = titles[max(above)] if above else "hooks"
        if not sections or sections[-1][0] != title:
            sections.append((title, []))
        sections[-1][1].append(node)
    return sections


def _signature(node: ast.FunctionDef) -> str:
    args = ", ".join(a.arg + (f": {ast.unparse(a.annotation)}" if a.annotation else "") for a in node.args.args)
    returns = f" -> {ast.unparse(node.returns)}" if node.returns else ""
    return f"{node.name}({args}){returns}".replace('"', "")


def _implementers() -> list[tuple[str, list[str]]]:
    """(label, hook names) of every built-in strategy and plugin."""
    rows = []
    for kind, label in (("strategies", "strategy"), ("plugins", "plugin")):
        for name in registry.names(kind):
            obj = registry.get(kind, name)
            if not getattr(obj, "__module__", "").startswith("scl_framework."):
                continue  # another distribution's: not this page's
            composed = getattr(obj, "composed_of", None)
            hooks = [f"its parts' (`{composed}`)"] if composed else [
                f"`{attr}`" for attr in dir(obj) if attr.startswith(hookspecs.PREFIX) and callable(getattr(obj, attr))]
            rows.append((f"{label} `{name}`", hooks))
    return rows


def render() -> str:
    """The whole page."""
    lines = ["# Hook reference", "",
             "*Generated from `scl_framework/learning/hookspecs.py` by "
             "`python -m scl_framework.learning.hook_reference`: edit the docstrings there, not this page.*", "",
             markdown(inspect.getdoc(hookspecs), headings=True), ""]
    for title, nodes in _sections():
        lines += [f"## {title[0].upper()}{title[1:]}", ""]
        for node in nodes:
            caller = getattr(hookspecs, node.name)
            first = " (`firstresult`: one answer)" if getattr(caller, "scl_framework_spec", {}).get("firstresult") \
                else ""
            lines += [f"### `{node.name}`{first}", "", "```python", _signature(node), "```", "",
                      markdown(inspect.getdoc(caller) or ""), ""]
    lines += ["## Who implements what (installed built-ins)", "", "| object | hooks |", "|---|---|"]
    lines += [f"| {label} | {', '.join(hooks) or 'none'} |" for label, hooks in _implementers()]
    return "\n".join(lines).rstrip() + "\n"


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description="write docs/hooks.md from the hookspecs")
    parser.add_argument("--check", action="store_true", help="exit 1 if docs/hooks.md is stale")
    args = parser.parse_args(argv)
    page = render()
    if args.check:
        stale = not PAGE.is_file() or PAGE.read_text() != page
        if stale:
            print(f"{PAGE} is stale: run python -m scl_framework.learning.hook_reference", file=sys.stderr)
        return int(stale)
    write_atomic(PAGE, page)
    return 0


if __name__ == "__main__":
    sys.exit(main())
