"""Social and grid features on hand-built frames and a synthetic map."""
import numpy as np
import pytest
import torch

from scl_framework.features.grid import GridFeatures, GridPatches
from scl_framework.features.social import NEUTRAL, SocialFeatures
from scl_framework.core.frame import Frame
from scl_framework.features.grid_encoder import GridEncoder, random_map
from scl_framework.core.maps import OccupancyMap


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


def reference_patches(patcher, f):
    """Every cell centre rotated and looked up one by one in the map: what the patches must equal."""
    from scl_framework.features.ego_coordinates import heading
    angle = heading(f.velocities) if patcher.frame == "ego" else np.zeros(len(f))
    c, s = np.cos(angle)[:, None, None], np.sin(angle)[:, None, None]
    centres = (np.arange(patcher.cells) + 0.5) * (patcher.extent / patcher.cells) - patcher.extent / 2
    u, v = np.meshgrid(centres, centres, indexing="xy")  # (ahead, left) = (centres[col], centres[row])
    world = np.stack([c * u - s * v, s * u + c * v], axis=-1) + f.positions[:, None, None, :]
    cells = f.occupancy.world_to_cell(world)
    rows, cols = f.occupancy.shape
    out = np.full(world.shape[:-1], patcher.outside_occupied)
    for index in np.ndindex(*out.shape):
        r, k = cells[index]
        if 0 <= r < rows and 0 <= k < cols:
            out[index] = f.occupancy.occupied[r, k]
    return out


@pytest.mark.parametrize("outside_occupied", [False, True])
@pytest.mark.parametrize("grid_frame", ["ego", "world"])
def test_grid_patches_equal_the_cell_by_cell_lookup(outside_occupied, grid_frame):
    rng = np.random.default_rng(5)
    occupancy = OccupancyMap(random_map(rng, size_m=24.0).occupied, 0.1, (-12.0, -12.0))
    positions = np.concatenate([rng.uniform(-16, 16, (10, 2)),  # in the open, by walls, off the map
                                [[0.0, 0.0], [40.0, 40.0], [-11.95, 11.95]]])
    velocities = np.concatenate([rng.normal(0, 1, (10, 2)), [[0.05, 0.0], [1.0, 1.0], [0.0, -1.0]]])
    patcher = GridPatches(cells=20, frame=grid_frame, outside_occupied=outside_occupied)
    f = frame(positions, velocities, occupancy)
    assert np.array_equal(patcher.patches(f), reference_patches(patcher, f))


def test_any_occupied_near_never_misses_an_occupied_cell():
    rng = np.random.default_rng(1)
    occupancy = random_map(rng, size_m=12.0)
    points = np.concatenate([rng.uniform(-3, 15, (200, 2)), [[np.nan, 1.0]]])
    near = occupancy.any_occupied_near(points, 1.0)
    assert near[-1]  # unknown: maybe
    for point, flagged in zip(points[:-1], near[:-1]):
        offsets = np.stack(np.meshgrid(np.linspace(-1, 1, 41), np.linspace(-1, 1, 41)), -1).reshape(-1, 2)
        assert flagged or not occupancy.is_occupied(point + offsets).any()


def test_grid_features_reuse_the_previous_rows_exactly():
    torch.manual_seed(0)
    encoder = GridEncoder()
    f = frame([[0, 0], [-9, 9], [1, 0.5], [2.5, -0.2]], [[1, 0], [1, 0], [0, 1], [-1, 0.3]], wall_map())
    fresh = GridFeatures(encoder).embed(f)
    features = GridFeatures(encoder)
    assert torch.equal(features.embed(f), fresh)
    assert torch.equal(features.embed(f), fresh)  # every row reused: the very same values
    moved = Frame(0.0, f.ids, f.positions + 0.5, f.velocities, f.occupancy)
    assert torch.equal(features.embed(moved), GridFeatures(encoder).embed(moved))
    other_map = Frame(0.0, f.ids, f.positions, f.velocities, OccupancyMap(np.zeros((10, 10), bool), 0.1))
    assert torch.equal(features.embed(other_map), GridFeatures(encoder).embed(other_map))  # not reused
    # rows 0 and 2 reused, 1 and 3 encoded in a batch of their own: the conv encoder's
    # result depends on the batch at float rounding only
    subset = Frame(0.0, f.ids[[0, 2]], f.positions[[0, 2]], f.velocities[[0, 2]], f.occupancy)
    reused = features.embed(subset)
    assert torch.equal(features.embed(f)[[0, 2]], reused)
    assert torch.allclose(features.embed(f), fresh, atol=1e-6)
