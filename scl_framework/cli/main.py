"""The ``scl`` command line.

Every sub-command lives in its own module of :mod:`scl_framework.cli.commands`
and exposes ``register(subparsers)``, which adds its parser and sets
``func(args) -> int``. Errors a user can fix (unknown names, missing files,
malformed data) are printed as one line, with a non-zero exit code.
"""
from __future__ import annotations

import argparse
import importlib
import os
import pkgutil
import sys

from scl_framework.cli import commands, options
from scl_framework.core.errors import USER_ERRORS


def build_parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(
        prog="scl", description="Self-supervised continual learning of pedestrian prediction models."
    )
    subparsers = parser.add_subparsers(dest="command", required=True, metavar="COMMAND")
    options.new_plugin_set()  # the command line's plugins: built once, each adds its own flags
    for info in sorted(pkgutil.iter_modules(commands.__path__), key=lambda m: m.name):
        if info.name.startswith("_"):
            continue
        module = importlib.import_module(f"{commands.__name__}.{info.name}")
        module.register(subparsers)
    return parser


def main(argv: list[str] | None = None) -> int:
    os.environ.setdefault("MLFLOW_DISABLE_TELEMETRY", "true")
    try:  # building the parser loads the plugins (their options), which can fail on a broken plugin
        parser = build_parser()
    except USER_ERRORS as exc:
        print(f"scl: error: {exc}", file=sys.stderr)
        return 2
    args = parser.parse_args(argv)
    try:
        return int(args.func(args) or 0)
    except USER_ERRORS as exc:
        print(f"scl {args.command}: error: {exc}", file=sys.stderr)
        return 2
    except KeyboardInterrupt:
        print(f"scl {args.command}: interrupted", file=sys.stderr)
        return 130


if __name__ == "__main__":
    sys.exit(main())
