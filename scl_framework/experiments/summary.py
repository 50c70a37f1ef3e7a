"""From cell results to the reproduction's rows and significance tests.

Following the paper, means and standard deviations are over validation
examples; with several seeds the examples of all seeds are pooled (each seed
has its own validation sets). Forgotten error: per example of each earlier
task, its error after the last task minus its error right after that task.
Every figure also gets a 95 % confidence interval (``_ci``) from a bootstrap
over whole tracks and seeds (:mod:`scl_framework.experiments.bootstrap`): a
track is one pedestrian on one task's validation set of one seed (of every
seed, for a recorded environment, whose data the seeds share). The
significance tests compare, per order and environment, the errors after the
last task of the reference method (``scl``) against each baseline of the same
predictor: Mann-Whitney U on windows (the paper's) and a paired Wilcoxon test
on per-track means with Holm's correction (the one to read;
:mod:`scl_framework.experiments.significance`).
"""
from __future__ import annotations

from collections import defaultdict
from typing import Any, Sequence

import numpy as np

from scl_framework.experiments.bootstrap import cluster_bootstrap_ci
from scl_framework.experiments.cell import CellResult
from scl_framework.experiments.grid import REFERENCE_METHOD
from scl_framework.experiments.significance import holm, mann_whitney, paired_tracks

METRICS = ("ade", "fde")

GroupKey = tuple[tuple[str, ...], str, "int | None", str | None]
"""(order, method, agents, predictor) of a row; predictor None on a single-predictor grid."""


def _errors(cell: CellResult, metric: str) -> list[list[np.ndarray]]:
    return cell.after_ade if metric == "ade" else cell.after_fde


def task_tracks(cell: CellResult, task: int) -> np.ndarray:
    """[n, 3] track keys (seed, task, track id) of task ``task``'s validation windows: the seed is -1 where
    the task's data is the same for every seed (recorded), so one pedestrian is one track across seeds;
    without stored track ids every window is its own track."""
    n = len(cell.after_ade[-1][task]) if cell.after_ade else 0
    ids = cell.val_tracks[task] if len(cell.val_tracks) > task and len(cell.val_tracks[task]) == n else \
        -1 - np.arange(n)
    shared = len(cell.shared_tasks) > task and cell.shared_tasks[task]
    return np.stack([np.full(n, -1 if shared else cell.cell.seed, np.int64), np.full(n, task, np.int64),
                     np.asarray(ids, np.int64)], 1)


def forgotten_examples(cell: CellResult, metric: str) -> np.ndarray:
    """Per-example increase of the error on every earlier task, after the last task."""
    return forgotten_with_tracks(cell, metric)[0]


def forgotten_with_tracks(cell: CellResult, metric: str) -> tuple[np.ndarray, np.ndarray]:
    """:func:`forgotten_examples` and each example's track key (:func:`task_tracks`)."""
    after = _errors(cell, metric)
    last = len(after) - 1
    parts = [after[last][j] - after[j][j] for j in range(last)]
    if not parts:
        return np.zeros(0), np.zeros((0, 3), np.int64)
    return np.concatenate(parts), np.concatenate([task_tracks(cell, j) for j in range(last)])


def seq_end_examples(cell: CellResult, metric: str) -> np.ndarray:
    """Per-example errors on every task after the last task."""
    return np.concatenate(_errors(cell, metric)[-1])


def seq_end_with_tracks(cell: CellResult, metric: str) -> tuple[np.ndarray, np.ndarray]:
    """:func:`seq_end_examples` and each example's track key (:func:`task_tracks`)."""
    last = _errors(cell, metric)[-1]
    return np.concatenate(last), np.concatenate([task_tracks(cell, j) for j in range(len(last))])


def _mean_std(values: np.ndarray) -> tuple[float, float]:
    if values.size == 0:
        return 0.0, 0.0
    return float(values.mean()), float(values.std())


def group(cells: Sequence[CellResult]) -> dict[GroupKey, list[CellResult]]:
    """Cells by (order, method, agents, predictor), seeds in order."""
    groups: dict[Any, list[CellResult]] = defaultdict(list)
    for cell in sorted(cells, key=lambda c: c.cell.seed):
        groups[(cell.cell.order, cell.cell.method, cell.cell.agents, cell.cell.predictor)].append(cell)
    return dict(groups)


def rows(cells: Sequence[CellResult], default_agents: int | None, predictor: str | None = None
         ) -> list[dict[str, Any]]:
    """The rows of the reproduction JSON (docs/cli-contract.md), one per (order, method, agents,
    predictor); ``predictor``: the reproduction's learned predictor (each row's ``predictor``: the
    cell's, ``cv`` for the CV row)."""
    out = []
    for (order, method, agents, learned), members in group(cells).items():
        row: dict[str, Any] = {"order": ",".join(order), "method": method,
                               "agents": default_agents if agents is None else agents,
                               "predictor": "cv" if method == "cv" else (learned or predictor)}
        for metric in METRICS:
            for name, pick in (("forgotten", forgotten_with_tracks), ("seq_end", seq_end_with_tracks)):
                per_seed = [pick(c, metric) for c in members]
                mean, std = _mean_std(np.concatenate([values for values, _ in per_seed]))
                low, high = cluster_bootstrap_ci(per_seed)
                row[f"{name}_{metric}"], row[f"{name}_{metric}_std"] = mean, std
                row[f"{name}_{metric}_ci"] = [low, high]
        row["seeds"] = len(members)
        row["wall_s"] = sum(c.wall_s for c in members)
        out.append(row)
    return out


def _last_task(cells: Sequence[CellResult], task: int, metric: str) -> tuple[np.ndarray, np.ndarray]:
    """Errors on task ``task`` after the last task, pooled over seeds, and their track keys."""
    values = [_errors(c, metric)[-1][task] for c in cells]
    return np.concatenate(values), np.concatenate([task_tracks(c, task) for c in cells])


def significance(cells: Sequence[CellResult], reference: str = REFERENCE_METHOD) -> list[dict[str, Any]]:
    """Per order, environment and metric, ``reference`` against every other method of the same predictor
    (CV against every predictor's): ``p`` (Mann-Whitney U on windows), ``p_paired`` (Wilcoxon on per-track
    means, Holm-corrected within the order), ``p_paired_raw`` and ``n_tracks`` (the pairs)."""
    groups = group(cells)
    predictors = sorted({k[3] for k in groups if k[1] == reference}, key=lambda p: (p is not None, p or ""))
    out = []
    for (order, method, agents, learned), members in groups.items():
        if method == reference:
            continue
        for ref_predictor in (predictors if method == "cv" else [learned]):
            ref = groups.get((order, reference, agents, ref_predictor))
            if ref is None:
                continue
            labels = members[0].result["tasks"]
            for j, env in enumerate(labels):
                for metric in METRICS:
                    a, a_keys = _last_task(ref, j, metric)
                    b, b_keys = _last_task(members, j, metric)
                    p_paired, tracks = paired_tracks(a, a_keys, b, b_keys)
                    out.append({"order": ",".join(order), "baseline": method, "env": env, "metric": metric,
                                "p": mann_whitney(a, b), "p_paired_raw": p_paired, "n_tracks": tracks,
                                **({} if agents is None else {"agents": agents}),
                                **({} if ref_predictor is None else {"predictor": ref_predictor})})
    for order in dict.fromkeys(t["order"] for t in out):
        family = [t for t in out if t["order"] == order]
        for test, adjusted in zip(family, holm([t["p_paired_raw"] for t in family])):
            test["p_paired"] = adjusted
    return out
