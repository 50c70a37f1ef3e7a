"""The TensorDict key schema of training examples: written down once, here.

One *example* is one pedestrian's window of ``t_tbptt`` consecutive steps
(``T``), extracted in hindsight once the next ``t_pred`` steps (``H``) are known.
A batch of examples is a TensorDict with batch size ``[B]``:

=====================  ==============  =====================================================
key                    shape           meaning
=====================  ==============  =====================================================
``("obs", "pos")``     [B, T, 2]       world position at each step (m)
``("obs", "vel")``     [B, T, 2]       world velocity at each step (m/s)
``("obs", <feature>)`` [B, T, ...]     further per-step model inputs from the predictor's
                                       feature extractor (e.g. ``"grid"``, ``"social"``)
``("obs", "grid")``    [B, T, 64]      frozen-encoder embedding of the heading-aligned 8 m
                                       occupancy patch (:mod:`scl_framework.features.grid`)
``("obs", "social")``  [B, T, n, 4]    the n nearest others' (dx, dy, dvx, dvy), sorted by
                                       distance (:mod:`scl_framework.features.social`)
``("target", "vel")``  [B, T, H, 2]    the next H true velocities after each step (m/s)
``("meta", "task")``   [B]             index of the task the example comes from
``("meta", "agent")``  [B]             the pedestrian's track id
``("meta", "time")``   [B]             stream time of the window's first step (s)
``("pred", "vel")``    [B, T, H, 2]    a predictor's output: predicted next H velocities
=====================  ==============  =====================================================

Per-frame features (before aggregation) use the same ``obs`` keys without the
time dimension: batch size ``[n]`` for the ``n`` pedestrians of a frame.
"""
from __future__ import annotations

OBS = "obs"
TARGET = "target"
META = "meta"
PRED = "pred"

OBS_POS = (OBS, "pos")
OBS_VEL = (OBS, "vel")
OBS_GRID = (OBS, "grid")
OBS_SOCIAL = (OBS, "social")
TARGET_VEL = (TARGET, "vel")
META_TASK = (META, "task")
META_AGENT = (META, "agent")
META_TIME = (META, "time")
PRED_VEL = (PRED, "vel")
