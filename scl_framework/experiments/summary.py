"""From cell results to the reproduction's rows and significance tests.

Following the paper, means and standard deviations are over validation
examples; with several seeds the examples of all seeds are pooled (each seed
has its own validation sets). Forgotten error: per example of each earlier
task, its error after the last task minus its error right after that task.
The significance tests compare, per order and environment, the per-example
errors after the last task of the reference method (``scl``) against each
baseline with a two-sided Mann-Whitney U test.
"""
from __future__ import annotations

import math
from collections import defaultdict
from typing import Any, Sequence

import numpy as np
from scipy.stats import mannwhitneyu

from scl_framework.experiments.cell import CellResult
from scl_framework.experiments.grid import REFERENCE_METHOD

METRICS = ("ade", "fde")


def _errors(cell: CellResult, metric: str) -> list[list[np.ndarray]]:
    return cell.after_ade if metric == "ade" else cell.after_fde


def forgotten_examples(cell: CellResult, metric: str) -> np.ndarray:
    """Per-example increase of the error on every earlier task, after the last task."""
    after = _errors(cell, metric)
    last = len(after) - 1
    parts = [after[last][j] - after[j][j] for j in range(last)]
    return np.concatenate(parts) if parts else np.zeros(0)


def seq_end_examples(cell: CellResult, metric: str) -> np.ndarray:
    """Per-example errors on every task after the last task."""
    return np.concatenate(_errors(cell, metric)[-1])


def _mean_std(values: np.ndarray) -> tuple[float, float]:
    if values.size == 0:
        return 0.0, 0.0
    return float(values.mean()), float(values.std())


def group(cells: Sequence[CellResult]) -> dict[tuple[tuple[str, ...], str, int | None], list[CellResult]]:
    """Cells by (order, method, agents), seeds in order."""
    groups: dict[Any, list[CellResult]] = defaultdict(list)
    for cell in sorted(cells, key=lambda c: c.cell.seed):
        groups[(cell.cell.order, cell.cell.method, cell.cell.agents)].append(cell)
    return dict(groups)


def rows(cells: Sequence[CellResult], default_agents: int) -> list[dict[str, Any]]:
    """The rows of the reproduction JSON (docs/cli-contract.md), one per (order, method, agents)."""
    out = []
    for (order, method, agents), members in group(cells).items():
        row: dict[str, Any] = {"order": ",".join(order), "method": method,
                               "agents": default_agents if agents is None else agents}
        for metric in METRICS:
            for name, pick in (("forgotten", forgotten_examples), ("seq_end", seq_end_examples)):
                mean, std = _mean_std(np.concatenate([pick(c, metric) for c in members]))
                row[f"{name}_{metric}"], row[f"{name}_{metric}_std"] = mean, std
        row["seeds"] = len(members)
        row["wall_s"] = sum(c.wall_s for c in members)
        out.append(row)
    return out


def significance(cells: Sequence[CellResult], reference: str = REFERENCE_METHOD) -> list[dict[str, Any]]:
    """Two-sided Mann-Whitney U p-values: ``reference`` against every other method, per order,
    environment and metric, on the pooled per-example errors after the last task."""
    groups = group(cells)
    out = []
    for (order, method, agents), members in groups.items():
        ref = groups.get((order, reference, agents))
        if method == reference or ref is None:
            continue
        labels = members[0].result["tasks"]
        for j, env in enumerate(labels):
            for metric in METRICS:
                a = np.concatenate([_errors(c, metric)[-1][j] for c in ref])
                b = np.concatenate([_errors(c, metric)[-1][j] for c in members])
                p = float(mannwhitneyu(a, b, alternative="two-sided").pvalue) if a.size and b.size else math.nan
                out.append({"order": ",".join(order), "baseline": method, "env": env, "metric": metric,
                            "p": None if math.isnan(p) else p,
                            **({} if agents is None else {"agents": agents})})
    return out
