"""``scl reproduce``: run the grid, then write the paper's tables, tests and figures.

One MLflow parent run per reproduction holds the configuration, the rows as
metrics and every output file as an artifact; each cell is a run nested
under it (see :mod:`scl_framework.experiments.cell`). Finished cells are kept
in ``OUT/cells/`` and a re-run with the same ``--out`` resumes (see
:mod:`scl_framework.experiments.store`); the aggregated examples are cached
there until the reproduction is complete, so each (environment, seed) is
simulated and aggregated once per predictor, not once per method and order.
"""
from __future__ import annotations

import json
import os
import re
import shutil
import sys
import time
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from scl_framework.core import registry
from scl_framework.core.json_io import write_json
from scl_framework.core.errors import UserError
from scl_framework.experiments import paper, plots, summary, tables
from scl_framework.experiments.backends import BACKENDS, run_cells
from scl_framework.experiments.cell import CellSpec
from scl_framework.experiments.grid import METHODS, ORDERS, build_cells
from scl_framework.experiments.profiles import PROFILES
from scl_framework.experiments.progress import GridProgress
from scl_framework.experiments.store import CellStore
from scl_framework.learning.factories import strategy_parts
from scl_framework.sources.environment import build_environment

OUTPUTS = ("table.md", "table.tex", "paper_comparison.md", "significance.md", "square_curve.png", "trajectories.png",
           "reproduction.json")


@dataclass
class Reproduction:
    """Everything one ``scl reproduce`` needs."""

    out: Path
    profile: str = "paper"
    seeds: int = 5
    agents: int | None = None
    methods: list[str] = field(default_factory=lambda: list(METHODS))
    orders: list[tuple[str, ...]] = field(default_factory=lambda: list(ORDERS))
    predictor: str = "lstm_grid"
    backend: str = "local"
    address: str | None = None
    workers: int | None = None
    """Cells at once (default: one per CPU core; on a Ray cluster the cluster decides)."""
    threads: int = 1
    run_options: dict[str, Any] = field(default_factory=dict)
    """RunConfig fields over the profile's (e.g. a tinier budget for tests)."""
    tracking_uri: str = "sqlite:///mlflow.db"
    experiment: str = "scl-reproduce"
    progress: bool | None = None
    """Progress bars: None = when stderr is a terminal."""
    fresh: bool = False
    """Discard the finished cells in ``out/cells`` instead of resuming from them."""
    report_only: bool = False
    """Write the outputs from the cells finished so far (each row pools the seeds it has) and run
    nothing: a look at a long reproduction while it runs. Logs nothing to MLflow."""

    def validate(self) -> None:
        if self.report_only and self.fresh:
            raise UserError("--report-only reads the finished cells; it cannot be combined with --fresh")
        if self.profile not in PROFILES:
            raise UserError(f"unknown profile '{self.profile}'; known: {', '.join(PROFILES)}")
        if self.backend not in BACKENDS:
            raise UserError(f"unknown backend '{self.backend}'; known: {', '.join(BACKENDS)}")
        if self.seeds < 1:
            raise UserError(f"--seeds must be at least 1, got {self.seeds}")
        if not self.methods or not self.orders:
            raise UserError("at least one method and one order are needed")
        if any(m != "cv" for m in self.methods):
            registry.get("predictors", self.predictor)
        for method in self.methods:
            if method != "cv":
                strategy_parts(method)
        for env in {e for order in self.orders for e in order}:
            registry.get("environments", env)


def absolute_uri(uri: str) -> str:
    """``sqlite:///relative.db`` -> an absolute path, so that workers in other directories agree."""
    prefix = "sqlite:///"
    if uri.startswith(prefix) and not uri.startswith(prefix + "/"):
        return prefix + str(Path(uri[len(prefix):]).resolve())
    return uri


def default_agents(env: str) -> int:
    return int(getattr(build_environment(env, seed=0), "agents", 0)) or 0


def reproduce(job: Reproduction) -> dict[str, Any]:
    """Run the grid of ``job`` and write its outputs; returns the reproduction JSON."""
    import mlflow

    job.validate()
    started = time.perf_counter()
    out = Path(job.out)
    out.mkdir(parents=True, exist_ok=True)
    tracking_uri = absolute_uri(job.tracking_uri)
    profile = dict(PROFILES[job.profile])
    run_options = {**profile, **job.run_options,
                   "train": {**profile.get("train", {}), **job.run_options.get("train", {})}}
    cells = build_cells(job.orders, job.methods, job.seeds, job.agents)
    if job.report_only and not (out / "cells" / "state.json").is_file():
        raise UserError(f"{out / 'cells'}: no reproduction here to report on; run it first without --report-only")
    store = CellStore(out / "cells", fingerprint(job, run_options), fresh=job.fresh)
    finished = {cell: store.load(cell) for cell in cells}
    pending = [cell for cell in cells if finished[cell] is None]
    if job.report_only:
        return _report(job, out, [r for r in finished.values() if r is not None], len(cells), started)
    if len(pending) < len(cells):
        print(f"resuming: {len(cells) - len(pending)} of {len(cells)} cells already finished in {store.directory}"
              " (--fresh recomputes them)", file=sys.stderr)
    on_cluster = job.backend == "ray" and job.address is not None
    workers = job.workers or max(1, len(pending) if on_cluster else min(len(pending), os.cpu_count() or 1))

    client = mlflow.MlflowClient(tracking_uri)
    parent_id, name = _parent_run(client, job, store)
    spec = CellSpec(predictor=job.predictor, run_options=run_options, tracking_uri=tracking_uri,
                    experiment=job.experiment, parent_run_id=parent_id, cache_dir=str(store.examples_dir),
                    threads=job.threads, qualitative_order=plots.figure_order(job.orders), reproduction=name)
    steps = [0 if c.method == "cv" else run_options["train"].get("steps", 0) * len(c.order) for c in pending]
    progress = GridProgress(pending, steps, disable=None if job.progress is None else not job.progress)

    def keep(result) -> None:
        store.save(result)
        finished[result.cell] = result

    store.begin_session(started, cells_loaded=len(cells) - len(pending))
    try:
        if pending:
            run_cells(pending, spec, progress, job.backend, workers, job.address, on_result=keep)
    except BaseException as error:
        client.set_terminated(parent_id, "KILLED" if isinstance(error, KeyboardInterrupt) else "FAILED")
        raise
    finally:
        progress.close()
        store.end_session()
    shutil.rmtree(store.examples_dir, ignore_errors=True)
    results = [finished[cell] for cell in cells]

    wall_s = time.perf_counter() - started
    data = _write_outputs(job, out, results, {
        "backend": job.backend, "workers": workers, "wall_s": wall_s,
        "wall_s_all_sessions": store.total_wall_s, "sessions": len(store.state["sessions"]),
        "mlflow_parent_run_id": parent_id, "tracking_uri": tracking_uri, "experiment": job.experiment})
    rows = data["rows"]

    client.log_batch(parent_id, params=_params(job, run_options, workers))
    from mlflow.entities import Metric

    now = int(time.time() * 1000)
    metrics = [Metric(metric_name(r, key), float(r[key]), now, 0)
               for r in rows for key in r if key.startswith(("forgotten_", "seq_end_"))]
    metrics.append(Metric("wall_s", wall_s, now, 0))
    for start in range(0, len(metrics), 1000):
        client.log_batch(parent_id, metrics=metrics[start:start + 1000])
    for file in OUTPUTS:
        if (out / file).is_file():
            client.log_artifact(parent_id, str(out / file))
    client.set_terminated(parent_id, "FINISHED")
    return data


def _write_outputs(job: Reproduction, out: Path, results: list, extra: dict[str, Any],
                   table_note: str = "") -> dict[str, Any]:
    """Tables, significance tests, plots and the reproduction JSON of ``results`` in ``out``
    (``table_note``, if any, opens ``table.md``)."""
    agents = job.agents or default_agents(job.orders[0][0])
    rows = summary.rows(results, agents)
    tests = summary.significance(results)
    data = {"rows": rows, "significance": tests, "profile": job.profile, "seeds": job.seeds, **extra,
            "cells_wall_s_sum": sum(c.wall_s for c in results),
            "cells": [{"cell": c.cell.name, "wall_s": c.wall_s, "adapt_s": c.result["timing"]["adapt_s"],
                       "n_train": c.result["n_train"], "n_val": c.result["n_val"]} for c in results]}
    (out / "table.md").write_text(table_note + tables.markdown_table(rows, agents))
    (out / "table.tex").write_text(tables.latex_table(rows, agents))
    (out / "significance.md").write_text(tables.significance_markdown(tests))
    (out / "paper_comparison.md").write_text(paper.comparison_markdown(rows, agents))
    plots.square_curve(results, str(out / "square_curve.png"))
    plots.trajectories(results, str(out / "trajectories.png"))
    write_json(out / "reproduction.json", data)
    return data


def _report(job: Reproduction, out: Path, results: list, total: int, started: float) -> dict[str, Any]:
    """``--report-only``: the outputs of the cells finished so far."""
    if not results:
        raise UserError(f"{out / 'cells'}: none of the {total} cells has finished yet; nothing to report")
    print(f"report only: {len(results)} of {total} cells finished; each row pools the seeds it has "
          "(its 'seeds')", file=sys.stderr)
    note = ""
    if len(results) < total:
        seeds = [len(members) for members in summary.group(results).values()]
        pooled = f"{min(seeds)}" if min(seeds) == max(seeds) else f"{min(seeds)}-{max(seeds)}"
        note = f"*Partial: {len(results)} of {total} cells finished; each row pools {pooled} of {job.seeds} seeds.*\n\n"
    return _write_outputs(job, out, results, {"wall_s": time.perf_counter() - started, "report_only": True,
                                              "cells_finished": len(results), "cells_total": total}, note)


def fingerprint(job: Reproduction, run_options: dict[str, Any]) -> dict[str, Any]:
    """What a finished cell's result depends on beyond its (order, method, seed, agents)."""
    from scl_framework import __version__

    return {"profile": job.profile, "predictor": job.predictor, "threads": job.threads,
            "run_options": run_options, "version": __version__}


def _parent_run(client, job: Reproduction, store: CellStore) -> tuple[str, str]:
    """The MLflow parent run: the one an interrupted run of this grid started, else a new one (a grown
    grid, e.g. more seeds, is a new reproduction whose parent run has the new parameters)."""
    from mlflow.exceptions import MlflowException

    grid = json.loads(json.dumps({"seeds": job.seeds, "agents": job.agents, "methods": job.methods,
                                  "orders": job.orders}))
    known = store.state.get("parent_run_id")
    if known and store.state.get("parent_grid") == grid:
        try:
            run = client.get_run(known)
            client.update_run(known, status="RUNNING")
            return known, run.info.run_name
        except MlflowException:
            pass
    experiment = client.get_experiment_by_name(job.experiment)
    experiment_id = experiment.experiment_id if experiment else client.create_experiment(job.experiment)
    name = f"reproduce-{job.profile}-{time.strftime('%Y%m%d-%H%M%S')}"
    parent = client.create_run(experiment_id, run_name=name, tags={"kind": "reproduction", "profile": job.profile})
    store.state |= {"parent_run_id": parent.info.run_id, "parent_grid": grid}
    store.write_state()
    return parent.info.run_id, name


def metric_name(row: dict[str, Any], key: str) -> str:
    """``square-obstacle-hall/si_coreset-6/forgotten_ade``: MLflow allows no ``,`` or ``+`` in names."""
    return re.sub(r"[^\w\-. :/]", "_", f"{row['order'].replace(',', '-')}/{row['method']}-{row['agents']}/{key}")


def _params(job: Reproduction, run_options: dict[str, Any], workers: int) -> list:
    from mlflow.entities import Param

    values = {"profile": job.profile, "seeds": job.seeds, "agents": job.agents, "predictor": job.predictor,
              "methods": ",".join(job.methods), "orders": ";".join(",".join(o) for o in job.orders),
              "backend": job.backend, "workers": workers, "threads": job.threads,
              "run_options": json.dumps(run_options, sort_keys=True)}
    return [Param(k, str(v)) for k, v in values.items()]
