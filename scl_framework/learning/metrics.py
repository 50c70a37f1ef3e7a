"""Losses and displacement errors, and the summary of a continual-learning sequence.

- :func:`prediction_loss` is the paper's L_pred: the mean over the horizon of the
  squared norm of the velocity error, here per example and averaged over every
  step of the window (real truncated BPTT: every step's target is used).
- ADE / FDE are errors on positions obtained by integrating velocities with
  ``dt`` from the pedestrian's current position; with the framework's velocity
  convention (backward differences) the integral of the true velocities is the
  true future path. Evaluation uses the prediction made at the *last* step of a
  window, after T steps of history.
"""
from __future__ import annotations

from typing import Mapping, Sequence

import torch
from tensordict import TensorDictBase

from scl_framework.core import numerics, schema
from scl_framework.core.frame import DT
from scl_framework.core.types import EvalResult


def prediction_loss(model: torch.nn.Module, batch: TensorDictBase) -> torch.Tensor:
    """Per-example L_pred [B], averaged over all T steps and the H horizon steps."""
    pred = model(batch.exclude(schema.PRED)).get(schema.PRED_VEL)  # [B, T, H, 2]
    target = batch.get(schema.TARGET_VEL)
    return (pred - target).pow(2).sum(-1).mean(dim=(-1, -2))


def displacement_loss(model: torch.nn.Module, batch: TensorDictBase, dt: float = DT) -> torch.Tensor:
    """Per-example mean Euclidean position error [B] (metres) over all T steps and H horizon steps:
    ADE as a loss (pre-training). Its minimiser is the path's geometric median, not the mean that
    :func:`prediction_loss` gives; 1 mm under the square root keeps the gradient finite at zero."""
    pred = model(batch.exclude(schema.PRED)).get(schema.PRED_VEL)  # [B, T, H, 2]
    error = torch.cumsum(pred - batch.get(schema.TARGET_VEL), dim=-2) * dt
    return error.pow(2).sum(-1).add(1e-6).sqrt().mean(dim=(-1, -2))


LOSSES = {"mse": prediction_loss, "ade": displacement_loss}
"""Training losses by name: ``mse`` of velocities (the paper's L_pred, online adaptation) and ``ade``."""


def displacement_errors(pred_vel: torch.Tensor, true_vel: torch.Tensor, dt: float = DT
                        ) -> tuple[torch.Tensor, torch.Tensor]:
    """[..., H, 2] velocities -> (ADE [...], FDE [...]) of the integrated positions (metres)."""
    position_error = torch.cumsum(pred_vel - true_vel, dim=-2) * dt
    distance = position_error.norm(dim=-1)
    return distance.mean(-1), distance[..., -1]


def constant_velocity_errors(examples: TensorDictBase, dt: float = DT) -> torch.Tensor:
    """Per-example ADE [B] (metres) of the constant-velocity prediction (the last observed velocity
    held over the horizon) at the last step of each window, as :func:`evaluate` scores a model: a
    baseline that knows nothing of places (``error-drift``'s ``baseline="cv"``)."""
    target = examples.get(schema.TARGET_VEL)[:, -1].float()
    current = examples.get(schema.OBS_VEL)[:, -1].float()
    return displacement_errors(current.unsqueeze(-2).expand_as(target), target, dt)[0]


EVAL_BATCH = 1024
"""Validation examples per forward pass: a paper-budget run's every validation set in one batch."""


def evaluate(model: torch.nn.Module, examples: TensorDictBase, dt: float = DT,
             batch_size: int = EVAL_BATCH, precision: str = "fp32") -> EvalResult:
    """Per-example ADE/FDE of ``model`` on ``examples`` [B] at the last step of each window.

    Forward passes in ``torch.inference_mode`` (bf16 autocast for ``precision="bf16"``), with
    subnormal floats flushed to zero, on the model's device (``examples`` are moved there batch
    by batch if they are elsewhere); the errors come back on the CPU.
    """
    was_training = model.training
    model.eval()
    device = model_device(model)
    ades, fdes = [], []
    try:
        with torch.inference_mode(), numerics.autocast(device, precision), numerics.subnormals_flushed():
            for start in range(0, len(examples), batch_size):
                batch = examples[start:start + batch_size].exclude(schema.PRED)
                if batch.device != device:
                    batch = batch.to(device)
                pred = model(batch).get(schema.PRED_VEL)[:, -1].float()
                ade, fde = displacement_errors(pred, batch.get(schema.TARGET_VEL)[:, -1].float(), dt)
                ades.append(ade)
                fdes.append(fde)
    finally:
        model.train(was_training)
    if not ades:
        return EvalResult(torch.zeros(0), torch.zeros(0))
    return EvalResult(torch.cat(ades).cpu(), torch.cat(fdes).cpu())


def evaluate_sets(model: torch.nn.Module, sets: Mapping[str, TensorDictBase], dt: float = DT,
                  batch_size: int = EVAL_BATCH, precision: str = "fp32") -> dict[str, EvalResult]:
    """:func:`evaluate` on several validation sets at once: joined into big batches (one forward
    pass for a paper-budget run's three sets of 100), the errors split back per set."""
    names = [name for name in sets]
    parts = [sets[name] for name in names]
    keys = [frozenset(p.keys(True, True)) for p in parts]
    joinable = len(parts) > 1 and all(k == keys[0] for k in keys) and all(p.batch_dims == 1 for p in parts)
    if not joinable:
        return {name: evaluate(model, part, dt, batch_size, precision) for name, part in zip(names, parts)}
    joined = evaluate(model, torch.cat([p.exclude(schema.PRED) for p in parts], 0), dt, batch_size, precision)
    out, start = {}, 0
    for name, part in zip(names, parts):
        stop = start + len(part)
        out[name] = EvalResult(joined.ade[start:stop].clone(), joined.fde[start:stop].clone())
        start = stop
    return out


def model_device(model: torch.nn.Module) -> torch.device:
    """Where ``model`` computes: its first parameter's or buffer's device (cpu for none)."""
    for tensor in (*model.parameters(), *model.buffers()):
        return tensor.device
    return torch.device("cpu")


def _mean_std(values: Sequence[torch.Tensor]) -> tuple[float, float]:
    if not values:
        return 0.0, 0.0
    flat = torch.cat([v.reshape(-1) for v in values]).double()
    if flat.numel() == 0:
        return float("nan"), float("nan")
    return float(flat.mean()), float(flat.std(unbiased=False))


def sequence_summary(after_task: list[list[EvalResult]]) -> dict[str, object]:
    """The run-result metrics of a sequence from per-example errors.

    ``after_task[i][j]`` holds the errors on task j's validation set after
    learning task i. Forgotten error: per validation example of each earlier
    task j, its error after the last task minus its error right after task j;
    seq-end error: every task's errors after the last task. Means and standard
    deviations are over validation examples (as in the paper).
    """
    n = len(after_task)
    out: dict[str, object] = {}
    for metric in ("ade", "fde"):
        out[metric] = [[float(getattr(r, metric).mean()) if r.n else float("nan") for r in row] for row in after_task]
        out[f"{metric}_std"] = [[float(getattr(r, metric).std(unbiased=False)) if r.n else float("nan") for r in row]
                                for row in after_task]
        last = after_task[-1]
        forgotten = [getattr(last[j], metric) - getattr(after_task[j][j], metric) for j in range(n - 1)]
        out[f"forgotten_{metric}"], out[f"forgotten_{metric}_std"] = _mean_std(forgotten)
        out[f"seq_end_{metric}"], out[f"seq_end_{metric}_std"] = _mean_std([getattr(r, metric) for r in last])
    return out

