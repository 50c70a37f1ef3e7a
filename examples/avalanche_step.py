"""The ``avalanche_*`` keys of ``scl bench`` alone, as ``scl bench --quick`` measures them (its model and
examples), in a venv with the optional extra (``pip install -e '.[avalanche]'``)::

    python examples/avalanche_step.py [--cpu-time] [--rounds MIN MAX]

``--cpu-time``: one torch thread, timed in this thread's CPU time (the clock of
``scl_framework/experiments/bench_cpu.py``), for a loaded machine.
"""
from __future__ import annotations

import argparse
import json
import time

import torch

from scl_framework.core import numerics
from scl_framework.core.config import TrainConfig
from scl_framework.experiments import bench
from scl_framework.experiments.bench_avalanche import avalanche_phase


def main() -> dict:
    parser = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    parser.add_argument("--rounds", type=int, nargs=2, default=(3, 10), metavar=("MIN", "MAX"))
    parser.add_argument("--cpu-time", action="store_true")
    args = parser.parse_args()
    if args.cpu_time:
        torch.set_num_threads(1)
        bench.STEP_CLOCK = time.thread_time
    with numerics.subnormals_flushed():
        name, model, _, data = bench._setup(True)
        result = {"predictor": name, "machine": bench.machine(), "absolute": {}, "cpu_time": args.cpu_time}
        b = bench._Bench(True, 20, 2, (*args.rounds, 3600.0), name, model, None, data,
                         TrainConfig(steps=20, eval_every=0), result)
        b.initial = {k: v.detach().clone() for k, v in model.state_dict().items()}
        bench.bare_loop(model, data, 3, b.config)  # first use of every kernel, untimed
        avalanche_phase(b, bench)
    result["unstable"] = b.unstable
    return result


if __name__ == "__main__":
    print(json.dumps(main(), indent=2))
