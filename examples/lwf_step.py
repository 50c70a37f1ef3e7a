"""``lwf_step_vs_vanilla`` alone, as ``scl bench`` measures it: ``python examples/lwf_step.py [THREADS]``.

Times LwF (the example package ``lwf-example`` where installed, else the built-in ``lwf``) against
vanilla on their second task with the bench's own code, without the rest of ``scl bench``.
"""
from __future__ import annotations

import json
import statistics
import sys

import torch

from scl_framework.core import numerics, registry
from scl_framework.core.config import TrainConfig
from scl_framework.experiments import bench


def main(threads: int = 2) -> dict:
    torch.set_num_threads(threads)
    with numerics.subnormals_flushed():
        name, model, _, data = bench._setup(True)
        config = TrainConfig(steps=20, eval_every=0)
        initial = {k: v.detach().clone() for k, v in model.state_dict().items()}
        bench.bare_loop(model, data, 3, config)  # first use of every kernel, untimed
        timed = bench._subset(data, bench.TIMED_EXAMPLES)
        vanilla = bench._Side(model, "vanilla", config, data, initial, 5)
        lwf = bench.LWF_EXAMPLE if bench.LWF_EXAMPLE in registry.names("strategies") else "lwf"
        side = bench._Side(model, lwf, config, data, initial, 5)
        (a, b), stable = bench._rotate_until_stable(
            [lambda: side.step_s(timed, 20), lambda: vanilla.step_s(timed, 20)],
            lambda t: [bench._pairwise(t[0], t[1])], 3, 10, 60.0)
    ratios = bench._pairwise(a, b)
    return {"strategy": lwf, "predictor": name, "threads": threads, "lwf_step_vs_vanilla": statistics.median(ratios),
            "spread": [min(ratios), max(ratios)], "stable": stable,
            "lwf_step_ms": 1e3 * statistics.median(a), "vanilla_step_ms": 1e3 * statistics.median(b)}


if __name__ == "__main__":
    print(json.dumps(main(int(sys.argv[1]) if len(sys.argv) > 1 else 2)))
