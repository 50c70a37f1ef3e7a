"""A real `mlflow server` on 127.0.0.1 stopped during a run and started again: learning goes on, nothing lost."""
from __future__ import annotations

import os
import signal
import socket
import subprocess
import sys
import time
import urllib.request
from pathlib import Path

import pytest

from scl_framework.core.config import RunConfig
from scl_framework.learning.hookspecs import hookimpl
from scl_framework.drivers.sequence import run_sequence
from scl_framework.learning.trainer import TrainConfig

STEPS, TASKS = 6, 3


def free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


class Server:
    """``mlflow server`` on 127.0.0.1 with a sqlite store; stop() and start() keep the same store."""

    def __init__(self, root: Path) -> None:
        self.root, self.port, self.process = root, free_port(), None
        self.uri = f"http://127.0.0.1:{self.port}"

    def start(self) -> None:
        mlflow = Path(sys.executable).with_name("mlflow")
        self.process = subprocess.Popen(
            [str(mlflow), "server", "--host", "127.0.0.1", "--port", str(self.port), "--workers", "1",
             "--backend-store-uri", f"sqlite:///{self.root / 'server.db'}",
             "--artifacts-destination", str(self.root / "artifacts")],
            cwd=self.root, stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL, start_new_session=True,
            env={**os.environ, "MLFLOW_DISABLE_TELEMETRY": "true"})

    def wait_healthy(self, timeout: float = 120) -> None:
        deadline = time.monotonic() + timeout
        while time.monotonic() < deadline:
            try:
                if urllib.request.urlopen(f"{self.uri}/health", timeout=2).status == 200:
                    return
            except OSError:
                time.sleep(0.5)
        raise AssertionError("mlflow server did not come up")

    def stop(self) -> None:
        if self.process is not None and self.process.poll() is None:
            os.killpg(self.process.pid, signal.SIGTERM)  # the server and its worker, started by us
            self.process.wait(30)


class Outage:
    """Stops the server after the first task and starts it again after the second."""

    def __init__(self, server: Server) -> None:
        self.server, self.tasks = server, 0

    @hookimpl
    def scl_after_task(self) -> None:
        self.tasks += 1
        if self.tasks == 1:
            self.server.stop()
        elif self.tasks == 2:
            # the first task's metrics could not be sent: they wait on disk too (a kill now loses nothing)
            self.spooled = [p.read_text() for p in Path.cwd().glob("mlflow-spool-*.json")]
            self.server.start()  # not waited for: it takes ~20 s, learning goes on meanwhile


@pytest.fixture
def server(tmp_path):
    server = Server(tmp_path)
    server.start()
    server.wait_healthy()
    yield server
    server.stop()


@pytest.mark.slow
def test_server_down_mid_run_then_back_loses_no_metric(server, tmp_path, monkeypatch, caplog):
    monkeypatch.chdir(tmp_path)
    caplog.set_level("WARNING", logger="scl_framework.plugins.mlflow_tracking")
    config = RunConfig(predictor="lstm", strategy="vanilla", tasks=["synthetic"] * TASKS, task_length=16.0,
                       val_size=8, stride=5, predictor_options={"hidden": 8}, plugins=["mlflow"],
                       train=TrainConfig(steps=STEPS, batch_size=8, eval_every=0))
    outage = Outage(server)
    result = run_sequence(config, extra_plugins=[outage], plugin_options={"tracking_uri": server.uri}).result
    assert outage.tasks == TASKS  # every task was learned while the server was away
    assert len(outage.spooled) == 1 and "loss/task" in outage.spooled[0]
    assert any("MLflow not reachable" in r.getMessage() for r in caplog.records)  # the outage was real
    assert result["mlflow_run_id"] and not list(tmp_path.glob("mlflow-spool-*.json"))

    import mlflow
    client = mlflow.MlflowClient(server.uri)
    run = client.get_run(result["mlflow_run_id"])
    assert run.info.status == "FINISHED"
    losses = client.get_metric_history(run.info.run_id, "loss/task")
    assert sorted(m.step for m in losses) == list(range(1, STEPS * TASKS + 1))
    for label in result["tasks"]:
        assert len(client.get_metric_history(run.info.run_id, f"ade/{label}")) == TASKS
    assert "result.json" in [a.path for a in client.list_artifacts(run.info.run_id)]


def test_writes_left_after_the_retry_window_are_spooled_and_resent(tmp_path, monkeypatch):
    monkeypatch.chdir(tmp_path)
    monkeypatch.setenv("SCL_MLFLOW_RETRY_S", "0")
    from scl_framework.plugins.mlflow_tracking import MlflowTracking

    config = RunConfig(predictor="lstm", strategy="vanilla", tasks=["synthetic"], task_length=16.0, val_size=8,
                       stride=5, predictor_options={"hidden": 8}, plugins=["mlflow"],
                       train=TrainConfig(steps=STEPS, batch_size=8, eval_every=0))
    nobody = f"http://127.0.0.1:{free_port()}"  # nobody listens there
    result = run_sequence(config, plugin_options={"tracking_uri": nobody}).result
    assert result["mlflow_run_id"] is None
    [spool] = tmp_path.glob("mlflow-spool-*.json")
    store = f"sqlite:///{tmp_path / 'later.db'}"
    run_id = MlflowTracking.resend(spool, tracking_uri=store)
    import mlflow
    client = mlflow.MlflowClient(store)
    assert len(client.get_metric_history(run_id, "loss/task")) == STEPS
    assert client.get_run(run_id).info.status == "FINISHED" and not spool.exists()
