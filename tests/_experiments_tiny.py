"""The tiny reproduction the experiments tests share: synthetic environment, small LSTM, a few steps."""
from __future__ import annotations

from scl_framework.experiments.reproduce import Reproduction

TINY = {"task_length": 16.0, "val_size": 12, "stride": 4, "environment_options": {},
        "train": {"steps": 4, "eval_every": 2}}
ORDERS = [("synthetic", "synthetic"), ("synthetic", "synthetic", "synthetic")]


def tiny_job(out, tracking: str, **overrides) -> Reproduction:
    options = dict(out=out, profile="quick", seeds=1, methods=["cv", "vanilla"], orders=ORDERS,
                   predictor="lstm", workers=1, run_options=TINY,
                   plugin_options={"tracking_uri": tracking, "experiment": "test-experiments"}, progress=False)
    return Reproduction(**(options | overrides))
