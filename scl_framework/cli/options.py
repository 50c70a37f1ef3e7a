"""The flags several commands share, and the plugins' own flags (built once per command line).

Light, like every module the parser is built from: nothing here imports torch
(``scl --help`` and ``scl list`` stay fast). :func:`new_plugin_set` (called by
:func:`~scl_framework.cli.main.build_parser`) builds the command line's one
:class:`~scl_framework.learning.plugin_set.PluginSet`; every command that
takes plugin flags adds them with :func:`add_plugin_options`, and gets the set,
configured with exactly the values of each plugin's own flags, from
:func:`command_plugins`.
"""
from __future__ import annotations

import argparse
from typing import Any, Mapping

from scl_framework.core.config import BUDGETS, EVAL_SETS, PRECISIONS

_plugins: Any = None
"""The plugin set of the command line being built (see :func:`new_plugin_set`)."""


def new_plugin_set() -> Any:
    """A fresh plugin set for the command line about to be built: every installed plugin, once."""
    from scl_framework.learning.plugin_set import PluginSet

    global _plugins
    _plugins = PluginSet()
    return _plugins


def add_plugin_options(parser: argparse.ArgumentParser, command: str) -> None:
    """The installed plugins' own flags for ``scl COMMAND`` (``scl_add_options``), in a group of their own.

    The command never reads them: :func:`command_plugins` hands each plugin its own."""
    plugins = _plugins if _plugins is not None else new_plugin_set()
    plugins.add_options(parser.add_argument_group("plugin options"), command)
    parser.set_defaults(plugin_set=plugins)


def command_plugins(args: argparse.Namespace, common: Mapping[str, Any] | None = None) -> Any:
    """The command's plugin set, configured (once) with each plugin's own flags and ``common``
    (:data:`~scl_framework.learning.plugin_set.COMMON`, e.g. ``{"own_progress": True}``)."""
    plugins = args.plugin_set
    if not plugins.configured:
        plugins.configure_from(vars(args), common)
    return plugins


def plugin_options(args: argparse.Namespace) -> dict[str, Any]:
    """The values of the plugins' flags: what a worker process configures its own plugins with."""
    return dict(command_plugins(args).options)


def add_compute_args(parser) -> None:
    """``--device`` and ``--precision``: where and in what precision the model computes."""
    parser.add_argument("--device", help="torch device: cpu, cuda, cuda:N or mps (default cpu)")
    parser.add_argument("--precision", choices=PRECISIONS,
                        help="fp32 (default), or bf16 autocast of the forward passes where the device "
                             "computes bf16 natively (CPUs: AVX-512-BF16 or AMX)")


def add_eval_args(parser) -> None:
    """The evaluation schedule (``TrainConfig.eval_every`` / ``eval_sets``) over the budget's."""
    parser.add_argument("--eval-every", type=int, help="evaluate every N optimiser steps during a task "
                        "(0: only after each task; default: the budget's)")
    parser.add_argument("--eval-sets", choices=EVAL_SETS, help="validation sets evaluated during a task: "
                        "all (default), seen (learned so far and current) or current; after a task, all")


def add_learner_args(parser, seed_help: str = "seed of training (default 0)",
                     predictor_help: str = "predictor name (see `scl list`)") -> None:
    """What learns and how long: ``--predictor``, ``--strategy``, ``--seed``, ``--budget``, ``--config``."""
    parser.add_argument("--predictor", help=predictor_help)
    parser.add_argument("--strategy", help="strategy name or +-joined combination, e.g. si+coreset")
    parser.add_argument("--seed", type=int, help=seed_help)
    parser.add_argument("--budget", choices=sorted(BUDGETS), help="training budget: quick (default, 50 steps per task), paper (250), "
                        "reproduce-quick (a scl reproduce --quick cell: 100 steps on 60 s)")
    parser.add_argument("--config", help="TOML or JSON file with RunConfig fields")


def add_json_arg(parser, what: str = "the run result JSON") -> None:
    parser.add_argument("--json", dest="json_out", help=f"write {what} here")
