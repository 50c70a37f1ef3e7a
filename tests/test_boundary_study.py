"""The task-free evaluation's table and its oracle (the study itself runs for minutes: docs/boundaries.md)."""
from __future__ import annotations

from scl_framework.experiments.boundary_study import TrueBoundaries, table
from scl_framework.learning.boundary import Observation


def row(mode, strategy="scl", seed=0, delays=(5.0, None), false_alarms=1, forgotten=0.1):
    return {"seed": seed, "order": "square,obstacle,hall", "strategy": strategy, "mode": mode,
            "delays_s": list(delays), "missed": sum(d is None for d in delays), "false_alarms": false_alarms,
            "false_alarms_per_hour": 12.5, "forgotten_ade": forgotten, "seq_end_ade": 0.4, "bwt": -forgotten,
            "fwt": 0.05}


def test_the_table_counts_detections_over_seeds_and_averages_errors_per_mode():
    text = table([row("detected"), row("detected", seed=1, delays=(10.0, 20.0), false_alarms=0),
                  row("true", forgotten=0.2)])
    assert "| square,obstacle,hall | 2 | 11.667 | 3/4 | 1 | 1 | 12.500 |" in text
    assert "| scl | detected | 2 | 0.100 |" in text and "| scl | true | 1 | 0.200 |" in text


def test_the_oracle_fires_once_at_each_true_boundary():
    oracle = TrueBoundaries([2.0, 4.0])
    fired = [round(k * 0.2, 1) for k in range(40) if oracle.observe(Observation(k * 0.2, 0.0))]
    assert fired == [2.0, 4.0]
