"""The Avalanche side by side of `scl bench`: absent with a note where avalanche-lib is not installed (CI, the
default install), our model behind the tensor interface Avalanche calls, and (where the optional extra is
installed) every key measured."""
from __future__ import annotations

import importlib.util
import math
from types import SimpleNamespace

import pytest
import torch

from scl_framework.core import schema
from scl_framework.experiments import bench_avalanche
from scl_framework.learning.factories import build_predictor
from scl_framework.pipeline.examples import aggregate_task
from scl_framework.core import registry

INSTALLED = importlib.util.find_spec("avalanche") is not None


def _examples(n: int = 60):
    model = build_predictor("lstm", {})
    env = registry.get("environments", "synthetic")(seed=0)
    data, _ = aggregate_task(env.frames(40.0), model.feature_extractors(), 0, t_tbptt=15, t_pred=15, stride=2)
    return model, data[:n]


def test_without_avalanche_the_keys_are_absent_and_a_note_says_why(monkeypatch):
    real = importlib.util.find_spec
    monkeypatch.setattr(importlib.util, "find_spec", lambda name, *a: None if name == "avalanche" else real(name, *a))
    b = SimpleNamespace(result={}, absolute={})
    bench_avalanche.avalanche_phase(b, None)
    assert b.result == {} and "avalanche-lib is not installed" in b.absolute["avalanche_note"]


def test_the_packed_model_predicts_what_our_model_predicts_on_the_same_examples():
    model, data = _examples()
    shapes, x, y = bench_avalanche.pack(data)
    assert x.shape[:2] == data.batch_size + (15,) and torch.equal(y, data.get(schema.TARGET_VEL))
    packed = bench_avalanche._Packed(model, shapes)
    with torch.no_grad():
        expected = model(data.exclude(schema.PRED)).get(schema.PRED_VEL)
        assert torch.equal(packed(x), expected)
    assert list(packed.parameters()) == list(model.parameters())  # Avalanche's optimiser trains our weights


@pytest.mark.slow  # minutes: every shared strategy, both libraries
@pytest.mark.skipif(not INSTALLED, reason="the optional avalanche extra is not installed")
def test_with_avalanche_every_shared_strategy_is_measured():
    model, data = _examples(400)
    from scl_framework.core.config import TrainConfig
    from scl_framework.experiments import bench

    b = bench._Bench(True, 2, 1, (1, 1, 1.0), "lstm", model, None, data, TrainConfig(steps=2, eval_every=0),
                     {"absolute": {}})
    b.initial = {k: v.detach().clone() for k, v in model.state_dict().items()}
    bench_avalanche.avalanche_phase(b, bench)
    for name in bench_avalanche.SHARED:
        value = b.result[f"avalanche_{name}_step_vs_ours"]
        assert math.isfinite(value) and value > 0, name
        assert set(b.result[f"avalanche_{name}_step_vs_ours_spread"]) == {"min", "median", "max"}
    assert b.absolute["avalanche"]["version"] == "0.6.0"
