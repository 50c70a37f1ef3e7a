"""MLflow tracking: every run's configuration, metrics, tags and result.

- params: the fully resolved configuration (``RunConfig.flat()``);
- tags: strategy, predictor, seed, tasks and the git commit of the code;
- metrics: everything sent through ``scl_log_metrics`` plus the evaluation
  errors, buffered and written with ``log_batch`` at each task boundary (one
  ``log_metric`` call costs ~8 ms on sqlite: a call per step would dominate);
- artifacts: the run result as ``result.json``.

The store is the configuration's ``tracking_uri`` (default ``sqlite:///mlflow.db``
in the working directory). If a run is already active (``scl reproduce``'s
parent run), this run is nested under it.
"""
from __future__ import annotations

import os
import subprocess
import time
from pathlib import Path
from typing import Any

from scl_framework.hookspecs import hookimpl

os.environ.setdefault("MLFLOW_DISABLE_TELEMETRY", "true")


def git_commit() -> str:
    """The commit of the code that runs (``unknown`` outside a git checkout)."""
    try:
        out = subprocess.run(["git", "rev-parse", "HEAD"], cwd=Path(__file__).resolve().parent,
                             capture_output=True, text=True, timeout=5)
    except (OSError, subprocess.SubprocessError):
        return "unknown"
    return out.stdout.strip() if out.returncode == 0 else "unknown"


class MlflowTracking:
    """Logs each run to MLflow (see module docstring)."""

    def __init__(self) -> None:
        self._client = None
        self._run_id: str | None = None
        self._pending: list = []

    @hookimpl
    def scl_run_start(self, config: dict[str, Any], run_name: str) -> dict[str, Any]:
        import mlflow
        from mlflow.entities import Param

        mlflow.set_tracking_uri(config.get("tracking_uri", "sqlite:///mlflow.db"))
        experiment = mlflow.set_experiment(config.get("experiment", "scl"))
        parent = mlflow.active_run()
        self._client = mlflow.MlflowClient()
        tags = {
            "strategy": str(config.get("strategy")), "predictor": str(config.get("predictor")),
            "seed": str(config.get("seed")), "tasks": str(config.get("tasks")), "git_commit": git_commit(),
            "mlflow.runName": run_name,
        }
        if parent is not None:
            tags["mlflow.parentRunId"] = parent.info.run_id
        run = self._client.create_run(experiment.experiment_id, run_name=run_name, tags=tags)
        self._run_id = run.info.run_id
        params = [Param(k, str(v)[:6000]) for k, v in sorted(config.items())]
        for start in range(0, len(params), 100):
            self._client.log_batch(self._run_id, params=params[start:start + 100])
        return {"mlflow_run_id": self._run_id}

    @hookimpl
    def scl_log_metrics(self, metrics: dict[str, float], step: int) -> None:
        from mlflow.entities import Metric

        now = int(time.time() * 1000)
        self._pending.extend(Metric(key, float(value), now, int(step)) for key, value in metrics.items())

    @hookimpl
    def scl_evaluation(self, task, step: int, results) -> None:
        self.scl_log_metrics({f"{m}/{label}": float(getattr(r, m).mean()) for label, r in results.items()
                              for m in ("ade", "fde")}, step)

    @hookimpl
    def scl_after_task(self) -> None:
        self.flush()

    @hookimpl
    def scl_run_end(self, result: dict[str, Any]) -> None:
        if self._run_id is None:
            return
        summary = {k: result[k] for k in ("forgotten_ade", "forgotten_fde", "seq_end_ade", "seq_end_fde")
                   if isinstance(result.get(k), (int, float))}
        self.scl_log_metrics(summary, step=0)
        self.flush()
        self._client.log_dict(self._run_id, result, "result.json")
        self._client.set_terminated(self._run_id, "FINISHED")

    def flush(self) -> None:
        """Send buffered metrics (log_batch accepts at most 1000 per call)."""
        while self._pending and self._run_id is not None:
            batch, self._pending = self._pending[:1000], self._pending[1000:]
            self._client.log_batch(self._run_id, metrics=batch)
