"""The table of every build at a glance: rows over seeds from hand-made ``results.json`` files."""

from __future__ import annotations

import json

import pytest

from tests.benchmark_scripts import imported_benchmark

DIGEST_A = "a" * 64
DIGEST_B = "b" * 64


@pytest.fixture(scope="module")
def script():
    with imported_benchmark("results_glance") as module:
        yield module


def _write(folder, seed, *, cvar, mean=-6.0, median=-4.0, violations=0.0, **fields):
    """A finished run of training seed ``seed`` under ``folder``."""
    run = folder / f"seed{seed}"
    run.mkdir(parents=True)
    summary = {
        "method": "UDAC",
        "seed": seed,
        "steps": 10000,
        "dataset_sha256": DIGEST_A,
        "metrics": {
            "mean": mean,
            "median": median,
            "cvar_0.1": cvar,
            "violations": violations,
            "penalties": 0.0,
        },
    }
    summary.update(fields)
    (run / "results.json").write_text(json.dumps(summary))


def _five(folder, cvar, **fields):
    for seed in range(5):
        _write(folder, seed, cvar=cvar, **fields)


def test_a_row_is_the_mean_and_sample_std_over_its_seeds(script, tmp_path):
    folder = tmp_path / "udac"
    _write(folder, 0, cvar=-10.0, mean=-5.0, violations=0.0)
    _write(folder, 1, cvar=-12.0, mean=-6.0, violations=3.0)
    _write(folder, 2, cvar=-14.0, mean=-7.0, violations=0.0)
    (folder / "seed3").mkdir()  # an unfinished run: no results.json
    row, unfinished = script.load_row("draw A", folder)
    assert unfinished == [folder / "seed3"]
    assert (row.method, row.steps, row.digest, row.seeds) == ("UDAC", 10000, "a" * 16, (0, 1, 2))
    line = script.glance_table([row]).splitlines()[-1]
    # mean -6 with sample std 1; median -4 with 0; CVaR -12 with std 2; violations 1 with sqrt(3)
    assert line == (
        "| draw A | UDAC | 10 000 | 3 (0-2) | -6.0 (1.0) | -4.0 (0.0) | -12.0 (2.0) | 1.0 (1.7) |"
    )


def test_one_seed_shows_its_values_alone(script, tmp_path):
    _write(tmp_path / "run", 3, cvar=-59.94, mean=-28.2, median=-25.8, violations=57.0)
    row, _ = script.load_row("draw B", tmp_path / "run")
    assert script.glance_table([row]).splitlines()[-1] == (
        "| draw B | UDAC | 10 000 | 1 (3) | -28.2 | -25.8 | -59.9 | 57.0 |"
    )


def test_seeds_cell(script):
    assert script.seeds_cell([0, 1, 2, 3, 4]) == "5"
    assert script.seeds_cell([4, 0, 1]) == "3 (0, 1, 4)"
    assert script.seeds_cell([1, 2, 3, 4]) == "4 (1-4)"
    assert script.seeds_cell([0, 1, 2, 4, 5, 6, 8]) == "7 (0-2, 4-6, 8)"
    assert script.seeds_cell([0, 1, 2], full=3) == "3"


def test_bold_marks_each_builds_best_five_seed_cvar(script, tmp_path):
    _five(tmp_path / "a-udac", -20.0)
    _five(tmp_path / "a-variant", -11.1, method="the long name", steps=25000)
    for seed in range(3):  # better, but three seeds: not a competitor
        _write(tmp_path / "a-probe", seed, cvar=-5.0, method="probe")
    _five(tmp_path / "b-udac", -90.0, dataset_sha256=DIGEST_B)
    rows = [
        script.load_row("A", tmp_path / "a-udac")[0],
        script.load_row("A", tmp_path / "a-variant")[0],
        script.load_row("A", tmp_path / "a-probe")[0],
        script.load_row("B", tmp_path / "b-udac")[0],
    ]
    lines = script.glance_table(rows, {"the long name": "the variant"}).splitlines()
    cvars = [line.split(" | ")[6] for line in lines[2:]]
    assert cvars == ["-20.0 (0.0)", "**-11.1 (0.0)**", "-5.0 (0.0)", "**-90.0 (0.0)**"]
    assert lines[3].startswith("| A | the variant | 25 000 | 5 |")


def test_several_folders_make_one_row(script, tmp_path):
    _write(tmp_path / "first", 0, cvar=-21.9)
    for seed in (1, 2, 3, 4):
        _write(tmp_path / "rest", seed, cvar=-13.6)
    row, _ = script.load_row("A", [tmp_path / "first", tmp_path / "rest"])
    assert row.seeds == (0, 1, 2, 3, 4)
    assert row.cvar() == pytest.approx((-21.9 + 4 * -13.6) / 5)


@pytest.mark.parametrize(
    "field, value, message",
    [
        ("method", "IQL", "disagree on the method"),
        ("steps", 25000, "disagree on the gradient steps"),
        ("dataset_sha256", DIGEST_B, "disagree on the data"),
    ],
)
def test_a_row_of_runs_that_disagree_is_refused(script, tmp_path, field, value, message):
    _write(tmp_path / "runs", 0, cvar=-1.0)
    _write(tmp_path / "runs", 1, cvar=-1.0, **{field: value})
    with pytest.raises(ValueError, match=message):
        script.load_row("A", tmp_path / "runs")


def test_bad_folders_are_refused(script, tmp_path):
    with pytest.raises(FileNotFoundError, match="not a folder of runs"):
        script.load_row("A", tmp_path / "missing")
    (tmp_path / "empty" / "seed0").mkdir(parents=True)
    with pytest.raises(ValueError, match="no finished run"):
        script.load_row("A", tmp_path / "empty")
    _write(tmp_path / "one", 0, cvar=-1.0)
    _write(tmp_path / "two", 0, cvar=-2.0)
    with pytest.raises(ValueError, match="share a training seed"):
        script.load_row("A", [tmp_path / "one", tmp_path / "two"])
    bare = tmp_path / "bare" / "seed0"
    bare.mkdir(parents=True)
    (bare / "results.json").write_text(json.dumps({"method": "UDAC", "seed": 0}))
    with pytest.raises(ValueError, match=r"lacks \['steps', 'metrics'\]"):
        script.load_row("A", tmp_path / "bare")


def test_a_build_of_two_datasets_is_refused(script, tmp_path):
    _write(tmp_path / "a", 0, cvar=-1.0)
    _write(tmp_path / "b", 0, cvar=-1.0, dataset_sha256=DIGEST_B)
    rows = [script.load_row("A", tmp_path / name)[0] for name in ("a", "b")]
    with pytest.raises(ValueError, match="build 'A' trained on different data"):
        script.glance_table(rows)
    rows[1] = script.load_row("B", tmp_path / "b")[0]
    assert len(script.glance_table(rows).splitlines()) == 4


def test_main_prints_the_table_and_names_what_it_left_out(script, tmp_path, capsys):
    _five(tmp_path / "udac", -12.0)
    (tmp_path / "udac" / "seed5").mkdir()
    assert script.main(["--row", f"draw A={tmp_path / 'udac'}"]) == 0
    out, err = capsys.readouterr()
    assert out.splitlines()[0] == script.HEADER.splitlines()[0]
    assert out.splitlines()[2].startswith("| draw A | UDAC | 10 000 | 5 |")
    assert f"left out (no results.json): {tmp_path / 'udac' / 'seed5'}" in err
    assert script.main(["--row", f"draw A={tmp_path / 'missing'}"]) == 2
    assert "not a folder of runs" in capsys.readouterr().err
