"""MLflow tracking: every run's configuration, metrics, tags and result, and every study's.

- options: ``--tracking-uri`` (default :data:`DEFAULT_TRACKING_URI`, the one
  default store) and ``--experiment`` on every command that trains or
  evaluates, contributed through ``scl_add_options``; the core never sees them;
- params: the fully resolved configuration (``RunConfig.flat()``);
- tags: what the driver labels the run with (method, strategy, predictor,
  seed, tasks; a reproduction's cells add order, agents and the
  reproduction's name) and the git commit of the code;
- metrics: everything sent through ``scl_log_metrics`` plus the evaluation
  errors, buffered and written with ``log_batch`` at each task boundary (one
  ``log_metric`` call costs milliseconds on sqlite, docs/performance.md: a call per step would dominate);
- artifacts: the run result as ``result.json``;
- a study (``scl reproduce``) is a parent run: its parameters, headline
  metrics and output files; its cells are runs nested under it.

A run resumed from a checkpoint (``scl stream --resume``) continues the MLflow
run it was interrupted in. Everything logged is sent before each checkpoint is
written (``scl_before_checkpoint``: after every task, and after a task-free
stream's interim adaptations) and at each task's end: after a kill everything
before the checkpoint is there, and what came after it is sent once, by the
resumed run (only a kill between that send and the checkpoint write repeats
what was logged since the checkpoint before).

A relative sqlite store is made absolute when the plugin is configured, so
that the worker processes of a reproduction agree on it; an experiment the
plugin creates keeps its artifacts in ``mlruns/`` beside a sqlite store,
not in whatever directory a process runs in.

A tracking server that is unreachable or restarts never stops learning and
loses nothing: every write (run creation, params, metrics, result, end) goes
through an ordered outbox that is sent when the server answers; a failed send
keeps the rest for the next task boundary. At the end of the run the outbox is
retried for up to ``SCL_MLFLOW_RETRY_S`` seconds (default 120). While anything
is unsent it is also on disk, in ``mlflow-spool-<run>-<time>.json`` in the
working directory (rewritten atomically after every failed send, removed once
everything arrived), so neither the end of the run nor a kill during an outage
loses it; :meth:`MlflowTracking.resend` delivers such a file later. MLflow's own HTTP retries are capped
(``MLFLOW_HTTP_REQUEST_MAX_RETRIES`` 1, timeout 10 s, unless set) so that a
dead server costs seconds, not minutes, per task.
"""
from __future__ import annotations

import json
import logging
import os
import subprocess
import time
from pathlib import Path
from typing import Any

from scl_framework.core.atomic import write_atomic
from scl_framework.learning.hookspecs import hookimpl

DEFAULT_TRACKING_URI = "sqlite:///mlflow.db"
"""The store when none is given: ``mlflow.db`` in the working directory."""
DEFAULT_EXPERIMENTS = {"reproduce": "scl-reproduce", "demo": "scl-reproduce"}
"""Experiment per command where it is not ``scl``."""

os.environ.setdefault("MLFLOW_DISABLE_TELEMETRY", "true")
os.environ.setdefault("MLFLOW_HTTP_REQUEST_MAX_RETRIES", "1")
os.environ.setdefault("MLFLOW_HTTP_REQUEST_TIMEOUT", "10")
log = logging.getLogger(__name__)
logging.getLogger("mlflow").setLevel(logging.WARNING)  # its INFO lines would bury the progress output


def git_commit() -> str:
    """The commit of the code that runs (``unknown`` outside a git checkout)."""
    try:
        out = subprocess.run(["git", "rev-parse", "HEAD"], cwd=Path(__file__).resolve().parent,
                             capture_output=True, text=True, timeout=5)
    except (OSError, subprocess.SubprocessError):
        return "unknown"
    return out.stdout.strip() if out.returncode == 0 else "unknown"


def absolute_uri(uri: str) -> str:
    """``sqlite:///relative.db`` -> an absolute path, so that processes in other directories agree."""
    prefix = "sqlite:///"
    if uri.startswith(prefix) and not uri.startswith(prefix + "/"):
        return prefix + str(Path(uri[len(prefix):]).resolve())
    return uri


def artifact_location(uri: str) -> str | None:
    """Where a new experiment of a sqlite store keeps its artifacts: ``mlruns/`` beside the database."""
    prefix = "sqlite:///"
    if uri.startswith(prefix + "/"):
        return (Path(uri[len(prefix):]).parent / "mlruns").as_uri()
    return None


class MlflowTracking:
    """Logs each run to MLflow (see module docstring)."""

    def __init__(self) -> None:
        self.tracking_uri = absolute_uri(DEFAULT_TRACKING_URI)
        self.experiment = "scl"
        self._client = None
        self._run_id: str | None = None
        """The record this instance keeps: a run, or a study's parent run."""
        self._pending: list = []
        self._outbox: list[tuple[str, Any]] = []
        self._run_name = "run"
        self._spool_path: Path | None = None
        self._study = False
        self.failed_sends = 0

    @hookimpl
    def scl_add_options(self, parser, command: str) -> None:
        experiment = DEFAULT_EXPERIMENTS.get(command, "scl")
        parser.add_argument("--tracking-uri", default=DEFAULT_TRACKING_URI,
                            help=f"MLflow tracking URI (default: {DEFAULT_TRACKING_URI} in the working directory)")
        parser.add_argument("--experiment", default=experiment, help=f"MLflow experiment name (default: {experiment})")

    @hookimpl
    def scl_configure(self, options) -> None:
        self.tracking_uri = absolute_uri(options.get("tracking_uri") or DEFAULT_TRACKING_URI)
        self.experiment = options.get("experiment") or "scl"

    @hookimpl
    def scl_run_start(self, config: dict[str, Any], run_name: str, tags, parent, resumed) -> dict[str, Any]:
        tags = {**{k: str(v) for k, v in tags.items()}, "git_commit": git_commit(), "mlflow.runName": run_name}
        if parent.get("mlflow_parent_run_id"):
            tags["mlflow.parentRunId"] = parent["mlflow_parent_run_id"]
        self._open(run_name, tags, config, resumed.get("mlflow_run_id"))
        return {"mlflow_run_id": self._run_id}

    @hookimpl
    def scl_study_start(self, name: str, params, tags, resumed) -> dict[str, Any]:
        self._study = True
        tags = {**{k: str(v) for k, v in tags.items()}, "git_commit": git_commit(), "mlflow.runName": name}
        self._open(name, tags, params, resumed.get("mlflow_parent_run_id"))
        return {"mlflow_parent_run_id": self._run_id, "mlflow_experiment": self.experiment}

    def _open(self, run_name: str, tags: dict[str, str], params: dict[str, Any], resumed: str | None) -> None:
        """Queue the record's creation (or, resumed, its continuation) and its parameters; send."""
        from mlflow.entities import Param

        self._run_name = run_name
        safe = "".join(c if c.isalnum() or c in "-_." else "_" for c in run_name)
        self._spool_path = Path.cwd() / f"mlflow-spool-{safe}-{int(time.time())}.json"
        self._outbox.append(("create", (self.tracking_uri, self.experiment, run_name, tags, resumed)))
        params = [Param(k, str(v)[:6000]) for k, v in sorted(params.items())]
        self._outbox.extend(("params", params[start:start + 100]) for start in range(0, len(params), 100))
        self._send()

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
    def scl_boundary_signal(self, time: float, signal, boundary: bool) -> None:
        """A task-free stream's window: the detector's inputs and decision as ``boundary/*`` step
        metrics, step = the window's index (stream time / 0.2 s); NaN (no error known) left out."""
        values = {f"boundary/{k}": float(v) for k, v in signal.items() if v == v}
        self.scl_log_metrics({**values, "boundary/detected": float(boundary)}, round(time / 0.2))

    @hookimpl
    def scl_serving_switch(self, time: float, model: str, errors) -> None:
        """A switch of the served model: ``serving/model`` (its index in ``adapted, pretrained, cv``)
        and each candidate's windowed error ``serving/<candidate>``, step = the window's index."""
        from scl_framework.drivers.model_choice import CANDIDATES

        values = {f"serving/{name}": float(value) for name, value in errors.items() if value is not None}
        self.scl_log_metrics({**values, "serving/model": float(CANDIDATES.index(model))}, round(time / 0.2))

    @hookimpl
    def scl_task_end(self) -> None:
        """Send the task's metrics."""
        self.flush()

    @hookimpl
    def scl_before_checkpoint(self) -> None:
        """Send what was logged since the last send: the resumed run continues after the checkpoint."""
        self.flush()

    @hookimpl
    def scl_run_end(self, result: dict[str, Any]) -> dict[str, Any]:
        summary = {k: result[k] for k in ("forgotten_ade", "forgotten_fde", "seq_end_ade", "seq_end_fde", "bwt", "fwt")
                   if isinstance(result.get(k), (int, float))}
        self.scl_log_metrics(summary, step=0)
        self._finish([("dict", (dict(result), "result.json"))])
        return {"mlflow_run_id": self._run_id}

    @hookimpl
    def scl_study_end(self, summary, artifacts) -> dict[str, Any]:
        self.scl_log_metrics(summary, step=0)
        self._finish([("artifact", str(path)) for path in artifacts if Path(path).is_file()])
        return {"mlflow_parent_run_id": self._run_id}

    def _finish(self, writes: list[tuple[str, Any]]) -> None:
        """Queue the last writes and the end; retry for up to ``SCL_MLFLOW_RETRY_S`` seconds."""
        self._queue_metrics()
        self._outbox.extend([*writes, ("end", "FINISHED")])
        deadline = time.monotonic() + float(os.environ.get("SCL_MLFLOW_RETRY_S", "120"))
        while not self._send() and time.monotonic() < deadline:
            time.sleep(1.0)
        if self._outbox:
            log.warning("MLflow still unreachable at the end of the run: %d writes are in %s; "
                        "send them with MlflowTracking.resend(path)", len(self._outbox), self._spool_path)

    @hookimpl
    def scl_report_lines(self, result) -> list[str]:
        if self._run_id is None:
            return []
        what = "parent run" if self._study else "run"
        return [f"MLflow {what} {self._run_id} (experiment {self.experiment}) in {self.tracking_uri}",
                f"  browse: mlflow ui --backend-store-uri {self.tracking_uri}"]

    @hookimpl
    def scl_study_failed(self, error: BaseException) -> None:
        self.scl_run_failed(error)

    @hookimpl
    def scl_run_failed(self, error: BaseException) -> None:
        """Close the record as KILLED (interrupted) or FAILED, with what was logged so far; one try
        only (the run is already failing: no waiting for an absent server, the spool keeps it).
        Nothing where no record was opened (another plugin refused the run first)."""
        if self._client is None and not self._outbox:
            return
        self._queue_metrics()
        status = "KILLED" if isinstance(error, KeyboardInterrupt) else "FAILED"
        self._outbox.extend([("tags", {"error": f"{type(error).__name__}: {error}"[:5000]}), ("end", status)])
        self._send()

    def flush(self) -> None:
        """Send buffered metrics (log_batch accepts at most 1000 per call); keep them if the server is away."""
        self._queue_metrics()
        self._send()

    def _queue_metrics(self) -> None:
        while self._pending:
            batch, self._pending = self._pending[:1000], self._pending[1000:]
            self._outbox.append(("metrics", batch))

    def _send(self) -> bool:
        """Send the outbox in order, as far as the server allows; True when it is empty."""
        while self._outbox:
            kind, payload = self._outbox[0]
            try:
                self._apply(kind, payload)
            except Exception as exc:  # unreachable, restarting or failing server: keep it for later
                self.failed_sends += 1
                if self.failed_sends == 1 or self.failed_sends % 10 == 0:
                    log.warning("MLflow not reachable (%s); %d writes kept to send later",
                                str(exc).splitlines()[0][:200], len(self._outbox))
                self._write_spool()
                return False
            self._outbox.pop(0)
        if self._spool_path is not None:
            self._spool_path.unlink(missing_ok=True)
        return True

    def _apply(self, kind: str, payload: Any) -> None:
        if kind == "create":
            import mlflow

            from mlflow.exceptions import MlflowException

            uri, experiment_name, run_name, tags, resumed = payload
            self._client = mlflow.MlflowClient(uri)
            if resumed:  # continue the interrupted run's record, if the store still has it
                try:
                    self._client.update_run(resumed, status="RUNNING")
                    self._run_id = resumed
                    return
                except MlflowException:
                    log.warning("MLflow run %s to resume is not in %s; starting a new one", resumed, uri)
            experiment = self._client.get_experiment_by_name(experiment_name)
            experiment_id = (experiment.experiment_id if experiment else
                             self._client.create_experiment(experiment_name, artifact_location(uri), tags={
                                 # the UI then opens on the runs table, not on its GenAI trace page
                                 "mlflow.experimentKind": "custom_model_development"}))
            self._run_id = self._client.create_run(experiment_id, run_name=run_name, tags=tags).info.run_id
        elif kind == "params":
            self._client.log_batch(self._run_id, params=payload)
        elif kind == "metrics":
            self._client.log_batch(self._run_id, metrics=payload)
        elif kind == "dict":
            data, name = payload
            self._client.log_dict(self._run_id, {**data, "mlflow_run_id": self._run_id}, name)
        elif kind == "artifact":
            self._client.log_artifact(self._run_id, payload)
        elif kind == "tags":
            for key, value in payload.items():
                self._client.set_tag(self._run_id, key, value)
        elif kind == "end":
            self._client.set_terminated(self._run_id, payload)

    def _write_spool(self) -> None:
        """The unsent outbox on disk, written atomically (:func:`write_atomic`)."""
        if self._spool_path is None:
            return
        entries = []
        for kind, payload in self._outbox:
            if kind == "metrics":
                payload = [[m.key, m.value, m.timestamp, m.step] for m in payload]
            elif kind == "params":
                payload = [[p.key, p.value] for p in payload]
            entries.append([kind, payload])
        write_atomic(self._spool_path, json.dumps({"run_id": self._run_id, "tracking_uri": self.tracking_uri,
                                                   "outbox": entries}, default=str))

    @classmethod
    def resend(cls, path: str | Path, tracking_uri: str | None = None) -> str:
        """Send a spool file written at the end of a run (to ``tracking_uri`` if given); returns the run id."""
        from mlflow.entities import Metric, Param

        spool = json.loads(Path(path).read_text())
        plugin = cls()
        plugin._run_id, plugin._spool_path = spool["run_id"], Path(path)
        plugin.tracking_uri = tracking_uri or spool.get("tracking_uri") or plugin.tracking_uri
        if plugin._run_id is not None:
            import mlflow

            plugin._client = mlflow.MlflowClient(plugin.tracking_uri)
        for kind, payload in spool["outbox"]:
            if kind == "metrics":
                payload = [Metric(k, v, t, s) for k, v, t, s in payload]
            elif kind == "params":
                payload = [Param(k, v) for k, v in payload]
            elif kind == "create" and tracking_uri:
                payload = [tracking_uri, *payload[1:]]
            plugin._outbox.append((kind, payload))
        if not plugin._send():
            raise ConnectionError(f"{path}: MLflow still unreachable, {len(plugin._outbox)} writes not sent")
        return plugin._run_id
