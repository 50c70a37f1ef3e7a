"""Foxglove scenes out: `scl stream --mcap` read back with the `mcap` reader (map, tracks, both models'
predictions at the frames' times), `--foxglove-port` received by a WebSocket client, the live learner's file."""
from __future__ import annotations

import asyncio
import json
import os
import socket
import struct
import subprocess
import sys
import time

import numpy as np
import pytest

from scl_framework.cli.main import main
from scl_framework.core.frame import DT
from scl_framework.core.maps import load_ros_map
from scl_framework.sources.bag_write import BagLayout, write_bag
from scl_framework.sources.recorded import read_tracks

OFFSET = 1_700_000_000.0
FOXGLOVE = 'plugins = ["foxglove"]\npredictor_options = {hidden = 8}\nval_size = 10\n[train]\nsteps = 5\neval_every = 0\n'


def bag_of(folder, path):
    occupancy = load_ros_map(folder / "map.yaml")
    recording = read_tracks(folder / "tracks.csv", occupancy=occupancy)
    return write_bag(path, recording.frames, "mcap", occupancy, BagLayout(time_offset=OFFSET)), recording


def decoder(schema):
    """The protobuf class of an MCAP schema (a FileDescriptorSet, as foxglove writes them)."""
    from google.protobuf import descriptor_pb2, descriptor_pool, message_factory

    pool = descriptor_pool.DescriptorPool()
    for file in descriptor_pb2.FileDescriptorSet.FromString(schema.data).file:
        pool.Add(file)
    return message_factory.GetMessageClass(pool.FindMessageTypeByName(schema.name))


def read_scene(path) -> dict[str, list]:
    """topic -> [(log time ns, decoded message)]."""
    from mcap.reader import make_reader

    out: dict[str, list] = {}
    classes = {}
    with open(path, "rb") as handle:
        for schema, channel, message in make_reader(handle).iter_messages(log_time_order=True):
            if channel.message_encoding == "json":
                value = json.loads(message.data)
            else:
                classes.setdefault(schema.id, decoder(schema))
                value = classes[schema.id].FromString(message.data)
            out.setdefault(channel.topic, []).append((message.log_time, value))
    return out


def points(line) -> np.ndarray:
    return np.array([[p.x, p.y] for p in line.points])


def stream_with_scene(tmp_path, bag, predictor: str, *extra) -> int:
    (tmp_path / "fox.toml").write_text(FOXGLOVE)
    return main(["stream", "--bag", str(bag), "--predictor", predictor, "--strategy", "vanilla", "--config",
                 "fox.toml", "--checkpoint-dir", "ck", *extra])


@pytest.mark.slow  # a whole `scl stream` with the plugins' options (imports MLflow to build the parser)
def test_the_mcap_scene_holds_map_tracks_and_predictions_at_the_frames_times(square_stream, tmp_path):
    bag, recording = bag_of(square_stream, tmp_path / "square")
    assert stream_with_scene(tmp_path, bag, "cv", "--mcap", "scene.mcap") == 0
    assert not (tmp_path / "scene.mcap.partial").exists()
    scene = read_scene(tmp_path / "scene.mcap")
    stamps = [round(f.time * 1e9) + round(OFFSET * 1e9) for f in recording.frames]
    (map_time, grid), = scene["/map"]
    occupancy = recording.frames[0].occupancy
    assert map_time == stamps[0] and grid.column_count == occupancy.shape[1] and grid.frame_id == "map"
    assert np.array_equal(np.frombuffer(grid.data, np.uint8).reshape(occupancy.shape), occupancy.occupied)
    assert (grid.pose.position.x, grid.pose.position.y) == occupancy.origin
    updates = scene["/pedestrians"]
    assert [t for t, _ in updates] == stamps  # every frame, training and held-out part, at its own stamp
    k = 30
    frame, (_, update) = recording.frames[k], updates[k]
    entities = {e.id: e for e in update.entities}
    assert set(entities) == {f"{i}/{kind}" for i in frame.ids for kind in ("past", "pretrained", "adapted")}
    for i, position, velocity in zip(frame.ids, frame.positions, frame.velocities):
        past = points(entities[f"{i}/past"].lines[0])
        seen = [f.positions[list(f.ids).index(i)] for f in recording.frames[k - 10:k + 1]]
        assert np.allclose(past, seen)  # the last 2 s of track, ending where it is now
        expected = position + np.arange(16)[:, None] * DT * velocity  # cv: straight on at its velocity, 3 s
        for kind in ("pretrained", "adapted"):
            assert np.allclose(points(entities[f"{i}/{kind}"].lines[0]), expected, atol=1e-5)
    errors = scene["/live_error"]
    assert [t for t, _ in errors] == stamps
    assert errors[0][1]["boundary"] is True and errors[1][1]["boundary"] is False
    scored = [e for _, e in errors if e["adapted"] is not None]
    assert scored and all(e["adapted"] == pytest.approx(e["pretrained"]) and e["adapted"] > 0 for e in scored)


@pytest.mark.slow
def test_the_adapted_models_predictions_differ_from_the_pre_trained_ones(square_stream, tmp_path):
    bag, _ = bag_of(square_stream, tmp_path / "square")
    assert stream_with_scene(tmp_path, bag, "lstm", "--mcap", "scene.mcap") == 0
    _, update = read_scene(tmp_path / "scene.mcap")["/pedestrians"][40]
    lines = {e.id: points(e.lines[0]) for e in update.entities if not e.id.endswith("/past")}
    agent = next(iter(lines)).split("/")[0]
    before, after = lines[f"{agent}/pretrained"], lines[f"{agent}/adapted"]
    assert before.shape == after.shape == (16, 2)
    assert np.array_equal(before[0], after[0]) and np.abs(before - after).max() > 1e-4


def test_a_failed_run_leaves_no_scene_file(tmp_path):
    from scl_framework.plugins.foxglove_scene import FoxgloveScene

    scene = FoxgloveScene()
    scene.scl_configure({"mcap": str(tmp_path / "s.mcap")})
    scene.scl_run_start(plays_frames=True)
    assert (tmp_path / "s.mcap.partial").exists()
    scene.scl_run_failed()
    assert list(tmp_path.iterdir()) == []


def test_the_live_learner_writes_its_scene(tmp_path):
    from scl_framework.core.config import RunConfig
    from scl_framework.drivers.online_learner import OnlineLearner
    from scl_framework.sources.environment import build_environment

    environment = build_environment("square", seed=0, agents=2)
    config = RunConfig(predictor="cv", strategy="vanilla", task_length=10.0, plugins=["foxglove"])
    with OnlineLearner(config, mcap=tmp_path / "live.mcap", occupancy=environment.occupancy) as learner:
        for frame in environment.frames(12):
            learner.observe(frame)
    scene = read_scene(tmp_path / "live.mcap")
    assert len(scene["/map"]) == 1 and len(scene["/pedestrians"]) == len(scene["/live_error"]) == 60
    assert scene["/pedestrians"][-1][0] == round(59 * DT * 1e9)
    kinds = {e.id.split("/")[1] for e in scene["/pedestrians"][-1][1].entities}
    assert kinds == {"past", "pretrained", "adapted"}


def free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


async def receive_scene(port: int, deadline: float) -> tuple[int, list[str]]:
    """Connect (subprotocol foxglove.sdk.v1) as soon as the server listens, subscribe to /pedestrians,
    return (scene messages received, topics advertised)."""
    import websockets

    while True:
        try:
            ws = await websockets.connect(f"ws://127.0.0.1:{port}", subprotocols=["foxglove.sdk.v1"],
                                          max_size=None)
            break
        except OSError:
            if time.monotonic() > deadline:
                raise
            await asyncio.sleep(0.2)
    received, topics, subscribed = 0, [], False
    async with ws:
        while time.monotonic() < deadline and received < 5:
            try:
                message = await asyncio.wait_for(ws.recv(), max(0.1, deadline - time.monotonic()))
            except (asyncio.TimeoutError, websockets.ConnectionClosed):
                break
            if isinstance(message, str):
                data = json.loads(message)
                if data.get("op") == "advertise":
                    topics += [c["topic"] for c in data["channels"]]
                    channel = next((c for c in data["channels"] if c["topic"] == "/pedestrians"), None)
                    if channel and not subscribed:
                        await ws.send(json.dumps({"op": "subscribe",
                                                  "subscriptions": [{"id": 1, "channelId": channel["id"]}]}))
                        subscribed = True
            elif message[0] == 1 and struct.unpack_from("<I", message, 1)[0] == 1:  # message data, our subscription
                received += 1
    return received, topics


@pytest.mark.slow
def test_a_websocket_client_receives_the_scene_while_a_stream_plays(square_stream, tmp_path):
    bags = [str(bag_of(square_stream, tmp_path / name)[0]) for name in ("first", "second")]
    (tmp_path / "fox.toml").write_text(FOXGLOVE)
    port = free_port()
    command = [sys.executable, "-m", "scl_framework.cli.main", "stream", "--bag", ",".join(bags), "--predictor",
               "lstm", "--strategy", "vanilla", "--config", "fox.toml", "--checkpoint-dir", "ck",
               "--foxglove-port", str(port)]
    env = {**os.environ, "OMP_NUM_THREADS": "1"}
    process = subprocess.Popen(command, cwd=tmp_path, env=env, stdout=subprocess.PIPE, stderr=subprocess.PIPE,
                               text=True)
    try:
        received, topics = asyncio.run(receive_scene(port, time.monotonic() + 120))
        out, err = process.communicate(timeout=120)
    finally:
        if process.poll() is None:
            process.kill()
            process.communicate()
    assert process.returncode == 0, err
    assert {"/map", "/pedestrians", "/live_error"} <= set(topics)
    assert received >= 5


def test_a_port_in_use_is_a_one_line_error_and_opens_no_file(tmp_path):
    from scl_framework.core.errors import UserError
    from scl_framework.plugins.foxglove_scene import FoxgloveScene

    with socket.socket() as taken:
        taken.bind(("127.0.0.1", 0))
        taken.listen()
        scene = FoxgloveScene()
        scene.scl_configure({"mcap": str(tmp_path / "s.mcap"), "foxglove_port": taken.getsockname()[1]})
        with pytest.raises(UserError, match="--foxglove-port .*: cannot serve on 127.0.0.1"):
            scene.scl_run_start(plays_frames=True)
    assert list(tmp_path.iterdir()) == []


def test_the_task_free_stream_refuses_a_scene():
    from scl_framework.core.errors import UserError
    from scl_framework.plugins.foxglove_scene import FoxgloveScene

    scene = FoxgloveScene()
    scene.scl_configure({"mcap": "s.mcap"})
    with pytest.raises(UserError, match="--boundaries files"):
        scene.scl_run_start(plays_frames=False)  # the task-free driver's run
    quiet = FoxgloveScene()
    quiet.scl_configure({})
    quiet.scl_run_start(plays_frames=False)  # no scene asked for: nothing to refuse
