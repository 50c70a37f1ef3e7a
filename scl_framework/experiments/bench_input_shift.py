"""What ``input-shift`` costs per window: the window's input summary and the detector's update.

One window is 0.2 s of stream (one tracker frame): a live learner has that long
for everything it does per window. The measured stream is a simulated hall of
``pedestrians`` with the ``lstm_grid`` features (grid embedding and social
vector), played back to back with a square, so that the detector runs its
tests on a full reference and finds the move; the time per window is the mean
over every window (the KS tests run once per second, so their cost is spread, as is
the onset's scan at the detection).
"""
from __future__ import annotations

import time

import numpy as np
import torch

from scl_framework.core import registry, schema
from scl_framework.core.frame import DT
from scl_framework.detectors.input_shift import InputShift
from scl_framework.features.input_summary import input_summary
from scl_framework.learning.boundary import Observation
from scl_framework.pipeline.examples import aggregate_task
from scl_framework.sources.environment import build_environment


def _stream(seconds: float, seed: int):
    """The examples of ``seconds`` of square then hall [N] and the window in which each one's inputs end [N]."""
    model = registry.construct("predictor", "lstm_grid", registry.get("predictors", "lstm_grid"), {"checkpoint": None})
    parts, ends = [], []
    for index, env in enumerate(("square", "hall")):
        frames = list(build_environment(env, seed=seed).frames(seconds))
        data, _ = aggregate_task(frames, model.feature_extractors(), index, t_tbptt=15, t_pred=15, stride=1)
        parts.append(data)
        first_step = np.round(data.get(schema.META_TIME).numpy() / DT).astype(np.int64)
        ends.append(first_step + 14 + index * round(seconds / DT))  # the input window's last step
    end = np.concatenate(ends)
    order = np.argsort(end, kind="stable")
    return torch.cat(parts)[torch.as_tensor(order)], end[order]


def input_shift_window_ms(quick: bool = False, seed: int = 0) -> dict[str, float | list[float]]:
    """``{"ms": [mean ms per window, one per repeat], "windows", "detected"}`` (module docstring)."""
    seconds, repeats = (60.0, 3) if quick else (120.0, 5)
    examples, end = _stream(seconds, seed)
    n_windows = 2 * round(seconds / DT)
    bounds = np.searchsorted(end, np.arange(n_windows + 1))
    windows = [examples[bounds[k]:bounds[k + 1]] for k in range(n_windows)]
    measured, detected = [], 0
    for _ in range(repeats):
        detector = InputShift()
        started = time.perf_counter()
        for k, part in enumerate(windows):
            t = round(k * DT, 6)
            if detector.observe(Observation(time=t, task_time=t, inputs=input_summary(part))):
                detected += 1
                detector.onset()  # where the driver ends the task: one scan of the kept rows per detection
                detector.reset()
        measured.append(1e3 * (time.perf_counter() - started) / n_windows)
    return {"ms": measured, "windows": n_windows, "detected": detected / repeats}
