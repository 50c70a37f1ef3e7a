"""The simulated environments over 200 s with 6, 10 and 20 pedestrians: physical plausibility, determinism, behaviour.

Bounds stated here (body radius 0.25 m):
- no centre inside an obstacle or wall (exact polygons) nor on an occupied map cell;
- closest approach between two centres >= 0.2 m, and at most 1 % of the
  (frame, pair) samples have overlapping bodies (centres < 0.5 m apart);
- speeds in [0, 2.5] m/s;
- within every 10 s of a track the pedestrian gets at least 1 m from where it was.
"""
from __future__ import annotations

import numpy as np
import pytest
from numpy.lib.stride_tricks import sliding_window_view

from scl_framework.core import registry
from scl_framework.sources.environment import Environment
from scl_framework.core.errors import UserError
from scl_framework.core.frame import DT
from scl_framework.sources.simulation.geometry import clearance

ENVIRONMENTS = ("square", "obstacle", "hall", "square-ring", "obstacle-walled", "hall-lanes")
AGENTS = (6, 10, 20)
DURATION = 200.0
BODY = 0.25


@pytest.fixture(scope="module")
def streams() -> dict:
    """(env, agents) -> (environment, frames), simulated once for the whole module."""
    out = {}
    for env in ENVIRONMENTS:
        for n in AGENTS:
            environment = registry.get("environments", env)(agents=n, seed=0)
            out[env, n] = environment, list(environment.frames(DURATION))
    return out


def tracks(frames) -> dict[int, np.ndarray]:
    """id -> [k, 2] positions over the frames it appears in (consecutive in these streams)."""
    points: dict[int, list] = {}
    for frame in frames:
        for i, p in zip(frame.ids.tolist(), frame.positions):
            points.setdefault(i, []).append(p)
    return {i: np.asarray(p) for i, p in points.items()}


CASES = [(env, n) for env in ENVIRONMENTS for n in AGENTS]


@pytest.mark.parametrize("env,n", CASES)
def test_stream_shape_and_velocity_convention(streams, env, n):
    environment, frames = streams[env, n]
    assert isinstance(environment, Environment) and environment.name == env
    assert len(frames) == round(DURATION / DT)
    assert np.allclose([f.time for f in frames], DT * np.arange(len(frames)))
    assert all(f.occupancy is environment.occupancy for f in frames)
    for before, after in zip(frames, frames[1:]):
        common, i, j = np.intersect1d(before.ids, after.ids, return_indices=True)
        assert np.allclose(after.velocities[j], (after.positions[j] - before.positions[i]) / DT)


@pytest.mark.parametrize("env,n", CASES)
def test_no_centre_inside_obstacles_or_walls(streams, env, n):
    environment, frames = streams[env, n]
    points = np.concatenate([f.positions for f in frames])
    assert clearance(points, environment.polygons).min() > 0.0
    assert not environment.occupancy.is_occupied(points, outside=True).any()


@pytest.mark.parametrize("env,n", CASES)
def test_closest_approach_and_overlap_are_bounded(streams, env, n):
    _, frames = streams[env, n]
    distances = []
    for frame in frames:
        d = np.linalg.norm(frame.positions[:, None] - frame.positions[None], axis=-1)
        distances.append(d[np.triu_indices(len(frame), 1)])
    distances = np.concatenate(distances)
    assert distances.min() >= 0.2
    assert np.mean(distances < 2 * BODY) <= 0.01


@pytest.mark.parametrize("env,n", CASES)
def test_speeds_are_walking_speeds(streams, env, n):
    _, frames = streams[env, n]
    speeds = np.concatenate([np.linalg.norm(f.velocities, axis=1) for f in frames])
    assert speeds.max() <= 2.5
    assert 0.8 <= speeds.mean() <= 1.8


@pytest.mark.parametrize("env,n", CASES)
def test_nobody_stalls_for_more_than_10_seconds(streams, env, n):
    _, frames = streams[env, n]
    window = round(10.0 / DT) + 1
    for track_id, path in tracks(frames).items():
        if len(path) < window:
            continue
        windows = sliding_window_view(path, (window, 2))[:, 0]  # [k, window, 2]
        reach = np.linalg.norm(windows - windows[:, :1], axis=-1).max(axis=1)
        assert reach.min() >= 1.0, f"{env}/{n}: pedestrian {track_id} stalled near {path[reach.argmin()]}"


@pytest.mark.parametrize("env", ENVIRONMENTS)
def test_same_seed_same_stream_other_seed_other_stream(env):
    make = registry.get("environments", env)
    a, b, c = (list(make(agents=6, seed=s).frames(20.0)) for s in (3, 3, 4))
    assert all(np.array_equal(x.ids, y.ids) and np.array_equal(x.positions, y.positions)
               and np.array_equal(x.velocities, y.velocities) for x, y in zip(a, b))
    assert not np.array_equal(a[0].positions, c[0].positions)


@pytest.mark.parametrize("env", ["square", "square-ring"])
@pytest.mark.parametrize("n", AGENTS)
def test_square_pedestrians_lap_both_ways(streams, env, n):
    _, frames = streams[env, n]
    positions = np.stack([f.positions for f in frames])  # fixed population
    angle = np.unwrap(np.arctan2(positions[..., 1], positions[..., 0]), axis=0)
    laps = (angle[-1] - angle[0]) / (2 * np.pi)
    assert np.sum(laps <= -2) + np.sum(laps >= 2) == n  # everyone at least two laps, one way or the other
    assert np.sum(laps < 0) == (n + 1) // 2 and np.sum(laps > 0) == n // 2


@pytest.mark.parametrize("n", AGENTS)
def test_hall_lanes_flow_both_ways_with_arrivals_and_departures(streams, n):
    _, frames = streams["hall-lanes", n]
    from scl_framework.environments.hall_lanes import LENGTH

    paths = tracks(frames)
    counts = np.array([len(f) for f in frames])
    assert 0.6 * n <= counts.mean() <= 1.6 * n
    assert len(paths) > 2 * n  # newcomers arrive with new ids
    left_at = {i for f in frames[:-1] for i in f.ids.tolist()} - set(frames[-1].ids.tolist())
    assert left_at, "nobody left the hall"
    for i in left_at:  # those who disappear leave through an end, not in the middle
        assert min(paths[i][-1][0], LENGTH - paths[i][-1][0]) < 1.0
    crossed = [p for p in paths.values() if abs(p[-1][0] - p[0][0]) > LENGTH - 2]
    assert any(p[-1][0] > p[0][0] for p in crossed) and any(p[-1][0] < p[0][0] for p in crossed)


@pytest.mark.parametrize("n", AGENTS)
def test_obstacle_walled_pedestrians_cross_the_pillar_field(streams, n):
    _, frames = streams["obstacle-walled", n]
    from scl_framework.environments.obstacle_walled import GOAL, WIDTH

    for track_id, path in tracks(frames).items():
        assert path[:, 0].min() <= GOAL + 0.5 and path[:, 0].max() >= WIDTH - GOAL - 0.5, track_id


@pytest.mark.parametrize("n", AGENTS)
def test_obstacle_pedestrians_cross_the_pillar_rows(streams, n):
    _, frames = streams["obstacle", n]
    from scl_framework.environments.obstacle import BEYOND, ROWS_Y

    low, high = min(ROWS_Y) - BEYOND, max(ROWS_Y) + BEYOND
    paths = tracks(frames)
    gone = [i for i in paths if i not in set(frames[-1].ids.tolist())]
    assert len(gone) >= n  # walkers leave at the far side and newcomers take their place
    from scl_framework.environments.obstacle import START

    for track_id in gone:  # every walker who left had crossed the field from its start to the far line
        y = paths[track_id][:, 1]
        assert (y.max() >= high - 0.5 or y.min() <= low + 0.5) and np.ptp(y) >= high - low - START - 0.5, track_id


@pytest.mark.parametrize("env", ENVIRONMENTS)
@pytest.mark.parametrize("agents", [0, -3, 2.5, True])
def test_bad_agent_counts_are_user_errors(env, agents):
    with pytest.raises(UserError, match="agents"):
        registry.get("environments", env)(agents=agents)


@pytest.mark.parametrize("env", ENVIRONMENTS)
@pytest.mark.parametrize("duration", [0, -1.0, float("nan")])
def test_bad_durations_are_user_errors(env, duration):
    with pytest.raises(UserError, match="duration"):
        registry.get("environments", env)().frames(duration)


@pytest.mark.parametrize("env", ENVIRONMENTS)
def test_too_many_pedestrians_is_a_clear_error_not_a_hang(env):
    with pytest.raises(UserError, match=r"cannot place \d+ pedestrians without overlap"):
        next(registry.get("environments", env)(agents=3000).frames(1.0))


def test_unknown_option_is_a_user_error():
    with pytest.raises(UserError, match="unknown option.*known: position_noise"):
        registry.get("environments", "square")(position_nois=0.1)


@pytest.mark.parametrize("n", AGENTS)
def test_hall_spawns_pairs_that_walk_towards_each_other_and_leave_early(streams, n):
    _, frames = streams["hall", n]
    from scl_framework.environments.hall import AXIS, LEAVE, SPAWN_X

    paths = tracks(frames)
    newcomers = set(paths) - set(frames[0].ids.tolist())
    assert len(newcomers) >= 2 * int(190 // (5.0 * 5 / n))  # one every interval at each end, nearly always
    births = {}
    for frame in frames[1:]:
        for i in set(frame.ids.tolist()) & newcomers - set(births):
            births[i] = frame.time
    starts = {i: paths[i][0] for i in newcomers}
    assert all(min(abs(p[0] - x) for x in SPAWN_X) < 1e-6 and abs(p[1] - AXIS) <= 0.6 for p in starts.values())
    for i in newcomers - set(frames[-1].ids.tolist()):  # gone: walked most of the way to the other spawn point
        start, end = starts[i][0], paths[i][-1][0]
        other = SPAWN_X[1] if start == SPAWN_X[0] else SPAWN_X[0]
        assert abs(other - end) <= LEAVE + 0.5 and abs(end - start) >= abs(other - start) - LEAVE - 0.5
    everybody = np.concatenate(list(paths.values()))
    if n <= 6:  # the default crowd; denser ones spread wider
        assert np.percentile(np.abs(everybody[:, 1] - AXIS), 90) < 1.5  # a band about 2.5 m wide


def test_paper_obstacle_has_eight_pillars_in_rows_of_3_2_3_and_no_walls():
    from scl_framework.environments.obstacle import Obstacle

    environment = Obstacle()
    assert len(environment.polygons) == 8
    centres = np.array([p.mean(axis=0) for p in environment.polygons])
    assert sorted(np.unique(centres[:, 1], return_counts=True)[1].tolist()) == [2, 3, 3]  # rows across y
    occupancy = environment.occupancy
    x_min, x_max, y_min, y_max = occupancy.extent
    border = np.array([[x, y] for x in np.linspace(x_min + 0.05, x_max - 0.05, 50) for y in (y_min + 0.05, y_max - 0.05)])
    assert not occupancy.is_occupied(border).any()  # open space all round: no walls
