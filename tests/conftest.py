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


def _write_stream(path, kind: str, seconds: float, agents: int = 3):
    """``straight``: agents walk straight lines (constant velocity is exact); ``circles``: they walk
    circles of 2 m radius at 1.2 m/s (constant velocity is off by metres within 3 s)."""
    rows = ["time,id,x,y,vx,vy"]
    for k in range(round(seconds / DT)):
        t = k * DT
        for agent in range(agents):
            if kind == "straight":
                pos, vel = np.array([1.2 * t, 3.0 * agent]), np.array([1.2, 0.0])
            else:
                w = 1.2 / 2.0
                phase = w * t + agent
                pos = np.array([8.0 * agent + 2 * np.cos(phase), 2 * np.sin(phase)])
                vel = np.array([-1.2 * np.sin(phase), 1.2 * np.cos(phase)])
            rows.append(f"{t:.1f},{agent},{pos[0]:.4f},{pos[1]:.4f},{vel[0]:.4f},{vel[1]:.4f}")
    path.write_text("\n".join(rows) + "\n")
    return path


@pytest.fixture
def write_stream():
    """``write_stream(path, kind, seconds, agents=3)``: a tiny tracker CSV (``time,id,x,y,vx,vy``) of an
    environment a constant-velocity model finds easy (``straight``) or hard (``circles``)."""
    return _write_stream


@pytest.fixture
def walk():
    """``walk(steps, agent=0, start=(0, 0), velocity=(1, 0), t0=0)``: frames of one pedestrian walking straight."""
    return straight_walk
