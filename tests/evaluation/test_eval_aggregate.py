"""Aggregation over seeds and the exact text of result tables."""

from __future__ import annotations

import math
import os

import pytest

from torchrl_udac.evaluation import (
    PAPER_RISKY_NAVIGATION,
    aggregate_metrics,
    format_mean_std,
    format_metric,
    mean_std,
    results_table,
)


def _run(mean, median, cvar, violations, duration):
    return {
        "mean": mean,
        "median": median,
        "cvar_0.1": cvar,
        "violations": violations,
        "duration": duration,
        "num_episodes": 100,
    }


ROWS = {
    "UDAC": [
        _run(-5.0, -4.0, -12.0, 0, 50),
        _run(-6.0, -4.5, -14.0, 0, 60),
        _run(-7.0, -5.0, -16.0, 0, 70),
    ],
    "CODAC": [_run(-6.14, -4.9, -14.66, 3, 41)],
}


def test_mean_std_uses_the_sample_std():
    result = mean_std([1.0, 2.0, 3.0, 4.0])
    assert result.mean == 2.5
    assert result.std == pytest.approx(math.sqrt(5.0 / 3.0))  # ddof = 1
    assert result.n == 4
    assert mean_std([7.0]) == (7.0, 0.0, 1)


def test_aggregate_metrics_per_key():
    aggregated = aggregate_metrics(ROWS["UDAC"])
    assert aggregated["mean"] == (-6.0, 1.0, 3)
    assert aggregated["cvar_0.1"] == (-14.0, 2.0, 3)
    assert aggregated["duration"] == (60.0, 10.0, 3)
    assert aggregated["violations"] == (0.0, 0.0, 3)


def test_format_mean_std():
    assert format_mean_std(-5.84, 1.25) == "-5.8 (1.2)"
    assert format_mean_std(-0.04, 0.0) == "0.0 (0.0)"
    assert format_mean_std(1302.4, 27.6, decimals=0) == "1302 (28)"
    assert format_mean_std(0.123, 0.0456, decimals=2) == "0.12 (0.05)"


def test_format_metric_shows_no_spread_for_one_seed():
    assert format_metric(mean_std([-5.0, -7.0])) == "-6.0 (1.4)"
    assert format_metric(mean_std([-6.14])) == "-6.1"
    assert format_metric(mean_std([-0.04])) == "0.0"
    assert format_metric(mean_std([3.0]), decimals=0) == "3"


def test_markdown_table_exact():
    table = results_table(ROWS)
    assert table.to_markdown() == (
        "| Method | Mean | Median | CVaR_0.1 | Violations | Duration |\n"
        "|---|---|---|---|---|---|\n"
        "| UDAC | -6.0 (1.0) | -4.5 (0.5) | -14.0 (2.0) | 0.0 (0.0) | 60.0 (10.0) |\n"
        "| CODAC | -6.1 | -4.9 | -14.7 | 3.0 | 41.0 |\n"
    )


def test_csv_table_exact_with_paper_rows_and_decimals():
    table = results_table(
        ROWS,
        ["mean", "cvar_0.1", "violations"],
        decimals={"violations": 0},
        paper=PAPER_RISKY_NAVIGATION["RiskyPointMass"],
    )
    lines = table.to_csv().splitlines()
    assert lines[:5] == [
        "Method,Mean,CVaR_0.1,Violations",
        "UDAC,-6.0 (1.0),-14.0 (2.0),0 (0)",
        "UDAC (paper),-5.8 (1.4),-12.4 (2.0),0 (0)",
        "CODAC,-6.1,-14.7,3",
        "CODAC (paper),-6.1 (1.8),-14.7 (2.4),0 (0)",
    ]
    # The quoted methods without a measured row follow, in the paper's order.
    assert [line.split(",")[0] for line in lines[5:]] == [
        "O-RAAC (paper)",
        "CQL (paper)",
        "O-WCPG (paper)",
        "Diffusion-QL (paper)",
        "BEAR (paper)",
    ]
    assert lines[5] == "O-RAAC (paper),-10.7 (1.6),-64.1 (2.6),139 (20)"


def test_custom_labels_missing_cells_and_escaping():
    rows = {"a|b": [{"mean": 1.0}, {"mean": 3.0}]}
    table = results_table(rows, {"mean": "Return", "violations": "Steps in disc"}, missing="n/a")
    assert table.header == ("Method", "Return", "Steps in disc")
    assert table.rows == (("a|b", "2.0 (1.4)", "n/a"),)
    assert table.to_markdown().splitlines()[-1] == "| a\\|b | 2.0 (1.4) | n/a |"


def test_write_is_atomic_and_by_suffix(tmp_path):
    table = results_table(ROWS)
    table.write(tmp_path / "table.csv")
    table.write(tmp_path / "table.md")
    assert (tmp_path / "table.csv").read_text() == table.to_csv()
    assert (tmp_path / "table.md").read_text() == table.to_markdown()
    assert sorted(os.listdir(tmp_path)) == ["table.csv", "table.md"]  # no temporary left over
    with pytest.raises(ValueError, match=".csv or .md"):
        table.write(tmp_path / "table.txt")
    with pytest.raises(FileNotFoundError, match="does not exist"):
        table.write(tmp_path / "missing" / "table.csv")


def test_bad_input():
    with pytest.raises(ValueError, match="same metrics"):
        aggregate_metrics([{"mean": 1.0}, {"mean": 1.0, "violations": 0.0}])
    with pytest.raises(ValueError, match="non-empty"):
        results_table({"UDAC": []})
    with pytest.raises(ValueError, match="non-finite"):
        mean_std([1.0, float("nan")])
    with pytest.raises(ValueError, match="paper cell"):
        results_table(ROWS, ["mean"], paper={"UDAC": {"mean": (1.0, 2.0, 3.0)}})
    with pytest.raises(ValueError, match="decimals"):
        format_mean_std(1.0, 1.0, decimals=-1)


@pytest.mark.parametrize("decimals", [-1, {"mean": -1}, 1.5])
def test_bad_decimals_give_a_clear_error_also_for_single_seed_cells(decimals):
    # A one-seed cell is formatted without its std; the check must not depend on that path.
    with pytest.raises(ValueError, match="decimals must be a non-negative integer"):
        results_table({"UDAC": [{"mean": 1.0}]}, ["mean"], decimals=decimals)
    with pytest.raises(ValueError, match="decimals must be a non-negative integer"):
        format_metric(mean_std([1.0]), decimals=-1)
