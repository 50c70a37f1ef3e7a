"""Table layout, pooled summaries and Mann-Whitney U tests on hand-made cell results."""
from __future__ import annotations

import numpy as np
import pytest
from scipy.stats import mannwhitneyu

from scl_framework.experiments import summary, tables
from scl_framework.experiments.cell import CellResult
from scl_framework.experiments.grid import Cell

ORDER = ("square", "obstacle")


def cell(method: str, seed: int, after: list[list[list[float]]]) -> CellResult:
    arrays = [[np.array(v, dtype=float) for v in row] for row in after]
    return CellResult(cell=Cell(ORDER, method, seed), result={"tasks": list(ORDER)}, after_ade=arrays,
                      after_fde=[[2 * a for a in row] for row in arrays], wall_s=1.0)


def test_rows_pool_examples_over_seeds():
    cells = [cell("vanilla", 0, [[[1.0, 1.0], [5.0, 5.0]], [[2.0, 3.0], [1.0, 1.0]]]),
             cell("vanilla", 1, [[[1.0, 1.0], [5.0, 5.0]], [[1.0, 1.0], [3.0, 3.0]]])]
    (row,) = summary.rows(cells, default_agents=6)
    # forgotten: per example of task 0, after last - after task 0: [1, 2] and [0, 0]
    assert row["forgotten_ade"] == pytest.approx(0.75)
    assert row["forgotten_ade_std"] == pytest.approx(np.std([1, 2, 0, 0]))
    assert row["seq_end_ade"] == pytest.approx(np.mean([2, 3, 1, 1, 1, 1, 3, 3]))
    assert row["forgotten_fde"] == pytest.approx(1.5)
    assert row["seeds"] == 2 and row["agents"] == 6 and row["order"] == "square,obstacle"


def test_significance_on_known_samples():
    rng = np.random.default_rng(0)
    low, high = rng.normal(0.2, 0.05, 40), rng.normal(0.6, 0.05, 40)
    same = rng.normal(0.2, 0.05, 40)
    cells = [cell("scl", 0, [[low, low], [low, low]]), cell("vanilla", 0, [[low, low], [high, high]]),
             cell("ewc", 0, [[low, low], [same, same]])]
    tests = {(t["baseline"], t["env"], t["metric"]): t["p"] for t in summary.significance(cells)}
    assert len(tests) == 2 * 2 * 2  # 2 baselines x 2 environments x ADE/FDE
    expected = mannwhitneyu(low, high, alternative="two-sided").pvalue
    assert tests[("vanilla", "square", "ade")] == pytest.approx(expected)
    assert tests[("vanilla", "square", "ade")] < 1e-6
    assert tests[("ewc", "square", "ade")] == pytest.approx(mannwhitneyu(low, same, alternative="two-sided").pvalue)
    assert tests[("ewc", "obstacle", "fde")] > 0.05
    md = tables.significance_markdown(summary.significance(cells))
    assert "| Vanilla | **p = 1e-14** |" in md and "### square → obstacle" in md
    assert md.index("paired over tracks, Holm:") < md.index("Mann-Whitney U on windows:")


def test_table_layout_matches_the_paper():
    rows = [{"order": o, "method": m, "agents": a, "seeds": 2,
             **{f"{k}_{x}{s}": v for k in ("forgotten", "seq_end") for x in ("ade", "fde")
                for s, v in (("", 0.125), ("_std", 0.25))}}
            for o in ("square,obstacle,hall", "hall,obstacle,square")
            for m, a in (("vanilla", 6), ("scl", 6), ("cv", 6), ("scl", 10))]
    md = tables.markdown_table(rows, default_agents=6).splitlines()
    assert md[0] == ("| Method |  | square → obstacle → hall: forgotten | square → obstacle → hall: seq. end | "
                     "hall → obstacle → square: forgotten | hall → obstacle → square: seq. end |")
    labels = [line.split("|")[1].strip() for line in md[2:]]
    assert labels == ["CV", "", "Vanilla", "", "SCL", "", "SCL-10", ""]  # paper order, dense rows last
    assert md[4].split("|")[2:4] == [" ADE ", " +0.12±0.25 "] and md[5].split("|")[2] == " FDE "
    tex = tables.latex_table(rows, default_agents=6)
    assert r"\multirow{2}{*}{SCL-10}" in tex
    assert r"square $\shortrightarrow$ obstacle $\shortrightarrow$ hall" in tex
    assert r"+0.12$\pm$0.25/ & 0.12$\pm$0.25/" in tex
    assert tex.count(r"\\") >= 2 + 2 * 4
    with_ci = [{**r, **{f"{k}_{x}_ci": [0.0625, 0.25] for k in ("forgotten", "seq_end") for x in ("ade", "fde")}}
               for r in rows]
    assert tables.markdown_table(with_ci, 6).splitlines()[4].split("|")[3] == " +0.12 [+0.06, +0.25] "
    assert "0.12 [0.06, 0.25]/" in tables.latex_table(with_ci, 6)


def test_grid_cells_and_their_configuration():
    from scl_framework.experiments.cell import CellSpec, cell_config
    from scl_framework.experiments.grid import build_cells

    cells = build_cells([("synthetic", "synthetic")], ["cv", "vanilla"], seeds=2, agents=10)
    assert [c.method for c in cells] == ["vanilla", "vanilla", "cv", "cv"]  # learning cells first
    spec = CellSpec(predictor="lstm", run_options={"task_length": 16.0, "train": {"steps": 3}})
    cv, vanilla = cell_config(cells[2], spec), cell_config(cells[0], spec)
    assert (cv.predictor, cv.strategy) == ("cv", "vanilla")
    assert (vanilla.predictor, vanilla.strategy, vanilla.agents) == ("lstm", "vanilla", 10)
    assert vanilla.train.steps == 3 and vanilla.task_length == 16.0 and vanilla.plugins is None  # all: quiet bars


def test_study_metric_names_read_as_method_and_order_and_are_valid_for_mlflow():
    import re

    from scl_framework.experiments.reproduce import headline_metrics

    rows = [{"order": order, "method": "si+coreset", "agents": 6, "forgotten_ade": value, "forgotten_ade_std": 0.1,
             "seq_end_ade": 2 * value} for order, value in (("square,obstacle,hall", 0.1), ("hall,obstacle,square", 0.3))]
    metrics = headline_metrics(rows, dense=False)
    assert metrics["forgotten_ade/si and coreset/square-obstacle-hall"] == 0.1
    assert abs(metrics["forgotten_ade/si and coreset"] - 0.2) < 1e-12  # the mean over the orders
    assert not any(key.endswith("_std") for key in metrics)
    assert all(re.fullmatch(r"[\w\-. :/]+", name) for name in metrics)
    assert "seq_end_ade/si and coreset n6/hall-obstacle-square" in headline_metrics(rows, dense=True)


def test_comparison_with_the_paper_puts_our_row_beside_its_row():
    from scl_framework.experiments.paper import PAPER_ROWS, comparison_markdown

    ours = {"order": "obstacle,hall,square", "method": "scl", "agents": 6, "forgotten_ade": 0.10,
            "seq_end_ade": 0.30, "forgotten_fde": 0.20, "seq_end_fde": 0.50}
    assert PAPER_ROWS[("obstacle,hall,square", "scl", None)] == {"forgotten_ade": 0.04, "seq_end_ade": 0.17,
                                                                 "forgotten_fde": 0.08, "seq_end_fde": 0.36}
    text = comparison_markdown([ours, {**ours, "agents": 10}, {**ours, "method": "si"}], agents=6)
    (line,) = [l for l in text.splitlines() if "SCL" in l]
    assert line.startswith("| obstacle → hall → square | SCL | +0.10 / +0.04 / +0.06 | 0.30 / 0.17 / +0.13 |")
    assert len([l for l in text.splitlines() if l.startswith("|")]) == 3  # head, rule, one row: no dense, no SI
    dense = [{**ours, "agents": 20}, {**ours, "agents": 20, "method": "vanilla"}]
    (line,) = [l for l in comparison_markdown(dense, agents=20, dense=20).splitlines() if "SCL" in l]
    assert line.startswith("| obstacle → hall → square | SCL-20 | +0.10 / +0.03 / +0.07 | 0.30 / 0.22 / +0.08 |")
    assert "Vanilla" not in comparison_markdown(dense, agents=20, dense=20)  # the paper has no dense Vanilla
    assert "No (order, method)" in comparison_markdown([{**ours, "order": "synthetic,synthetic"}], 6)
    assert "†" not in text  # no interval, nothing to be outside of


def test_the_comparison_marks_a_paper_figure_outside_our_interval():
    from scl_framework.experiments.paper import comparison_markdown

    ours = {"order": "obstacle,hall,square", "method": "scl", "agents": 6,  # the paper: +0.04, 0.17, +0.08, 0.36
            "forgotten_ade": 0.05, "forgotten_ade_ci": [0.03, 0.08], "seq_end_ade": 0.30, "seq_end_ade_ci": [0.25, 0.35],
            "forgotten_fde": 0.20, "seq_end_fde": 0.50}
    text = comparison_markdown([ours], agents=6)
    (line,) = [l for l in text.splitlines() if "SCL" in l]
    cells = [c.strip() for c in line.strip("|").split("|")]
    assert "/ +0.04 /" in cells[2] and "†" not in cells[2]  # inside [0.03, 0.08]
    assert "/ 0.17† /" in cells[3]  # below [0.25, 0.35]
    assert "†" not in cells[4] + cells[5]  # no interval
    assert "† the paper's figure lies outside our 95 % interval." in text.splitlines()


def test_the_agreement_count_takes_the_tolerance_or_the_interval():
    from scl_framework.experiments.paper import agreement, comparison_markdown

    # the paper (obstacle -> hall -> square): SCL forgets +0.04 and ends at 0.17; Vanilla +0.18 and 0.26
    scl = {"order": "obstacle,hall,square", "method": "scl", "agents": 6, "forgotten_ade": 0.09,  # 0.05 off
           "seq_end_ade": 0.30, "seq_end_ade_ci": [0.10, 0.35], "forgotten_fde": 0.0, "seq_end_fde": 0.0}
    vanilla = {**scl, "method": "vanilla", "forgotten_ade": 0.30, "seq_end_ade": 0.40, "seq_end_ade_ci": [0.35, 0.45]}
    cv = {**scl, "method": "cv", "forgotten_ade": 0.0, "seq_end_ade": 3.0}
    assert agreement([scl, vanilla, cv], agents=6) == (2, 4)  # SCL's two agree, Vanilla's two do not
    assert agreement([scl], agents=10) == (0, 0)
    assert "2 of the 4 ADE figures" in comparison_markdown([scl, vanilla, cv], agents=6)
    variant = {**vanilla, "method": "ewc[fisher=task-gradient]", "forgotten_ade": 0.11}  # the paper's EWC: +0.10
    assert agreement([variant], agents=6) == (1, 2)  # a method with options is set beside its strategy's row
    assert "| obstacle → hall → square | ewc[fisher=task-gradient] |" in comparison_markdown([variant], agents=6)
