"""Coupled L2 against decoupled weight decay in online adaptation: paper-budget runs, paired intervals.

    .venv/bin/python examples/online_weight_decay.py OUT SEEDS [STRATEGY=vanilla] [PREDICTORS=attention,lstm_grid]
    .venv/bin/python examples/online_weight_decay.py OUT --report [STRATEGY]

Per predictor, seed and choice one `scl run --budget paper` (square, obstacle, hall) through
run_sequence, one torch thread; a finished run is skipped (resumable). Each writes OUT/NAME.json
(forgotten / seq-end ADE and FDE, dead_share, shrunk_share) and OUT/NAME.npz (per-window errors).
--report prints, per predictor, the decoupled - coupled differences of forgotten and seq-end
ADE/FDE with a 95 % bootstrap over (seed, task, track) clusters, the seeds resampled too: the same
seed gives both choices the same validation windows, so the differences are paired
(docs/predictors.md#online-weight-decay).
"""
import json
import sys
from pathlib import Path

import numpy as np
import torch

from scl_framework.core import schema
from scl_framework.core.config import RunConfig
from scl_framework.drivers.sequence import run_sequence
from scl_framework.experiments.bootstrap import cluster_bootstrap_ci

torch.set_num_threads(1)
out = Path(sys.argv[1])
out.mkdir(parents=True, exist_ok=True)
report = sys.argv[2] == "--report"
strategy = sys.argv[3] if len(sys.argv) > 3 else "vanilla"
predictors = sys.argv[4].split(",") if len(sys.argv) > 4 else ["attention", "lstm_grid"]
CHOICES = ("coupled", "decoupled")
KEYS = ("forgotten_ade", "seq_end_ade", "forgotten_fde", "seq_end_fde")


def name(predictor: str, choice: str, seed: int) -> str:
    return f"{strategy}-{predictor}-{choice}-s{seed}"


def measure(seeds: list[int]) -> None:
    for seed in seeds:
        for predictor in predictors:
            for choice in CHOICES:
                run = name(predictor, choice, seed)
                if (out / f"{run}.json").is_file():
                    continue
                config = RunConfig.resolve(None, predictor=predictor, strategy=strategy, budget="paper", seed=seed,
                                           train={"decoupled_weight_decay": choice == "decoupled"})
                o = run_sequence(config, plugin_options={"tracking_uri": f"sqlite:///{out.resolve()}/mlflow.db"})
                summary = {k: o.result[k] for k in (*KEYS, "dead_share", "shrunk_share")}
                (out / f"{run}.json").write_text(json.dumps({"name": run, **summary}, indent=1))
                labels = o.result["tasks"]
                np.savez(out / f"{run}.npz",
                         **{f"{m}_{i}_{j}": getattr(o.after_task[i][j], m).numpy()
                            for m in ("ade", "fde") for i in range(len(labels)) for j in range(len(labels))},
                         **{f"agent_{j}": o.validation[label].get(schema.META_AGENT).cpu().numpy()
                            for j, label in enumerate(labels)})
                print(run, json.dumps(summary), flush=True)


def paired() -> dict:
    result = {}
    for predictor in predictors:
        groups = {k: [] for k in KEYS}
        means = {k: {c: [] for c in CHOICES} for k in (*KEYS, "dead_share", "shrunk_share")}
        seeds = [s for s in range(100) if all((out / f"{name(predictor, c, s)}.npz").is_file() for c in CHOICES)]
        for seed in seeds:
            z = {c: np.load(out / f"{name(predictor, c, seed)}.npz") for c in CHOICES}
            for c in CHOICES:
                summary = json.loads((out / f"{name(predictor, c, seed)}.json").read_text())
                for k in means:
                    means[k][c].append(summary[k])
            tasks = sum(1 for k in z["coupled"].files if k.startswith("agent_"))
            last = tasks - 1

            def keys(js):
                return np.concatenate([np.column_stack([np.full(len(z["coupled"][f"agent_{j}"]), seed),
                                                        np.full(len(z["coupled"][f"agent_{j}"]), j),
                                                        z["coupled"][f"agent_{j}"]]) for j in js])
            for m in ("ade", "fde"):
                forgotten = {c: np.concatenate([z[c][f"{m}_{last}_{j}"] - z[c][f"{m}_{j}_{j}"] for j in range(last)])
                             for c in CHOICES}
                end = {c: np.concatenate([z[c][f"{m}_{last}_{j}"] for j in range(tasks)]) for c in CHOICES}
                groups[f"forgotten_{m}"].append((forgotten["decoupled"] - forgotten["coupled"], keys(range(last))))
                groups[f"seq_end_{m}"].append((end["decoupled"] - end["coupled"], keys(range(tasks))))
        if not seeds:
            continue
        result[predictor] = {"seeds": seeds, **{k: {c: float(np.mean(v[c])) for c in CHOICES} for k, v in means.items()}}
        for k, g in groups.items():
            result[predictor][k]["difference"] = float(np.mean([np.mean(v) for v, _ in g]))
            result[predictor][k]["difference_ci"] = list(cluster_bootstrap_ci(g))
    return result


if report:
    print(json.dumps(paired(), indent=1))
else:
    measure([int(s) for s in sys.argv[2].split(",")])
