"""Property-based tests of ingestion (hypothesis): whatever a tracker writes, no crash, no corrupt example.

Recorded files: NaN/inf, duplicate ids, time going backwards, jumps, empty files, unknown and missing
columns. Live frames: the same defects through OnlineLearner.observe, and the examples it aggregates.
"""
from __future__ import annotations

import math

import numpy as np
import pytest
import torch
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from scl_framework.core import schema
from scl_framework.core.errors import DataError
from scl_framework.core.frame import DT
from scl_framework.drivers.online_learner import OnlineLearner
from scl_framework.sources.recorded import parse_columns, read_tracks
from scl_framework.core.config import RunConfig
from scl_framework.learning.trainer import TrainConfig

SETTINGS = settings(max_examples=40, deadline=None, suppress_health_check=[HealthCheck.function_scoped_fixture])
value = st.one_of(st.floats(-50, 50, allow_nan=False), st.sampled_from([math.nan, math.inf, -math.inf, 1e6]))
row = st.tuples(st.one_of(st.floats(0, 20, allow_nan=False), st.sampled_from([math.nan, -1.0])),
                st.integers(0, 3), value, value)


def write(path, header, rows):
    path.write_text(",".join(header) + "\n" + "".join(",".join(map(str, r)) + "\n" for r in rows))


@SETTINGS
@given(rows=st.lists(row, max_size=60), sort=st.booleans(), extra=st.booleans())
def test_any_rows_give_clean_frames_on_the_grid(tmp_path_factory, rows, sort, extra):
    if sort:
        rows = sorted(rows, key=lambda r: (math.isnan(r[0]), r[0]))
    path = tmp_path_factory.mktemp("p") / "t.csv"
    header = ["t_ms", "who", "px", "py"] + (["unknown"] if extra else [])
    write(path, header, [(r[0] * 1000, r[1], r[2], r[3], *(["x"] if extra else [])) for r in rows])
    recording = read_tracks(path, parse_columns("time=t_ms,id=who,x=px,y=py"), "ms")
    assert recording.stats["rows"] == len(rows)
    times = np.array([f.time for f in recording.frames])
    assert np.allclose(np.diff(times), DT) if len(times) > 1 else True
    assert np.allclose(times / DT, np.round(times / DT))
    for frame in recording.frames:
        assert np.isfinite(frame.positions).all() and np.isfinite(frame.velocities).all()
        assert len(set(frame.ids.tolist())) == len(frame)


@SETTINGS
@given(missing=st.sampled_from(["time", "id", "x", "y"]), rows=st.lists(row, max_size=5))
def test_a_missing_column_is_a_data_error_naming_file_and_column(tmp_path_factory, missing, rows):
    path = tmp_path_factory.mktemp("p") / "t.csv"
    header = [c for c in ("time", "id", "x", "y", "vx", "vy") if c != missing]
    write(path, header, [(0.0,) * len(header) for _ in rows])
    with pytest.raises(DataError, match=rf"t\.csv: missing column '{missing}'"):
        read_tracks(path)


frame_strategy = st.tuples(
    st.one_of(st.floats(0, 0.5, allow_nan=False), st.just(-0.4), st.just(math.nan)),  # time step (or back)
    st.lists(st.integers(0, 4), max_size=6),  # ids, duplicates allowed, possibly empty
    st.floats(0, 8),  # speed of this frame's moves: beyond 3 m/s is faster than a person walks
    st.sampled_from([None, math.nan, math.inf]),  # a poisoned value somewhere
    st.booleans(),  # lengths that disagree
)


@SETTINGS
@given(script=st.lists(frame_strategy, min_size=1, max_size=80))
def test_live_frames_never_crash_and_examples_stay_plausible(script):
    rng = np.random.default_rng(0)
    positions = {i: rng.uniform(0, 10, 2) for i in range(5)}
    learner = OnlineLearner(RunConfig(predictor="lstm", predictor_options={"hidden": 4}, task_length=1e9,
                                      train=TrainConfig(steps=1, eval_every=0), t_tbptt=3, t_pred=2, plugins=[]))
    time = 0.0
    with learner:
        for step, ids, speed, poison, mismatch in script:
            time += step if not math.isnan(step) else 0.0
            heading = rng.normal(size=(len(ids), 2))
            velocities = speed * heading / np.maximum(np.linalg.norm(heading, axis=1, keepdims=True), 1e-9)
            for i, v in zip(ids, velocities):
                positions[i] = positions[i] + v * DT
            pos = np.array([positions[i] for i in ids]).reshape(-1, 2)
            if poison is not None and len(ids):
                pos[0, 0] = poison
            learner.observe(math.nan if math.isnan(step) else time, ids, pos[:len(pos) - mismatch], velocities)
            for predicted in learner.predict().values():
                assert predicted.shape == (15, 2) and np.isfinite(predicted).all()
        examples = learner.task_examples()
    if len(examples):
        obs, target = examples.get(schema.OBS_VEL), examples.get(schema.TARGET_VEL)
        assert torch.isfinite(obs).all() and torch.isfinite(target).all()
        assert obs.norm(dim=-1).max() <= 3.0 + 1e-6 and target.norm(dim=-1).max() <= 3.0 + 1e-6
        pos = examples.get(schema.OBS_POS)
        assert (pos.diff(dim=1).norm(dim=-1) / DT).max() <= 3.0 + 1e-4  # no jump inside an example
