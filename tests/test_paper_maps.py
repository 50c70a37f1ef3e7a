"""The paper's square and obstacle field: their maps, their layouts, and how smoothly obstacle's crowd walks."""
from __future__ import annotations

import numpy as np
import pytest

from scl_framework.experiments.stream_stats import stream_stats
from scl_framework.sources.environment import build_environment


def _chebyshev_ring(inner: float, outer: float, n: int = 4000) -> np.ndarray:
    """Points whose larger of |x| and |y| lies in (inner, outer), all round the centre."""
    rng = np.random.default_rng(0)
    points = rng.uniform(-outer, outer, (n, 2))
    radius = np.abs(points).max(axis=1)
    return points[(radius > inner) & (radius < outer)]


def test_the_square_is_a_free_corridor_between_a_solid_block_and_solid_walls():
    occupancy = build_environment("square").occupancy
    assert not occupancy.is_occupied_xy(*_chebyshev_ring(6.0, 10.0).T).any()  # the 4.2 m corridor, 0.1 m cells
    assert occupancy.is_occupied_xy(*np.random.default_rng(1).uniform(-5.8, 5.8, (2000, 2)).T).all()  # the block
    assert occupancy.is_occupied_xy(*_chebyshev_ring(10.2, 14.9).T).all()  # beyond the outer walls


def test_the_square_keeps_its_walkers_near_the_inner_wall():
    frames = list(build_environment("square", seed=0).frames(60.0))
    radius = np.concatenate([np.abs(f.positions).max(axis=1) for f in frames])
    assert np.mean((radius > 6.4) & (radius < 8.4)) > 0.9
    stats = stream_stats(frames)
    assert stats["grid_wall_share"] == 1.0 and 0.29 < stats["grid_occupied_share"] < 0.49


def _pillars(env) -> list[tuple[float, float, float]]:
    """(x, y, across) of each pillar: its centre and its flat-to-flat width."""
    out = []
    for polygon in env.polygons:
        centre = polygon.mean(axis=0)
        out.append((round(float(centre[0]), 6), round(float(centre[1]), 6),
                    round(float(2 * np.abs(polygon[:, 0] - centre[0]).max()), 6)))
    return sorted(out)


OUTER_FIVE = [-6.0, -3.0, 0.0, 3.0, 6.0]


@pytest.mark.parametrize("agents,outer,middle", [
    (None, [-3.0, 0.0, 3.0], [-2.0, 2.0]),
    (10, OUTER_FIVE, [-6.0, -2.0, 2.0, 6.0]),
    (20, OUTER_FIVE, [-8.0, -3.0, 3.0, 8.0]),
])
def test_the_obstacle_field_has_the_papers_layout_for_its_crowd(agents, outer, middle):
    env = build_environment("obstacle", agents=agents)
    assert env.agents == (agents or 4)
    expected = sorted([(x, y, 2.05) for y in (7.0, -4.0) for x in outer] + [(x, 2.0, 2.55) for x in middle])
    got = _pillars(env)
    assert [g[:2] for g in got] == [e[:2] for e in expected]
    assert [g[2] for g in got] == pytest.approx([e[2] for e in expected], abs=1e-6)
    assert env.occupancy.is_occupied_xy(*np.array([e[:2] for e in expected]).T).all()


def test_the_obstacle_crowd_turns_smoothly():
    stats = stream_stats(build_environment("obstacle", seed=0).frames(100.0))
    assert stats["heading_change_median"] <= 0.10 and stats["heading_change_p90"] <= 0.8
    assert stats["speed_mean"] > 1.0  # nobody is stuck


def test_the_obstacle_crowd_walks_through_the_rows_gaps():
    frames = list(build_environment("obstacle", seed=0).frames(100.0))
    positions = np.concatenate([f.positions for f in frames])
    between_outer_pillars = (np.abs(positions[:, 0]) < 3.0) & (np.abs(positions[:, 1] - 7.0) < 0.5)
    assert between_outer_pillars.sum() >= 5  # not only round the field: its 0.95 m gaps are walked through
