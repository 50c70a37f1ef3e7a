"""``lwf_step_vs_vanilla`` alone, as ``scl bench`` measures it, beside LwF with a teacher pass per step:
``python examples/lwf_step.py [THREADS] [--cpu-time] [--rounds N]``.

Times LwF (the example package ``lwf-example`` where installed, else the built-in ``lwf``), the same LwF
with one teacher forward pass of every step's batch instead of its recorded predictions (as before issue
36), and vanilla, on their second task with the bench's own code (``_Side``), rounds alternated, without
the rest of ``scl bench``. ``--cpu-time``: this thread's CPU time (one thread), for a loaded machine.
"""
from __future__ import annotations

import argparse
import json
import statistics
import time

import torch

from scl_framework.core import numerics, registry
from scl_framework.core.config import TrainConfig
from scl_framework.experiments import bench
from scl_framework.learning.model_tools import predict, velocity_mse
from scl_framework.strategies.lwf import LwF


class EveryStep(LwF):
    """LwF with a teacher forward pass of every step's batch (the reference)."""

    def scl_batch_loss(self, task, model, batch, predictions):
        if self.teacher is None:
            return None
        with torch.no_grad():
            target = predict(self.teacher, batch)
        return self.lam * velocity_mse(predictions, target).mean()


def _ratios(a, b) -> dict:
    values = bench._pairwise(a, b)
    return {"median": statistics.median(values), "min": min(values), "max": max(values), "rounds": values}


def main(threads: int = 2, cpu_time: bool = False, rounds: int = 0) -> dict:
    torch.set_num_threads(threads)
    if cpu_time:
        bench.STEP_CLOCK = time.thread_time
    built = bench.build_strategies
    bench.build_strategies = lambda name, *a, **k: [EveryStep()] if name == "every-step" else built(name, *a, **k)
    lwf = bench.LWF_EXAMPLE if bench.LWF_EXAMPLE in registry.names("strategies") else "lwf"
    with numerics.subnormals_flushed():
        name, model, _, data = bench._setup(True)
        config = TrainConfig(steps=20, eval_every=0)
        initial = {k: v.detach().clone() for k, v in model.state_dict().items()}
        bench.bare_loop(model, data, 3, config)  # first use of every kernel, untimed
        timed = bench._subset(data, bench.TIMED_EXAMPLES)
        sides = [bench._Side(model, n, config, data, initial, 5) for n in (lwf, "every-step", "vanilla")]
        measures = [lambda side=side: side.step_s(timed, 20) for side in sides]
        if rounds:
            (a, e, v), stable = bench._rotate(measures, rounds), None
        else:
            (a, e, v), stable = bench._rotate_until_stable(measures, lambda t: [bench._pairwise(t[0], t[2])], 3, 10, 60.0)
    return {"strategy": lwf, "predictor": name, "threads": threads, "cpu_time": cpu_time, "stable": stable,
            "lwf_step_vs_vanilla": _ratios(a, v), "every_step_vs_vanilla": _ratios(e, v),
            "recorded_vs_every_step": _ratios(a, e), "step_ms": {"lwf": 1e3 * statistics.median(a),
            "every_step": 1e3 * statistics.median(e), "vanilla": 1e3 * statistics.median(v)},
            "machine": bench.machine()}


if __name__ == "__main__":
    parser = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    parser.add_argument("threads", nargs="?", type=int, default=2)
    parser.add_argument("--cpu-time", action="store_true")
    parser.add_argument("--rounds", type=int, default=0, help="a fixed number of rounds (default: until stable)")
    args = parser.parse_args()
    print(json.dumps(main(args.threads, args.cpu_time, args.rounds)))
