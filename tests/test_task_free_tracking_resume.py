"""A task-free stream killed (SIGKILL) right after an interim checkpoint, then --resume: MLflow holds
every window's metrics exactly once, because the trackers are flushed before every checkpoint
(``scl_before_checkpoint``), interim ones included."""
from __future__ import annotations

import collections
import json
import os
import subprocess
import sys

import pytest

from scl_framework.core import checkpoint_io

CONFIG = "predictor_options = {hidden = 8}\nval_size = 10\nstride = 5\n[train]\nsteps = 5\neval_every = 0\n"
KILL_AT_WRITE = 2
KILLED = f"""
import os, signal, sys
from scl_framework.cli.main import main
from scl_framework.drivers import checkpoint
real, writes = checkpoint.write, []
def write_then_die(*args, **kwargs):  # SIGKILL right after the checkpoint is on disk
    path = real(*args, **kwargs)
    writes.append(path)
    if len(writes) == {KILL_AT_WRITE}:
        os.kill(os.getpid(), signal.SIGKILL)
    return path
checkpoint.write = write_then_die
sys.exit(main(sys.argv[1:]))
"""


def scl(*args, cwd, env, killed=False):
    head = ["-c", KILLED] if killed else ["-m", "scl_framework.cli.main"]
    return subprocess.run([sys.executable, *head, *args], cwd=cwd, capture_output=True, text=True, timeout=300,
                          env=env)


@pytest.mark.slow
def test_a_stream_killed_after_an_interim_checkpoint_logs_every_window_once(tmp_path):
    import mlflow

    env = {**os.environ, "OMP_NUM_THREADS": "1", "MLFLOW_DISABLE_TELEMETRY": "true"}
    for name, world in (("a", "synthetic"), ("b", "hall")):
        done = scl("simulate", "--env", world, "--duration", "30", "--agents", "6", "--out", name, cwd=tmp_path, env=env)
        assert done.returncode == 0, done.stderr
    (tmp_path / "c.toml").write_text(CONFIG)
    uri = f"sqlite:///{tmp_path / 'mlflow.db'}"
    stream = ["stream", "--tracks", "a/tracks.csv,b/tracks.csv", "--maps", "a/map.yaml,b/map.yaml",
              "--boundaries", "error-drift|input-shift", "--adapt-every", "4", "--predictor", "lstm",
              "--strategy", "ewc", "--config", "c.toml", "--tracking-uri", uri, "--checkpoint-dir", "ck"]

    killed = scl(*stream, cwd=tmp_path, env=env, killed=True)
    assert killed.returncode == -9, killed.stderr
    [saved] = (tmp_path / "ck").glob("stream-*.pt")
    position = checkpoint_io.load(saved)["progress"]
    assert position["boundaries"] == [] and len(position["signal"]["adaptations"]) == KILL_AT_WRITE, \
        "the kill did not come right after an interim checkpoint"

    resumed = scl(*stream, "--resume", "--json", "r.json", cwd=tmp_path, env=env)
    assert resumed.returncode == 0, resumed.stderr
    result = json.loads((tmp_path / "r.json").read_text())
    windows = round(result["stream_s"] / 0.2)
    client = mlflow.MlflowClient(uri)
    [run] = client.search_runs([e.experiment_id for e in client.search_experiments()])
    assert run.info.status == "FINISHED"
    for key in ("boundary/detected", "boundary/task_time", "boundary/map_change"):
        steps = collections.Counter(m.step for m in client.get_metric_history(run.info.run_id, key))
        assert sorted(steps) == list(range(windows)), f"{key}: windows missing"
        assert set(steps.values()) == {1}, f"{key}: windows logged twice: {[s for s, n in steps.items() if n > 1]}"
    losses = collections.Counter(m.step for m in client.get_metric_history(run.info.run_id, "loss/task"))
    assert set(losses.values()) == {1} and len(losses) == 5 * len(result["timing"]["adapt_s"])
