"""Batched aggregation (``aggregate_task``, ``defer_features=True``) gives today's per-frame examples.

The reference is the per-frame path the live learner runs: ``TaskAggregator.observe``
frame by frame, each frame's features computed as it arrives (the dense grid encoder).
The batched path computes the features of a whole task at once (grid patches and the
encoder's lookup tables over chunks of rows, social vectors over stacked frames).
Both must give the same examples in the same order, every key equal within float
rounding.
"""
from __future__ import annotations

from collections import Counter

import numpy as np
import pytest
import torch
from tensordict import TensorDict

from scl_framework.core import schema
from scl_framework.core.frame import DT, Frame
from scl_framework.core.maps import OccupancyMap
from scl_framework.features.extractor import extract, extract_many
from scl_framework.features.grid import GRID, GridFeatures, GridPatches
from scl_framework.features.grid_encoder import GridEncoder, LookupGridEncoder, random_map
from scl_framework.features.social import SOCIAL, SocialFeatures
from scl_framework.pipeline.aggregation import TaskAggregator
from scl_framework.pipeline.examples import aggregate_task, validation_set
from scl_framework.predictors.lstm_grid import LSTMGrid
from scl_framework.sources.environment import build_environment

TIGHT = dict(rtol=1e-5, atol=1e-5)
"""Float rounding of a 64-d embedding of magnitude ~10: the tables sum in another order."""


def per_frame(frames, extractors, **window) -> tuple[TensorDict, Counter]:
    """Today's path: the live learner's per-frame observe loop."""
    aggregator = TaskAggregator(extractors, **window)
    for frame in frames:
        aggregator.observe(frame)
    return aggregator.examples(), aggregator.stats


def assert_same_examples(batched: TensorDict, reference: TensorDict) -> None:
    assert batched.batch_size == reference.batch_size
    keys = set(reference.keys(True, True))
    assert set(batched.keys(True, True)) == keys
    for key in (schema.META_TASK, schema.META_AGENT, schema.META_TIME):  # the same examples, in order
        assert torch.equal(batched.get(key), reference.get(key)), key
    for key in keys:
        assert batched.get(key).dtype == reference.get(key).dtype, key
        torch.testing.assert_close(batched.get(key), reference.get(key), **TIGHT, msg=lambda m, key=key: f"{key}: {m}")
    for key in keys - {GRID}:  # everything but the encoder's output is computed by the same operations
        assert torch.equal(batched.get(key), reference.get(key)), key


@pytest.fixture(scope="module")
def shipped_extractors():
    return LSTMGrid().feature_extractors()


@pytest.mark.parametrize("environment", ["square-ring", "obstacle", "hall"])  # with walls in the patches
@pytest.mark.parametrize("weights", ["random", "shipped"])
def test_batched_examples_equal_the_per_frame_ones(environment, weights, shipped_extractors):
    frames = list(build_environment(environment, agents=10, seed=2).frames(16.0))
    torch.manual_seed(0)
    extractors = LSTMGrid(checkpoint=None).feature_extractors() if weights == "random" else shipped_extractors
    window = dict(t_tbptt=15, t_pred=15, stride=2)
    reference, stats = per_frame(frames, extractors, task_index=3, **window)
    batched, batched_stats = aggregate_task(frames, extractors, 3, **window)
    assert len(reference) > 100
    walls = (reference.get(GRID) != extractors[1]._empty).any(-1)
    assert walls.float().mean() > 0.3  # the walls are in the patches (not the all-free embedding)
    assert_same_examples(batched, reference)
    assert batched_stats == dict(stats)


def test_batched_examples_of_a_defective_stream(shipped_extractors):
    """Dropped rows, duplicates, jumps, gaps, early and backward frames: the same examples and counts."""
    frames = list(build_environment("square", agents=6, seed=4).frames(12.0))
    rng = np.random.default_rng(0)
    broken = []
    for index, frame in enumerate(frames):
        positions, velocities, ids = frame.positions.copy(), frame.velocities.copy(), frame.ids.copy()
        if index % 7 == 3:
            positions[0, 0] = np.nan
        if index % 11 == 5:
            ids[1] = ids[2]
        if index % 13 == 6:
            positions[-1] += 5.0
        keep = rng.random(len(ids)) > 0.05
        broken.append(Frame(frame.time, ids[keep], positions[keep], velocities[keep], frame.occupancy))
        if index == 20:
            broken.append(Frame(frame.time + 0.05, ids, positions, velocities, frame.occupancy))  # early
        if index == 30:
            broken.append(Frame(frame.time - 1.0, ids, positions, velocities, frame.occupancy))  # backwards
    del broken[40:43]  # a time gap
    window = dict(t_tbptt=4, t_pred=3, stride=1)
    reference, stats = per_frame(broken, shipped_extractors, **window)
    batched, batched_stats = aggregate_task(broken, shipped_extractors, 0, **window)
    assert len(reference) > 50
    assert_same_examples(batched, reference)
    assert batched_stats == dict(stats)
    for defect in ("non_finite", "duplicate_id", "implausible", "time_gap", "early_frame", "time_backwards"):
        assert stats[defect] > 0, defect


def test_batched_validation_set_equals_the_per_frame_draw(shipped_extractors):
    frames = list(build_environment("obstacle", agents=8, seed=1).frames(20.0))
    drawn, _ = validation_set(frames, shipped_extractors, 1, t_tbptt=5, t_pred=5, size=20, seed=7)
    reference, _ = per_frame(frames, shipped_extractors, t_tbptt=5, t_pred=5, stride=10, task_index=1)
    index = torch.randperm(len(reference), generator=torch.Generator().manual_seed(7))[:20].sort().values
    assert len(drawn) == 20
    assert_same_examples(drawn, reference[index])


def test_deferred_examples_grow_as_frames_arrive(shipped_extractors):
    """examples() may be called at any point; features are computed once for the frames since the last call."""
    frames = list(build_environment("hall", agents=6, seed=0).frames(10.0))
    live = TaskAggregator(shipped_extractors, t_tbptt=3, t_pred=2)
    deferred = TaskAggregator(shipped_extractors, t_tbptt=3, t_pred=2, defer_features=True)
    for part in (frames[:10], frames[10:11], frames[11:]):
        assert sum(live.observe(f) for f in part) == sum(deferred.observe(f) for f in part)
        assert_same_examples(deferred.examples(), live.examples())
    assert_same_examples(deferred.examples(), live.examples())  # nothing pending: the same again


def test_deferred_without_extractors_and_without_examples():
    frames = list(build_environment("square", agents=3, seed=0).frames(3.0))
    assert len(TaskAggregator(defer_features=True).extend(frames[:2]).examples()) == 0
    reference, _ = per_frame(frames, (), t_tbptt=2, t_pred=2)
    assert_same_examples(TaskAggregator(t_tbptt=2, t_pred=2, defer_features=True).extend(frames).examples(), reference)


# --- the batched extractors, one by one ---------------------------------------------------------

def varied_frames() -> list[Frame]:
    """Frames of 0 ... 6 pedestrians, on two maps and none, some standing, some off the map."""
    rng = np.random.default_rng(3)
    maps = [OccupancyMap(random_map(rng).occupied, 0.1, (-12.0, -12.0)), random_map(rng)]
    frames = []
    for index in range(40):
        n = index % 7
        positions = rng.uniform(-14, 26, (n, 2))
        velocities = rng.normal(0, 1, (n, 2)) * (rng.random((n, 1)) > 0.2)
        occupancy = None if index % 9 == 8 else maps[(index // 5) % 2]
        frames.append(Frame(index * DT, np.arange(n), positions, velocities, occupancy))
    return frames


@pytest.mark.parametrize("grid_frame", ["ego", "world"])
@pytest.mark.parametrize("neighbours", [1, 3, 8])
def test_social_many_equals_per_frame_exactly(grid_frame, neighbours):
    frames = varied_frames()
    social = SocialFeatures(neighbours, grid_frame)
    social.chunk_frames = 2  # several chunks per pedestrian count
    expected = torch.cat([social(f) for f in frames]).get(SOCIAL)
    assert torch.equal(social.many(frames).get(SOCIAL), expected)
    assert social.many([]).get(SOCIAL).shape == (0, neighbours, 4)


@pytest.mark.parametrize("threads", [1, 2])
def test_grid_many_equals_per_frame(threads):
    torch.manual_seed(1)
    features = GridFeatures(GridEncoder())
    features.chunk_rows = 16  # several chunks, and runs of frames on one map
    frames = varied_frames()
    expected = torch.cat([GridFeatures(features.encoder)(f) for f in frames]).get(GRID)
    before = torch.get_num_threads()
    torch.set_num_threads(threads)
    try:
        grid = features.many(frames).get(GRID)
        assert torch.get_num_threads() == threads  # the workers' one thread each is not left behind
    finally:
        torch.set_num_threads(before)
    torch.testing.assert_close(grid, expected, **TIGHT)
    assert features.many([]).get(GRID).shape == (0, 64)


def test_grid_many_keeps_the_live_reuse_and_falls_back_to_a_foreign_encoder():
    torch.manual_seed(2)
    frames = varied_frames()
    features = GridFeatures(GridEncoder())
    live = features.embed(frames[5])
    features.many(frames)
    assert torch.equal(features.embed(frames[5]), live)  # the previous call's rows, reused as they were

    class Wrapped(torch.nn.Module):  # not a GridEncoder: no lookup tables, the module itself
        def __init__(self, inner):
            super().__init__()
            self.inner = inner

        def forward(self, patches):
            return self.inner(patches)

    foreign = GridFeatures(Wrapped(features.encoder))
    torch.testing.assert_close(foreign.many(frames).get(GRID), features.many(frames).get(GRID), **TIGHT)
    assert foreign._lookup is None


def test_extractors_copy_and_pickle_after_many():
    """A deep copy of a model (e.g. the reproduction's start model) copies its extractors, tables and all."""
    import copy
    import pickle

    model = LSTMGrid(checkpoint=None)
    frames = varied_frames()
    grid = model.feature_extractors()[1].many(frames).get(GRID)
    for twin in (copy.deepcopy(model), pickle.loads(pickle.dumps(model))):
        assert torch.equal(twin.feature_extractors()[1].many(frames).get(GRID), grid)


def test_extract_many_equals_extract_and_calls_plain_extractors_per_frame():
    class Speed:  # a plain FeatureExtractor: no many()
        out_keys = [("obs", "speed")]
        calls = 0

        def __call__(self, frame):
            Speed.calls += 1
            return TensorDict({("obs", "speed"): torch.from_numpy(np.linalg.norm(frame.velocities, axis=1))},
                              batch_size=[len(frame)])

    frames = [f for f in varied_frames() if f.occupancy is not None][:10]
    extractors = [SocialFeatures(), Speed()]
    many = extract_many(frames, extractors)
    expected = torch.cat([extract(f, extractors) for f in frames])
    assert Speed.calls == 2 * len(frames)
    assert set(many.keys(True, True)) == set(expected.keys(True, True))
    for key in expected.keys(True, True):
        assert torch.equal(many.get(key), expected.get(key)), key
    assert extract_many([], extractors).batch_size == torch.Size([0])


# --- the encoder's lookup tables and the block-wise patches ---------------------------------------

def test_lookup_encoder_equals_the_encoder():
    torch.manual_seed(3)
    encoder = GridEncoder().eval()
    rng = np.random.default_rng(4)
    patcher = GridPatches()
    f = Frame(0.0, np.arange(64), rng.uniform(0, 24, (64, 2)), rng.normal(0, 1, (64, 2)), random_map(rng))
    patches = np.concatenate([patcher.patches(f), np.zeros((1, 60, 60), bool), np.ones((1, 60, 60), bool),
                              rng.random((4, 60, 60)) < 0.5])  # maps, all free, all occupied, noise
    lookup = LookupGridEncoder(encoder)
    with torch.no_grad():
        expected = encoder(torch.from_numpy(patches.astype(np.float32)))
    torch.testing.assert_close(lookup(patches), expected, **TIGHT)
    torch.testing.assert_close(lookup(torch.from_numpy(patches).float()), expected, **TIGHT)  # tables reused
    with torch.no_grad():  # new weights: the tables are rebuilt
        encoder.conv[0].weight.mul_(1.5)
        encoder.conv[2].bias.add_(0.1)
        expected = encoder(torch.from_numpy(patches.astype(np.float32)))
    torch.testing.assert_close(lookup(patches), expected, **TIGHT)
    with pytest.raises(ValueError):
        lookup(patches[:, :30])
    assert not LookupGridEncoder.supports(torch.nn.Linear(3, 3))


def test_lookup_encoder_with_the_shipped_weights():
    encoder = LSTMGrid().encoder
    rng = np.random.default_rng(5)
    patcher = GridPatches()
    f = Frame(0.0, np.arange(200), rng.uniform(0, 24, (200, 2)), rng.normal(0, 1, (200, 2)), random_map(rng))
    patches = patcher.patches(f)
    with torch.no_grad():
        expected = encoder(torch.from_numpy(patches.astype(np.float32)))
    torch.testing.assert_close(LookupGridEncoder(encoder)(patches), expected, **TIGHT)


@pytest.mark.parametrize("outside_occupied", [False, True])
@pytest.mark.parametrize("cells", [60, 20, 7])
def test_block_wise_patches_equal_the_map_lookup_of_every_cell(outside_occupied, cells):
    """The same cells as ``OccupancyMap.is_occupied_xy`` on every cell centre (no block skipped wrongly),
    non-finite positions included (off the map: every cell ``outside``)."""
    rng = np.random.default_rng(6)
    occupancy = OccupancyMap(random_map(rng).occupied, 0.1, (-12.0, -12.0))
    positions = np.concatenate([rng.uniform(-16, 16, (300, 2)), [[np.nan, 0.0], [np.inf, 1.0]]])
    velocities = np.concatenate([rng.normal(0, 1, (300, 2)), [[1.0, 0.0], [0.0, 1.0]]])
    patcher = GridPatches(cells=cells, outside_occupied=outside_occupied)
    from scl_framework.features.ego_coordinates import heading
    angle = heading(velocities)
    c, s = np.cos(angle)[:, None, None], np.sin(angle)[:, None, None]
    centres = (np.arange(cells) + 0.5) * (8.0 / cells) - 4.0
    u, v = np.meshgrid(centres, centres, indexing="xy")
    x = c * u - s * v + positions[:, 0, None, None]
    y = s * u + c * v + positions[:, 1, None, None]
    expected = occupancy.is_occupied_xy(x, y, outside=outside_occupied)
    assert np.array_equal(patcher.patches_at(positions, velocities, occupancy), expected)
    assert patcher.block < cells or cells == 7
