"""ROS bags in: a known `scl simulate` stream written as real bags (ROS 1, db3, MCAP) with rosbags, in a
tracker frame that moves against the map, comes back in the map frame (`scl convert`, `scl stream --bag`)."""
from __future__ import annotations

import csv
import json
import sqlite3
from pathlib import Path

import numpy as np
import pytest

from scl_framework.cli.main import main
from scl_framework.core.maps import OccupancyMap, load_ros_map
from scl_framework.sources import bag_types
from scl_framework.sources.bag import bag_label, read_bag, read_bag_rows
from scl_framework.sources.bag_map import rotated_map
from scl_framework.sources.bag_write import BagLayout, write_bag
from scl_framework.sources.recorded import read_tracks

OFFSET = 1_700_000_000.0
"""Bag stamps: Unix seconds, as a robot records them."""
TRACKED = "spencer_tracking_msgs/msg/TrackedPersons"
NO_PLUGINS = 'plugins = []\npredictor_options = {hidden = 8}\nval_size = 10\n[train]\nsteps = 3\neval_every = 0\n'


def odom(t: float) -> tuple[float, float, float]:
    """map -> odom drifts and turns while the robot drives (linear in time: exactly interpolated)."""
    return 0.4 + 0.05 * t, -0.3 + 0.02 * t, 0.2 + 0.01 * t


TRACKER_IN_ODOM = (0.5, 0.1, 0.3)
"""odom -> tracker on /tf_static."""


def stream(folder):
    occupancy = load_ros_map(folder / "map.yaml")
    return read_tracks(folder / "tracks.csv", occupancy=occupancy), occupancy


def by_key(recording, offset: float = 0.0) -> dict:
    return {(round(f.time - offset, 3), int(i)): (p, v) for f in recording.frames
            for i, p, v in zip(f.ids, f.positions, f.velocities)}


def write(path, folder, fmt: str, msgtype: str = TRACKED, tracker_in_odom=None, **options):
    """The stream as a bag: tracks in ``odom`` (or in ``tracker``, fixed in odom by /tf_static),
    ``map -> odom`` moving in /tf, the map on /map."""
    recording, occupancy = stream(folder)
    layout = BagLayout(msgtype=msgtype, odom=odom, tracker_in_odom=tracker_in_odom, time_offset=OFFSET, **options)
    return write_bag(path, recording.frames, fmt, occupancy, layout)


def read_csv(path) -> dict:
    with open(path, newline="") as handle:
        return {(round(float(r["time"]), 3), int(r["id"])): np.array([float(r[k]) for k in ("x", "y", "vx", "vy")])
                for r in csv.DictReader(handle)}


@pytest.mark.parametrize("fmt", ["ros1", "db3", "mcap"])
def test_convert_gives_back_positions_and_velocities_in_the_map_frame(square_stream, tmp_path, fmt, capsys):
    bag = write(tmp_path / ("square.bag" if fmt == "ros1" else "square"), square_stream, fmt)
    rows = read_bag_rows(bag)
    assert rows.frame == "map" and rows.map_topic == "/map"
    from rosbags.highlevel import AnyReader

    with AnyReader([Path(bag)]) as reader:  # the tracks really are in odom, which moves in /tf
        tracks = next(c for c in reader.connections if c.topic == "/tracked_persons")
        first = reader.deserialize(next(reader.messages(connections=[tracks]))[2], tracks.msgtype)
        assert first.header.frame_id == "odom"
    assert main(["convert", str(bag), "--out", "out"]) == 0
    assert "in frame map, map from /map" in capsys.readouterr().out
    truth = read_csv(square_stream / "tracks.csv")
    got = {(round(t - OFFSET, 3), i): v for (t, i), v in read_csv(tmp_path / "out" / "tracks.csv").items()}
    assert set(got) == set(truth)
    assert max(np.abs(got[k] - truth[k]).max() for k in truth) <= 1e-6 + 1e-9  # both printed to 6 decimals
    recording, _ = stream(square_stream)
    exact = by_key(read_bag(bag)[0], OFFSET)
    for key, (p, v) in by_key(recording).items():
        assert np.abs(exact[key][0] - p).max() < 1e-9 and np.abs(exact[key][1] - v).max() < 1e-6
    converted, original = load_ros_map(tmp_path / "out" / "map.yaml"), load_ros_map(square_stream / "map.yaml")
    assert converted.origin == original.origin and converted.resolution == original.resolution
    assert np.array_equal(converted.occupied, original.occupied)


def test_the_fast_tracked_persons_decoder_gives_the_generic_decoders_rows(square_stream, tmp_path, monkeypatch):
    for fmt, name in (("ros1", "a.bag"), ("mcap", "b")):
        bag = write(tmp_path / name, square_stream, fmt)
        fast = read_bag_rows(bag)
        monkeypatch.setattr(bag_types, "fast_decoder_fits", lambda *args: False)
        slow = read_bag_rows(bag)
        monkeypatch.undo()
        order_f, order_s = np.lexsort((fast.ids, fast.times)), np.lexsort((slow.ids, slow.times))
        assert np.array_equal(fast.ids[order_f], slow.ids[order_s])
        assert np.array_equal(fast.values[order_f], slow.values[order_s])


@pytest.mark.parametrize("msgtype, fmt", [("people_msgs/msg/People", "db3"),
                                          ("pedsim_msgs/msg/TrackedPersons", "ros1")])
def test_people_and_pedsim_bags_round_trip(square_stream, tmp_path, msgtype, fmt):
    bag = write(tmp_path / ("run.bag" if fmt == "ros1" else "run"), square_stream, fmt, msgtype=msgtype,
                tracker_in_odom=TRACKER_IN_ODOM)  # a chain: tracker -> odom (static) -> map (moving)
    recording, _ = stream(square_stream)
    got, truth = by_key(read_bag(bag)[0], OFFSET), by_key(recording)
    assert set(got) == set(truth)
    assert max(np.abs(got[k][0] - truth[k][0]).max() for k in truth) < 1e-9
    assert max(np.abs(got[k][1] - truth[k][1]).max() for k in truth) < 1e-6


def test_a_velocity_free_type_gets_backward_differences_as_a_csv_without_velocities(square_stream, tmp_path):
    bag = write(tmp_path / "legs.bag", square_stream, "ros1", msgtype="leg_tracker/msg/PersonArray",
                tracker_in_odom=TRACKER_IN_ODOM)
    with open(square_stream / "tracks.csv", newline="") as src, open(tmp_path / "plain.csv", "w", newline="") as dst:
        out = csv.writer(dst)
        for row in csv.reader(src):
            out.writerow(row[:4])  # time,id,x,y: velocities derived
    plain = by_key(read_tracks(tmp_path / "plain.csv"))
    got = by_key(read_bag(bag)[0], OFFSET)
    assert set(got) == set(plain) and len(plain) > 500
    assert max(np.abs(got[k][0] - plain[k][0]).max() for k in plain) < 1e-9
    assert max(np.abs(got[k][1] - plain[k][1]).max() for k in plain) < 1e-6


def test_a_db3_without_its_message_definitions_still_reads(square_stream, tmp_path):
    bag = write(tmp_path / "bare", square_stream, "db3")
    database = next(bag.glob("*.db3"))
    with sqlite3.connect(database) as db:
        assert db.execute("SELECT COUNT(*) FROM message_definitions").fetchone()[0] > 0
        db.execute("DELETE FROM message_definitions")
    from rosbags.rosbag2 import Reader

    with Reader(bag) as reader:  # the bag really has no definitions left
        assert all(not c.msgdef.data for c in reader.connections)
    recording, _ = stream(square_stream)
    assert set(by_key(read_bag(bag)[0], OFFSET)) == set(by_key(recording))


def test_a_bare_mcap_file_reads_like_its_folder(square_stream, tmp_path):
    bag = write(tmp_path / "folder", square_stream, "mcap")
    bare = next(bag.glob("*.mcap"))
    assert bag_label(bag) == "folder"
    assert set(by_key(read_bag(bare)[0])) == set(by_key(read_bag(bag)[0]))


def test_zero_header_stamps_fall_back_to_bag_time_said_once(tmp_path, capsys):
    from scl_framework.core.frame import DT, Frame

    frames = [Frame(k * DT, [1], [[k * 0.2, 0.0]], [[1.0, 0.0]]) for k in range(40)]
    bag = write_bag(tmp_path / "zero.bag", frames, "ros1")  # the first frame is at t = 0: a zero stamp
    recording, rows = read_bag(bag)
    assert rows.stats["stamp_from_bag_time"] == 1 and len(recording.frames) == 40
    assert capsys.readouterr().err.count("zero header.stamp") == 1


def test_a_grid_with_a_turned_origin_is_placed_in_the_map_frame():
    occupied = np.zeros((4, 10), bool)
    occupied[0, 9] = True  # the far end of the grid's first row: 0.95 m along its x axis
    straight = rotated_map(occupied, 0.1, 2.0, 3.0, 0.0)
    turned = rotated_map(occupied, 0.1, 2.0, 3.0, np.pi / 2)  # x along the map's y
    assert straight.is_occupied(np.array([2.95, 3.05])) and isinstance(turned, OccupancyMap)
    assert turned.is_occupied(np.array([1.95, 3.95]))
    assert not turned.is_occupied(np.array([2.95, 3.05]))
    assert turned.occupied.sum() == 1


@pytest.mark.slow
def test_scl_stream_on_a_bag_gives_the_run_result_of_the_csv(square_stream, tmp_path):
    bag = write(tmp_path / "square", square_stream, "mcap")
    (tmp_path / "tiny.toml").write_text(NO_PLUGINS)
    common = ["--predictor", "lstm", "--strategy", "ewc", "--config", "tiny.toml", "--checkpoint-dir", "ck"]
    assert main(["stream", "--bag", str(bag), "--json", "bag.json", *common]) == 0
    assert main(["stream", "--tracks", str(square_stream / "tracks.csv"), "--maps", str(square_stream / "map.yaml"),
                 "--json", "csv.json", *common]) == 0
    a, b = (json.loads((tmp_path / name).read_text()) for name in ("bag.json", "csv.json"))
    assert a["tasks"] == b["tasks"] == ["square"]
    for key in ("ade", "fde", "forgotten_ade", "seq_end_ade", "seq_end_fde", "before_ade", "n_train", "n_val",
                "n_val_tracks"):
        assert np.allclose(a[key], b[key], rtol=1e-6, atol=1e-7), key


def test_a_study_environment_may_be_a_bag(square_stream, tmp_path):
    from scl_framework.core.config import RunConfig
    from scl_framework.experiments.study import load_study, study_tasks

    write(tmp_path / "lab.mcap.d", square_stream, "mcap")
    (tmp_path / "study.toml").write_text('[environments.lab]\nbag = "lab.mcap.d"\ntracks_topic = "/tracked_persons"\n'
                                         '[environments.sim]\nenv = "square"\n')
    study = load_study(tmp_path / "study.toml")
    entry = study.environments["lab"]
    assert entry.recorded and entry.bag.endswith("lab.mcap.d") and entry.digest
    task = study_tasks(study.environments, ["lab"], RunConfig(tasks=["lab"]))[0]
    recording, _ = stream(square_stream)
    frames = list(task.train_frames()) + list(task.val_frames())
    assert len(frames) == len(recording.frames)
    assert frames[0].occupancy is not None and frames[0].occupancy.occupied.any()


def test_the_bag_read_benchmark_reads_every_row():
    from scl_framework.experiments.bench_bag import TRACKS_PER_MESSAGE, bag_read_rows_per_s

    rates = bag_read_rows_per_s(messages=300, repeats=2)
    assert len(rates) == 2 and all(np.isfinite(r) and r > 0 for r in rates) and TRACKS_PER_MESSAGE == 5


def message(store, name: str, **given):
    """A message of type ``name`` with every field zero / empty except ``given`` (nested: dicts)."""
    from rosbags.interfaces import Nodetype

    def value(desc):
        kind, detail = desc
        if kind == Nodetype.BASE:
            base = detail[0]
            return "" if base == "string" else False if base == "bool" else 0.0 if base.startswith("float") else 0
        if kind == Nodetype.NAME:
            return message(store, detail)
        inner, length = detail
        if inner[0] == Nodetype.BASE and inner[1][0] != "string":  # numeric arrays are numpy arrays
            return np.zeros(length if kind == Nodetype.ARRAY else 0, np.dtype(inner[1][0]))
        return [value(inner) for _ in range(length if kind == Nodetype.ARRAY else 0)]

    fields = {}
    for field, desc in store.fielddefs[name][1]:
        if field in given:
            v = given[field]
            fields[field] = message(store, desc[1], **v) if isinstance(v, dict) else v
        else:
            fields[field] = value(desc)
    return store.types[name](**fields)


@pytest.mark.parametrize("ros1", [True, False])
def test_every_shipped_tracker_type_serializes_and_gives_its_rows(ros1):
    store = bag_types.build_typestore(ros1, {})
    serialize, decode = ((store.serialize_ros1, store.deserialize_ros1) if ros1 else
                         (store.serialize_cdr, store.deserialize_cdr))
    point = {"x": 1.5, "y": -2.0, "z": 0.1}
    pedestrian = message(store, "derived_object_msgs/msg/Object", id=7, classification=4,
                         pose={"position": point}, twist={"linear": {"x": 0.5, "y": 0.25, "z": 0.0}})
    car = message(store, "derived_object_msgs/msg/Object", id=8, classification=6)
    zed_ok = message(store, "zed_msgs/msg/Object", label="Person", label_id=3, tracking_state=1,
                     position=np.array([1.5, -2.0, 0.1], np.float32), velocity=np.array([0.5, 0.25, 0], np.float32))
    zed_lost = message(store, "zed_msgs/msg/Object", label="Person", label_id=4, tracking_state=2)
    detection = message(store, "vision_msgs/msg/Detection3D", id="person-9", bbox={"center": {"position": point}})
    cases = {
        "derived_object_msgs/msg/ObjectArray": ({"objects": [pedestrian, car]}, 7, (0.5, 0.25)),
        "zed_msgs/msg/ObjectsStamped": ({"objects": [zed_ok, zed_lost]}, 3, (0.5, 0.25)),
        "vision_msgs/msg/Detection3DArray": ({"detections": [detection]}, "person-9", None),
    }
    for name, (fields, track, velocity) in cases.items():
        decoded = decode(serialize(message(store, name, **fields), name), name)
        rows = list(bag_types.TRACKER_TYPES[name].rows(decoded))
        assert len(rows) == 1 and rows[0][0] == track, name
        assert np.allclose(rows[0][1:3], (1.5, -2.0)), name
        assert np.allclose(rows[0][4:6], velocity) if velocity else np.isnan(rows[0][4]), name


def test_convert_without_a_map_writes_the_tracks_in_the_trackers_frame(tmp_path, capsys):
    from scl_framework.core.frame import DT, Frame

    frames = [Frame(1.0 + k * DT, [4], [[k * 0.2, 1.0]], [[1.0, 0.0]]) for k in range(20)]
    bag = write_bag(tmp_path / "nomap.bag", frames, "ros1", layout=BagLayout(frame="base_link"))
    assert main(["convert", str(bag), "--out", "out"]) == 0
    assert "no map" in capsys.readouterr().out
    assert sorted(p.name for p in (tmp_path / "out").iterdir()) == ["tracks.csv"]
    rows = read_csv(tmp_path / "out" / "tracks.csv")
    assert len(rows) == 20 and np.allclose(rows[(round(1.0 + 5 * DT, 3), 4)], [1.0, 1.0, 1.0, 0.0])
