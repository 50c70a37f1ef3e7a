"""bwt / fwt (Lopez-Paz & Ranzato 2017) on the ADE matrix: hand-computed values, and in the run result."""
from __future__ import annotations

import pytest

from scl_framework.learning.transfer import backward_transfer, forward_transfer, transfer

# ade[i][j]: error on task j after learning task i; before[j]: the pre-trained model's error on task j
ADE = [[0.50, 0.90, 0.80],
       [0.60, 0.40, 0.70],
       [0.70, 0.50, 0.30]]
BEFORE = [0.60, 1.00, 0.90]


def test_bwt_is_minus_the_mean_rise_of_the_earlier_tasks_errors():
    # task 0: 0.50 -> 0.70 (+0.20), task 1: 0.40 -> 0.50 (+0.10): forgetting, so bwt = -(0.20 + 0.10) / 2
    assert backward_transfer(ADE) == pytest.approx(-0.15)


def test_fwt_is_the_mean_drop_below_the_pretrained_error_before_each_task_is_learned():
    # task 1 before it is learned: 1.00 (pre-trained) -> 0.90 (after task 0); task 2: 0.90 -> 0.70 (after task 1)
    assert forward_transfer(ADE, BEFORE) == pytest.approx((0.10 + 0.20) / 2)


def test_one_task_has_no_transfer_and_nan_propagates():
    assert transfer([[0.4]], [0.5]) == {"bwt": 0.0, "fwt": 0.0}
    nan = float("nan")
    out = transfer([[0.5, nan], [0.6, 0.4]], [0.6, 1.0])
    assert out["bwt"] == pytest.approx(-0.1) and out["fwt"] != out["fwt"]


def test_the_run_result_has_bwt_and_fwt_of_its_own_matrix(tiny_config, tracking_uri):
    from scl_framework.core.config import RunConfig
    from scl_framework.drivers.sequence import run_sequence

    config = RunConfig.resolve(tiny_config, predictor="lstm", strategy="vanilla", tasks=["synthetic", "square"])
    result = run_sequence(config, plugin_options={"tracking_uri": tracking_uri}).result
    assert result["bwt"] == pytest.approx(result["ade"][0][0] - result["ade"][1][0])
    assert result["fwt"] == pytest.approx(result["before_ade"][1] - result["ade"][0][1])
    assert result["bwt"] == pytest.approx(-result["forgotten_ade"], abs=1e-6)  # one earlier task, same examples
