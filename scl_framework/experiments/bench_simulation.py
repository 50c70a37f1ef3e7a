"""How fast the simulated environments run: simulated seconds per wall second.

``scl bench`` reports :func:`sim_realtime_factor` for 6, 10 and 20 pedestrians;
``python -m scl_framework.experiments.bench_simulation`` prints it for every environment.
A stream is timed from construction to its last frame; the static map and
routes, built once per process, are built before the clock starts.
"""
from __future__ import annotations

import time

from scl_framework.core import registry


def sim_realtime_factor(agents: int, env: str = "square", seconds: float = 200.0, repeats: int = 3) -> float:
    """Simulated seconds per wall second for ``agents`` pedestrians in ``env`` (best of ``repeats`` streams)."""
    environment_class = registry.get("environments", env)
    for _ in environment_class(agents=agents, seed=0).frames(1.0):  # builds the per-process caches
        pass
    best = float("inf")
    for seed in range(repeats):
        start = time.perf_counter()
        for _ in environment_class(agents=agents, seed=seed).frames(seconds):
            pass
        best = min(best, time.perf_counter() - start)
    return seconds / best


def main() -> None:
    print(f"{'environment':<12}" + "".join(f"{n:>8}" for n in (6, 10, 20)) + "   (simulated s per wall s)")
    for env in ("square", "obstacle", "hall"):
        print(f"{env:<12}" + "".join(f"{sim_realtime_factor(n, env):>7.0f}x" for n in (6, 10, 20)))


if __name__ == "__main__":
    main()
