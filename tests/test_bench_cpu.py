"""The CPU-time step ratios run the bench's own measurement and put the wall clock back (keys, never speeds)."""
from __future__ import annotations

import time

import pytest

from scl_framework.experiments import bench
from scl_framework.experiments.bench_cpu import cpu_step_ratios


@pytest.mark.slow  # aggregates a 200 s square task with lstm_grid's features
def test_cpu_step_ratios_report_each_strategy_and_restore_the_clock():
    out = cpu_step_ratios(rounds=2, steps=2, strategies=("ewc",))
    ratio = out["ewc_step_vs_vanilla_cpu"]
    assert 0 < ratio["min"] <= ratio["median"] <= ratio["max"]
    assert out["vanilla_step_ms_cpu"] > 0
    assert bench.STEP_CLOCK is time.perf_counter
