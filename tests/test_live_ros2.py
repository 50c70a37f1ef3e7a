"""``scl live`` and ``scl play --ros2`` on a real DDS domain (cyclonedds on both sides, no stub):
a simulated stream played with its map and a moving ``map -> odom``, learned live, its predictions
heard in the map frame, the run result against ``scl stream`` on the same file; and a node killed
with SIGKILL mid-stream that goes on with ``--resume``, MLflow holding every task's metrics once.

Each test has a DDS domain of its own (a random id) with discovery on the loopback interface only
(``ROS_AUTOMATIC_DISCOVERY_RANGE=LOCALHOST``), so that tests never hear each other."""
from __future__ import annotations

import collections
import json
import os
import random
import signal
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pytest

from scl_framework.core import checkpoint_io

CONFIG = {"predictor_options": {"hidden": 8}, "val_size": 10, "train": {"steps": 5, "eval_every": 0}}
LEARNER = ["--predictor", "lstm", "--strategy", "ewc", "--config", "c.json", "--val-fraction", "0.35"]
"""A small learner (the node must keep up with a stream played faster than recorded on a shared
2-core machine), the held-out part large enough for validation windows in 20 s tasks."""
TOLERANCE_M = 1e-3
"""How far a live run's errors may lie from ``scl stream``'s on the same file. The node hears every
frame (reliable QoS, a 100-deep reader, the player waiting for it) with the file's steps, so live
timing changes neither the tasks nor the examples; what differs is the inputs' rounding: positions
and velocities come back from odom through /tf, whose drift is sampled every 0.1 s and differentiated
(~3e-5 m in the errors here). 1 mm is far above that and far below any effect of learning."""


def _env(tmp_path: Path) -> dict[str, str]:
    env = {k: v for k, v in os.environ.items() if k not in ("CYCLONEDDS_URI", "ROS_LOCALHOST_ONLY", "ROS_STATIC_PEERS")}
    return {**env, "ROS_AUTOMATIC_DISCOVERY_RANGE": "LOCALHOST", "ROS_DOMAIN_ID": str(random.randint(1, 200)),
            "OMP_NUM_THREADS": "1", "MLFLOW_DISABLE_TELEMETRY": "true", "PYTHONUNBUFFERED": "1"}


def _scl(args, cwd: Path, env, log: str) -> subprocess.Popen:
    out = open(cwd / log, "w")
    return subprocess.Popen([sys.executable, "-m", "scl_framework.cli.main", *args], cwd=cwd, env=env,
                            stdout=out, stderr=subprocess.STDOUT)


def _wait_for(condition, timeout: float, what: str) -> None:
    deadline = time.monotonic() + timeout
    while not condition():
        assert time.monotonic() < deadline, f"timed out waiting for {what}"
        time.sleep(0.2)


def _said(path: Path, text: str):
    return lambda: path.exists() and text in path.read_text()


@pytest.fixture(scope="module")
def stream(tmp_path_factory) -> Path:
    """A 40 s hall stream with its map, as scl simulate writes it."""
    folder = tmp_path_factory.mktemp("stream")
    done = subprocess.run([sys.executable, "-m", "scl_framework.cli.main", "simulate", "--env", "hall", "--agents",
                           "6", "--duration", "40", "--seed", "0", "--out", str(folder)], capture_output=True, text=True)
    assert done.returncode == 0, done.stderr
    return folder


def _listen(env):
    """A subscriber of its own on the node's outputs, in this process."""
    from scl_framework.sources.ros2_types import Participant

    participant = Participant(env=env)
    return participant, {"predictions": participant.reader("/scl/predictions",
                                                           "trajectory_msgs/msg/MultiDOFJointTrajectory"),
                         "markers": participant.reader("/scl/markers", "visualization_msgs/msg/MarkerArray")}


@pytest.mark.slow
def test_a_played_stream_is_learned_live_as_scl_stream_learns_the_file(stream, tmp_path):
    from scl_framework.cli.main import main
    from scl_framework.sources.recorded import read_tracks
    from scl_framework.sources.ros2_types import stamp_ns

    env = _env(tmp_path)
    (tmp_path / "c.json").write_text(json.dumps({**CONFIG, "plugins": []}))
    live = _scl(["live", *LEARNER, "--task-length", "20", "--adapt-every", "0", "--json", "live.json",
                 "--checkpoint-dir", "ck"], tmp_path, env, "live.log")
    _participant, readers = _listen(env)
    heard = {"predictions": [], "markers": []}
    try:
        _wait_for(_said(tmp_path / "live.log", "looking for the tracker topic"), 240, "scl live to start")
        play = _scl(["play", str(stream / "tracks.csv"), "--map", str(stream / "map.yaml"), "--ros2", "--rate", "3"],
                    tmp_path, env, "play.log")
        while play.poll() is None or any(heard[k] == [] for k in heard):
            for name, reader in readers.items():
                heard[name] += [reader.decode(data) for data, _ in reader.take()]
            time.sleep(0.05)
            assert play.poll() in (None, 0), (tmp_path / "play.log").read_text()
        live.send_signal(signal.SIGINT)
        assert live.wait(240) == 0, (tmp_path / "live.log").read_text()
    finally:
        live.kill()
    result = json.loads((tmp_path / "live.json").read_text())
    first = result["learned_tasks"][0]["start"]
    # predictions from the stream's first frame on, in the map frame, and markers with them
    predictions, markers = heard["predictions"], heard["markers"]
    assert predictions[0].header.frame_id == "map" and predictions[0].joint_names
    assert stamp_ns(predictions[0].header.stamp) * 1e-9 == pytest.approx(first, abs=1e-6)
    assert len(predictions[0].points) == 15 and predictions[0].points[-1].time_from_start.sec == 3
    marker = markers[0].markers[0]
    assert marker.header.frame_id == "map" and stamp_ns(marker.header.stamp) == stamp_ns(predictions[0].header.stamp)
    starts = np.array([[p.x, p.y] for p in marker.points[::2]])[::15]  # each person's path begins where it is
    frame = read_tracks(stream / "tracks.csv").frames[0]  # the file, in the map frame: odom's drift undone
    where = dict(zip(frame.ids.tolist(), frame.positions))
    assert np.abs(starts - np.array([where[int(n)] for n in predictions[0].joint_names])).max() < 1e-6
    assert result["live"]["frames"] == result["live"]["predictions_published"] == 200
    # the same file through scl stream: the same tasks, examples and validation sets, the same errors
    assert main(["stream", "--tracks", str(stream / "tracks.csv"), "--maps", str(stream / "map.yaml"),
                 *LEARNER, "--task-length", "20", "--json", str(tmp_path / "stream.json"), "--checkpoint-dir",
                 str(tmp_path / "ck"), "--tracking-uri", f"sqlite:///{tmp_path / 'mlflow.db'}"]) == 0
    offline = json.loads((tmp_path / "stream.json").read_text())
    spans = [offline["environments"][label]["span_s"] for label in offline["tasks"]]
    live_spans = [t[k] - first for t in result["learned_tasks"] for k in ("start", "end")]
    assert live_spans == pytest.approx([t for span in spans for t in span], abs=1e-6)
    assert result["n_train"] == offline["n_train"] and result["n_val"] == offline["n_val"]
    n = len(spans)
    for key in ("ade", "fde"):
        live_seen = [result[key][i][j] for i in range(n) for j in range(i + 1)]  # a live learner cannot see ahead
        assert live_seen == pytest.approx([offline[key][i][j] for i in range(n) for j in range(i + 1)], abs=TOLERANCE_M)
        assert result[f"before_{key}"] == pytest.approx(offline[f"before_{key}"], abs=TOLERANCE_M)
    assert result["seq_end_ade"] == pytest.approx(offline["seq_end_ade"], abs=TOLERANCE_M)
    assert result["serving"][0]["model"] == "adapted" and result["boundary_detector"] == "fixed"


@pytest.mark.slow
def test_a_node_killed_mid_stream_goes_on_from_its_checkpoint_and_logs_every_task_once(stream, tmp_path):
    import mlflow

    env = _env(tmp_path)
    (tmp_path / "c.json").write_text(json.dumps(CONFIG))
    uri = f"sqlite:///{tmp_path / 'mlflow.db'}"
    flags = ["live", *LEARNER, "--serve", "adapted", "--task-length", "10", "--adapt-every", "3", "--checkpoint-dir", "ck",
             "--tracking-uri", uri]
    play = _scl(["play", str(stream / "tracks.csv"), "--map", str(stream / "map.yaml"), "--ros2", "--rate", "3",
                 "--loop"], tmp_path, env, "play.log")
    live = _scl(flags, tmp_path, env, "live.log")
    resumed = live
    try:
        def learned(at_least: int, in_progress: bool = False):
            def check() -> bool:
                saved = list((tmp_path / "ck").glob("live-*.pt"))
                state = checkpoint_io.load(saved[0]) if saved else None
                return bool(state) and state["tasks_learned"] >= at_least and (
                    not in_progress or state["progress"]["task"]["examples"] is not None)
            return check

        _wait_for(learned(1, in_progress=True), 300, "a task learned and the next one under way")
        live.send_signal(signal.SIGKILL)
        assert live.wait(60) == -9
        [saved] = (tmp_path / "ck").glob("live-*.pt")
        killed = checkpoint_io.load(saved)
        before, in_progress = killed["tasks_learned"], killed["progress"]["task"]
        resumed = _scl([*flags, "--resume", "--json", "resumed.json"], tmp_path, env, "resumed.log")
        _wait_for(learned(before + 1), 300, "a task learned after the restart")
        resumed.send_signal(signal.SIGINT)
        assert resumed.wait(240) == 0, (tmp_path / "resumed.log").read_text()
    finally:
        for process in (live, resumed, play):
            process.kill()
    result = json.loads((tmp_path / "resumed.json").read_text())
    tasks = result["learned_tasks"]
    assert len(tasks) == result["tasks_learned"] > before  # the tasks before the kill, and more
    # the task in progress went on where it began, with the examples it had
    assert tasks[before]["start"] == pytest.approx(in_progress["start"])
    assert tasks[before]["examples"] >= len(in_progress["examples"]) > 0
    client = mlflow.MlflowClient(uri)
    [run] = client.search_runs([e.experiment_id for e in client.search_experiments()])
    assert run.info.status == "FINISHED" and run.info.run_id == result["mlflow_run_id"]
    for index, (label, n_val) in enumerate(zip(result["tasks"], result["n_val"])):
        steps = [m.step for m in client.get_metric_history(run.info.run_id, f"ade/{label}")]
        assert len(steps) == len(set(steps)), f"{label} logged twice: {steps}"
        assert len(steps) == (len(tasks) - index if n_val else 0), f"{label}: {steps}"  # once after each task
    losses = collections.Counter(m.step for m in client.get_metric_history(run.info.run_id, "loss/task"))
    assert set(losses.values()) == {1}, "a training step logged twice"
    assert sorted(losses) == list(range(1, max(losses) + 1)) or sorted(losses) == list(range(max(losses)))
