"""The strategies' step cost against vanilla in this thread's CPU time, one torch thread.

``scl bench`` times wall seconds, which other jobs on a shared machine stretch unevenly; CPU time of
one thread shows their load much less (memory bandwidth and caches are still shared). The same
measurement as the bench's ``*_step_vs_vanilla`` (its ``_Side``: a second task of ``steps`` steps from
the same state, every round), rounds alternated, on the quick bench's examples::

    python -m scl_framework.experiments.bench_cpu --rounds 5 --steps 20
"""
from __future__ import annotations

import argparse
import json
import statistics
import sys
import time
from typing import Any, Sequence

import torch

from scl_framework.core import numerics
from scl_framework.experiments import bench


def cpu_step_ratios(rounds: int = 5, steps: int = 20, strategies: Sequence[str] = ("ewc", "si")) -> dict[str, Any]:
    """Per strategy: the median, min and max over rounds of its step CPU time / vanilla's."""
    torch.set_num_threads(1)
    clock, bench.STEP_CLOCK = bench.STEP_CLOCK, time.thread_time
    try:
        with numerics.subnormals_flushed():
            _, model, _, data = bench._setup(True)
            config = bench.TrainConfig(steps=steps, eval_every=0)
            initial = {k: v.detach().clone() for k, v in model.state_dict().items()}
            bench.bare_loop(model, data, 3, config)  # first-use costs
            timed = bench._subset(data, bench.TIMED_EXAMPLES)
            names = ["vanilla", *strategies]
            sides = {n: bench._Side(model, n, config, data, initial, 5) for n in names}
            times: dict[str, list[float]] = {n: [] for n in names}
            for round_ in range(rounds):
                for name in names if round_ % 2 == 0 else names[::-1]:
                    times[name].append(sides[name].step_s(timed, steps))
    finally:
        bench.STEP_CLOCK = clock
    out: dict[str, Any] = {"vanilla_step_ms_cpu": 1e3 * statistics.median(times["vanilla"]), "rounds": rounds,
                           "steps": steps}
    for name in strategies:
        ratios = [a / b for a, b in zip(times[name], times["vanilla"])]
        out[f"{name}_step_vs_vanilla_cpu"] = {"median": statistics.median(ratios), "min": min(ratios),
                                              "max": max(ratios)}
    return out


def main(argv: Sequence[str] | None = None) -> int:
    parser = argparse.ArgumentParser(prog="python -m scl_framework.experiments.bench_cpu",
                                     description=__doc__.split("\n")[0])
    parser.add_argument("--rounds", type=int, default=5)
    parser.add_argument("--steps", type=int, default=20)
    args = parser.parse_args(argv)
    print(json.dumps(cpu_step_ratios(args.rounds, args.steps), indent=2))
    return 0


if __name__ == "__main__":
    sys.exit(main())
