"""How learnable each environment is, and how much learning one disturbs the others.

Read from a reproduction's finished cells (``scl reproduce --out OUT``): a Vanilla cell's first
task is that environment learned alone from the starting model, and the error matrix after it
holds every environment of the order on its own validation stream. Per environment:

- the **learnability** row: the starting model's error, constant velocity's, and the error after
  learning that environment alone (Vanilla), beside the authors' figures;
- the **interference** matrix: the error on each environment (columns) after learning each one
  alone (rows), under the starting model's row.

Figures are mean ADE (m) over the validation windows of every seed, with a 95 % interval from a
bootstrap over whole tracks within seeds (overlapping windows of one pedestrian are not
independent). Orders that begin with the same environment share that first task (the same data
and seed give the same model), so each (environment, seed) counts once.

::

    python -m scl_framework.experiments.learnability reproduction/ [--json OUT]
"""
from __future__ import annotations

import argparse
import sys
from pathlib import Path
from typing import Sequence

import numpy as np

from scl_framework.core.errors import USER_ERRORS, UserError
from scl_framework.core.json_io import write_json
from scl_framework.experiments.bootstrap import cluster_bootstrap_ci
from scl_framework.experiments.cell import CellResult
from scl_framework.experiments.store import CellStore

AUTHORS = {"square": (0.16, 0.18), "obstacle": (0.14, 0.15), "hall": (0.10, 0.12)}
"""The authors' errors right after learning each environment (their published per-example results), m."""

Groups = list[tuple[np.ndarray, np.ndarray]]


def _groups(cells: Sequence[CellResult], env: str, errors) -> Groups:
    """``(per-window errors, (seed, track) keys)`` of ``env`` in each cell, by ``errors(cell, j)``."""
    out = []
    for cell in cells:
        j = cell.cell.order.index(env)
        values = np.asarray(errors(cell, j), np.float64)
        tracks = cell.val_tracks[j] if cell.val_tracks else np.arange(len(values))
        out.append((values, np.stack([np.full(len(values), cell.cell.seed), tracks], axis=1)))
    return out


def _figure(groups: Groups) -> dict[str, float]:
    values = np.concatenate([g[0] for g in groups])
    low, high = cluster_bootstrap_ci(groups)
    return {"ade": float(values.mean()), "low": low, "high": high, "seeds": len(groups)}


def learnability(cells: Sequence[CellResult]) -> dict:
    """``{"environments": [...], "before": {env: figure}, "cv": {...}, "after": {learned: {env: figure}}}``."""
    first_tasks: dict[tuple[str, int], CellResult] = {}  # (environment learned first, seed) -> a Vanilla cell
    for cell in cells:
        if cell.cell.method == "vanilla":
            first_tasks.setdefault((cell.cell.order[0], cell.cell.seed), cell)
    if not first_tasks:
        raise UserError("no finished Vanilla cell: run `scl reproduce` with the vanilla method first")
    environments = sorted({env for cell in first_tasks.values() for env in cell.cell.order})
    learned = sorted({env for env, _ in first_tasks})

    def per_seed(method_cells, env: str) -> list[CellResult]:
        """One cell per seed whose order holds ``env``."""
        return list({c.cell.seed: c for c in method_cells if env in c.cell.order}.values())

    cv = [c for c in cells if c.cell.method == "cv"]
    out = {"environments": environments,
           "before": {env: _figure(_groups(per_seed(first_tasks.values(), env), env, lambda c, j: c.before_ade[j]))
                      for env in environments},
           "cv": {env: _figure(_groups(per_seed(cv, env), env, lambda c, j: c.after_ade[0][j]))
                  for env in environments if per_seed(cv, env)},
           "after": {}}
    for source in learned:
        runs = [c for (e, _), c in sorted(first_tasks.items()) if e == source]
        out["after"][source] = {env: _figure(_groups(runs, env, lambda c, j: c.after_ade[0][j]))
                                for env in environments if all(env in c.cell.order for c in runs)}
    return out


def _cell(figure: dict[str, float] | None) -> str:
    return "" if figure is None else f"{figure['ade']:.3f} [{figure['low']:.3f}, {figure['high']:.3f}]"


def tables(result: dict) -> str:
    """The two markdown tables."""
    envs = result["environments"]
    lines = ["| environment | starting model | constant velocity | after learning it alone (Vanilla) | the authors' | seeds |",
             "|---|---|---|---|---|---|"]
    for env in envs:
        after = result["after"].get(env, {}).get(env)
        authors = "-".join(f"{a:.2f}" for a in AUTHORS[env]) if env in AUTHORS else ""
        lines.append(f"| {env} | {_cell(result['before'][env])} | {_cell(result['cv'].get(env))} | {_cell(after)} "
                     f"| {authors} | {after['seeds'] if after else ''} |")
    lines += ["", "| after learning \\ error on | " + " | ".join(envs) + " |", "|---" * (len(envs) + 1) + "|",
              "| (the starting model) | " + " | ".join(_cell(result["before"][e]) for e in envs) + " |"]
    for source, row in result["after"].items():
        lines.append(f"| {source} | " + " | ".join(_cell(row.get(e)) for e in envs) + " |")
    return "\n".join(lines) + "\n"


def main(argv: Sequence[str] | None = None) -> int:
    parser = argparse.ArgumentParser(prog="python -m scl_framework.experiments.learnability",
                                     description=__doc__.split("\n")[0])
    parser.add_argument("out", help="a reproduction's output directory (scl reproduce --out)")
    parser.add_argument("--json", metavar="OUT", help="also write the figures here")
    args = parser.parse_args(argv)
    try:
        result = learnability(CellStore.open(Path(args.out) / "cells").finished())
    except USER_ERRORS as exc:
        print(f"error: {exc}", file=sys.stderr)
        return 2
    print(tables(result), end="")
    write_json(args.json, result)
    return 0


if __name__ == "__main__":
    sys.exit(main())
