"""Past runs from the MLflow store, as a table: compare predictors and strategies without the UI.

Runs are the sequences that ``scl run``, ``scl stream`` and the cells of
``scl reproduce`` logged (the tracking plugin tags them with strategy,
predictor, seed and tasks and logs the summary metrics); reproduction parent
runs have no strategy and are left out. :func:`group_runs` summarises them by
a column (``--group-by predictor``): runs per group and the mean of each metric.
"""
from __future__ import annotations

from typing import Any

from scl_framework.core.errors import UserError

COLUMNS = ("run", "experiment", "predictor", "strategy", "tasks", "seed", "forgotten_ade", "forgotten_fde",
           "seq_end_ade", "seq_end_fde", "start")


def list_runs(tracking_uri: str, experiment: str | None = None, strategy: str | None = None,
              predictor: str | None = None, limit: int = 100) -> list[dict[str, Any]]:
    """Finished sequence runs, newest first, filtered by experiment name, strategy and predictor tags."""
    import time

    import mlflow

    client = mlflow.MlflowClient(tracking_uri)
    if experiment is None:
        experiments = client.search_experiments()
    else:
        found = client.get_experiment_by_name(experiment)
        if found is None:
            known = ", ".join(e.name for e in client.search_experiments()) or "none"
            raise UserError(f"unknown experiment '{experiment}'; known: {known}")
        experiments = [found]
    names = {e.experiment_id: e.name for e in experiments}
    filters = ["attributes.status = 'FINISHED'"]
    for tag, value in (("strategy", strategy), ("predictor", predictor)):
        if value is not None:
            filters.append(f"tags.{tag} = '{value}'")
    runs = client.search_runs(list(names), " and ".join(filters), max_results=limit,
                              order_by=["attributes.start_time DESC"]) if names else []
    out = []
    for run in runs:
        tags, metrics = run.data.tags, run.data.metrics
        if "strategy" not in tags:
            continue
        out.append({
            "run": run.info.run_name, "run_id": run.info.run_id, "experiment": names[run.info.experiment_id],
            "predictor": tags.get("predictor"), "strategy": tags.get("strategy"), "tasks": tags.get("tasks"),
            "seed": tags.get("seed"), "parent_run_id": tags.get("mlflow.parentRunId"),
            **{k: metrics.get(k) for k in ("forgotten_ade", "forgotten_fde", "seq_end_ade", "seq_end_fde")},
            "start": time.strftime("%Y-%m-%d %H:%M", time.localtime(run.info.start_time / 1000)),
        })
    return out


def format_runs(runs: list[dict[str, Any]]) -> str:
    """An aligned text table of ``runs`` (metrics in metres, 3 decimals)."""
    return _aligned(COLUMNS, runs)


def _aligned(columns: tuple[str, ...], rows: list[dict[str, Any]]) -> str:
    """``rows`` as an aligned text table of ``columns``: floats to 3 decimals (signed for forgetting)."""
    if not rows:
        return "no runs found"

    def text(column: str, value: Any) -> str:
        if not isinstance(value, float):
            return "-" if value is None else str(value)
        return f"{value:+.3f}" if column.startswith("forgotten") else f"{value:.3f}"

    table = [list(columns)] + [[text(c, r.get(c)) for c in columns] for r in rows]
    widths = [max(len(row[i]) for row in table) for i in range(len(columns))]
    return "\n".join("  ".join(cell.ljust(w) for cell, w in zip(row, widths)).rstrip() for row in table)


GROUP_COLUMNS = ("predictor", "strategy", "tasks", "experiment")
METRIC_COLUMNS = ("forgotten_ade", "forgotten_fde", "seq_end_ade", "seq_end_fde")


def group_runs(runs: list[dict[str, Any]], by: str) -> list[dict[str, Any]]:
    """One row per value of ``by`` (a column of :data:`GROUP_COLUMNS`): ``runs`` and each metric's mean
    over the runs that have it (None where none has), groups in order of first appearance."""
    if by not in GROUP_COLUMNS:
        raise UserError(f"--group-by: unknown column '{by}'; known: {', '.join(GROUP_COLUMNS)}")
    groups: dict[Any, list[dict[str, Any]]] = {}
    for run in runs:
        groups.setdefault(run.get(by), []).append(run)
    out = []
    for value, members in groups.items():
        row: dict[str, Any] = {by: value, "runs": len(members)}
        for metric in METRIC_COLUMNS:
            values = [r[metric] for r in members if isinstance(r.get(metric), float)]
            row[metric] = sum(values) / len(values) if values else None
        out.append(row)
    return out


def format_groups(groups: list[dict[str, Any]], by: str) -> str:
    """An aligned text table of :func:`group_runs` (means in metres, 3 decimals)."""
    return _aligned((by, "runs", *METRIC_COLUMNS), groups)
