"""Shared fixtures: each test in its own tmp directory, small streams, tiny run configurations, a throwaway MLflow store."""
from __future__ import annotations

import os
import signal
import subprocess
import time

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
    path.write_text(TINY_TOML.replace("eval_every = 0", "eval_every = 2"))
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


EXPERIMENT_ORDERS = [("synthetic", "synthetic"), ("synthetic", "synthetic", "synthetic")]


@pytest.fixture(scope="session")
def tiny_run() -> dict:
    """The tiny reproduction's run options (:data:`TINY_RUN`, a copy)."""
    import copy

    return copy.deepcopy(TINY_RUN)


@pytest.fixture(scope="session")
def experiment_orders() -> list:
    return list(EXPERIMENT_ORDERS)


@pytest.fixture(scope="session")
def tiny_job():
    """``tiny_job(out, tracking_uri, **overrides)``: the tiny reproduction the experiments tests share
    (cv and vanilla on two orders of the synthetic environment, small LSTM, one seed, one worker)."""
    from scl_framework.experiments.reproduce import Reproduction

    def make(out, tracking: str, **overrides) -> Reproduction:
        options = dict(out=out, profile="quick", seeds=1, methods=["cv", "vanilla"], orders=list(EXPERIMENT_ORDERS),
                       predictor="lstm", workers=1, run_options=TINY_RUN,
                       plugin_options={"tracking_uri": tracking, "experiment": "test-experiments"}, progress=False)
        return Reproduction(**(options | overrides))

    return make


RECORDED_COLUMNS = "time=stamp_ms,id=track_id,x=pos_x,y=pos_y"


def _circle(t: np.ndarray, agent: int) -> np.ndarray:
    """A pedestrian at 1.2 m/s on a circle of radius 4 m (exactly known at any time)."""
    w = 0.3 * (1 + 0.2 * agent)
    return np.stack([10 + 4 * np.cos(w * t + agent), 10 + 4 * np.sin(w * t + agent)], -1)


def _write_20hz_ms(path, seconds: float = 30.0, agents: int = 3) -> None:
    """A hand-made tracker file: other column names, ms timestamps at 20 Hz, an extra column, no velocities."""
    import csv

    t = np.arange(0, seconds, 0.05)
    with path.open("w", newline="") as out:
        writer = csv.writer(out)
        writer.writerow(["stamp_ms", "confidence", "track_id", "pos_x", "pos_y"])
        for time in t:
            for agent in range(agents):
                x, y = _circle(np.array(time), agent)
                writer.writerow([int(round(time * 1000)), 0.9, agent, f"{x:.6f}", f"{y:.6f}"])


@pytest.fixture(scope="session")
def tracker():
    """A hand-made tracker recording and the command line that reads it: ``write(path, seconds=30,
    agents=3)`` (20 Hz, ms stamps, other column names, no velocities, pedestrians on circles),
    ``columns`` (the ``--columns`` mapping), ``config`` (a tiny run configuration, TOML), ``env``
    (one intra-op thread) and ``scl(*args, cwd)`` (the CLI in a subprocess)."""
    import subprocess
    import sys
    from types import SimpleNamespace

    env = {**os.environ, "OMP_NUM_THREADS": "1"}  # tiny models; the test machine is shared

    def scl(*args, cwd):
        return subprocess.run([sys.executable, "-m", "scl_framework.cli.main", *args], cwd=cwd, capture_output=True,
                              text=True, timeout=300, env=env)

    return SimpleNamespace(write=_write_20hz_ms, columns=RECORDED_COLUMNS, config=RECORDED_CONFIG, env=env, scl=scl,
                           circle=_circle)


def _linear_parts():
    from tensordict import TensorDict
    from torch import nn

    from scl_framework.core import schema
    from scl_framework.learning.predictor import Predictor

    class LinearPredictor(Predictor):
        """pred[b, t, h] = W vel[b, t] (a tiny trainable predictor with known gradients)."""

        def __init__(self, horizon: int = 2) -> None:
            super().__init__()
            self.horizon = horizon
            self.linear = nn.Linear(2, 2 * horizon, bias=False)

        def forward(self, td):
            vel = td.get(schema.OBS_VEL)
            td.set(schema.PRED_VEL, self.linear(vel).unflatten(-1, (self.horizon, 2)))
            return td

    def dataset(n: int = 12, T: int = 3, H: int = 2, seed: int = 0) -> TensorDict:
        g = torch.Generator().manual_seed(seed)
        return TensorDict({
            schema.OBS_VEL: torch.randn(n, T, 2, generator=g),
            schema.TARGET_VEL: torch.randn(n, T, H, 2, generator=g),
        }, batch_size=[n])

    return LinearPredictor, dataset


@pytest.fixture(scope="session")
def linear():
    """A tiny trainable predictor with known gradients and examples for it: ``Predictor(horizon=2)``
    (pred[b, t, h] = W vel[b, t]) and ``dataset(n=12, T=3, H=2, seed=0)`` (random velocities and targets)."""
    from types import SimpleNamespace

    predictor, dataset = _linear_parts()
    return SimpleNamespace(Predictor=predictor, dataset=dataset)




@pytest.fixture(scope="session")
def tiny_toml() -> str:
    """:data:`TINY_TOML`: short tasks, four optimiser steps, no evaluation during a task."""
    return TINY_TOML


@pytest.fixture(scope="session")
def run_strategy():
    """``run_strategy(tmp, strategy)``: ``scl run`` of the LSTM with ``strategy`` on two synthetic tasks at
    :data:`TINY_TOML`, in-process; returns the run result."""
    import json

    from scl_framework.cli.main import main

    def run(tmp, strategy: str) -> dict:
        config, out = tmp / "tiny.toml", tmp / f"{strategy}.json"
        config.write_text(TINY_TOML)
        argv = ["run", "--predictor", "lstm", "--strategy", strategy, "--tasks", "synthetic,synthetic",
                "--config", str(config), "--json", str(out), "--tracking-uri", f"sqlite:///{tmp / 'mlflow.db'}"]
        assert main(argv) == 0
        return json.loads(out.read_text())

    return run


@pytest.fixture(scope="session")
def losses_after_training():
    """``losses_after_training(model, examples, steps=150, lr=1e-2) -> (first, last)``: the mean
    prediction loss on ``examples`` before and after ``steps`` Adam steps on them alone."""
    from scl_framework.learning.metrics import prediction_loss

    def losses(model, td, steps: int = 150, lr: float = 1e-2) -> tuple[float, float]:
        optimizer = torch.optim.Adam(model.parameters(), lr=lr)
        first = prediction_loss(model, td).mean().item()
        for _ in range(steps):
            optimizer.zero_grad()
            loss = prediction_loss(model, td).mean()
            loss.backward()
            optimizer.step()
        return first, loss.item()

    return losses


@pytest.fixture(scope="session")
def same_statistic():
    """``same_statistic(fast, looped, rtol=1e-4)``: asserts two per-parameter statistics are equal within
    float32 tolerance, relative to each parameter's largest value (and that none is zero)."""
    def check(fast: dict, looped: dict, rtol: float = 1e-4) -> None:
        assert fast.keys() == looped.keys()
        for name, expected in looped.items():
            assert expected.abs().max() > 0, name  # a zero statistic would compare equal to anything small
            torch.testing.assert_close(fast[name], expected, rtol=rtol, atol=rtol * expected.abs().max().item(),
                                       msg=lambda m: f"{name}: {m}")

    return check


@pytest.fixture(scope="session")
def straight_scene():
    """``straight_scene(folder)``: writes ``folder/line.txt``, an ETH/UCY-format scene of three pedestrians
    on straight lines (16 s, every 0.4 s: constant velocity is exact on it); returns ``folder``."""
    def write(folder):
        rows = []
        for ped, (x0, y0, vx, vy) in enumerate([(0, 0, 1.2, 0.0), (10, -5, -0.3, 0.9), (-8, 4, 0.7, -0.7)]):
            for k in range(40):
                rows.append((10 * k, ped, x0 + 0.4 * k * vx, y0 + 0.4 * k * vy))
        (folder / "line.txt").write_text("".join("\t".join(str(v) for v in row) + "\n" for row in rows))
        return folder

    return write


@pytest.fixture(scope="session")
def learns_one_task_live():
    """``learns_one_task_live(config, env)``: ``config``'s live learner fed 8.4 s of ``env``: one task
    learned without a rollback, and a finite prediction for every pedestrian of the last frame."""
    def check(config, env) -> None:
        from scl_framework.drivers.online_learner import OnlineLearner

        with OnlineLearner(config, occupancy=env.occupancy) as learner:
            for frame in env.frames(8.4):
                learner.observe(frame.time, frame.ids, frame.positions, frame.velocities)
            assert learner.wait(120) and learner.tasks_learned == 1 and learner.stats["rollbacks"] == 0
            assert sorted(learner.predict()) == sorted(frame.ids.tolist())
            assert all(np.isfinite(p).all() for p in learner.predict().values())

    return check


# --- the one tiny run configuration -------------------------------------------------------------

TINY = {"task_length": 16.0, "val_size": 8, "stride": 5, "train": {"steps": 4, "batch_size": 8, "eval_every": 0}}
"""The tests' one tiny run configuration (``RunConfig`` fields): short tasks, a few optimiser steps.
Each variant below is this one with what its kind of test needs changed, said there."""


def _with(base: dict, **changes) -> dict:
    """``base`` with ``changes`` (a ``train`` dict replaces the base's keys it names; None drops a key)."""
    out = {**base, **{k: v for k, v in changes.items() if k != "train"}}
    if "train" in changes:
        out["train"] = {k: v for k, v in {**base["train"], **changes["train"]}.items() if v is not None}
    return {k: v for k, v in out.items() if v is not None}


def _toml(fields: dict) -> str:
    """``RunConfig`` fields as the TOML a ``--config`` file holds."""
    def value(v):
        if isinstance(v, dict):
            return "{" + ", ".join(f"{k} = {value(x)}" for k, x in v.items()) + "}"
        return str(v).lower() if isinstance(v, bool) else repr(v) if isinstance(v, str) else str(v)

    top = [f"{k} = {value(v)}" for k, v in fields.items() if k != "train"]
    return "\n".join([*top, "[train]", *(f"{k} = {value(v)}" for k, v in fields["train"].items())]) + "\n"


TINY_TOML = _toml(TINY)
"""The command-line tests' configuration file."""
TINY_RUN = _with(TINY, val_size=12, stride=4, environment_options={}, train={"batch_size": None, "eval_every": 2})
"""A reproduction's run options: 12 validation windows and an evaluation every 2 steps, so that the
curves and the significance tests have points; the default batch."""
RECORDED_CONFIG = _toml(_with(TINY, task_length=None, stride=None, val_size=10, predictor_options={"hidden": 8},
                              train={"steps": 3, "batch_size": None}))
"""Recorded streams: an 8-unit LSTM, the task length and stride of the recording's command line."""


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


def _sigkill_after_checkpoint(args, cwd, env, checkpoint_dir, wait_s: float):
    """Start ``args``, SIGKILL it ``wait_s`` seconds after its first ``stream-*.pt`` checkpoint
    appears in ``checkpoint_dir``; returns that checkpoint's path (the process is always reaped)."""
    victim = subprocess.Popen(args, cwd=cwd, stdout=subprocess.DEVNULL, stderr=subprocess.PIPE, env=env)
    try:
        deadline = time.monotonic() + 240
        while not list(checkpoint_dir.glob("stream-*.pt")):
            assert victim.poll() is None, victim.stderr.read().decode()
            assert time.monotonic() < deadline, "no checkpoint written"
            time.sleep(0.05)
        time.sleep(wait_s)
        os.kill(victim.pid, signal.SIGKILL)
        victim.wait(30)
    finally:
        if victim.poll() is None:
            victim.kill()
    [saved] = list(checkpoint_dir.glob("stream-*.pt"))
    return saved


@pytest.fixture
def sigkill_after_checkpoint():
    """``sigkill_after_checkpoint(args, cwd, env, checkpoint_dir, wait_s)`` -> the checkpoint a killed run left."""
    return _sigkill_after_checkpoint
