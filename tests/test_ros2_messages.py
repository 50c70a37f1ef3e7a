"""ROS 2 on DDS without ROS: names, discovery settings, wire layout, and a tracker input that never
crashes on what a robot sends (a real DDS domain in this process, loopback only, a random id)."""
from __future__ import annotations

import io
import random
import time

import numpy as np
import pytest

from scl_framework.core.errors import UserError
from scl_framework.sources import ros2_types as r
from scl_framework.sources.bag_types import TRACKER_TYPES


def test_topic_and_type_names_are_ros_2s():
    assert r.dds_topic("/scl/predictions") == "rt/scl/predictions" and r.ros_topic("rt/tf") == "/tf"
    assert r.ros_topic("DCPSParticipant") is None
    assert r.dds_type_name("std_msgs/msg/Header") == "std_msgs::msg::dds_::Header_"
    assert r.ros_type_name("spencer_tracking_msgs::msg::dds_::TrackedPersons_") in TRACKER_TYPES
    assert r.ros_type_name("Shape") is None
    assert r.message_type("tf2_msgs/msg/TFMessage").__idl_typename__ == "tf2_msgs::msg::dds_::TFMessage_"


@pytest.mark.parametrize("name", ["spencer_tracking_msgs/msg/TrackedPersons", "nav_msgs/msg/OccupancyGrid",
                                  "visualization_msgs/msg/MarkerArray", "tf2_msgs/msg/TFMessage",
                                  "trajectory_msgs/msg/MultiDOFJointTrajectory", "people_msgs/msg/People"])
def test_the_dds_type_lays_a_message_out_byte_for_byte_as_rosbags_cdr(name):
    """The generated cyclonedds type (what DDS matches) and the rosbags code that writes and reads the
    samples agree on every byte: so does any ROS 2 node with the same definition."""
    message = _example(name)
    data = bytes(r.store().serialize_cdr(message, name))
    assert r.message_type(name).deserialize(data).serialize(use_version_2=False) == data


def _example(name: str):
    point = r.new("geometry_msgs/msg/Point", x=1.5, y=-2.25)
    header = r.new("std_msgs/msg/Header", stamp=r.stamp(1_700_000_000_500_000_000), frame_id="odom")
    pose = r.new("geometry_msgs/msg/Pose", position=point)
    if name.endswith("TrackedPersons"):
        person = r.new("spencer_tracking_msgs/msg/TrackedPerson", track_id=7,
                       pose=r.new("geometry_msgs/msg/PoseWithCovariance", pose=pose, covariance=np.arange(36.0)))
        return r.new(name, header=header, tracks=[person, person])
    if name.endswith("OccupancyGrid"):
        info = r.new("nav_msgs/msg/MapMetaData", resolution=0.05, width=3, height=2, origin=pose)
        return r.new(name, header=header, info=info, data=np.array([0, 100, -1, 0, 0, 100], np.int8))
    if name.endswith("MarkerArray"):
        return r.new(name, markers=[r.new("visualization_msgs/msg/Marker", header=header, ns="scl", type=5,
                                          points=[point, point], text="x")])
    if name.endswith("TFMessage"):
        return r.new(name, transforms=[r.new("geometry_msgs/msg/TransformStamped", header=header,
                                             child_frame_id="base_link")])
    if name.endswith("People"):
        return r.new(name, header=header, people=[r.new("people_msgs/msg/Person", name="ann", position=point,
                                                        tagnames=["a"], tags=["b"])])
    from scl_framework.drivers.live_node import trajectory_cdr

    return r.store().deserialize_cdr(trajectory_cdr(5, "map", ["1", "22"], np.ones((2, 15, 2))), name)


def test_the_predictions_message_written_by_hand_reads_back_with_rosbags():
    from scl_framework.drivers.live_node import trajectory_cdr

    paths = np.random.default_rng(0).normal(size=(3, 15, 2))
    message = r.store().deserialize_cdr(trajectory_cdr(1_700_000_000_123_456_789, "map", ["7", "ann", "9"], paths),
                                        "trajectory_msgs/msg/MultiDOFJointTrajectory")
    assert (message.header.stamp.sec, message.header.stamp.nanosec, message.header.frame_id) == (
        1_700_000_000, 123_456_789, "map")
    assert message.joint_names == ["7", "ann", "9"] and len(message.points) == 15
    got = np.array([[[t.translation.x, t.translation.y] for t in p.transforms] for p in message.points])
    assert np.array_equal(got.transpose(1, 0, 2), paths)
    assert [(p.time_from_start.sec, p.time_from_start.nanosec) for p in message.points][::7] == [
        (0, 200_000_000), (1, 600_000_000), (3, 0)]


def test_ros_2s_discovery_settings_become_cyclone_configuration():
    assert r.domain_config({}) == ""
    local = r.domain_config({"ROS_AUTOMATIC_DISCOVERY_RANGE": "LOCALHOST"})
    assert local == r.domain_config({"ROS_LOCALHOST_ONLY": "1"}) and 'address="127.0.0.1"' in local
    peers = r.domain_config({"ROS_STATIC_PEERS": "10.0.0.2; robot.local", "CYCLONEDDS_URI": "file:///my.xml"})
    assert '<Peer address="10.0.0.2"/><Peer address="robot.local"/>' in peers and peers.endswith(",file:///my.xml")
    for bad in ({"ROS_AUTOMATIC_DISCOVERY_RANGE": "OFF"}, {"ROS_AUTOMATIC_DISCOVERY_RANGE": "LAN"}):
        with pytest.raises(UserError):
            r.domain_config(bad)
    assert r.domain_id(None, {"ROS_DOMAIN_ID": "42"}) == 42 and r.domain_id(None, {}) == 0
    assert r.domain_id(7, {"ROS_DOMAIN_ID": "42"}) == 7
    for bad in ("x", "300"):
        with pytest.raises(UserError, match="(?i)domain"):
            r.domain_id(None, {"ROS_DOMAIN_ID": bad})


@pytest.mark.slow  # a DDS domain, and the transform wait
def test_the_tracker_input_says_what_is_wrong_and_never_crashes():
    """A good message (in the map's frame); one in base_link, which no transform joins to it (waits,
    then dropped); a zero stamp; NaN
    positions (passed on: the learner drops such rows); time going back 30 s (a bag that loops); bytes
    that are no message (Cyclone itself drops malformed CDR from the wire; here handed in): one warning
    line per kind, never an exception."""
    from scl_framework.sources.ros2_tracker import TrackerInput, Warnings

    env = {"ROS_AUTOMATIC_DISCOVERY_RANGE": "LOCALHOST", "ROS_DOMAIN_ID": str(random.randint(201, 232))}
    participant = r.Participant(env=env)
    kind = "spencer_tracking_msgs/msg/TrackedPersons"
    said = io.StringIO()
    source = TrackerInput(participant, "/people", kind, warn=Warnings(out=said))
    writer = participant.writer("/people", kind)
    grid = participant.writer("/map", "nav_msgs/msg/OccupancyGrid", "latched")
    grid.write(_example("nav_msgs/msg/OccupancyGrid"))  # a map in frame odom: the good messages' frame
    deadline = time.monotonic() + 10
    while not writer.matched():
        assert time.monotonic() < deadline
        time.sleep(0.05)
    time.sleep(0.5)

    def persons(seconds: float, frame: str = "map", x: float | None = None):
        header = r.new("std_msgs/msg/Header", stamp=r.stamp(int(seconds * 1e9)), frame_id=frame)
        pose = r.new("geometry_msgs/msg/PoseWithCovariance", pose=r.new(
            "geometry_msgs/msg/Pose", position=r.new("geometry_msgs/msg/Point", x=seconds if x is None else x)))
        return r.new(kind, header=header, tracks=[r.new("spencer_tracking_msgs/msg/TrackedPerson", track_id=3,
                                                        pose=pose)])

    for message in (persons(100.0, "odom"), persons(100.2, "base_link"), persons(100.4, "odom", float("nan")),
                    persons(0.0, "odom"), persons(70.0, "odom")):
        writer.write(message)
    frames = []
    deadline = time.monotonic() + 10
    while time.monotonic() < deadline and sum(source.warn.counts.values()) < 3:
        frames += source.poll(0.1)
    source._pending.append((time.monotonic(), (b"\x00\x01\x00\x00garbage", 0)))
    frames += source.poll(0.1)
    assert [f.ids.tolist() for f in frames] == [[3]] * 4 and frames[0].positions[0, 0] == 100.0
    assert np.isnan(frames[1].positions[0, 0])
    assert set(source.warn.counts) == {"no_transform", "zero_stamp", "time_jump", "malformed"}, said.getvalue()
    assert len(said.getvalue().splitlines()) == 4
    times = [f.time for f in frames]
    assert times == sorted(times)  # after the jump back the stream goes on later


def test_the_commands_refuse_what_they_cannot_do_in_one_line(tmp_path, capsys):
    from scl_framework.cli.main import main

    assert main(["play", str(tmp_path / "tracks.csv")]) == 2
    assert "--ros2" in capsys.readouterr().err
    assert main(["play", str(tmp_path / "gone.csv"), "--ros2"]) == 2
    assert "gone.csv: tracks file not found" in capsys.readouterr().err
    assert main(["play", str(tmp_path / "run.mcap"), "--ros2", "--map", "m.yaml"]) == 2
    assert "--map is for a tracks CSV" in capsys.readouterr().err
    assert main(["live", "--val-fraction", "0"]) == 2
    assert "--val-fraction" in capsys.readouterr().err
