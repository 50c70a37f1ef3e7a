"""Argument groups and output helpers shared by several sub-commands."""
from __future__ import annotations

import argparse
from typing import Any

from scl_framework.core.json_io import write_json  # noqa: F401  (the commands' one JSON writer)


def add_plugin_options(parser: argparse.ArgumentParser, command: str) -> None:
    """The installed plugins' own flags for ``scl COMMAND`` (``scl_add_options``), in a group of their own.

    The command never reads them: :func:`plugin_options` hands them all to the plugins."""
    from scl_framework.learning import factories

    group = parser.add_argument_group("plugin options")
    factories.plugin_manager(factories.build_plugins()).hook.scl_add_options(parser=group, command=command)


def plugin_options(args: argparse.Namespace) -> dict[str, Any]:
    """The parsed command line as the plugins' options (``scl_configure``)."""
    return {k: v for k, v in vars(args).items() if not callable(v)}


def split_names(text: str | None) -> list[str] | None:
    return None if text is None else [t.strip() for t in text.split(",") if t.strip()]


def format_matrix(labels: list[str], matrix: list[list[float]], title: str) -> str:
    """``matrix[i][j]`` (after task i, on task j) as an aligned text table."""
    width = max(10, *(len(l) + 2 for l in labels))
    head = f"{title:<{width}}" + "".join(f"{l:>{width}}" for l in labels)
    rows = [f"{'after ' + labels[i]:<{width}}" + "".join(f"{v:>{width}.3f}" for v in row)
            for i, row in enumerate(matrix)]
    return "\n".join([head, *rows])


def print_run_summary(result: dict[str, Any], report: list[str], extra: str = "") -> None:
    """The error matrix, forgotten and seq-end errors, and what the plugins report (where the run is)."""
    print(format_matrix(result["tasks"], result["ade"], "ADE (m)"))
    print(f"forgotten ADE {result['forgotten_ade']:+.3f} m   seq-end ADE {result['seq_end_ade']:.3f} m   "
          f"seq-end FDE {result['seq_end_fde']:.3f} m")
    for line in report:
        print(line)
    if extra:
        print(extra)
