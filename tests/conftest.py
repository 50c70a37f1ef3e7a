"""Shared fixtures: each test in its own tmp directory, small streams, tiny run configurations, a throwaway MLflow store."""
from __future__ import annotations

import os

import numpy as np
import pytest
import torch

from scl_framework.core.frame import DT, Frame

os.environ.setdefault("MLFLOW_DISABLE_TELEMETRY", "true")
# the tests' models are tiny: one intra-op thread is faster than two and does not fight parallel jobs
torch.set_num_threads(1)


def straight_walk(steps: int, agent: int = 0, start=(0.0, 0.0), velocity=(1.0, 0.0), t0: float = 0.0):
    """Frames of one pedestrian walking in a straight line."""
    v = np.asarray(velocity, float)
    return [Frame(t0 + k * DT, [agent], [np.asarray(start) + v * DT * k], [v]) for k in range(steps)]


@pytest.fixture(autouse=True)
def _in_tmp_path(tmp_path, monkeypatch):
    """Every test runs in its own temporary directory, so whatever it writes to a relative path
    (./mlruns, a spool file, a plot) lands under pytest's tmp dirs, never in the checkout."""
    monkeypatch.chdir(tmp_path)


@pytest.fixture(autouse=True)
def _arithmetic_as_found():
    """Subnormal floats as the test found them: code that flushes them for good (a worker process's
    set-up run in-process, say) must not change later tests' arithmetic (hypothesis refuses to run)."""
    yield
    import torch

    torch.set_flush_denormal(False)


@pytest.fixture
def one_thread():
    """One intra-op thread for this test, even if an earlier test (a cell, the bench) changed it."""
    threads = torch.get_num_threads()
    torch.set_num_threads(1)
    yield
    torch.set_num_threads(threads)


@pytest.fixture
def tracking_uri(tmp_path) -> str:
    return f"sqlite:///{tmp_path / 'mlflow.db'}"


@pytest.fixture
def tiny_config(tmp_path):
    """A TOML run configuration small enough for a test: short tasks, few steps."""
    path = tmp_path / "tiny.toml"
    path.write_text(
        "task_length = 16.0\n"
        "val_size = 8\n"
        "stride = 5\n"
        "[train]\n"
        "steps = 4\n"
        "batch_size = 8\n"
        "eval_every = 2\n"
    )
    return path


@pytest.fixture(scope="session")
def square_stream(tmp_path_factory):
    """A small known stream from `scl simulate` (square-ring, 3 pedestrians, 40 s): its folder with
    tracks.csv and map.yaml + map.png, shared by the bag and Foxglove tests (read only). The ring,
    not the paper's open square, so that the map has walls to carry through a bag."""
    from scl_framework.cli.main import main

    folder = tmp_path_factory.mktemp("square-stream") / "square"
    assert main(["simulate", "--env", "square-ring", "--agents", "3", "--duration", "40", "--seed", "1",
                 "--out", str(folder)]) == 0
    return folder
