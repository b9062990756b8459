"""The experiments' answers from hand-built rows with known results: summaries, the budget to reach 0.79 px."""

from __future__ import annotations

import json

import pytest

from ichain_cli.errors import UsageError
from ichain_cli.experiments.grid import split_budget
from ichain_cli.experiments.report import budget_to_reach, check_rows, markdown_table, report, summarise


def row(method, steps, seed, track, error, coverage=1.0, bundled=True):
    return {"method": method, "steps": steps, "seed": seed, "track": track, "mean_error_px": error,
            "coverage": coverage, "bundled": bundled}


ROWS = [
    # factored: 0.6 px at 100 steps in both seeds, every track finished
    *(row("factored", 100, s, t, 0.6) for s in (0, 1) for t in ("circle", "square")),
    # factored at 50: one seed stalls on the square (a small error, but it did not finish)
    row("factored", 50, 0, "circle", 0.7), row("factored", 50, 0, "square", 0.1, coverage=0.3),
    row("factored", 50, 1, "circle", 0.7), row("factored", 50, 1, "square", 0.7),
    # monolithic: 3 px at 50, 0.9 / 0.7 at 100 (median 0.8 > 0.79), never reaches
    *(row("monolithic", 50, s, t, 3.0) for s in (0, 1) for t in ("circle", "square")),
    *(row("monolithic", 100, s, t, (0.9, 0.7)[s]) for s in (0, 1) for t in ("circle", "square")),
    row("monolithic", 100, 0, "random-0", 50.0, bundled=False),
]


def test_a_run_that_did_not_finish_counts_as_an_infinite_error():
    at50 = next(s for s in summarise(ROWS) if s["method"] == "factored" and s["steps"] == 50)
    assert at50["errors"] == [None, pytest.approx(0.7)]        # seed 0 stalled: no error, however small
    assert at50["median_error_px"] is None and at50["q3_error_px"] is None and at50["q1_error_px"] is None
    assert at50["finished"] == 0.75
    at100 = next(s for s in summarise(ROWS) if s["method"] == "monolithic" and s["steps"] == 100)
    assert at100["median_error_px"] == pytest.approx(0.8) and at100["q1_error_px"] == pytest.approx(0.75)


def test_the_budget_to_reach_the_papers_error_needs_every_run_finished_and_the_median_below():
    assert budget_to_reach(ROWS, "factored") == 100
    assert budget_to_reach(ROWS, "monolithic") is None         # 0.8 px median at its best
    assert budget_to_reach(ROWS, "monolithic", threshold=0.85) == 100
    assert budget_to_reach(ROWS, "bc") is None                 # a method with no rows reaches nothing


def test_random_tracks_are_summarised_apart():
    random = summarise(ROWS, bundled=False)
    assert [(s["method"], s["steps"], s["median_error_px"]) for s in random] == [("monolithic", 100, 50.0)]


def test_the_table_has_a_column_per_budget_and_a_row_per_method():
    table = markdown_table(summarise(ROWS), "steps", "steps").splitlines()
    assert table[0] == "| method | 50 steps | 100 steps |"
    assert table[2] == "| factored (ichain) | -, 75% | 0.60 (0.60-0.60), 100% |"
    assert table[3].startswith("| monolithic inverse | 3.00 (3.00-3.00), 100% | 0.80 (0.75-0.85), 100% |")


def test_report_writes_the_rows_the_table_and_the_plot(tmp_path):
    made = report("sample-efficiency", ROWS, tmp_path, {"command": "ichain experiment sample-efficiency"})
    assert made["reach"] == {"factored": 100, "monolithic": None}
    assert json.loads((tmp_path / "sample-efficiency.json").read_text())["rows"] == ROWS
    text = (tmp_path / "sample-efficiency.md").read_text()
    assert "- factored (ichain): 100 steps" in text and "- monolithic inverse: not reached within 100 steps" in text
    assert "![sample-efficiency](sample-efficiency.png)" in text
    assert (tmp_path / "sample-efficiency.png").read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"


def test_rows_missing_a_key_are_named():
    assert check_rows([{"method": "bc"}], "sample-efficiency")[0] == "row 0: no steps"
    assert check_rows([{k: 0 for k in ("method", "steps", "seed", "track", "mean_error_px", "coverage", "bundled")}],
                      "transfer") == ["row 0: no logs"]


@pytest.mark.parametrize("steps, expected", [(1, (1, 1)), (100, (1, 100)), (101, (2, 51)), (250, (3, 84)),
                                             (2000, (20, 100))])
def test_a_budget_is_split_into_as_few_logs_as_hold_it(steps, expected):
    logs, per = split_budget(steps)
    assert (logs, per) == expected and logs * per >= steps and (logs - 1) * per < steps


def test_a_budget_of_nothing_is_refused():
    with pytest.raises(UsageError, match="positive"):
        split_budget(0)
