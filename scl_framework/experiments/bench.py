"""``scl bench``: speed ratios measured side by side in one process.

Ratios, not seconds, so that they hold on a noisy shared machine: each pair of
things compared is measured alternately in the same process. Keys follow
docs/cli-contract.md; a key whose component is not installed is ``null``.
"""
from __future__ import annotations

import statistics
import time
from typing import Any, Callable

import torch
from torch import nn

from scl_framework.core import registry
from scl_framework.learning.hookspecs import hookimpl
from scl_framework.learning.metrics import prediction_loss
from scl_framework.learning.factories import build_predictor, build_strategies, plugin_manager
from scl_framework.core.types import TaskInfo
from scl_framework.pipeline.examples import aggregate_task
from scl_framework.learning.trainer import TrainConfig, Trainer, adam


class _StepTimer:
    """Wall time of every optimiser step (before_batch .. after_batch)."""

    def __init__(self) -> None:
        self.times: list[float] = []
        self._start = 0.0

    @hookimpl
    def scl_before_batch(self) -> None:
        self._start = time.perf_counter()

    @hookimpl
    def scl_after_batch(self) -> None:
        self.times.append(time.perf_counter() - self._start)


def _alternate(a: Callable[[], float], b: Callable[[], float], repeats: int) -> tuple[float, float]:
    """(median(a), median(b)), measuring a and b alternately."""
    ta, tb = [], []
    for _ in range(repeats):
        ta.append(a())
        tb.append(b())
    return statistics.median(ta), statistics.median(tb)


def _timed(fn: Callable[[], Any]) -> float:
    start = time.perf_counter()
    fn()
    return time.perf_counter() - start


def _setup(quick: bool, predictor_name: str | None = None):
    predictor_name = predictor_name or ("lstm_grid" if "lstm_grid" in registry.names("predictors") else "lstm")
    env_name = "square" if "square" in registry.names("environments") else "synthetic"
    model = build_predictor(predictor_name, {"checkpoint": None} if predictor_name == "lstm_grid" else {})
    env = registry.get("environments", env_name)(seed=0)
    # a real task (T = 200 s, stride 1) or, for --quick, a fifth of its examples
    data, _ = aggregate_task(env.frames(200.0), model.feature_extractors(), 0,
                             t_tbptt=15, t_pred=15, stride=5 if quick else 1)
    return predictor_name, model, data


def bare_loop(model: torch.nn.Module, data, steps: int, config: TrainConfig, seed: int = 0) -> None:
    """A plain PyTorch loop: the same optimiser steps as the trainer (fused Adam, clipping), nothing else."""
    params = [p for p in model.parameters() if p.requires_grad]
    optimizer = adam(params, config)
    generator = torch.Generator().manual_seed(seed)
    order = torch.randperm(len(data), generator=generator)
    for step in range(steps):
        start = (step * config.batch_size) % max(1, len(data) - config.batch_size)
        batch = data[order[start:start + config.batch_size]]
        optimizer.zero_grad(set_to_none=True)
        loss = prediction_loss(model, batch).mean()
        loss.backward()
        torch.nn.utils.clip_grad_norm_(params, config.grad_clip)
        optimizer.step()


def _strategy_step_times(model, data, strategy: str, steps: int, config: TrainConfig,
                         first_steps: int | None = None) -> tuple[float, float]:
    """(median step time on a second task, time of the first task boundary's consolidation).

    The first task (``first_steps``, default ``steps``) gives the strategy its state (importances,
    a memory); only the second task's steps are timed."""
    timer = _StepTimer()
    strategies = build_strategies(strategy, seed=0)
    manager = plugin_manager([*strategies, timer])
    trainer = Trainer(model, manager.hook, config)
    boundary = {}

    class _BoundaryTimer:
        @hookimpl(tryfirst=True)
        def scl_after_task(self) -> None:
            boundary["start"] = time.perf_counter()

    manager.register(_BoundaryTimer())
    trainer.adapt(TaskInfo(0, "a", 2, steps=steps if first_steps is None else first_steps), data)
    consolidation = time.perf_counter() - boundary["start"]
    timer.times.clear()
    trainer.adapt(TaskInfo(1, "b", 2, steps=steps), data)
    return statistics.median(timer.times), consolidation


def _matmul_flops_per_s(size: int = 1024, repeats: int = 10, rounds: int = 5) -> float:
    """fp32 matrix-multiply FLOP/s: the best of ``rounds`` (the ceiling, not a noisy average)."""
    a, b = torch.randn(size, size), torch.randn(size, size)
    a @ b
    best = 0.0
    for _ in range(rounds):
        start = time.perf_counter()
        for _ in range(repeats):
            a @ b
        best = max(best, 2 * size ** 3 * repeats / (time.perf_counter() - start))
    return best


def machine() -> dict[str, Any]:
    """What the absolute figures were measured on."""
    import os
    import platform

    model = next((line.split(":", 1)[1].strip() for line in _read_lines("/proc/cpuinfo")
                  if line.startswith("model name")), platform.processor() or platform.machine())
    return {"cpu": model, "cores": os.cpu_count(), "torch": torch.__version__,
            "torch_threads": torch.get_num_threads(), "gpu": torch.cuda.is_available()}


def _read_lines(path: str) -> list[str]:
    try:
        with open(path) as file:
            return file.readlines()
    except OSError:
        return []


def _train_flops_per_step(model: torch.nn.Module, data, batch_size: int) -> float:
    """FLOPs of one training step, counted from the shapes the LSTM and Linear layers see
    in a forward pass (multiply-adds of the gate and output projections), times 3 for
    forward + backward. (torch's FlopCounterMode does not count the fused nn.LSTM.)"""
    flops = 0

    def count(module, inputs, _output) -> None:
        nonlocal flops
        positions = inputs[0].shape[:-1].numel()  # batch x time
        if isinstance(module, nn.LSTM):
            flops += 2 * 4 * module.hidden_size * (module.input_size + module.hidden_size) * positions
        else:
            flops += 2 * module.in_features * module.out_features * positions

    handles = [m.register_forward_hook(count) for m in model.modules() if isinstance(m, (nn.LSTM, nn.Linear))]
    try:
        with torch.no_grad():
            model(data[:batch_size].clone())
    finally:
        for handle in handles:
            handle.remove()
    return 3.0 * flops


def run_bench(quick: bool = False, predictor: str | None = None, steps: int | None = None) -> dict[str, Any]:
    """Every key of docs/cli-contract.md's benchmark result, plus the absolute figures behind the ratios.

    ``predictor`` (default: the paper's ``lstm_grid``, random weights) and ``steps`` per measurement
    (default 30 quick, 100 full: enough that one-off setup is amortised as in a task) are for tests.
    """
    default_steps, repeats = (30, 2) if quick else (100, 3)
    steps = steps or default_steps
    predictor_name, model, data = _setup(quick, predictor)
    config = TrainConfig(steps=steps, eval_every=0)
    result: dict[str, Any] = {"predictor": predictor_name, "examples": len(data), "steps": steps,
                              "machine": machine(), "absolute": {}}
    absolute = result["absolute"]

    initial = {k: v.clone() for k, v in model.state_dict().items()}

    def trainer_run() -> float:
        model.load_state_dict(initial)
        trainer = Trainer(model, plugin_manager(build_strategies("vanilla")).hook, config,
                          generator=torch.Generator().manual_seed(0))
        return _timed(lambda: trainer.adapt(TaskInfo(0, "bench", 1, steps=steps), data))

    def bare_run() -> float:
        model.load_state_dict(initial)
        return _timed(lambda: bare_loop(model, data, steps, config))

    trainer_s, bare_s = _alternate(trainer_run, bare_run, repeats)
    result["trainer_vs_bare_loop"] = trainer_s / bare_s
    absolute |= {"trainer_step_ms": 1e3 * trainer_s / steps, "bare_loop_step_ms": 1e3 * bare_s / steps}

    # each strategy against a vanilla run just before it, so that drifts of the machine cancel
    vanilla_steps = []
    for name in ("ewc", "si", "coreset"):
        key = f"{name}_step_vs_vanilla"
        if name not in registry.names("strategies"):
            result[key] = None
            continue
        model.load_state_dict(initial)
        vanilla_step, _ = _strategy_step_times(model, data, "vanilla", steps, config, first_steps=5)
        model.load_state_dict(initial)
        step, consolidation = _strategy_step_times(model, data, name, steps, config)
        vanilla_steps.append(vanilla_step)
        result[key] = step / vanilla_step
        absolute[f"{name}_step_ms"] = 1e3 * step
        if name == "ewc":
            epoch = vanilla_step * len(data) / config.batch_size
            result["fisher_vs_epoch"] = consolidation / epoch
            absolute |= {"fisher_s": consolidation, "epoch_s": epoch}
    result.setdefault("fisher_vs_epoch", None)
    vanilla_step = statistics.median(vanilla_steps) if vanilla_steps else trainer_s / steps
    absolute["vanilla_step_ms"] = 1e3 * vanilla_step

    paper_steps, task_length = TrainConfig().steps, 200.0
    if quick:  # estimated from the step time
        adapt_s = vanilla_step * paper_steps
    else:  # measured: one task's adaptation at the default budget
        model.load_state_dict(initial)
        trainer = Trainer(model, plugin_manager(build_strategies("vanilla")).hook,
                          TrainConfig(steps=paper_steps, eval_every=0), generator=torch.Generator().manual_seed(0))
        adapt_s = _timed(lambda: trainer.adapt(TaskInfo(0, "bench", 1, steps=paper_steps), data))
    result["adapt_realtime_factor"] = adapt_s / task_length
    absolute |= {"adapt_s": adapt_s, "adapt_measured": not quick}
    flops = _train_flops_per_step(model, data, config.batch_size)
    peak = _matmul_flops_per_s()
    result["train_flops_fraction_of_peak"] = (flops / vanilla_step) / peak
    absolute |= {"matmul_gflops": peak / 1e9, "train_gflops": flops / vanilla_step / 1e9}

    try:
        from scl_framework.experiments.bench_simulation import sim_realtime_factor
    except ImportError:
        result["sim_realtime_factor"] = None
    else:
        result["sim_realtime_factor"] = {str(n): sim_realtime_factor(n, seconds=50.0 if quick else 200.0)
                                         for n in (6, 10, 20)}
    try:
        from scl_framework.experiments.bench_latency import predict_latency_ms
    except ImportError:
        result["predict_latency_ms"] = None
    else:
        result["predict_latency_ms"] = predict_latency_ms(quick=quick)
        if not quick:
            absolute["predict_latency_ms_idle"] = predict_latency_ms(adapting=False)
    return result
