"""Occupancy maps and ROS map_server files (row 0 of the image is the largest y)."""
from __future__ import annotations

import numpy as np
import pytest
from PIL import Image

from scl_framework.core.maps import MapError, OccupancyMap, load_ros_map, save_ros_map


def l_shaped_map() -> OccupancyMap:
    occupied = np.zeros((4, 6), bool)
    occupied[0, :] = True      # bottom row (lowest y)
    occupied[:, 5] = True      # right column
    return OccupancyMap(occupied, resolution=0.5, origin=(-1.0, 2.0))


def test_world_queries():
    m = l_shaped_map()
    assert m.extent == (-1.0, 2.0, 2.0, 4.0)
    pts = np.array([[-0.9, 2.1], [0.0, 3.0], [1.9, 3.9], [10.0, 10.0]])
    assert m.is_occupied(pts).tolist() == [True, False, True, False]
    assert m.is_occupied(pts, outside=True).tolist() == [True, False, True, True]


def test_ros_round_trip_flips_rows(tmp_path):
    m = l_shaped_map()
    save_ros_map(m, tmp_path / "map.yaml")
    pixels = np.asarray(Image.open(tmp_path / "map.png"))
    assert (pixels[-1] == 0).all() and (pixels[0, :5] > 200).all()  # bottom image row = lowest y, black
    back = load_ros_map(tmp_path / "map.yaml")
    np.testing.assert_array_equal(back.occupied, m.occupied)
    assert back.resolution == 0.5 and back.origin == (-1.0, 2.0)


def test_pgm_and_negate(tmp_path):
    pixels = np.full((3, 3), 255, np.uint8)
    pixels[0, 0] = 0  # top-left black: occupied, largest y
    Image.fromarray(pixels).save(tmp_path / "m.pgm")
    (tmp_path / "m.yaml").write_text("image: m.pgm\nresolution: 1.0\norigin: [0, 0, 0]\nnegate: 0\n"
                                     "occupied_thresh: 0.65\nfree_thresh: 0.196\n")
    m = load_ros_map(tmp_path / "m.yaml")
    assert m.occupied[2, 0] and m.occupied.sum() == 1
    (tmp_path / "n.yaml").write_text("image: m.pgm\nresolution: 1.0\norigin: [0, 0, 0]\nnegate: 1\n")
    assert load_ros_map(tmp_path / "n.yaml").occupied.sum() == 8


@pytest.mark.parametrize("text, message", [
    ("resolution: 1.0\norigin: [0, 0, 0]\n", "missing key 'image'"),
    ("image: nothere.png\nresolution: 1.0\norigin: [0, 0, 0]\n", "image 'nothere.png' not found"),
    ("image: m.pgm\nresolution: -1\norigin: [0, 0, 0]\n", "resolution must be positive"),
    ("image: [unclosed\n", "not valid YAML"),
])
def test_bad_map_files_name_the_file(tmp_path, text, message):
    Image.fromarray(np.zeros((2, 2), np.uint8)).save(tmp_path / "m.pgm")
    (tmp_path / "bad.yaml").write_text(text)
    with pytest.raises(MapError, match=message) as info:
        load_ros_map(tmp_path / "bad.yaml")
    assert "bad.yaml" in str(info.value)


def test_missing_map_file(tmp_path):
    with pytest.raises(MapError, match="map file not found"):
        load_ros_map(tmp_path / "none.yaml")
