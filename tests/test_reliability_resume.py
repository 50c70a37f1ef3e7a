"""kill -9 of a real `scl stream` in the middle of an adaptation, then --resume: same result, no task lost."""
from __future__ import annotations

import json
import subprocess
import sys

import pytest
import torch

from scl_framework.core import checkpoint_io as checkpoint
from scl_framework.learning.hookspecs import hookimpl

# enough optimiser steps per task that the kill lands inside an adaptation
CONFIG = 'predictor_options = {hidden = 8}\nval_size = 10\n[train]\nsteps = 1000\neval_every = 250\n'


def stream_args(tracker, tmp_path, *extra):
    return [sys.executable, "-m", "scl_framework.cli.main", "stream", "--tracks", str(tmp_path / "robot.csv"),
            "--columns", tracker.columns, "--time-unit", "ms", "--task-length", "30", "--predictor", "lstm",
            "--strategy", "vanilla", "--config", str(tmp_path / "c.toml"), *extra]


@pytest.fixture
def recorded(tracker, tmp_path):
    tracker.write(tmp_path / "robot.csv", seconds=100)
    (tmp_path / "c.toml").write_text(CONFIG)
    return tmp_path


def test_checkpoint_is_plain_and_loads_weights_only(tmp_path):
    from tensordict import TensorDict
    state = {"model": {"w": torch.ones(2)}, "coreset": TensorDict({"x": torch.zeros(3, 2)}, batch_size=[3])}
    checkpoint.save_atomic(state, tmp_path / "c.pt")
    raw = torch.load(tmp_path / "c.pt", weights_only=True)  # no pickled objects in the file
    assert isinstance(raw["coreset"], dict)
    back = checkpoint.load(tmp_path / "c.pt")
    assert torch.equal(back["coreset"]["x"], torch.zeros(3, 2)) and back["coreset"].batch_size == (3,)
    assert [p.name for p in tmp_path.iterdir()] == ["c.pt"]  # no temporary file left behind


@pytest.mark.slow
def test_sigkill_mid_adaptation_then_resume_gives_the_uninterrupted_result(tracker, recorded, sigkill_after_checkpoint):
    run_dir, ref_dir = recorded / "run", recorded / "ref"
    run_dir.mkdir(), ref_dir.mkdir()
    uri = f"sqlite:///{recorded / 'mlflow.db'}"
    ckpt_dir = run_dir / "ckpt"
    # 0.5 s after task 0's checkpoint: inside the adaptation to task 1 (aggregating it takes ~0.1 s, 1000 steps seconds)
    saved = sigkill_after_checkpoint(stream_args(tracker, recorded, "--checkpoint-dir", str(ckpt_dir), "--tracking-uri", uri),
                                     run_dir, tracker.env, ckpt_dir, 0.5)
    assert checkpoint.load(saved)["tasks_learned"] == 1, "the kill did not land in task 1's adaptation"

    resumed = subprocess.run(stream_args(tracker, recorded, "--checkpoint-dir", str(ckpt_dir), "--resume", "--json",
                                         "r.json", "--tracking-uri", uri), cwd=run_dir, capture_output=True,
                             text=True, timeout=300, env=tracker.env)
    assert resumed.returncode == 0, resumed.stderr
    reference = subprocess.run(stream_args(tracker, recorded, "--checkpoint-dir", str(ref_dir / "ckpt"), "--json",
                                           "r.json", "--tracking-uri", uri), cwd=ref_dir, capture_output=True,
                               text=True, timeout=300, env=tracker.env)
    assert reference.returncode == 0, reference.stderr
    got, want = (json.loads((d / "r.json").read_text()) for d in (run_dir, ref_dir))
    assert got["tasks"] == want["tasks"] == ["robot-t0", "robot-t1", "robot-t2"]
    for key in ("ade", "fde", "ade_std", "before_ade", "n_train", "n_val", "seq_end_ade", "forgotten_ade"):
        assert got[key] == want[key], key
    assert len(got["timing"]["adapt_s"]) == 3  # every task learned once: no task lost or repeated
    assert got["curve"]["step"] == want["curve"]["step"]

    import mlflow  # the resumed run continued the interrupted run's MLflow record, with no step twice
    client = mlflow.MlflowClient(uri)
    [killed_run] = [r for r in client.search_runs(client.get_experiment_by_name("scl").experiment_id)
                    if r.info.run_id != want["mlflow_run_id"]]
    assert got["mlflow_run_id"] == killed_run.info.run_id
    assert client.get_run(got["mlflow_run_id"]).info.status == "FINISHED"
    steps = [m.step for m in client.get_metric_history(got["mlflow_run_id"], "loss/task")]
    assert sorted(steps) == [m.step for m in client.get_metric_history(want["mlflow_run_id"], "loss/task")]
    assert len(steps) == len(set(steps)) == 3 * 1000


@pytest.mark.slow
def test_resume_refuses_a_checkpoint_of_another_configuration(tracker, recorded):
    ckpt_dir = recorded / "ckpt"
    (recorded / "c.toml").write_text(CONFIG.replace("steps = 1000", "steps = 2"))
    first = subprocess.run(stream_args(tracker, recorded, "--checkpoint-dir", str(ckpt_dir), "--tracking-uri",
                                       f"sqlite:///{recorded / 'mlflow.db'}"), cwd=recorded, capture_output=True,
                           text=True, timeout=300, env=tracker.env)
    assert first.returncode == 0, first.stderr
    [saved] = list(ckpt_dir.glob("stream-*.pt"))
    state = checkpoint.load(saved)
    state["fingerprint"] = "something else"
    checkpoint.save_atomic(state, saved)
    again = subprocess.run(stream_args(tracker, recorded, "--checkpoint-dir", str(ckpt_dir), "--resume", "--tracking-uri",
                                       f"sqlite:///{recorded / 'mlflow.db'}"), cwd=recorded, capture_output=True,
                           text=True, timeout=300, env=tracker.env)
    assert again.returncode == 2 and "checkpoint of another configuration" in again.stderr


class Crash:
    """Interrupts the run when task ``at`` starts (the process dies there; its checkpoint stays)."""

    def __init__(self, at: int) -> None:
        self.at = at

    @hookimpl
    def scl_before_task(self, task) -> None:
        if task.index == self.at:
            raise KeyboardInterrupt


@pytest.mark.parametrize("strategy", ["ewc+coreset", "si"])
def test_resume_restores_strategy_state(tmp_path, strategy):
    from scl_framework.core.config import RunConfig
    from scl_framework.drivers.sequence import run_sequence
    from scl_framework.learning.trainer import TrainConfig

    def config():
        return RunConfig(predictor="lstm", strategy=strategy, tasks=["synthetic"] * 3, task_length=16.0,
                         val_size=8, stride=5, predictor_options={"hidden": 8}, plugins=[],
                         strategy_options={"coreset": {"size": 10, "update": 4}} if "coreset" in strategy else {},
                         train=TrainConfig(steps=6, batch_size=8, eval_every=3))

    path = tmp_path / "run.pt"
    with pytest.raises(KeyboardInterrupt):
        run_sequence(config(), checkpoint=path, extra_plugins=[Crash(at=2)])
    assert checkpoint.load(path)["tasks_learned"] == 2
    resumed = run_sequence(config(), checkpoint=path, resume=True).result
    straight = run_sequence(config()).result
    for key in ("ade", "fde", "before_ade", "n_train", "seq_end_ade"):
        assert resumed[key] == straight[key], key
