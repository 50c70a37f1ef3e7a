"""`scl bench` returns every key of docs/cli-contract.md (tiny model and budget: this checks the keys, their
types and that each measurement ran, never a speed)."""
from __future__ import annotations

import importlib.util
import math
import sys

import pytest

from scl_framework.experiments import bench
from scl_framework.experiments.bench import run_bench

RATIOS = ("trainer_vs_bare_loop", "ewc_step_vs_vanilla", "si_step_vs_vanilla", "coreset_step_vs_vanilla",
          "fisher_vs_epoch", "adapt_realtime_factor", "train_flops_fraction_of_peak",
          # added in the second round
          "aggregate_realtime_factor", "eval_fraction",
          # added in the third round
          "paper_cell_non_training_fraction",
          # added in the fourth round
          "lwf_step_vs_vanilla", "live_latency_p50_ms", "live_latency_p99_ms", "live_cpu_share")
CONTRACT = (*RATIOS, "sim_realtime_factor", "predict_latency_ms",
            "cli_start_s", "bf16_step_vs_fp32", "demo_cold_s")


def _positive(value) -> bool:
    return isinstance(value, float) and math.isfinite(value) and value > 0


def _check_spread(result, key) -> None:
    spread = result[f"{key}_spread"]
    assert set(spread) == {"min", "median", "max"}, key
    assert all(_positive(v) for v in spread.values()), key
    assert spread["min"] <= spread["median"] <= spread["max"], key


@pytest.mark.slow  # ~1-2 min: deselected by default
def test_bench_reports_every_contract_key_with_a_measured_value(monkeypatch):
    monkeypatch.setattr(bench, "demo_cold_s", lambda: (12.5, None))  # the real one runs `scl demo` (minutes)
    result = run_bench(quick=True, predictor="lstm", steps=3, demo=True)
    for key in CONTRACT:
        assert key in result, key
    for key in RATIOS:
        assert _positive(result[key]), key
        _check_spread(result, key)
    assert set(result["sim_realtime_factor"]) == {"6", "10", "20"}
    assert all(_positive(v) for v in result["sim_realtime_factor"].values())
    assert set(result["sim_realtime_factor_spread"]) == {"6", "10", "20"}
    assert 0 < result["predict_latency_ms"]["p50"] <= result["predict_latency_ms"]["p99"]
    assert _positive(result["cli_start_s"])
    _check_spread(result, "cli_start_s")
    if bench.bf16_supported():
        assert _positive(result["bf16_step_vs_fp32"])
        _check_spread(result, "bf16_step_vs_fp32")
    else:
        assert result["bf16_step_vs_fp32"] is None
    assert result["demo_cold_s"] == 12.5
    # the Avalanche side by side: optional (its extra is not in the default install or CI)
    from scl_framework.experiments.bench_avalanche import SHARED

    measured = [k for k in result if k.startswith("avalanche_")]
    if importlib.util.find_spec("avalanche") is None:
        assert measured == [] and "not installed" in result["absolute"]["avalanche_note"]
    else:
        for name in SHARED:
            assert _positive(result[f"avalanche_{name}_step_vs_ours"]), name
            _check_spread(result, f"avalanche_{name}_step_vs_ours")
    # absolute figures and the machine
    absolute = result["absolute"]
    assert result["machine"]["cores"] >= 1 and absolute["fisher_s"] > 0
    for key in ("trainer_step_ms", "bare_loop_step_ms", "vanilla_step_ms", "step_ms_random", "adapt_s"):
        assert _positive(absolute[key]), key
    assert absolute["step_ms_shipped"] is None and result["shipped_step_vs_random"] is None  # lstm: no checkpoint
    assert set(result["machine"]["flush_denormal"]) == {"main_thread", "all_threads", "supported"}
    assert isinstance(result["machine"]["bf16"], bool)
    parts = absolute["paper_cell"]["grid_cell"]
    assert all(parts[k] > 0 for k in ("aggregation_s", "training_steps_s", "ewc_importances_s", "evaluation_s",
                                      "writing_s"))
    assert result["paper_cell_non_training_fraction"] == pytest.approx(
        1 - parts["training_steps_s"] / parts["total_s"])
    rounds = absolute["paper_cell"]["non_training_fraction_rounds"]
    assert len(rounds) >= 3  # the quick bench's minimum of rounds
    assert result["paper_cell_non_training_fraction_spread"]["max"] == max(rounds)
    assert isinstance(result["unstable"], list)
    tasks = absolute["eval_fraction_tasks"]
    assert tasks and all(t["evaluations"] >= 2 and t["steps"] > 0 and t["eval_s"] > 0 for t in tasks)


@pytest.mark.slow
def test_quick_bench_leaves_out_the_cold_demo():
    result = run_bench(quick=True, predictor="lstm", steps=2)
    assert "demo_cold_s" not in result


def test_measurements_alternate_so_neither_side_always_goes_first():
    calls = []
    a, b = bench._alternate(lambda: calls.append("a") or 1.0, lambda: calls.append("b") or 2.0, 4)
    assert calls == ["a", "b", "b", "a", "a", "b", "b", "a"]
    assert a == [1.0] * 4 and b == [2.0] * 4


def test_a_ratio_is_the_median_of_its_repeats_and_comes_with_its_spread():
    result = {}
    bench._put_ratio(result, "x", [3.0, 1.0, 2.0])
    assert result == {"x": 2.0, "x_spread": {"min": 1.0, "median": 2.0, "max": 3.0}}


def test_eval_fraction_on_the_paper_schedule_is_evaluation_over_training_time():
    assert bench._evaluations_per_task(bench.PAPER) == 5  # at 50, 100, 150, 200 and after the task
    paper_task = {"eval_s": 2.0, "evaluations": 5, "train_s": 25.0, "steps": 250}
    assert bench._paper_fractions([paper_task]) == [pytest.approx(0.08)]
    # a shorter run on the same schedule scales to the paper's: the same cost per evaluation and per step
    short_task = {"eval_s": 0.8, "evaluations": 2, "train_s": 10.0, "steps": 100}
    assert bench._paper_fractions([short_task]) == [pytest.approx(0.08)]
    assert bench._run_timing_fraction({"adapt_s": [1.0]}) is None
    assert bench._run_timing_fraction({"train_s": [10.0, 10.0], "eval_s": [1.0, 1.0]}) == pytest.approx(0.1)


def test_cold_demo_runs_in_a_fresh_directory_with_its_own_store(tmp_path):
    check = ("import os, sys; a = sys.argv; out = a[a.index('--out') + 1]; uri = a[a.index('--tracking-uri') + 1];"
             "cwd = os.getcwd(); assert out.startswith(cwd) and uri == 'sqlite:///' + os.path.join(cwd, 'mlflow.db');"
             "assert os.listdir(cwd) == [], os.listdir(cwd); assert os.environ['MPLCONFIGDIR'].startswith(cwd)")
    seconds, error = bench.demo_cold_s([sys.executable, "-c", check])
    assert error is None and seconds > 0
    seconds, error = bench.demo_cold_s([sys.executable, "-c", "import sys; sys.exit('broken')"])
    assert seconds is None and "exited with 1" in error and "broken" in error


def test_machine_reports_bf16_from_the_cpu_flags_and_flush_denormal(monkeypatch):
    state = bench.flush_denormal_state()
    assert set(state) == {"main_thread", "all_threads"} and all(isinstance(v, bool) for v in state.values())
    from scl_framework.core import numerics

    for flags, bf16, avx512 in (({"avx512f", "avx512_bf16"}, True, True), ({"amx_bf16"}, True, False),
                                ({"avx512f", "avx2"}, False, True), (set(), False, False)):
        monkeypatch.setattr(numerics, "cpu_flags", lambda flags=flags: set(flags))
        info = bench.machine()
        assert (info["bf16"], info["avx512"]) == (bf16, avx512), flags


def _scripted_cell(monkeypatch, fractions):
    """paper_cell_parts with its first cell and its timed cells replaced: each round gives the next fraction."""
    from types import SimpleNamespace

    from scl_framework.experiments import bench_cell

    script = iter(fractions)
    monkeypatch.setattr(bench_cell, "run_cell", lambda cell, spec: SimpleNamespace(result={"timing": {"aggregate_s": 1.0}}))
    monkeypatch.setattr(bench_cell, "_timed_cell", lambda *args: {"non_training_fraction": next(script), "cell": {}})
    return bench_cell.paper_cell_parts


def test_the_paper_cell_repeats_until_its_rounds_agree_and_spreads_over_rounds(monkeypatch):
    parts = _scripted_cell(monkeypatch, [0.100, 0.104, 0.098, 0.5])
    cell = parts(min_rounds=3, max_rounds=10)
    assert cell["non_training_fraction_rounds"] == [0.100, 0.104, 0.098]  # agree within 5 % at the third
    assert cell["stable"] and cell["non_training_fraction"] == 0.100  # the median round's


def test_the_paper_cell_says_when_its_rounds_never_agree(monkeypatch):
    parts = _scripted_cell(monkeypatch, [0.10, 0.20] * 5)
    cell = parts(min_rounds=3, max_rounds=4)
    assert len(cell["non_training_fraction_rounds"]) == 4 and not cell["stable"]
