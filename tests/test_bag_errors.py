"""Bad bags: each case is one line naming the bag and the topic, type or frames, exit 2, and no output file."""
from __future__ import annotations

import pytest

from scl_framework.cli.main import main
from scl_framework.core.frame import DT, Frame
from scl_framework.core.maps import OccupancyMap
from scl_framework.sources import bag_types
from scl_framework.sources.bag_write import BagLayout, write_bag


def frames(n: int = 40, t0: float = 1.0):
    return [Frame(t0 + k * DT, [1, 2], [[k * 0.2, 0.0], [0.0, k * 0.2]], [[1.0, 0.0], [0.0, 1.0]]) for k in range(n)]


def convert(capsys, bag, *extra) -> str:
    code = main(["convert", str(bag), "--out", "out", *extra])
    err = capsys.readouterr().err
    assert code == 2, err
    lines = err.strip().splitlines()
    assert len(lines) == 1, err
    return lines[0]


def nothing_written(tmp_path) -> bool:
    out = tmp_path / "out"
    return not out.exists() or not any(out.iterdir())


def extra_topic(path, topic: str, msgtype: str, messages: int = 1):
    """A ROS 2 MCAP bag with one topic of ``msgtype`` (``messages`` of them; 0: a connection and no message)."""
    from rosbags.rosbag2 import StoragePlugin, Writer

    store = bag_types.build_typestore(False, {})
    with Writer(path, version=9, storage_plugin=StoragePlugin.MCAP) as writer:
        connection = writer.add_connection(topic, msgtype, typestore=store)
        message = store.types[msgtype]() if msgtype == "std_msgs/msg/Empty" else None
        for k in range(messages):
            writer.write(connection, (k + 1) * 10**9, store.serialize_cdr(message, msgtype))
    return path


def test_a_bag_with_no_supported_topic_lists_its_topics_and_types(tmp_path, capsys):
    bag = extra_topic(tmp_path / "empty", "/chatter", "std_msgs/msg/Empty")
    line = convert(capsys, bag)
    assert str(bag) in line and "no topic of a supported tracker type" in line
    assert "/chatter (std_msgs/msg/Empty)" in line and nothing_written(tmp_path)


def test_a_topic_of_an_unknown_message_type_is_named_with_its_type(tmp_path, capsys):
    bag = extra_topic(tmp_path / "other", "/chatter", "std_msgs/msg/Empty")
    line = convert(capsys, bag, "--tracks-topic", "/chatter")
    assert str(bag) in line and "topic /chatter has message type std_msgs/msg/Empty" in line
    assert "no supported tracker type" in line and nothing_written(tmp_path)


def test_several_tracker_topics_are_listed_as_candidates(tmp_path, capsys):
    from rosbags.rosbag1 import Writer

    store = bag_types.build_typestore(True, {})
    bag = tmp_path / "two.bag"
    with Writer(bag) as writer:
        for topic, msgtype in (("/a", "people_msgs/msg/People"), ("/b", "leg_tracker/msg/PersonArray")):
            writer.add_connection(topic, msgtype, typestore=store)
    line = convert(capsys, bag)
    assert "several tracker topics: /a (people_msgs/msg/People), /b (leg_tracker/msg/PersonArray)" in line
    assert "--tracks-topic" in line and nothing_written(tmp_path)


def test_a_missing_transform_names_both_frames_and_the_stamp(tmp_path, capsys):
    occupancy = OccupancyMap.empty(10, 10)
    bag = write_bag(tmp_path / "noodom.bag", frames(), "ros1", occupancy, BagLayout(odom=lambda t: (0.0, 0.0, 0.0)))
    # the same bag without /tf: tracks in odom, the map in map
    from rosbags.rosbag1 import Reader, Writer

    stripped = tmp_path / "stripped.bag"
    with Reader(bag) as reader, Writer(stripped) as writer:
        connections = {}
        for connection, stamp, raw in reader.messages():
            if connection.topic == "/tf":
                continue
            if connection.topic not in connections:
                connections[connection.topic] = writer.add_connection(connection.topic, connection.msgtype,
                                                                      msgdef=connection.msgdef.data,
                                                                      md5sum=connection.digest)
            writer.write(connections[connection.topic], stamp, raw)
    line = convert(capsys, stripped)
    assert str(stripped) in line and "no transform from frame 'odom' to frame 'map'" in line
    assert nothing_written(tmp_path)


def test_a_transform_that_ends_before_the_tracks_names_the_stamp(tmp_path, capsys):
    import numpy as np

    occupancy = OccupancyMap.empty(10, 10)
    bag = write_bag(tmp_path / "short", frames(), "mcap", occupancy, BagLayout(odom=lambda t: (0.1 * t, 0.0, 0.0)))
    from rosbags.rosbag2 import Reader, StoragePlugin, Writer

    cut = tmp_path / "cut"
    last_tf = None
    with Reader(bag) as reader, Writer(cut, version=9, storage_plugin=StoragePlugin.MCAP) as writer:
        connections = {}
        for connection, stamp, raw in reader.messages():
            if connection.topic == "/tf" and stamp > 5 * 10**9:
                continue  # /tf stops at 5 s; the tracks go on to 8.8 s
            if connection.topic == "/tf":
                last_tf = stamp
            if connection.topic not in connections:
                connections[connection.topic] = writer.add_connection(
                    connection.topic, connection.msgtype, msgdef=connection.msgdef.data, rihs01=connection.digest)
            writer.write(connections[connection.topic], stamp, raw)
    line = convert(capsys, cut)
    assert "no transform from frame 'odom' to frame 'map' at stamp 5.2" in line
    assert f"known from 0.000000000 to {last_tf * 1e-9:.9f}" in line and np.isfinite(last_tf)
    assert nothing_written(tmp_path)


def test_a_map_topic_without_messages_is_named(tmp_path, capsys):
    from rosbags.rosbag2 import StoragePlugin, Writer

    source = write_bag(tmp_path / "tracks", frames(), "mcap")
    from rosbags.rosbag2 import Reader

    bag = tmp_path / "nomap"
    store = bag_types.build_typestore(False, {})
    with Reader(source) as reader, Writer(bag, version=9, storage_plugin=StoragePlugin.MCAP) as writer:
        writer.add_connection("/map", bag_types.OCCUPANCY_GRID, typestore=store)
        connections = {}
        for connection, stamp, raw in reader.messages():
            if connection.topic not in connections:
                connections[connection.topic] = writer.add_connection(connection.topic, connection.msgtype,
                                                                      typestore=store)
            writer.write(connections[connection.topic], stamp, raw)
    line = convert(capsys, bag)
    assert str(bag) in line and "map topic /map has no message" in line and nothing_written(tmp_path)


@pytest.mark.parametrize("layout", ["bag", "mcap", "db3", "garbage"])
def test_an_unreadable_or_truncated_bag_is_one_line(tmp_path, capsys, layout):
    if layout == "garbage":
        bag = tmp_path / "noise.mcap"
        bag.write_bytes(b"not a bag at all" * 100)
    else:
        written = write_bag(tmp_path / ("whole.bag" if layout == "bag" else "whole"), frames(200),
                            "ros1" if layout == "bag" else layout)
        whole = written if layout == "bag" else next(written.glob(f"*.{layout}"))
        data = whole.read_bytes()
        bag = tmp_path / f"cut.{layout}"
        bag.write_bytes(data[: len(data) // 2])
    line = convert(capsys, bag)
    assert str(bag) in line and "unreadable or truncated bag" in line and nothing_written(tmp_path)


def test_a_missing_bag_and_a_non_bag_file_are_one_line(tmp_path, capsys):
    assert "bag not found" in convert(capsys, tmp_path / "nowhere.bag")
    (tmp_path / "tracks.csv").write_text("time,id,x,y\n")
    assert "not a bag" in convert(capsys, tmp_path / "tracks.csv")


@pytest.mark.slow  # builds the stream parser with every plugin (imports MLflow)
def test_scl_stream_refuses_bags_with_csv_options(tmp_path, capsys):
    bag = write_bag(tmp_path / "b.bag", frames(), "ros1")
    assert main(["stream", "--bag", str(bag), "--maps", "m.yaml"]) == 2
    assert "--maps is for --tracks" in capsys.readouterr().err
    assert main(["stream", "--tracks", "a.csv", "--bag", str(bag)]) == 2
    assert "give --tracks (CSV files) or --bag (ROS bags), one of them" in capsys.readouterr().err
    assert main(["stream", "--tracks", "a.csv", "--tracks-topic", "/x"]) == 2
    assert "--tracks-topic and --map-topic are for --bag" in capsys.readouterr().err
