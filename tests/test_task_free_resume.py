"""kill -9 of a real task-free `scl stream --boundaries error-drift`, then --resume: the uninterrupted result."""
from __future__ import annotations

import json
import os
import subprocess
import sys

import pytest

from scl_framework.core import checkpoint_io

COMPARED = ("tasks", "ade", "fde", "ade_std", "before_ade", "forgotten_ade", "seq_end_ade", "n_train", "n_val",
            "boundaries", "true_boundaries", "boundary_scores", "learned_tasks", "bwt", "fwt")
# enough optimiser steps per adaptation that the kill lands between two of them
CONFIG = "predictor_options = {hidden = 8}\nval_size = 10\nstride = 5\n[train]\nsteps = 300\neval_every = 0\n"


def stream_args(tmp_path, *extra):
    return [sys.executable, "-m", "scl_framework.cli.main", "stream", "--tracks", "easy.csv,hard.csv",
            "--boundaries", "error-drift", "--adapt-every", "8", "--min-task-length", "10", "--predictor", "lstm",
            "--strategy", "ewc", "--config", str(tmp_path / "c.toml"),
            "--tracking-uri", f"sqlite:///{tmp_path / 'mlflow.db'}", *extra]


@pytest.mark.slow
def test_sigkill_of_a_task_free_stream_then_resume_gives_the_uninterrupted_result(tmp_path, write_stream,
                                                                                   sigkill_after_checkpoint):
    write_stream(tmp_path / "easy.csv", "straight", 40.0)
    write_stream(tmp_path / "hard.csv", "circles", 40.0)
    (tmp_path / "c.toml").write_text(CONFIG)
    env = {**os.environ, "OMP_NUM_THREADS": "1", "MLFLOW_DISABLE_TELEMETRY": "true"}
    ckpt = tmp_path / "ckpt"
    saved = sigkill_after_checkpoint(stream_args(tmp_path, "--checkpoint-dir", str(ckpt)), tmp_path, env, ckpt,
                                     0.3)  # after the first adaptation learned and saved
    position = checkpoint_io.load(saved)
    assert position["driver"] == "task-free" and "detector" in position["parts"]
    windows = round(80.0 / 0.2)
    assert 0 < position["progress"]["k"] < windows, "the kill did not land inside the stream"

    resumed = subprocess.run(stream_args(tmp_path, "--checkpoint-dir", str(ckpt), "--resume", "--json", "r.json"),
                             cwd=tmp_path, capture_output=True, text=True, timeout=300, env=env)
    assert resumed.returncode == 0, resumed.stderr
    reference = subprocess.run(stream_args(tmp_path, "--checkpoint-dir", str(tmp_path / "ref"), "--json",
                                           "ref.json"), cwd=tmp_path, capture_output=True, text=True, timeout=300,
                               env=env)
    assert reference.returncode == 0, reference.stderr
    got, want = (json.loads((tmp_path / name).read_text()) for name in ("r.json", "ref.json"))
    for key in COMPARED:
        assert got[key] == want[key], key
    assert len(got["timing"]["adapt_s"]) == len(want["timing"]["adapt_s"])  # no adaptation lost or repeated
    assert got["curve"]["step"] == want["curve"]["step"]


def test_numpy_state_of_a_detector_survives_a_weights_only_checkpoint(tmp_path):
    import numpy as np
    import torch

    state = {"window": np.arange(6, dtype=np.float64).reshape(2, 3), "count": np.int64(4), "mean": np.float32(0.5)}
    checkpoint_io.save_atomic({"parts": {"detector": state}}, tmp_path / "c.pt")
    torch.load(tmp_path / "c.pt", weights_only=True)  # nothing pickled
    back = checkpoint_io.load(tmp_path / "c.pt")["parts"]["detector"]
    assert isinstance(back["window"], np.ndarray) and np.array_equal(back["window"], state["window"])
    assert back["count"] == 4 and isinstance(back["count"], int) and back["mean"] == 0.5
