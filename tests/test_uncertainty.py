"""Uncertainty on every figure: the track bootstrap, the paired test over tracks, and the predictor axis."""
from __future__ import annotations

import numpy as np
import pytest

from scl_framework.experiments import summary, tables
from scl_framework.experiments.bootstrap import cluster_bootstrap_ci
from scl_framework.experiments.cell import CellResult
from scl_framework.experiments.grid import Cell, build_cells
from scl_framework.experiments.significance import holm

ORDER = ("square", "obstacle")


def test_identical_tracks_give_a_zero_width_interval_and_an_outlier_track_widens_it():
    tracks = np.repeat(np.arange(10), 5)
    same = np.tile([0.3, 0.4, 0.5, 0.4, 0.3], 10)  # every track the same five errors
    low, high = cluster_bootstrap_ci([(same, tracks)])
    assert low == pytest.approx(same.mean()) and high == pytest.approx(same.mean())
    outlier = same.copy()
    outlier[tracks == 3] += 2.0
    low, high = cluster_bootstrap_ci([(outlier, tracks)])
    assert low < outlier.mean() < high and high - low > 0.3
    # resampling windows, not tracks, would call the same data much more certain
    windows = cluster_bootstrap_ci([(outlier, np.arange(len(outlier)))])
    assert windows[1] - windows[0] < high - low


def test_seeds_are_resampled_where_there_are_several():
    tracks = np.repeat(np.arange(5), 4)
    one = np.full(20, 0.2)
    assert cluster_bootstrap_ci([(one, tracks), (one, tracks)]) == pytest.approx((0.2, 0.2))
    low, high = cluster_bootstrap_ci([(one, tracks), (one + 0.4, tracks)])
    assert low == pytest.approx(0.2) and high == pytest.approx(0.6)  # all of one seed or all of the other


def cell(method: str, errors: np.ndarray, tracks: np.ndarray, seed: int = 0, predictor: str | None = None
         ) -> CellResult:
    both = [[errors, errors], [errors, errors]]
    return CellResult(cell=Cell(ORDER, method, seed, None, predictor), result={"tasks": list(ORDER)},
                      after_ade=both, after_fde=[[2 * e for e in row] for row in both], wall_s=1.0,
                      val_tracks=[tracks, tracks])


def test_duplicating_every_window_leaves_the_paired_test_unchanged_while_mann_whitney_shrinks():
    rng = np.random.default_rng(1)
    tracks = np.repeat(np.arange(12), 3)
    base = np.repeat(rng.uniform(0.2, 0.6, 12), 3) + rng.normal(0, 0.01, 36)
    better = base - rng.normal(0.03, 0.05, 12).repeat(3)

    def tests(copies: int) -> dict:
        cells = [cell("scl", np.tile(better, copies), np.tile(tracks, copies)),
                 cell("vanilla", np.tile(base, copies), np.tile(tracks, copies))]
        return {(t["env"], t["metric"]): t for t in summary.significance(cells)}

    once, twice = tests(1), tests(2)
    for key in once:
        assert twice[key]["p_paired"] == pytest.approx(once[key]["p_paired"])
        assert twice[key]["n_tracks"] == once[key]["n_tracks"] == 12
        assert twice[key]["p"] < once[key]["p"]


def test_holm_is_step_down_and_monotone():
    assert holm([0.01, 0.04, None, 0.03]) == pytest.approx([0.03, 0.06, None, 0.06], nan_ok=True)
    assert holm([0.5, 0.9]) == [1.0, 1.0]


def test_rows_carry_intervals_and_the_table_shows_them():
    tracks = np.repeat(np.arange(6), 4)
    errors = np.linspace(0.1, 0.6, 24)
    (row,) = summary.rows([cell("vanilla", errors, tracks)], default_agents=6, predictor="lstm")
    low, high = row["seq_end_ade_ci"]
    assert low < row["seq_end_ade"] < high and row["forgotten_ade_ci"] == [0.0, 0.0]
    assert row["predictor"] == "lstm"
    md = tables.markdown_table([row], 6)
    assert f"{row['seq_end_ade']:.2f} [{low:.2f}, {high:.2f}]" in md


def test_several_predictors_are_an_axis_of_the_grid_and_a_column_of_the_tables():
    cells = build_cells([ORDER], ["cv", "vanilla", "scl"], seeds=1, predictors=["lstm", "lstm_grid"])
    assert sorted((c.method, c.predictor) for c in cells) == [
        ("cv", None), ("scl", "lstm"), ("scl", "lstm_grid"), ("vanilla", "lstm"), ("vanilla", "lstm_grid")]
    assert len({c.name for c in cells}) == 5
    assert build_cells([ORDER], ["vanilla"], 1, predictors=["lstm"])[0] == Cell(ORDER, "vanilla", 0)
    tracks = np.repeat(np.arange(6), 2)
    results = [cell(c.method, np.linspace(0.1, 0.5, 12) * (1 + (c.predictor == "lstm")), tracks,
                    predictor=c.predictor) for c in cells]
    rows = summary.rows(results, 6, predictor="lstm")
    assert sorted((r["method"], r["predictor"]) for r in rows) == [
        ("cv", "cv"), ("scl", "lstm"), ("scl", "lstm_grid"), ("vanilla", "lstm"), ("vanilla", "lstm_grid")]
    md = tables.markdown_table(rows, 6).splitlines()
    assert md[0].startswith("| Method | Predictor |  |") and any("| Vanilla | lstm_grid | ADE |" in l for l in md)
    assert r"\multirow{2}{*}{lstm\_grid}" in tables.latex_table(rows, 6)
    tests = summary.significance(results)
    pairs = {(t["baseline"], t["predictor"]) for t in tests}
    assert pairs == {("vanilla", "lstm"), ("vanilla", "lstm_grid"), ("cv", "lstm"), ("cv", "lstm_grid")}
    assert "| Vanilla | lstm_grid |" in tables.significance_markdown(tests)


def test_recorded_tracks_shared_by_the_seeds_are_not_new_evidence_in_every_seed():
    rng = np.random.default_rng(3)
    tracks = np.repeat(np.arange(8), 3)
    errors = np.repeat(rng.uniform(0.2, 0.8, 8), 3)

    def seeds(shared: bool) -> list[CellResult]:
        out = []
        for seed in (0, 1):
            result = cell("vanilla", errors, tracks, seed=seed)
            result.shared_tasks = [shared, shared]
            out.append(result)
        return out

    (alone,) = summary.rows([cell("vanilla", errors, tracks)], 6)
    (shared,) = summary.rows(seeds(True), 6)
    (nested,) = summary.rows(seeds(False), 6)
    assert shared["seq_end_ade_ci"] == pytest.approx(alone["seq_end_ade_ci"])  # the same 8 pedestrians
    width = lambda row: row["seq_end_ade_ci"][1] - row["seq_end_ade_ci"][0]  # noqa: E731
    assert width(nested) < width(shared)  # 16 pedestrians, if the seeds had their own
    scl = [cell("scl", errors - 0.01 * np.arange(24) % 3, tracks, seed=s) for s in (0, 1)]
    for c in scl:
        c.shared_tasks = [True, True]
    tests = summary.significance(scl + seeds(True))
    assert {t["n_tracks"] for t in tests} == {8}
