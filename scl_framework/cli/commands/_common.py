"""Output and argument helpers shared by several sub-commands (their shared flags: :mod:`scl_framework.cli.options`).

Everything here is light: the command modules import it while the parser is
built, which must not import torch (``scl --help`` and ``scl list`` stay
fast), and :func:`announce` prints a command's first line before its work begins.
"""
from __future__ import annotations

import argparse
from typing import Any

from scl_framework.cli.options import add_plugin_options, plugin_options  # noqa: F401  (where commands found them)
from scl_framework.core.json_io import write_json  # noqa: F401  (the commands' one JSON writer)

EVAL_STRIDE = 5
"""Steps between two evaluated windows of a pedestrian (``scl evaluate --stride``, ``scl pretrain``'s test)."""


def announce(args: argparse.Namespace, config: Any = None) -> str:
    """Print the command's first line at once (stdout, flushed), before the slow imports and work.

    With a :class:`~scl_framework.core.config.RunConfig` (``scl run``, ``scl stream``)::

        scl run: lstm_grid / scl on square,obstacle,hall, budget quick (50 steps per task), seed 0, cpu

    without one, from the arguments of ``scl reproduce`` / ``scl demo``::

        scl demo: quick reproduction, 8 methods x 4 orders x 2 seeds = 64 cells, local backend, out demo/

    Returns the line."""
    command = f"scl {getattr(args, 'command', None) or 'run'}"
    if config is not None:
        precision = getattr(config, "precision", "fp32")
        what = (f"{config.predictor} / {config.strategy} on {','.join(config.tasks)}, budget {config.budget} "
                f"({config.train.steps} steps per task), seed {config.seed}, {config.device}"
                + ("" if precision in (None, "fp32") else f" {precision}"))
    elif getattr(args, "report_only", False):
        what = f"report on the finished cells in {args.out}/cells"
    else:
        from scl_framework.experiments.grid import METHODS, ORDERS

        methods = split_methods(getattr(args, "methods", None)) or list(METHODS)
        study = getattr(args, "tasks_file", None)
        orders = [o for o in args.orders.split(";") if o.strip()] if getattr(args, "orders", None) else \
            (None if study else ORDERS)  # None: the study file's, counted once it is read
        seeds = args.seeds if getattr(args, "seeds", None) is not None else (2 if args.quick else 5)
        predictors = split_names(getattr(args, "predictors", None)) or []
        learned = len(predictors) if len(predictors) > 1 else 1
        extra = f", {args.agents} agents" if getattr(args, "agents", None) else ""
        extra += f", {args.device}" if getattr(args, "device", None) else ""
        grid = f"{len(methods)} methods" + (f" x {learned} predictors" if learned > 1 else "")
        if orders is None:
            grid += f" x the orders of {study} x {seeds} seeds"
        else:
            cells = sum(learned if m != "cv" else 1 for m in methods) * len(orders) * seeds
            grid += f" x {len(orders)} orders x {seeds} seeds = {cells} cells" + (f", study {study}" if study else "")
        what = (f"{'quick' if args.quick else 'paper'} reproduction, {grid}{extra}, {args.backend} backend, "
                f"out {args.out}/")
    line = f"{command}: {what}"
    print(line, flush=True)
    return line


def split_names(text: str | None) -> list[str] | None:
    return None if text is None else [t.strip() for t in text.split(",") if t.strip()]


def split_methods(text: str | None) -> list[str] | None:
    """``"vanilla,lwf[lam=10,x=1]"`` -> ``["vanilla", "lwf[lam=10,x=1]"]``: commas inside brackets stay."""
    from scl_framework.core.method_spec import split_top

    return None if text is None else split_top(text)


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
    for line in validation_lines(result):
        print(line)
    from scl_framework.core.checkpoint_io import dead_share_warning

    warning = dead_share_warning(result.get("dead_share", 0.0))  # the shrink figure stays a result key only
    if warning:
        print(warning)
    for line in report:
        print(line)
    if extra:
        print(extra)


def validation_lines(result: dict[str, Any]) -> list[str]:
    """The validation windows and tracks per task, and a one-line warning where a set is small
    (``small_validation``: fewer than 30 tracks or 100 windows, so its mean error is noise) for a
    reason the user can change: a recorded set, or a simulated one of fewer than 100 windows. A
    simulated set of 100 windows is not warned about for its tracks: a simulated environment has the
    crowd it has (the paper's square: six pedestrians, 6 tracks in its 100 windows, the paper's L_v), so
    every default run would print the warning."""
    from scl_framework.pipeline.examples import SMALL_WINDOWS

    if "n_val_tracks" not in result:
        return []
    sizes = [f"{label} {n} windows / {tracks} tracks"
             for label, n, tracks in zip(result["tasks"], result["n_val"], result["n_val_tracks"])]
    lines = [f"validation: {', '.join(sizes)}"]
    sources = result.get("environments") or {}
    small = [label for label, flag, n in zip(result["tasks"], result.get("small_validation", []), result["n_val"])
             if flag and (n < SMALL_WINDOWS or not _simulated(sources.get(label)))]
    if small:
        lines.append(f"warning: small validation set for {', '.join(small)} (fewer than 30 tracks or 100 windows):"
                     " its mean errors are noisy (more pedestrians or a longer held-out stream would help)")
    return lines


def _simulated(source: Any) -> bool:
    """Whether a run result's ``environments`` entry is a simulated environment (``{"env": NAME, ...}``)."""
    return isinstance(source, dict) and "env" in source


def parse_scales(text: str) -> tuple[float, ...]:
    """``--scales 0.9,1.1``: the factors, checked (one-line error)."""
    from scl_framework.core.errors import UserError

    try:
        factors = tuple(float(x) for x in split_names(text))
    except ValueError:
        raise UserError(f"--scales: expected comma-separated numbers, got '{text}'") from None
    if any(not 0 < f < 10 for f in factors):
        raise UserError(f"--scales: factors must be between 0 and 10, got '{text}'")
    return factors


def parse_options(pairs: list[str]) -> tuple[tuple[str, object], ...]:
    """``--option NAME=VALUE`` pairs: VALUE as JSON, a bare word as a string."""
    import json

    from scl_framework.core.errors import UserError

    out = []
    for pair in pairs:
        name, sep, value = pair.partition("=")
        if not sep or not name.strip():
            raise UserError(f"--option: expected NAME=VALUE, got '{pair}'")
        try:
            out.append((name.strip(), json.loads(value)))
        except json.JSONDecodeError:
            out.append((name.strip(), value))  # a bare word: a string
    return tuple(out)
