"""The demo's story: the first task's error before, right after and after the last task, and its reading."""
from __future__ import annotations

from scl_framework.experiments.cell import CellResult
from scl_framework.experiments.grid import Cell
from scl_framework.experiments.story import first_task_story, reading, story_markdown

ORDER = ("square", "obstacle", "hall")


def cell(method: str, seed: int, learned: float, end: float, forgotten: float, seq_end: float,
         pretrained: float = 0.6) -> CellResult:
    ade = [[learned, 0.5, 0.5], [0.55, 0.4, 0.5], [end, 0.45, 0.3]]
    result = {"before_ade": [pretrained, 0.5, 0.4], "ade": ade, "forgotten_ade": forgotten, "seq_end_ade": seq_end}
    return CellResult(cell=Cell(ORDER, method, seed), result=result, after_ade=[], after_fde=[], wall_s=1.0)


def paper_like() -> list[CellResult]:
    return [cell("cv", 0, 0.6, 0.6, 0.0, 0.55), cell("vanilla", 0, 0.32, 0.52, 0.15, 0.45),
            cell("vanilla", 1, 0.34, 0.50, 0.13, 0.43), cell("scl", 0, 0.33, 0.36, 0.03, 0.36),
            cell("scl", 1, 0.35, 0.38, 0.05, 0.38)]


def test_the_story_pools_seeds_per_method_in_the_tables_order():
    story = first_task_story(paper_like() + [cell("ewc", 0, 0.3, 0.4, 0.1, 0.4)], ORDER)
    assert [row["method"] for row in story] == ["cv", "vanilla", "ewc", "scl"]
    vanilla = story[1]
    assert vanilla["seeds"] == 2 and abs(vanilla["learned"] - 0.33) < 1e-12 and abs(vanilla["end"] - 0.51) < 1e-12
    assert abs(vanilla["forgotten_ade"] - 0.14) < 1e-12 and vanilla["pretrained"] == 0.6
    table = story_markdown(story, ORDER)
    assert "| Vanilla | 0.600 | 0.330 | 0.510 | +0.140 | 0.440 |" in table


def test_the_reading_says_what_the_numbers_show():
    text = reading(first_task_story(paper_like(), ORDER), ORDER)
    assert "brought every learned method below the pre-trained model's 0.60 m and constant velocity's 0.60 m" in text
    assert "Vanilla's error on square rose from 0.33 to 0.51 m" in text and "SCL forgot 71 % less" in text
    assert "SCL has the lowest error" in text and "2 seeds per method" in text


def test_the_reading_says_so_when_the_story_does_not_hold():
    cells = [cell("cv", 0, 0.5, 0.5, 0.0, 0.5), cell("vanilla", 0, 0.55, 0.56, 0.01, 0.5),
             cell("scl", 0, 0.45, 0.6, 0.2, 0.52)]
    text = reading(first_task_story(cells, ORDER), ORDER)
    assert "did not bring every method below" in text and "Vanilla stayed above" in text
    assert "SCL did not forget less than Vanilla" in text and "1 seed per method" in text


def test_the_story_table_shows_intervals_where_the_cells_hold_per_example_errors():
    import numpy as np

    tracks = np.repeat(np.arange(5), 4)
    errors = [np.linspace(0.2, 0.6, 20) + k for k in range(3)]
    full = CellResult(cell=Cell(ORDER, "vanilla", 0), wall_s=1.0, after_fde=[],
                      result={"before_ade": [0.6, 0.5, 0.4], "ade": [[0.4, 0, 0], [0, 0, 0], [0.5, 0, 0]],
                              "forgotten_ade": 0.1, "seq_end_ade": 0.4},
                      after_ade=[[e for e in errors]] * 3, before_ade=list(errors), val_tracks=[tracks] * 3)
    (row,) = first_task_story([full], ORDER)
    low, high = row["learned_ci"]
    assert low < errors[0].mean() < high and row["forgotten_ade_ci"] == [0.0, 0.0]
    table = story_markdown([row], ORDER)
    assert "[95 % interval" in table and f"0.400 [{low:.3f}, {high:.3f}]" in table
