"""How fast the simulated environments run, and how fast their frames become training examples.

``scl bench`` reports :func:`sim_realtime_factor` (simulated seconds per wall second) for 6, 10
and 20 pedestrians, and :func:`aggregate_realtime_factors` (wall seconds of aggregating a task per
second of stream); ``python -m scl_framework.experiments.bench_simulation`` prints the first for
every environment. A stream is timed from construction to its last frame; the static map and
routes, built once per process, are built before the clock starts.
"""
from __future__ import annotations

import time

from scl_framework.core import registry


def sim_realtime_factors(agents: int, env: str = "square", seconds: float = 200.0, repeats: int = 3) -> list[float]:
    """Simulated seconds per wall second of each of ``repeats`` streams of ``agents`` pedestrians in ``env``."""
    environment_class = registry.get("environments", env)
    for _ in environment_class(agents=agents, seed=0).frames(1.0):  # builds the per-process caches
        pass
    factors = []
    for seed in range(repeats):
        start = time.perf_counter()
        for _ in environment_class(agents=agents, seed=seed).frames(seconds):
            pass
        factors.append(seconds / (time.perf_counter() - start))
    return factors


def sim_realtime_factor(agents: int, env: str = "square", seconds: float = 200.0, repeats: int = 3) -> float:
    """Simulated seconds per wall second for ``agents`` pedestrians in ``env`` (best of ``repeats`` streams)."""
    return max(sim_realtime_factors(agents, env, seconds, repeats))


def aggregate_realtime_factors(agents: int = 20, env: str = "square", seconds: float = 200.0, repeats: int = 3,
                               budget_s: float | None = None, extractors=None) -> list[float]:
    """Wall seconds of aggregating a task (``scl_framework.pipeline.examples.aggregate_task``: the
    features of every pedestrian in every frame, then the windows of ``t_tbptt`` + ``t_pred`` = 15 + 15
    steps at stride 1) per second of its stream, for each repeat.

    The stream (``seconds`` of ``env`` with ``agents`` pedestrians) is simulated first and not timed;
    the features are the paper's model's (``lstm_grid`` with the shipped checkpoint: its frozen grid
    encoder) unless ``extractors`` are given. A first aggregation of 5 frames, untimed, pays the
    per-process first-use costs. Repeats stop early once ``budget_s`` wall seconds are spent (at least
    one is made)."""
    from scl_framework.pipeline.examples import aggregate_task
    from scl_framework.sources.environment import build_environment

    if extractors is None:
        from scl_framework.predictors.lstm_grid import LSTMGrid

        extractors = LSTMGrid().feature_extractors()
    frames = list(build_environment(env, agents=agents, seed=0).frames(seconds))
    aggregate_task(frames[:5], extractors, 0, t_tbptt=15, t_pred=15, stride=1)
    factors, spent = [], 0.0
    for _ in range(repeats):
        start = time.perf_counter()
        aggregate_task(frames, extractors, 0, t_tbptt=15, t_pred=15, stride=1)
        elapsed = time.perf_counter() - start
        factors.append(elapsed / seconds)
        spent += elapsed
        if budget_s is not None and spent >= budget_s:
            break
    return factors


def main() -> None:
    print(f"{'environment':<12}" + "".join(f"{n:>8}" for n in (6, 10, 20)) + "   (simulated s per wall s)")
    for env in ("square", "obstacle", "hall"):
        print(f"{env:<12}" + "".join(f"{sim_realtime_factor(n, env):>7.0f}x" for n in (6, 10, 20)))


if __name__ == "__main__":
    main()
