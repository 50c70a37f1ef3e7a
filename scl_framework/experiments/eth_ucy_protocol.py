"""The field's standard ETH/UCY benchmark: five leave-one-scene-out folds, 8 observed and 12 predicted positions at 0.4 s.

Folds (test files): ETH (``biwi_eth``), HOTEL (``biwi_hotel``), UNIV
(``students001`` + ``students003``), ZARA1 (``crowds_zara01``), ZARA2
(``crowds_zara02``). A fold trains on every other shipped file whose scene is not
the test scene (``crowds_zara03`` in all five; ``uni_examples`` in all but UNIV,
whose scene it films), each file split in time: its first 80 % of frame ids train,
the last 20 % validate (model selection per epoch). Learned predictors are
pre-trained per fold with :mod:`~scl_framework.experiments.recipe` (the shipped
recipe plus the protocol's overrides), resumable through their state files.

Test windows (``mode="strict"``): every 20 consecutive annotations (0.4 s apart) of
one pedestrian, one window per start. The framework's models run at 0.2 s: the
loader inserts the midpoint between consecutive annotations, so the 8 observed
positions become 15 steps (2.8 s) at 0.2 s, the window's inputs; the first step's
velocity (which would reach before the 8 positions) is set to the second's. No
speed filter drops a window (pre-training's 3 m/s plausibility limit does not apply). Each
predictor starts from its zero / empty state at the first observed step and runs
over the 15 steps (the LSTMs carry their state along them; attention attends over
them). Its prediction at the last observed step (H velocities at 0.2 s, H = 15,
3 s) is continued with its last velocity to 24 steps (4.8 s), integrated, and
every second position is compared with the 12 annotations. A stochastic predictor
gives K samples; ``ade``/``fde`` are then minADE/minFDE (each the best sample for
that metric, as the literature computes them).

``mode="sequences"`` instead cuts windows as the Social-GAN loader that the
constant-velocity paper's code evaluates on: 20 consecutive frame ids of the file's
list of annotated frames (a frame in which nobody is annotated is skipped, not a
gap), the pedestrians present in all 20, and only sequences with at least two such
pedestrians.

Intervals: 95 % percentile bootstrap over pedestrians (clusters: file and track id);
the mean row's resamples the pedestrians of each fold independently and averages.
"""
from __future__ import annotations

import dataclasses
import json
import sys
from pathlib import Path
from typing import Any, Mapping, Sequence

import numpy as np
import torch
from tensordict import TensorDict

from scl_framework.core import registry, schema
from scl_framework.core.atomic import write_atomic
from scl_framework.core.frame import DT
from scl_framework.drivers.pretraining import pretrain_tracked, save_pretrained
from scl_framework.experiments.bootstrap import CONFIDENCE, RESAMPLES, cluster_bootstrap_means
from scl_framework.experiments.recipe import CHECKPOINTS, ProtocolSpec, fold_spec, recipe_of
from scl_framework.pipeline.aggregation import TaskAggregator
from scl_framework.sources.eth_ucy import FRAME_IDS_PER_STEP, frames_from_rows, read_rows, resample, scene_path

OBS, PRED, BENCH_DT = 8, 12, 0.4
STEPS_PER_ANNOTATION = round(BENCH_DT / DT)  # 2
OBS_STEPS = (OBS - 1) * STEPS_PER_ANNOTATION + 1  # 15 steps at 0.2 s: 8 positions and the midpoints
FUTURE_STEPS = PRED * STEPS_PER_ANNOTATION  # 24 steps at 0.2 s
FOLDS: dict[str, tuple[str, ...]] = {
    "eth": ("biwi_eth",), "hotel": ("biwi_hotel",), "univ": ("students001", "students003"),
    "zara1": ("crowds_zara01",), "zara2": ("crowds_zara02",),
}
SCENE_OF = {"biwi_eth": "eth", "biwi_hotel": "hotel", "students001": "univ", "students003": "univ",
            "uni_examples": "univ", "crowds_zara01": "zara1", "crowds_zara02": "zara2", "crowds_zara03": "zara3"}
VAL_SHARE = 0.2
MODES = ("strict", "sequences")
LITERATURE: tuple[tuple[str, int, float, float, str], ...] = (
    ("Social-LSTM", 1, 0.72, 1.54, "Alahi et al., CVPR 2016 (figure as reported by Gupta et al., CVPR 2018)"),
    ("Social-GAN, one sample", 1, 0.74, 1.54, "Gupta et al., CVPR 2018"),
    ("Trajectron++, corrected (no future information)", 1, 0.53, 1.11, "Salzmann et al., ECCV 2020, corrected"),
    ("MemoNet", 1, 0.55, 1.15, "Xu et al., CVPR 2022"),
    ("EqMotion", 1, 0.49, 1.03, "Xu et al., CVPR 2023"),
    ("CV (OUR), its repository's loading", 1, 0.39, 0.83, "Schöller et al., RA-L 2020, repository"),
    ("AgentFormer", 20, 0.23, 0.39, "Yuan et al., ICCV 2021"),
    ("MID", 20, 0.21, 0.38, "Gu et al., CVPR 2022"),
    ("EqMotion", 20, 0.21, 0.35, "Xu et al., CVPR 2023"),
    ("CV, sampled headings (OUR-S, 25 deg)", 20, 0.28, 0.56, "Schöller et al., RA-L 2020, repository"),
)
"""(method, K, ADE, FDE, source): the five-fold averages commonly cited (metres), each with its source."""


def training_files(fold: str) -> tuple[str, ...]:
    """The files fold ``fold`` trains and validates on (every shipped file of another scene)."""
    return tuple(f for f, scene in SCENE_OF.items() if scene != fold)


def split_files(data_dir: str | Path, files: Sequence[str], out: str | Path) -> Path:
    """Write ``<file>.train.txt`` (first 80 % of the frame-id range) and ``<file>.val.txt`` (the
    rest) of every file into ``out``; returns ``out``."""
    out = Path(out)
    out.mkdir(parents=True, exist_ok=True)
    for name in files:
        rows = read_rows(scene_path(data_dir, name))
        cut = rows[:, 0].min() + (1 - VAL_SHARE) * (rows[:, 0].max() - rows[:, 0].min())
        for part, keep in (("train", rows[:, 0] < cut), ("val", rows[:, 0] >= cut)):
            target = out / f"{name}.{part}.txt"
            if not target.is_file():
                write_atomic(target, "\n".join("\t".join(f"{v:.10g}" for v in row) for row in rows[keep]) + "\n")
    return out


@dataclasses.dataclass
class Windows:
    """Test windows: the model inputs at 0.2 s [N, 15], the last observed position [N, 2], the
    12 future annotated positions [N, 12, 2] and each window's pedestrian (file index, id) [N, 2]."""

    examples: TensorDict
    last: torch.Tensor
    future: torch.Tensor
    clusters: np.ndarray

    def __len__(self) -> int:
        return len(self.last)


def _sequence_starts(rows: np.ndarray) -> set[tuple[int, int]]:
    """(pedestrian, first frame id) of the Social-GAN-style sequences (module docstring)."""
    frames = np.unique(rows[:, 0])
    present: dict[float, set[int]] = {}
    for frame, ped in rows[:, :2]:
        present.setdefault(frame, set()).add(int(ped))
    starts = set()
    window = OBS + PRED
    for i in range(len(frames) - window + 1):
        peds = set.intersection(*(present[f] for f in frames[i:i + window]))
        if len(peds) > 1:
            starts.update((p, int(frames[i])) for p in peds)
    return starts


def benchmark_windows(data_dir: str | Path, files: Sequence[str], extractors: Sequence = (),
                      mode: str = "strict") -> Windows:
    """The test windows of ``files`` with ``extractors``' inputs (module docstring)."""
    parts, lasts, futures, clusters = [], [], [], []
    for index, name in enumerate(files):
        path = scene_path(data_dir, name)
        rows = read_rows(path)
        half = FRAME_IDS_PER_STEP // 2
        if mode == "strict":
            starts = {(int(p), int(round(f / half))) for f, p in rows[:, :2]}
        else:
            starts = {(p, int(round(f / half))) for p, f in _sequence_starts(rows)}
        frames = list(frames_from_rows(resample(path, rows)))
        examples = TaskAggregator(extractors, t_tbptt=OBS_STEPS, t_pred=FUTURE_STEPS, stride=1, max_speed=np.inf,
                                  defer_features=True).extend(frames).examples()
        if not len(examples):
            continue
        agents = examples.get(schema.META_AGENT).numpy()
        first = np.round(examples.get(schema.META_TIME).numpy() / DT).astype(np.int64)
        keep = torch.from_numpy(np.array([(int(a), int(s)) in starts for a, s in zip(agents, first)], bool))
        if not keep.any():
            continue
        examples = examples[keep]
        target = examples.get(schema.TARGET_VEL)[:, -1].double()  # [n, 24, 2] after the last observed step
        last = examples.get(schema.OBS_POS)[:, -1].double()
        futures.append((last[:, None] + torch.cumsum(target * DT, 1))[:, STEPS_PER_ANNOTATION - 1::STEPS_PER_ANNOTATION])
        lasts.append(last)
        examples = examples.exclude(schema.TARGET, schema.PRED)
        vel = examples.get(schema.OBS_VEL).clone()
        vel[:, 0] = vel[:, 1]  # the first velocity would use a position before the 8 observed ones
        examples.set(schema.OBS_VEL, vel)
        parts.append(examples)
        clusters.append(np.column_stack([np.full(len(agents[keep.numpy()]), index), agents[keep.numpy()]]))
    if not parts:
        raise ValueError(f"no {OBS + PRED}-annotation windows in {', '.join(files)}")
    return Windows(torch.cat(parts, 0), torch.cat(lasts), torch.cat(futures), np.concatenate(clusters))


def extended(vel: torch.Tensor, steps: int) -> torch.Tensor:
    """[..., H, 2] velocities continued with the last one to ``steps`` (or cut to it)."""
    if vel.shape[-2] >= steps:
        return vel[..., :steps, :]
    tail = vel[..., -1:, :].expand(*vel.shape[:-2], steps - vel.shape[-2], 2)
    return torch.cat([vel, tail], -2)


def predicted_positions(model: torch.nn.Module, windows: Windows, k: int = 1, seed: int = 0,
                        batch_size: int = 1024) -> torch.Tensor:
    """[K, N, 12, 2] predicted positions at the 12 future annotations (K = 1 for a deterministic
    predictor, whatever ``k`` is)."""
    device = next((p.device for p in model.parameters()), torch.device("cpu"))
    generator = torch.Generator().manual_seed(seed)
    stochastic = bool(getattr(model, "stochastic", False)) and k > 1
    model.eval()
    out = []
    with torch.inference_mode():
        for start in range(0, len(windows), batch_size):
            td = windows.examples[start:start + batch_size].to(device)
            if stochastic:
                vel = model.sample(td, k, generator)
            else:
                vel = model(td).get(schema.PRED_VEL).unsqueeze(0)
            vel = extended(vel[:, :, -1].double().cpu(), FUTURE_STEPS)  # [K, b, 24, 2]
            path = windows.last[start:start + batch_size][None, :, None] + torch.cumsum(vel * DT, -2)
            out.append(path[..., STEPS_PER_ANNOTATION - 1::STEPS_PER_ANNOTATION, :])
    return torch.cat(out, 1)


def errors(predicted: torch.Tensor, windows: Windows) -> tuple[np.ndarray, np.ndarray]:
    """Per window (min over the K samples) ADE and FDE (m), each minimised on its own."""
    distance = (predicted - windows.future[None]).norm(dim=-1)  # [K, N, 12]
    return distance.mean(-1).min(0).values.numpy(), distance[..., -1].min(0).values.numpy()


def interval(replicates: np.ndarray) -> list[float]:
    """The 95 % percentile interval of bootstrap replicates."""
    tail = (1 - CONFIDENCE) / 2
    return [float(x) for x in np.quantile(replicates, [tail, 1 - tail])]


def summarise(predictor: str, fold: str, samples: int, ade: np.ndarray, fde: np.ndarray,
              clusters: np.ndarray, seed: int = 0) -> tuple[dict[str, Any], np.ndarray, np.ndarray]:
    """A row (contract keys) and the bootstrap replicates of its ADE and FDE."""
    reps = [cluster_bootstrap_means([(v, clusters)], RESAMPLES, seed) for v in (ade, fde)]
    row = {"predictor": predictor, "fold": fold, "samples": samples, "n_windows": int(len(ade)),
           "n_pedestrians": int(len(np.unique(clusters, axis=0))), "ade": float(ade.mean()),
           "fde": float(fde.mean()), "ade_ci": list(interval(reps[0])),
           "fde_ci": list(interval(reps[1]))}
    return row, reps[0], reps[1]


def averaged_replicates(reps: Sequence[tuple[np.ndarray, np.ndarray]]) -> tuple[np.ndarray, np.ndarray]:
    """The folds' (ADE, FDE) bootstrap replicates averaged draw by draw: the mean over the folds' replicates."""
    n = min(len(r[0]) for r in reps)
    return np.mean([r[0][:n] for r in reps], 0), np.mean([r[1][:n] for r in reps], 0)


def mean_row(predictor: str, samples: int, folds: Sequence[dict], reps: Sequence[tuple[np.ndarray, np.ndarray]]
             ) -> dict[str, Any]:
    """The average over the five folds, its interval from the averaged per-fold replicates."""
    ade_reps, fde_reps = averaged_replicates(reps)
    return {"predictor": predictor, "fold": "mean", "samples": samples,
            "n_windows": int(sum(r["n_windows"] for r in folds)),
            "n_pedestrians": int(sum(r["n_pedestrians"] for r in folds)),
            "ade": float(np.mean([r["ade"] for r in folds])), "fde": float(np.mean([r["fde"] for r in folds])),
            "ade_ci": list(interval(ade_reps)), "fde_ci": list(interval(fde_reps))}


def learned(name: str) -> bool:
    """Pre-trainable: the constructor takes a ``checkpoint`` and the class can ``save`` one."""
    factory = registry.get("predictors", name)
    return "checkpoint" in registry.parameters(factory) and callable(getattr(factory, "save", None))


def run_eth_ucy(predictors: Sequence[str], data: str | Path, spec: ProtocolSpec, samples: int = 1,
                mode: str = "strict", shipped: bool = False) -> dict[str, Any]:
    """The benchmark table; writes ``spec.out/eth_ucy.json`` and ``eth_ucy.md`` after every row (a
    killed run keeps its rows; ``spec.resume`` continues the per-fold pre-training state files and
    reuses finished per-fold checkpoints). ``shipped``: learned predictors are evaluated with their
    shipped checkpoints instead of per-fold models (no pre-training; each row says whether the
    checkpoint was trained or validated on the fold's test files, ``seen``)."""
    if mode not in MODES:
        raise ValueError(f"mode must be one of {MODES}")
    out, seed, device, folds = Path(spec.out), spec.seed, spec.device, spec.folds or tuple(FOLDS)
    out.mkdir(parents=True, exist_ok=True)
    split = out / "split"
    rows: list[dict] = []
    reps: dict[tuple[str, str], tuple[np.ndarray, np.ndarray]] = {}
    recipes: dict[str, dict] = {}
    result = {"protocol": "eth-ucy", "obs": OBS, "pred": PRED, "dt": BENCH_DT, "mode": mode, "rows": rows,
              "recipes": recipes, "train_files": {f: list(training_files(f)) for f in folds},
              "val_share": VAL_SHARE, "literature": [dict(zip(("method", "samples", "ade", "fde", "source"), r))
                                                     for r in LITERATURE]}
    order = sorted(predictors, key=learned)  # the quick rows first
    for name in order:
        for index, fold in enumerate(folds):
            if learned(name) and shipped:
                model, extra = registry.create("predictors", name).to(device), _shipped_extra(name, fold)
            elif learned(name):
                model, extra = _fold_model(name, data, fold, split, spec, recipes)
            else:
                model, extra = registry.create("predictors", name).to(device), {}
            windows = benchmark_windows(data, FOLDS[fold], model.feature_extractors(), mode)
            k = samples if getattr(model, "stochastic", False) else 1
            ade, fde = errors(predicted_positions(model, windows, k, seed), windows)
            row, *fold_reps = summarise(name, fold, k, ade, fde, windows.clusters, seed + index)
            if shipped and learned(name):
                row["predictor"] = f"{name} (shipped)"
            rows.append({**row, **extra})
            reps[name, fold] = tuple(fold_reps)
            if len(folds) == len(FOLDS) and fold == folds[-1]:
                label = row["predictor"]
                rows.append(mean_row(label, k, [r for r in rows if r["predictor"] == label and r["fold"] != "mean"],
                                     [reps[name, f] for f in folds]))
            write_atomic(out / "eth_ucy.json", json.dumps(result, indent=1))
            write_atomic(out / "eth_ucy.md", markdown(result))
    return result


def _shipped_extra(name: str, fold: str) -> dict[str, Any]:
    """What the shipped checkpoint of ``name`` saw of ``fold``'s test files."""
    path = CHECKPOINTS / f"{name}.json"
    recorded = json.loads(path.read_text()) if path.is_file() else {}
    scenes = set(str(recorded.get("scenes", "")).split(",")) | set(str(recorded.get("val_scenes", "")).split(","))
    return {"checkpoint": "shipped", "seen": sorted(scenes & set(FOLDS[fold]))}


def _fold_model(name: str, data: str | Path, fold: str, split: Path, protocol: ProtocolSpec,
                recipes: dict[str, dict]) -> tuple[torch.nn.Module, dict]:
    files = training_files(fold)
    split_files(data, files, split)
    spec = fold_spec(name, str(split), [f"{f}.train" for f in files], [f"{f}.val" for f in files], protocol.recipe,
                     protocol.seed, protocol.encoder_steps)
    recipes[name] = recipe_of(spec)
    out, device = Path(protocol.out), protocol.device
    checkpoint, state, done = (out / f"{fold}-{name}{suffix}" for suffix in (".pt", ".state.pt", ".done.json"))
    if protocol.resume and checkpoint.is_file() and done.is_file():
        record = json.loads(done.read_text())
        if record.get("fingerprint") == spec.fingerprint():  # this recipe's finished fold: no retraining
            model = registry.create("predictors", name, {"checkpoint": str(checkpoint)}).to(device)
            return model, {k: record[k] for k in ("val_ade", "best_epoch")}
    print(f"eth-ucy {fold}: pre-training {name} on {', '.join(files)}", file=sys.stderr)
    model, outcome = pretrain_tracked(spec, protocol.fold_run("eth-ucy", fold, name, state))
    save_pretrained(model, checkpoint, fold=fold, best_epoch=outcome.best_epoch)
    best = outcome.best
    extra = {"val_ade": best.val_ade if best else None, "best_epoch": outcome.best_epoch}
    write_atomic(done, json.dumps({"fingerprint": spec.fingerprint(), **extra}))
    return model.to(device), extra


def _cell(row: dict) -> str:
    return (f"{row['ade']:.3f} / {row['fde']:.3f} "
            f"[{row['ade_ci'][0]:.2f}-{row['ade_ci'][1]:.2f} / {row['fde_ci'][0]:.2f}-{row['fde_ci'][1]:.2f}]")


def markdown(result: Mapping[str, Any]) -> str:
    """Folds as rows, predictors as columns: ADE / FDE (m) [95 % intervals], then the literature."""
    rows = result["rows"]
    columns = list(dict.fromkeys((r["predictor"], r["samples"]) for r in rows))
    cell = {(r["fold"], r["predictor"], r["samples"]): r for r in rows}
    folds = [f for f in (*FOLDS, "mean") if any(r["fold"] == f for r in rows)]
    head = [f"{p}" + (f" (best of {k})" if k > 1 else "") for p, k in columns]
    lines = [f"ETH/UCY, {result['obs']} observed / {result['pred']} predicted positions at {result['dt']} s, "
             f"{result['mode']} windows; ADE / FDE in metres [95 % bootstrap interval over pedestrians].", "",
             "| fold | windows | " + " | ".join(head) + " |", "|---|---:|" + "---|" * len(columns)]
    for fold in folds:
        n = next((cell[fold, p, k]["n_windows"] for p, k in columns if (fold, p, k) in cell), 0)
        lines.append(f"| {fold} | {n} | " + " | ".join(_cell(cell[fold, p, k]) if (fold, p, k) in cell else "–"
                                                      for p, k in columns) + " |")
    seen = sorted({f"{r['predictor']} on {r['fold']}" for r in rows if r.get("seen")})
    if seen:
        lines += ["", "Not held out (the shipped checkpoint trained or validated on these test files): "
                  + ", ".join(seen) + "."]
    lines += ["", "Literature (five-fold averages, their own data loading):", "",
              "| method | K | ADE | FDE | source |", "|---|---:|---:|---:|---|"]
    lines += [f"| {m['method']} | {m['samples']} | {m['ade']:.2f} | {m['fde']:.2f} | {m['source']} |"
              for m in result["literature"]]
    return "\n".join(lines) + "\n"
