"""``scl reproduce``: run the grid, then write the paper's tables, tests and figures.

A reproduction is a study for the plugins (``scl_study_start`` / ``_end``):
the MLflow plugin keeps one parent run per reproduction with the
configuration, headline metrics with readable names and every output file as
an artifact; each cell is a run of the study, nested under it (see
:mod:`scl_framework.experiments.cell`). Finished cells are kept
in ``OUT/cells/`` and a re-run with the same ``--out`` resumes (see
:mod:`scl_framework.experiments.store`); the aggregated examples are cached
there until the reproduction is complete, so each (environment, seed) is
simulated and aggregated once per predictor, not once per method and order.
The orders name registered environments, or those of a study file
(``--tasks-file``, :mod:`scl_framework.experiments.study`: simulated and
recorded); with ``--predictors`` the learned predictor is an axis of the grid.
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

from scl_framework.core.atomic import write_atomic
from scl_framework.core import numerics, registry
from scl_framework.core.json_io import write_json
from scl_framework.core.errors import UserError
from scl_framework.experiments import paper, plots, story, summary, tables
from scl_framework.experiments.backends import BACKENDS, run_cells
from scl_framework.experiments.cell import CellSpec
from scl_framework.experiments.grid import METHODS, ORDERS, REFERENCE_METHOD, build_cells
from scl_framework.experiments.profiles import PROFILES
from scl_framework.experiments.progress import GridProgress
from scl_framework.experiments.store import CellStore
from scl_framework.experiments.study import Study, check_orders
from scl_framework.drivers.tracked import TrackedStudy
from scl_framework.learning.factories import strategy_options_of, strategy_parts
from scl_framework.learning.plugin_set import PluginSet
from scl_framework.sources.environment import build_environment, describe_environment

OUTPUTS = ("table.md", "story.md", "table.tex", "paper_comparison.md", "significance.md", "square_curve.png", "trajectories.png",
           "reproduction.json")


@dataclass
class Reproduction:
    """Everything one ``scl reproduce`` needs."""

    out: Path
    profile: str = "paper"
    seeds: int = 5
    agents: int | None = None
    methods: list[str] = field(default_factory=lambda: list(METHODS))
    """Methods as written: a strategy (or ``cv``), with options where given (``lwf[lam=10]``)."""
    reference: str = REFERENCE_METHOD
    """The method the paired tests compare every other method with (``--reference``)."""
    orders: list[tuple[str, ...]] = field(default_factory=lambda: list(ORDERS))
    predictor: str = "lstm_grid"
    predictors: list[str] | None = None
    """Several learned predictors (``--predictors``): the predictor becomes an axis of the grid
    (``predictor`` is then the first); None or one name: ``predictor`` alone."""
    study: Study | None = None
    """A study file's environments (``--tasks-file``); None: the orders name registered environments."""
    backend: str = "local"
    address: str | None = None
    workers: int | None = None
    """Cells at once (default: one per CPU core; on a Ray cluster the cluster decides)."""
    threads: int = 1
    device: str = "cpu"
    """Where every cell computes (``--device``; checked here unless the cells run on a Ray cluster)."""
    precision: str = "fp32"
    """``--precision`` of every cell."""
    run_options: dict[str, Any] = field(default_factory=dict)
    """RunConfig fields over the profile's (e.g. a tinier budget for tests)."""
    plugin_options: dict[str, Any] = field(default_factory=dict)
    """The plugins' options (the parsed command line, e.g. ``tracking_uri``), for the study and every cell."""
    plugins: PluginSet | None = None
    """The command's plugins (configured) for the study's record; None: built and configured with
    ``plugin_options``. Every cell builds its own in its worker."""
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
        if not (self.backend == "ray" and self.address):  # a cluster's workers check their own devices
            numerics.prepare(self.device, self.precision)
        if self.seeds < 1:
            raise UserError(f"--seeds must be at least 1, got {self.seeds}")
        if not self.methods or not self.orders:
            raise UserError("at least one method and one order are needed")
        if self.predictors:
            if len(set(self.predictors)) != len(self.predictors):
                raise UserError(f"--predictors: a predictor named twice in {','.join(self.predictors)}")
            self.predictor = self.predictors[0]
        if any(m != "cv" for m in self.methods):
            for predictor in self.learned_predictors:
                registry.get("predictors", predictor)
        if self.reference != REFERENCE_METHOD and self.reference not in self.methods:
            raise UserError(f"--reference {self.reference}: not one of the methods ({', '.join(self.methods)})")
        if len(set(self.methods)) != len(self.methods):
            raise UserError(f"--methods: a method named twice in {','.join(self.methods)}")
        for method in self.methods:
            if method != "cv":
                strategy_parts(method)
                strategy_options_of(method)  # options written with the method name its parts
        if self.study is not None:
            check_orders(self.study, self.orders)
            return
        for env in {e for order in self.orders for e in order}:
            registry.get("environments", env)

    @property
    def learned_predictors(self) -> list[str]:
        """The learned predictors of the grid (one, unless ``--predictors`` named several)."""
        return list(self.predictors) if self.predictors and len(self.predictors) > 1 else [self.predictor]


def default_agents(env: str) -> int:
    return int(getattr(build_environment(env, seed=0), "agents", 0)) or 0


def job_agents(job: "Reproduction") -> int | None:
    """The rows' pedestrian count where a cell sets none: ``--agents``, else that of the first
    environment of the first order (a study's recorded environment has none: None)."""
    if job.agents is not None:
        return job.agents
    first = job.orders[0][0]
    if job.study is None:
        return default_agents(first)
    entry = job.study.environments[first]
    if entry.recorded:
        return None
    return entry.options.get("agents") or default_agents(entry.env)


def reproduce(job: Reproduction) -> dict[str, Any]:
    """Run the grid of ``job`` and write its outputs; returns the reproduction JSON."""
    job.validate()
    started = time.perf_counter()
    out = Path(job.out)
    out.mkdir(parents=True, exist_ok=True)
    profile = dict(PROFILES[job.profile])
    run_options = {**profile, **job.run_options,
                   "train": {**profile.get("train", {}), **job.run_options.get("train", {})}}
    cells = build_cells(job.orders, job.methods, job.seeds, job.agents, job.learned_predictors)
    if job.report_only and not (out / "cells" / "state.json").is_file():
        raise UserError(f"{out / 'cells'}: no reproduction here to report on; run it first without --report-only")
    store = CellStore(out / "cells", fingerprint(job, run_options), fresh=job.fresh)
    finished = {cell: store.load(cell) for cell in cells}
    pending = [cell for cell in cells if finished[cell] is None]
    if job.report_only:
        return _report(job, out, store, [r for r in finished.values() if r is not None], len(cells), started)
    if len(pending) < len(cells):
        print(f"resuming: {len(cells) - len(pending)} of {len(cells)} cells already finished in {store.directory}"
              " (--fresh recomputes them)", file=sys.stderr)
    on_cluster = job.backend == "ray" and job.address is not None
    workers = job.workers or max(1, len(pending) if on_cluster else min(len(pending), os.cpu_count() or 1))

    plugins = job.plugins
    if plugins is None:
        plugins = PluginSet()
        plugins.configure({**job.plugin_options, "own_progress": True})  # the grid draws its own bars
    with TrackedStudy(plugins.hooks) as tracked:
        return _run_study(job, tracked, out, store, cells, finished, pending, run_options, workers, started)


def _run_study(job: Reproduction, tracked: TrackedStudy, out: Path, store: CellStore, cells: list,
               finished: dict, pending: list, run_options: dict[str, Any], workers: int, started: float
               ) -> dict[str, Any]:
    """The study's body: its cells, then its outputs; any exception ends its record FAILED."""
    name, study = _start_study(tracked, job, store, run_options, workers)
    spec = CellSpec(predictor=job.predictor, run_options=run_options, plugin_options=job.plugin_options,
                    study=study, cache_dir=str(store.examples_dir), threads=job.threads,
                    device=job.device, precision=job.precision,
                    qualitative_order=plots.figure_order(job.orders), reproduction=name,
                    environments=dict(job.study.environments) if job.study else {})
    steps = [0 if c.method == "cv" else run_options["train"].get("steps", 0) * len(c.order) for c in pending]
    progress = GridProgress(pending, steps, disable=None if job.progress is None else not job.progress)

    def keep(result) -> None:
        store.save(result)
        finished[result.cell] = result

    store.begin_session(started, cells_loaded=len(cells) - len(pending))
    try:
        if pending:
            run_cells(pending, spec, progress, job.backend, workers, job.address, on_result=keep)
    finally:
        progress.close()
        store.end_session()
    shutil.rmtree(store.examples_dir, ignore_errors=True)
    results = [finished[cell] for cell in cells]

    wall_s = time.perf_counter() - started
    data = _write_outputs(job, out, results, {
        "backend": job.backend, "workers": workers, "wall_s": wall_s,
        "wall_s_all_sessions": store.total_wall_s, "sessions": len(store.state["sessions"]), **study})
    summary_metrics = {**headline_metrics(data["rows"], job.agents is not None), "wall_s": wall_s}
    return tracked.end(summary_metrics, [out / file for file in OUTPUTS], data)


def _write_outputs(job: Reproduction, out: Path, results: list, extra: dict[str, Any],
                   table_note: str = "") -> dict[str, Any]:
    """Tables, significance tests, plots and the reproduction JSON of ``results`` in ``out``
    (``table_note``, if any, opens ``table.md``)."""
    agents = job_agents(job)
    untracked = sum(1 for c in results if not c.val_tracks)
    if untracked:
        print(f"note: {untracked} of {len(results)} cells are stored without track ids: their windows "
              "count as separate tracks (intervals too narrow, paired test per window); --fresh recomputes them",
              file=sys.stderr)
    rows = summary.rows(results, agents, job.predictor)
    tests = summary.significance(results, job.reference)
    data = {"rows": rows, "significance": tests, "profile": job.profile, "seeds": job.seeds,
            "environments": environments_used(job), **extra,
            "cells_wall_s_sum": sum(c.wall_s for c in results),
            "cells": [{"cell": c.cell.name, "wall_s": c.wall_s, "adapt_s": c.result["timing"]["adapt_s"],
                       "n_train": c.result["n_train"], "n_val": c.result["n_val"]} for c in results]}
    write_atomic(out / "table.md", table_note + tables.markdown_table(rows, agents))
    write_atomic(out / "table.tex", tables.latex_table(rows, agents))
    write_atomic(out / "significance.md", tables.significance_markdown(tests, reference=job.reference))
    write_atomic(out / "paper_comparison.md", paper.comparison_markdown(rows, agents, job.agents))
    order = plots.figure_order(job.orders)
    first = [c for c in results if c.cell.predictor in (None, job.learned_predictors[0])]  # the story's predictor
    told = story.first_task_story(first, order)
    write_atomic(out / "story.md", story.story_markdown(told, order) + "\n" + story.reading(told, order) + "\n")
    data["story"] = {"order": list(order), "rows": told, "reading": story.reading(told, order)}
    plots.square_curve(results, str(out / "square_curve.png"))
    plots.trajectories(first, str(out / "trajectories.png"))
    write_json(out / "reproduction.json", data)
    return data


def _report(job: Reproduction, out: Path, store: CellStore, results: list, total: int, started: float
            ) -> dict[str, Any]:
    """``--report-only``: the outputs of the cells finished so far; ``wall_s`` is the report's own time,
    the run's sessions (``wall_s_all_sessions``, ``sessions``) come from the cell store."""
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
                                              "wall_s_all_sessions": store.total_wall_s,
                                              "sessions": len(store.state["sessions"]),
                                              "cells_finished": len(results), "cells_total": total}, note)


def environments_used(job: Reproduction) -> dict[str, Any]:
    """The reproduction's ``environments``: per task name of the orders, the registered environment
    with its class and options (:func:`describe_environment`), or a study's recorded files."""
    used: dict[str, Any] = {}
    for name in dict.fromkeys(env for order in job.orders for env in order):
        if job.study is None:
            used[name] = describe_environment(name, **({"agents": job.agents} if job.agents is not None else {}))
            continue
        entry = job.study.environments[name]
        if entry.recorded:
            used[name] = {"tracks": list(entry.tracks), "map": entry.map, "validation": list(entry.validation),
                          "digest": entry.digest}
        else:
            options = dict(entry.options)
            if job.agents is not None:
                options.setdefault("agents", job.agents)
            used[name] = describe_environment(entry.env, **options)
    return used


STORED_BUDGET = {"reproduce-quick": "quick"}
"""The budget name a cell store's fingerprint keeps: the quick profile's budget got its own name
(``reproduce-quick``) with the same steps, and its stores resume."""


def fingerprint(job: Reproduction, run_options: dict[str, Any]) -> dict[str, Any]:
    """What a finished cell's result depends on beyond its (order, method, seed, agents)."""
    from scl_framework import __version__

    extra = {"precision": job.precision} if job.precision != "fp32" else {}  # fp32: the key a store without the field has
    if len(job.learned_predictors) > 1:  # cells name their predictor; the keys of a one-predictor store stay
        extra["predictors"] = job.learned_predictors
    if job.study is not None:
        extra["study"] = job.study.fingerprint()
    stored = {**run_options, "budget": STORED_BUDGET.get(run_options.get("budget"), run_options.get("budget"))}
    return {"profile": job.profile, "predictor": job.predictor, "threads": job.threads,
            "run_options": stored, "version": __version__, "environments": environments_used(job), **extra}


def _start_study(tracked: TrackedStudy, job: Reproduction, store: CellStore, run_options: dict[str, Any], workers: int
                 ) -> tuple[str, dict[str, Any]]:
    """The study's name and info: those of the interrupted run of this grid, continued, else new ones
    (a grown grid, e.g. more seeds, is a new reproduction with the new parameters)."""
    grid = json.loads(json.dumps({"seeds": job.seeds, "agents": job.agents, "methods": job.methods,
                                  "orders": job.orders,
                                  **({"predictors": job.learned_predictors}
                                     if len(job.learned_predictors) > 1 else {})}))
    same = store.state.get("study_grid") == grid and store.state.get("study_name")
    name = store.state["study_name"] if same else f"{job.profile} reproduction {time.strftime('%Y-%m-%d %H:%M:%S')}"
    params = {"profile": job.profile, "seeds": job.seeds, "agents": job.agents, "predictor": job.predictor,
              **({"predictors": ",".join(job.learned_predictors)} if len(job.learned_predictors) > 1 else {}),
              **({"tasks_file": job.study.path} if job.study else {}),
              "methods": ",".join(job.methods), "orders": ";".join(",".join(o) for o in job.orders),
              "backend": job.backend, "workers": workers, "threads": job.threads,
              "device": job.device, "precision": job.precision,
              "run_options": json.dumps(run_options, sort_keys=True)}
    study = dict(tracked.start(name, params, {"kind": "reproduction", "profile": job.profile},
                               store.state.get("study_info", {}) if same else {}))
    store.state |= {"study_name": name, "study_grid": grid, "study_info": study}
    store.write_state()
    return name, study


_TRACKED_OPTIONS = str.maketrans({"[": ".", "]": "", "=": "-", ",": "."})


def headline_metrics(rows: list[dict[str, Any]], dense: bool) -> dict[str, float]:
    """``forgotten_ade/scl/square-obstacle-hall``: each row's figures under names a person reads in the
    MLflow UI, and ``forgotten_ade/scl`` the mean over the orders (tracking names allow no ``,``, ``+``,
    brackets or ``=``: ``si+coreset`` is ``si and coreset``, ``lwf[lam=10]`` is ``lwf.lam-10``)."""
    metrics: dict[str, float] = {}
    by_method: dict[str, dict[str, list[float]]] = {}
    several = len(tables.predictors_of(rows)) > 1
    for row in rows:
        method = row["method"].replace("+", " and ").translate(_TRACKED_OPTIONS) + (f" n{row['agents']}" if dense else "")
        if several and row["method"] != "cv":
            method += f" {row['predictor']}"
        for key, value in row.items():
            if key.startswith(("forgotten_", "seq_end_")) and not key.endswith(("_std", "_ci")):
                metrics[f"{key}/{method}/{row['order'].replace(',', '-')}"] = float(value)
                by_method.setdefault(method, {}).setdefault(key, []).append(float(value))
    for method, keys in by_method.items():
        for key, values in keys.items():
            metrics[f"{key}/{method}"] = sum(values) / len(values)
    return metrics
