"""Prediction latency of the live API, with and without an adaptation running in the background.

One measured call is what a robot does per tracker frame:
``learner.observe(frame); learner.predict()`` for ``pedestrians`` tracked
pedestrians. With ``adapting=True`` the samples are taken only while the
background worker is inside an adaptation (its training budget is sized from
a calibration run so that it outlasts the measurement), so the figure is the
latency under training load, not an average that includes idle periods.
"""
from __future__ import annotations

import math
import time
from typing import Any

import numpy as np

from scl_framework.core.frame import DT
from scl_framework.drivers.online_learner import OnlineLearner
from scl_framework.sources.environment import build_environment
from scl_framework.core.config import RunConfig
from scl_framework.learning.trainer import TrainConfig


def predict_latency_ms(pedestrians: int = 20, frames: int = 200, adapting: bool = True,
                       predictor: str = "lstm_grid", predictor_options: dict[str, Any] | None = None,
                       seed: int = 0, quick: bool = False) -> dict[str, float]:
    """``{"p50": ms, "p99": ms, "n": samples}`` of one observe + predict for ``pedestrians``
    (``quick``: 50 frames). By default the paper's model with random weights: latency does not
    depend on their values, and the bench needs no pre-trained checkpoint."""
    frames = min(frames, 50) if quick else frames
    if predictor_options is None:
        predictor_options = {"checkpoint": None} if predictor == "lstm_grid" else {}
    stream = list(build_environment("synthetic", agents=pedestrians, seed=seed).frames((frames + 60) * DT))
    warmup, measured = stream[:40], stream[40:]
    steps = _steps_outlasting(len(measured) * 0.004 + 2.0, predictor, predictor_options, warmup) if adapting else 1
    learner = OnlineLearner(RunConfig(predictor=predictor, predictor_options=predictor_options, task_length=math.inf,
                                      seed=seed, train=TrainConfig(steps=steps, eval_every=0), plugins=[]))
    try:
        for frame in warmup:
            learner.observe(frame)
        if adapting:
            learner.end_task()
            while not learner.adapting:
                time.sleep(0.001)
        samples = []
        for frame in measured:
            if adapting and not learner.adapting:
                break
            started = time.perf_counter()
            learner.observe(frame)
            learner.predict()
            samples.append((time.perf_counter() - started) * 1e3)
        learner.wait()
    finally:
        learner.close()
    return {"p50": float(np.percentile(samples, 50)), "p99": float(np.percentile(samples, 99)), "n": len(samples)}


def _steps_outlasting(seconds: float, predictor: str, options: dict[str, Any] | None, warmup) -> int:
    """Optimiser steps whose adaptation takes about ``seconds`` (from a timed 20-step adaptation)."""
    learner = OnlineLearner(RunConfig(predictor=predictor, predictor_options=options, task_length=math.inf,
                                      train=TrainConfig(steps=20, eval_every=0), plugins=[]))
    try:
        for frame in warmup:
            learner.observe(frame)
        learner.end_task()
        learner.wait()
    finally:
        learner.close()
    per_step = max(learner.adapt_s[0] / 20, 1e-4)
    return max(20, int(3 * seconds / per_step))


def latency_report(**options: Any) -> dict[str, dict[str, float]]:
    """Both figures side by side: ``{"idle": {...}, "adapting": {...}}``."""
    return {"idle": predict_latency_ms(adapting=False, **options),
            "adapting": predict_latency_ms(adapting=True, **options)}


if __name__ == "__main__":
    import json
    import sys

    print(json.dumps(latency_report(predictor=sys.argv[1] if len(sys.argv) > 1 else "lstm_grid")))
