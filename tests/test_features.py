"""Social and grid features on hand-built frames and a synthetic map."""
import numpy as np
import pytest
import torch

from scl_framework.features_grid import GridFeatures, GridPatches
from scl_framework.features_social import NEUTRAL, SocialFeatures
from scl_framework.frames import Frame
from scl_framework.grid_encoder import GridEncoder, random_map
from scl_framework.maps import OccupancyMap


def frame(positions, velocities, occupancy=None):
    return Frame(0.0, np.arange(len(positions)), positions, velocities, occupancy)


def test_social_sorted_by_distance_in_world_frame():
    f = frame([[0, 0], [3, 0], [0, 1], [-2, 0]], [[1, 0], [0, 0], [0, 1], [1, 1]])
    social = SocialFeatures(neighbours=3, frame="world")(f).get(("obs", "social"))
    assert social.shape == (4, 3, 4)
    # pedestrian 0: nearest is 2 (1 m), then 3 (2 m), then 1 (3 m)
    expected = torch.tensor([[0, 1, -1, 1], [-2, 0, 0, 1], [3, 0, -1, 0]], dtype=torch.float32)
    assert torch.allclose(social[0], expected)


def test_social_ego_frame_rotates_with_heading():
    # pedestrian 0 walks north (+y): someone 1 m east of it is on its right (ego y = -1)
    f = frame([[0, 0], [1, 0]], [[0, 1.0], [0, 1.0]])
    social = SocialFeatures(neighbours=1, frame="ego").vectors(f.positions, f.velocities)
    assert np.allclose(social[0, 0], [0, -1, 0, 0], atol=1e-12)


def test_social_repeats_nearest_and_is_neutral_alone():
    f = frame([[0, 0], [1, 0], [5, 0]], [[0, 0], [0, 0], [0, 0]])
    social = SocialFeatures(neighbours=5, frame="world").vectors(f.positions, f.velocities)
    assert np.allclose(social[0, :2, :2], [[1, 0], [5, 0]])
    assert np.allclose(social[0, 2:], social[0, 0])  # fewer than n: the nearest repeated
    alone = SocialFeatures(neighbours=5).vectors(np.zeros((1, 2)), np.ones((1, 2)))
    assert np.allclose(alone, np.broadcast_to(NEUTRAL, (1, 5, 4)))
    assert SocialFeatures().vectors(np.zeros((0, 2)), np.zeros((0, 2))).shape == (0, 5, 4)


def wall_map():
    """20 m x 20 m map centred on the origin with an occupied block x in [2, 3], y in [-1, 1]."""
    occ = np.zeros((200, 200), bool)
    occ[90:110, 120:130] = True
    return OccupancyMap(occ, 0.1, (-10.0, -10.0))


def test_grid_crop_ahead_and_rotation():
    patcher = GridPatches(extent=8.0, cells=80, frame="ego")  # 0.1 m cells, aligned with the map
    # facing +x: the block lies ahead (columns 60..70), centred laterally (rows 30..50)
    east, north = patcher.patches(frame([[0, 0], [0, 0]], [[1, 0], [0, 1]], wall_map()))
    assert east[30:50, 60:70].all() and east.sum() == 20 * 10
    # facing +y: the same block is to the right (ego y in [-3, -2] -> rows 10..20), columns 30..50
    assert north[10:20, 30:50].all() and north.sum() == 20 * 10
    world = GridPatches(extent=8.0, cells=80, frame="world").patches(frame([[0, 0]], [[0, 1]], wall_map()))
    assert np.array_equal(world[0], east)


def test_grid_outside_map_free_by_default():
    small = OccupancyMap(np.zeros((10, 10), bool), 0.1, (0.0, 0.0))  # 1 m x 1 m, nothing occupied
    f = frame([[0.5, 0.5]], [[1, 0]], small)
    assert not GridPatches().patches(f).any()
    outside = GridPatches(outside_occupied=True).patches(f)[0]
    assert outside.mean() > 0.9 and not outside[30, 30]  # everything but the map itself
    assert not GridPatches().patches(frame([[0, 0]], [[1, 0]])).any()  # no map: empty grid


def test_grid_features_encode_busy_patches_and_cache_empty_ones():
    torch.manual_seed(0)
    encoder = GridEncoder()
    features = GridFeatures(encoder)
    f = frame([[0, 0], [-9, 9]], [[1, 0], [1, 0]], wall_map())  # the second one sees no obstacle
    grid = features(f).get(("obs", "grid"))
    patches = torch.from_numpy(GridPatches().patches(f).astype(np.float32))
    assert grid.shape == (2, 64)
    assert torch.allclose(grid, encoder(patches), atol=1e-5)


def test_random_maps_have_obstacles_and_free_space():
    occupied = random_map(np.random.default_rng(3)).occupied
    assert 0 < occupied.mean() < 1
