"""Sensor realism on a simulated stream, and the geometry the environments are built from."""
from __future__ import annotations

import numpy as np
import pytest

from scl_framework.core import registry
from scl_framework.core.errors import UserError
from scl_framework.sources.simulation.geometry import clearance, inside, rasterise, rectangle, regular_polygon
from scl_framework.sources.simulation.placement import place


@pytest.fixture(scope="module")
def clean():
    return list(registry.get("environments", "square")(agents=10, seed=1).frames(60.0))


def test_noise_has_the_requested_spread_and_keeps_ids(clean):
    noisy = list(registry.get("environments", "square")(agents=10, seed=1, position_noise=0.05,
                                                        velocity_noise=0.2).frames(60.0))
    assert all(np.array_equal(a.ids, b.ids) for a, b in zip(clean, noisy))
    dp = np.concatenate([b.positions - a.positions for a, b in zip(clean, noisy)])
    dv = np.concatenate([b.velocities - a.velocities for a, b in zip(clean, noisy)])
    assert dp.std() == pytest.approx(0.05, rel=0.1) and abs(dp.mean()) < 0.01
    assert dv.std() == pytest.approx(0.2, rel=0.1)


def test_lost_tracks_come_back_under_new_ids(clean):
    rate = 0.1  # losses per track per second
    lossy = list(registry.get("environments", "square")(agents=10, seed=1, loss_rate=rate).frames(60.0))
    assert [f.time for f in lossy] == [f.time for f in clean]
    missing = sum(len(a) - len(b) for a, b in zip(clean, lossy))
    expected = rate * 60.0 * 10  # track-seconds x rate
    assert 0.6 * expected <= missing <= 1.4 * expected
    seen_at: dict[int, list[int]] = {}
    for k, frame in enumerate(lossy):
        for i in frame.ids.tolist():
            seen_at.setdefault(i, []).append(k)
    # a loss ends a track (no track has a gap) and the pedestrian comes back under a new id
    assert all(frames == list(range(frames[0], frames[-1] + 1)) for frames in seen_at.values())
    assert 10 + 0.8 * missing <= len(seen_at) <= 10 + missing  # fewer when a track is lost as soon as it is found
    assert all(len(np.unique(f.ids)) == len(f) for f in lossy)


@pytest.mark.parametrize("option", ["position_noise", "velocity_noise", "loss_rate"])
def test_negative_sensor_options_are_user_errors(option):
    with pytest.raises(UserError, match=option):
        registry.get("environments", "hall")(**{option: -0.1})


def test_rasterised_map_covers_every_point_inside_a_polygon():
    polygons = [regular_polygon((2.0, 2.0), 2.3), rectangle(3.3, 0.25, 4.05, 3.9)]
    occupancy = rasterise(polygons, (0.0, 5.0, 0.0, 4.0), resolution=0.1)
    points = np.random.default_rng(0).uniform((0, 0), (5, 4), (20000, 2))
    is_inside = inside(points, polygons)
    assert occupancy.is_occupied(points[is_inside]).all()
    far = clearance(points, polygons) > 0.15  # more than a cell diagonal away: free
    assert not occupancy.is_occupied(points[far]).any()


def test_regular_polygon_measures_across_flats_and_clearance_is_signed():
    octagon = regular_polygon((0.0, 0.0), 2.0)
    assert clearance(np.array([[1.5, 0.0], [0.0, 0.0]]), [octagon]) == pytest.approx([0.5, -1.0])


def test_placement_gives_up_with_a_clear_error():
    rng = np.random.default_rng(0)
    points = place(5, lambda k: rng.uniform(0, 3, (k, 2)), 1.0, "a box")
    assert np.min(np.linalg.norm(points[:, None] - points[None], axis=-1) + 9 * np.eye(5)) >= 1.0
    with pytest.raises(UserError, match="cannot place 50 pedestrians without overlap in a box"):
        place(50, lambda k: rng.uniform(0, 3, (k, 2)), 1.0, "a box")
