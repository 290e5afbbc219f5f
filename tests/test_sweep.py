"""``udac sweep``: grids as files and flags, their cells, and a tiny grid on a local Ray."""

from __future__ import annotations

import json
import shlex
import sys

import pytest

from tests.test_cli import TINY, datasets_root  # noqa: F401  (the tiny dataset fixture)
from torchrl_udac.cli import build_parser, main
from torchrl_udac.evaluation import aggregate_metrics, format_metric
from torchrl_udac.sweep import (
    grid_axes,
    plan_cells,
    ray_init_kwargs,
    run_cells,
    sweep_cells,
)


def _sweep_args(*argv: str):
    return build_parser().parse_args(["sweep", *argv])


def test_a_grid_file_and_flags_give_the_cells(tmp_path):
    grid = tmp_path / "grid.toml"
    grid.write_text(
        'methods = ["udac", "TD3+BC"]\nseeds = [0, 1]\nlam = [0.1, 0.5]\nsteps = 7\n'
        "normalize-observations = true\n"
    )
    cells = sweep_cells(_sweep_args(str(grid), "--output", "out"))
    # udac: 2 lambdas x 2 seeds; td3bc likewise (the grid does not know that it ignores lambda).
    assert len(cells) == 8
    assert [str(c.output_dir) for c in cells[:3]] == [
        "out/udac/lam=0.1/seed0",
        "out/udac/lam=0.1/seed1",
        "out/udac/lam=0.5/seed0",
    ]
    assert str(cells[4].output_dir) == "out/td3bc/lam=0.1/seed0"
    assert cells[0].argv == (
        "train", "--steps", "7", "--normalize-observations", "--threads", "1", "--method", "udac",
        "--lam", "0.1", "--seed", "0", "--output-dir", "out/udac/lam=0.1/seed0",
    )  # fmt: skip
    args = build_parser().parse_args(list(cells[0].argv))
    assert (args.steps, args.lam, args.normalize_observations, args.seed) == (7, 0.1, True, 0)

    # Flags replace the file's axes; --set adds one; the same grid as JSON reads the same.
    as_json = tmp_path / "grid.json"
    as_json.write_text(json.dumps({"methods": ["udac"], "seeds": [0, 1], "lam": [0.1, 0.5]}))
    cells = sweep_cells(
        _sweep_args(str(as_json), "--seeds", "3", "--set", "batch-size=8,16", "--output", "o")
    )
    assert [str(c.output_dir) for c in cells] == [
        "o/udac/lam=0.1/batch_size=8/seed3",
        "o/udac/lam=0.1/batch_size=16/seed3",
        "o/udac/lam=0.5/batch_size=8/seed3",
        "o/udac/lam=0.5/batch_size=16/seed3",
    ]
    (cell,) = sweep_cells(
        _sweep_args("--datasets", "mujoco/hopper/medium-v0", "--cpus-per-run", "2")
    )
    assert str(cell.output_dir) == "runs/sweep/udac/mujoco-hopper-medium-v0/seed0"
    assert "--dataset-id mujoco/hopper/medium-v0" in cell.command and "--threads 2" in cell.command


def test_a_wrong_grid_is_refused_with_what_to_do(tmp_path):
    with pytest.raises(ValueError, match="not a `udac train` flag"):
        grid_axes({"lamda": [0.1]})
    with pytest.raises(ValueError, match="manages itself"):
        grid_axes({"output_dir": "x"})
    with pytest.raises(ValueError, match="empty list"):
        grid_axes({"seeds": []})
    with pytest.raises(ValueError, match="twice"):
        grid_axes({"seed": 1, "seeds": [0]})
    with pytest.raises(ValueError, match="boolean"):
        grid_axes({"plots": ["maybe"]})
    with pytest.raises(ValueError, match="bcq"):
        grid_axes({"methods": ["bcq"]})
    bad = tmp_path / "grid.yaml"
    bad.write_text("seeds: [0]")
    with pytest.raises(ValueError, match=".toml or .json"):
        sweep_cells(_sweep_args(str(bad)))


def test_cells_are_checked_before_ray_starts(tmp_path, monkeypatch):
    import torchrl_udac.sweep as sweep

    def no_ray():
        raise AssertionError("Ray was started for a grid that cannot run")

    monkeypatch.setattr(sweep, "import_ray", no_ray)
    axes, fixed = grid_axes({"seeds": [0, 1], "label": "bogus"})
    with pytest.raises(ValueError, match="udac train --label bogus"):
        run_cells(plan_cells(axes, fixed, tmp_path))
    axes, fixed = grid_axes({"threads": -1})
    with pytest.raises(ValueError, match="--threads must be positive"):
        run_cells(plan_cells(axes, fixed, tmp_path))
    assert not any(tmp_path.iterdir())  # no folder was made


def test_without_ray_the_command_says_how_to_get_it(tmp_path, monkeypatch):
    monkeypatch.setitem(sys.modules, "ray", None)  # `import ray` raises ImportError
    with pytest.raises(SystemExit, match=r"pip install torchrl_udac\[sweep\]"):
        main(["sweep", "--methods", "td3bc", "--output", str(tmp_path)])
    assert not any(tmp_path.iterdir())
    assert main(["sweep", "--output", str(tmp_path), "--dry-run"]) == 0  # planning needs no Ray


def test_ray_init_arguments(monkeypatch):
    monkeypatch.delenv("RAY_ADDRESS", raising=False)
    local = {"num_cpus": 3, "include_dashboard": False, "log_to_driver": False}
    assert ray_init_kwargs(None, 3) == local
    monkeypatch.setenv("RAY_ADDRESS", "head:6379")
    assert ray_init_kwargs(None, None) == {"address": "head:6379", "log_to_driver": False}
    with pytest.raises(ValueError, match="--num-cpus"):
        ray_init_kwargs(None, 2)


@pytest.fixture(scope="module")
def local_ray():
    ray = pytest.importorskip("ray")
    ray.init(num_cpus=2, include_dashboard=False, log_to_driver=False)
    yield ray
    ray.shutdown()


def test_a_two_by_two_grid_on_a_local_ray(local_ray, datasets_root, tmp_path, capsys):  # noqa: F811
    out = tmp_path / "grid"
    train = shlex.join([*TINY, "--datasets-root", datasets_root, "--no-plots"])
    argv = ["sweep", "--methods", "td3bc,udac", "--seeds", "0,1", "--output", str(out),
            "--train-args", train]  # fmt: skip
    assert main(argv) == 0
    printed = capsys.readouterr().out
    folders = [out / m / f"seed{s}" for m in ("td3bc", "udac") for s in (0, 1)]
    results = {}
    for folder in folders:
        results[folder] = json.loads((folder / "results.json").read_text())
        assert results[folder]["steps"] == 4 and results[folder]["config"]["threads"] == 1
        assert "CVaR_0.1" in (folder / "train.log").read_text()  # the run's own table
        record = json.loads((folder / "run.json").read_text())
        assert record["wall_time_s"] > 0 and record["ray_resources"] == {"CPU": 1.0}
        assert f"(output: {folder / 'train.log'})" in printed
    # The report: one row per method, mean (std) over the two seeds of each metric.
    for name, method in (("TD3+BC", "td3bc"), ("UDAC", "udac")):
        runs = [results[out / method / f"seed{s}"]["metrics"] for s in (0, 1)]
        stats = aggregate_metrics(runs)
        cells = [format_metric(stats[k]) for k in ("mean", "median", "cvar_0.1")]
        assert f"| {name} | {' | '.join(cells)} | " in printed
    assert "Seeds per row: TD3+BC 2 (0, 1); UDAC 2 (0, 1)." in printed
    assert (out / "report.md").read_text() in printed

    # A cell is the `udac train` its command says: run here, it gives the same returns.
    direct = ["train", "--threads", "1", *shlex.split(train), "--method", "td3bc", "--seed", "1",
              "--output-dir", str(tmp_path / "direct")]  # fmt: skip
    assert main(direct) == 0
    capsys.readouterr()
    alone = json.loads((tmp_path / "direct" / "results.json").read_text())
    assert alone["returns"] == results[out / "td3bc" / "seed1"]["returns"]

    # A rerun keeps every finished cell and runs nothing.
    stamps = {f: (f / "results.json").stat().st_mtime_ns for f in folders}
    assert main(argv) == 0
    printed = capsys.readouterr().out
    assert printed.count("] kept ") == 4 and "(output: " not in printed
    assert stamps == {f: (f / "results.json").stat().st_mtime_ns for f in folders}

    # A failing cell is reported with its log, the others go on, and the command says so.
    bad = ["sweep", "--methods", "td3bc", "--seeds", "0,2,3", "--output", str(out),
           "--train-args", train + " --dataset-id missing/none-v0"]  # fmt: skip
    assert main(bad) == 1
    printed = capsys.readouterr().out
    assert printed.count("] failed: ") == 2 and printed.count("] kept ") == 1
    assert "Failed cells (2):" in printed and str(out / "td3bc/seed2/train.log") in printed
    assert "Traceback" in (out / "td3bc/seed2/train.log").read_text()
    assert "Seeds per row: TD3+BC 1 (0)." in printed


def test_a_forced_dry_run_plans_a_fresh_start_over_a_leftover_checkpoint(tmp_path, capsys):
    argv = ["sweep", "--methods", "td3bc", "--seeds", "0,1", "--output", str(tmp_path)]
    cells = sweep_cells(_sweep_args(*argv[1:]))
    cells[0].output_dir.mkdir(parents=True)
    cells[0].checkpoint.write_bytes(b"an interrupted attempt's checkpoint")
    capsys.readouterr()
    assert main([*argv, "--dry-run", "--force"]) == 0  # --force starts it over: nothing is read
    captured = capsys.readouterr()
    assert captured.out.splitlines() == [cell.command for cell in cells]
    assert captured.err.strip().endswith("# 2 cells")
