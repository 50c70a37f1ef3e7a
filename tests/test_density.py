"""Reading reproductions at several densities: figures, differences and their intervals."""
import numpy as np

from scl_framework.experiments.bootstrap import difference_ci
from scl_framework.experiments.cell import CellResult
from scl_framework.experiments.density import density_markdown, density_rows, main
from scl_framework.experiments.grid import Cell
from scl_framework.experiments.store import CellStore


def _cell(seed: int, forgetting: float, agents: int | None, method: str = "scl") -> CellResult:
    """Two tasks of 40 windows (8 tracks x 5); task 0's error rises by ``forgetting`` (+ track noise)."""
    rng = np.random.default_rng(seed)
    tracks = np.repeat(np.arange(8), 5)
    noise = rng.normal(0, 0.05, 8)[tracks]
    first = np.full(40, 0.3)
    after = [[first, np.full(40, 0.4)], [first + forgetting + noise, np.full(40, 0.35)]]
    return CellResult(cell=Cell(("square", "hall"), method, seed, agents), result={}, after_ade=after,
                      after_fde=after, wall_s=1.0, val_tracks=[tracks, tracks])


def test_difference_interval_is_exact_for_constant_samples_and_covers_zero_for_equal_ones():
    tracks = np.repeat(np.arange(10), 3)
    assert difference_ci([(np.full(30, 1.0), tracks)], [(np.full(30, 0.25), tracks)]) == (0.75, 0.75)
    rng = np.random.default_rng(1)
    same = [(rng.normal(0, 1, 30), tracks)]
    low, high = difference_ci(same, same)
    assert low < 0 < high


def test_density_rows_give_each_density_and_its_difference_to_the_reference():
    default = [_cell(s, 0.10, None) for s in range(3)] + [_cell(s, 0.30, None, "vanilla") for s in range(3)]
    dense = [_cell(s + 10, 0.02, 10) for s in range(3)]
    rows = density_rows([("6", default), ("10", dense)])
    scl = {r["density"]: r for r in rows if r["method"] == "scl"}
    assert set(scl) == {"6", "10"} and scl["10"]["seeds"] == 3
    assert abs(scl["6"]["forgotten_ade"] - 0.10) < 0.05 and abs(scl["10"]["forgotten_ade"] - 0.02) < 0.05
    low, high = scl["10"]["forgotten_ade_diff_ci"]
    assert low <= scl["10"]["forgotten_ade_diff"] <= high < 0  # less forgetting, and the interval says so
    assert "forgotten_ade_diff" not in scl["6"]  # the reference has no difference
    assert [r["density"] for r in rows if r["method"] == "vanilla"] == ["6"]
    text = density_markdown(rows)
    assert "| square → hall | SCL | 10 | 3 | +0.0" in text and text.count("\n") == 2 + len(rows)


def test_the_command_reads_cell_stores_and_names_a_bad_argument(tmp_path, capsys):
    store = CellStore(tmp_path / "a" / "cells", {"profile": "test"})
    for seed in range(2):
        store.save(_cell(seed, 0.1, None))
    assert [c.cell.seed for c in CellStore.open(tmp_path / "a" / "cells").finished()] == [0, 1]
    assert main([f"6={tmp_path / 'a'}", "--out", str(tmp_path / "d.md")]) == 0
    assert "| square → hall | SCL | 6 | 2 |" in (tmp_path / "d.md").read_text()
    assert main(["dense10"]) == 2 and "expected LABEL=OUT" in capsys.readouterr().err
    assert main([f"6={tmp_path / 'missing'}"]) == 2 and "no reproduction" in capsys.readouterr().err


def test_a_method_whose_options_hold_dots_keeps_one_cell_per_seed(tmp_path):
    store = CellStore(tmp_path / "cells", {"profile": "test"})
    method = "scl[ewc.fisher=task-gradient,coreset.size=0.5]"
    for seed, forgetting in ((0, 0.1), (1, 0.3)):
        store.save(_cell(seed, forgetting, None, method))
    finished = CellStore.open(tmp_path / "cells").finished()
    assert [(c.cell.method, c.cell.seed) for c in finished] == [(method, 0), (method, 1)]
    assert finished[0].after_ade[1][0].mean() != finished[1].after_ade[1][0].mean()
