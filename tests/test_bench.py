"""`scl bench` returns every key of docs/cli-contract.md (tiny model and budget: this checks the keys and
that each measurement ran, never a speed)."""
from __future__ import annotations

import math

import pytest

from scl_framework.experiments.bench import run_bench

pytestmark = pytest.mark.slow  # every test here takes >= ~3 s: deselected by default

CONTRACT = ("trainer_vs_bare_loop", "ewc_step_vs_vanilla", "si_step_vs_vanilla", "coreset_step_vs_vanilla",
            "fisher_vs_epoch", "adapt_realtime_factor", "train_flops_fraction_of_peak", "sim_realtime_factor",
            "predict_latency_ms")


def test_bench_reports_every_contract_key_with_a_measured_value():
    result = run_bench(quick=True, predictor="lstm", steps=3)
    for key in CONTRACT:
        assert key in result, key
    for key in CONTRACT[:7]:
        assert isinstance(result[key], float) and math.isfinite(result[key]) and result[key] > 0, key
    assert set(result["sim_realtime_factor"]) == {"6", "10", "20"}
    assert all(v > 0 for v in result["sim_realtime_factor"].values())
    assert 0 < result["predict_latency_ms"]["p50"] <= result["predict_latency_ms"]["p99"]
    assert result["machine"]["cores"] >= 1 and result["absolute"]["fisher_s"] > 0
