"""Task aggregation: hindsight examples on hand-computed streams, and defective streams."""
from __future__ import annotations

import numpy as np
import pytest
import torch

from scl_framework.core import schema
from scl_framework.pipeline.aggregation import TaskAggregator, aggregate
from scl_framework.core.frame import DT, Frame


def ramp_stream(steps: int, ids=(7,), t0: float = 0.0):
    """Each pedestrian's velocity at step k is (0.01 k + id, 0.02 k); positions integrate it."""
    frames, positions = [], {i: np.zeros(2) for i in ids}
    for k in range(steps):
        vel = np.array([[0.01 * k + 0.1 * i, 0.02 * k] for i in ids])
        for row, i in enumerate(ids):
            positions[i] = positions[i] + vel[row] * DT
        frames.append(Frame(t0 + k * DT, list(ids), np.array([positions[i] for i in ids]), vel))
    return frames


def test_targets_are_exactly_the_next_velocities():
    T, H = 4, 3
    td = aggregate(ramp_stream(T + H), t_tbptt=T, t_pred=H)
    assert td.batch_size == torch.Size([1])
    vel = np.array([[0.01 * k + 0.7, 0.02 * k] for k in range(T + H)], dtype=np.float32)
    np.testing.assert_allclose(td[schema.OBS_VEL][0].numpy(), vel[:T])
    for k in range(T):
        np.testing.assert_allclose(td[schema.TARGET_VEL][0, k].numpy(), vel[k + 1:k + 1 + H])
    assert td[schema.META_AGENT].tolist() == [7]
    assert td[schema.META_TIME].tolist() == pytest.approx([0.0])


def test_stride_and_window_count():
    T, H, steps = 4, 3, 20
    for stride, expected in [(1, steps - (T + H) + 1), (3, 5), (20, 1)]:
        td = aggregate(ramp_stream(steps), t_tbptt=T, t_pred=H, stride=stride)
        assert len(td) == expected
        starts = td[schema.META_TIME].numpy()
        np.testing.assert_allclose(np.diff(starts), stride * DT, atol=1e-9)


def test_windows_stay_exact_when_the_rolling_buffer_wraps_around():
    T, H, steps = 4, 3, 5 * (4 + 3) + 2
    td = aggregate(ramp_stream(steps), t_tbptt=T, t_pred=H)
    vel = np.array([[0.01 * k + 0.7, 0.02 * k] for k in range(steps)], dtype=np.float32)
    assert len(td) == steps - (T + H) + 1
    for start in range(len(td)):
        assert np.array_equal(td[schema.OBS_VEL][start].numpy(), vel[start:start + T])
        for k in range(T):
            assert np.array_equal(td[schema.TARGET_VEL][start, k].numpy(), vel[start + k + 1:start + k + 1 + H])


def test_only_complete_windows_of_appearing_and_disappearing_pedestrians():
    T, H = 3, 2
    frames = []
    for k in range(12):
        ids = [1] + ([2] if 3 <= k < 7 else []) + ([3] if k >= 8 else [])  # 2: 4 steps, 3: 4 steps
        vel = np.full((len(ids), 2), 0.5)
        frames.append(Frame(k * DT, ids, np.outer(np.ones(len(ids)), [k * 0.1, 0.0]) + np.array(ids)[:, None], vel))
    td = aggregate(frames, t_tbptt=T, t_pred=H)
    agents = td[schema.META_AGENT].tolist()
    assert agents.count(1) == 12 - (T + H) + 1
    assert 2 not in agents  # 4 steps < t_buff = 5
    assert 3 not in agents


def test_examples_per_pedestrian_in_one_frame_stay_apart():
    td = aggregate(ramp_stream(10, ids=(1, 2)), t_tbptt=3, t_pred=2)
    for agent in (1, 2):
        rows = td[td[schema.META_AGENT] == agent]
        # velocity x offset 0.1 * id identifies the pedestrian in every step of its windows
        offset = rows[schema.OBS_VEL][:, 0, 0] - 0.01 * (rows[schema.META_TIME] / DT).round().float()
        np.testing.assert_allclose(offset.numpy(), 0.1 * agent, atol=1e-5)


def _count(frames, **kw):
    agg = TaskAggregator(t_tbptt=3, t_pred=2, **kw)
    agg.extend(frames)
    return agg


def test_non_finite_rows_are_dropped_counted_and_break_the_track():
    frames = ramp_stream(12)
    bad = frames[6]
    frames[6] = Frame(bad.time, bad.ids, np.array([[np.nan, 0.0]]), bad.velocities)
    agg = _count(frames)
    assert agg.stats["non_finite"] == 1
    td = agg.examples()
    assert np.isfinite(td[schema.OBS_VEL].numpy()).all() and np.isfinite(td[schema.TARGET_VEL].numpy()).all()
    # steps 0-5 give 2 windows, steps 7-11 give 1; no window spans step 6
    assert len(td) == 3
    starts = set(np.round(td[schema.META_TIME].numpy() / DT).astype(int).tolist())
    assert starts == {0, 1, 7}


def test_duplicate_ids_drop_every_row_of_that_id():
    frames = ramp_stream(10, ids=(1, 2))
    f = frames[4]
    frames[4] = Frame(f.time, [1, 1, 2], np.vstack([f.positions[:1], f.positions]), np.vstack([f.velocities[:1], f.velocities]))
    agg = _count(frames)
    assert agg.stats["duplicate_id"] == 2
    agents = agg.examples()[schema.META_AGENT].tolist()
    assert agents.count(2) == 10 - 5 + 1 and agents.count(1) == 1  # id 1: steps 5-9 only, after the break


def test_time_going_backwards_drops_the_frame_without_moving_the_clock():
    frames = ramp_stream(10)
    frames.insert(5, Frame(frames[2].time, frames[2].ids, frames[2].positions, frames[2].velocities))
    agg = _count(frames)
    assert agg.stats["time_backwards"] == 1
    assert len(agg) == 10 - 5 + 1  # the stream is otherwise intact


def test_a_time_gap_restarts_every_track():
    frames = ramp_stream(6) + ramp_stream(6, t0=3.0)
    agg = _count(frames)
    assert agg.stats["time_gap"] == 1
    assert len(agg) == 2 + 2


def test_implausible_jumps_and_speeds_are_dropped():
    frames = ramp_stream(12)
    f = frames[6]
    frames[6] = Frame(f.time, f.ids, f.positions + 5.0, f.velocities)  # 25 m/s jump
    agg = _count(frames, max_speed=3.0)
    assert agg.stats["implausible"] >= 1
    assert (agg.examples()[schema.OBS_POS].numpy() < 4.0).all()


def test_empty_frames_and_empty_streams():
    agg = _count([Frame.empty(k * DT) for k in range(5)])
    assert len(agg) == 0 and len(agg.examples()) == 0


def test_frame_rejects_mismatched_lengths():
    with pytest.raises(ValueError, match="same length"):
        Frame(0.0, [1, 2], [[0, 0]], [[0, 0]])
