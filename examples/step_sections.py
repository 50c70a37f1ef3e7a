"""Where a strategy's optimiser step goes: the median milliseconds of each part of the trainer's step.

    .venv/bin/python examples/step_sections.py [--rounds 6] [--steps 20] [vanilla ewc si ...]

The quick bench's setting (``lstm_grid`` with random weights, the quick bench's square task, batch
20, torch's default threads): each strategy learns a first task of 5 steps, then every round
restores that state and times a second task (as ``scl bench``'s ``*_step_vs_vanilla``), the
strategies in alternated order. A plugin of hooks only (the trainer is not changed) stamps the
time where the step passes them, ``tryfirst`` so that it runs before the strategies' own:

- ``forward + backward``: ``scl_before_batch`` to ``scl_after_backward`` (the batch drawn before);
- ``after_backward``: the strategies' ``scl_after_backward`` (SI copies the gradient and theta);
- ``penalty``: ``scl_loss_penalty`` (EWC's, SI's and MAS's closed-form quadratic; a differentiable
  penalty's backward is in ``clip + optimiser``, which starts at ``scl_before_step``);
- ``clip + optimiser``: gradient clipping and fused Adam;
- ``after_step``: the strategies' ``scl_after_step`` (SI's path integral).
"""
from __future__ import annotations

import argparse
import statistics
import time
from collections import defaultdict

from scl_framework.core import numerics
from scl_framework.experiments import bench
from scl_framework.learning.hookspecs import hookimpl

PARTS = ("forward + backward", "after_backward", "penalty", "clip + optimiser", "after_step")


class StepClock:
    """Stamps the time at five hooks of every step; ``parts`` collects each part's milliseconds."""

    def __init__(self) -> None:
        self.parts: dict[str, list[float]] = defaultdict(list)
        self._stamps: list[float] = []

    def _stamp(self) -> None:
        self._stamps.append(time.perf_counter())

    @hookimpl(tryfirst=True)
    def scl_before_batch(self) -> None:
        self._stamps = []
        self._stamp()

    @hookimpl(tryfirst=True)
    def scl_after_backward(self) -> None:
        self._stamp()

    @hookimpl(tryfirst=True)
    def scl_loss_penalty(self) -> None:
        self._stamp()  # no penalty of its own

    @hookimpl(tryfirst=True)
    def scl_before_step(self) -> None:
        self._stamp()  # returns None: the gradients stay as they are

    @hookimpl(tryfirst=True)
    def scl_after_step(self) -> None:
        self._stamp()

    @hookimpl(tryfirst=True)
    def scl_after_batch(self) -> None:
        self._stamp()
        if len(self._stamps) == len(PARTS) + 1:
            for name, start, stop in zip(PARTS, self._stamps, self._stamps[1:]):
                self.parts[name].append(1e3 * (stop - start))


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    parser.add_argument("strategies", nargs="*", default=["vanilla", "ewc", "si"])
    parser.add_argument("--rounds", type=int, default=6)
    parser.add_argument("--steps", type=int, default=20)
    args = parser.parse_args()
    with numerics.subnormals_flushed():
        _, model, _, data = bench._setup(True)
        config = bench.TrainConfig(steps=args.steps, eval_every=0)
        initial = {k: v.detach().clone() for k, v in model.state_dict().items()}
        bench.bare_loop(model, data, 3, config)  # first-use costs
        timed = bench._subset(data, bench.TIMED_EXAMPLES)
        sides, clocks = {}, {}
        for name in args.strategies:
            sides[name] = bench._Side(model, name, config, data, initial, 5)
            clocks[name] = StepClock()
            sides[name].trainer.hooks = bench.PluginSet(  # the same plugins, and the clock
                [*sides[name].strategies, sides[name].timer, clocks[name]]).hooks
        for round_ in range(args.rounds):
            for name in args.strategies if round_ % 2 == 0 else args.strategies[::-1]:
                sides[name].step_s(timed, args.steps)
    print(f"{'median ms of a step':22s}" + "".join(f"{part:>20s}" for part in PARTS) + f"{'sum':>10s}")
    for name, clock in clocks.items():
        medians = [statistics.median(clock.parts[part]) for part in PARTS]
        print(f"{name:22s}" + "".join(f"{m:20.2f}" for m in medians) + f"{sum(medians):10.2f}")


if __name__ == "__main__":
    main()
