"""The Risky PointMass results harness: the planned commands, and a tiny grid end to end."""

from __future__ import annotations

import json
import shlex
from pathlib import Path

import pytest

from tests.benchmark_scripts import imported_benchmark
from tests.test_cli import TINY, datasets_root  # noqa: F401  (the tiny dataset fixture)


@pytest.fixture(scope="module")
def harness():
    with imported_benchmark("pointmass_results") as module:
        yield module


def without(argv: list[str], *flags: str) -> list[str]:
    """``argv`` without the given flags and their values."""
    out, skip = [], False
    for item in argv:
        if skip:
            skip = False
        elif item in flags:
            skip = True
        else:
            out.append(item)
    return out


def test_dry_run_prints_the_grid(harness, tmp_path, capsys):
    argv = ["--output", str(tmp_path / "grid"), "--methods", "udac-noguidance", "--seeds", "0",
            "--lams", "", "--dry-run"]  # fmt: skip
    assert harness.main(argv) == 0
    (command,) = capsys.readouterr().out.splitlines()
    assert "--method udac-noguidance" in command and "--guidance-scale" not in command
    argv = ["--output", str(tmp_path / "grid"), "--methods", "udac,IQL,td3bc", "--seeds", "0,1",
            "--steps", "7", "--lams", "0,0.25,1", "--dry-run"]  # fmt: skip
    assert harness.main(argv) == 0
    commands = capsys.readouterr().out.splitlines()
    # 3 methods x 2 seeds, then lambda 0 and 1 x 2 seeds (lambda 0.25 is the main UDAC run).
    assert len(commands) == 10
    assert all(c.startswith("udac train ") and "--steps 7" in c for c in commands)
    assert sum("--method iql" in c for c in commands) == 2
    lam = [c for c in commands if "--lam " in c]
    assert [shlex.split(c)[shlex.split(c).index("--lam") + 1] for c in lam] == ["0", "0", "1", "1"]
    assert all("--guidance-scale 1" in c for c in commands if "--method udac" in c)
    assert "--guidance-scale" not in next(c for c in commands if "--method td3bc" in c)
    assert not (tmp_path / "grid").exists()
    with pytest.raises(SystemExit):
        harness.main(["--methods", "bcq", "--dry-run"])


def test_tiny_grid_writes_the_report(harness, datasets_root, tmp_path, capsys):  # noqa: F811
    extra = without(TINY, "--steps", "--eval-episodes") + ["--datasets-root", datasets_root]
    out = tmp_path / "grid"
    argv = ["--output", str(out), "--methods", "td3bc,udac", "--seeds", "0", "--steps", "3",
            "--eval-episodes", "2", "--lams", "0.25,1", "--in-process",
            "--train-args", shlex.join([*extra, "--no-plots"])]  # fmt: skip
    assert harness.main(argv) == 0
    capsys.readouterr()
    for folder in ("td3bc/seed0", "udac/seed0", "lambda/lam1/seed0"):
        results = json.loads((out / folder / "results.json").read_text())
        assert results["steps"] == 3 and len(results["returns"]) == 2
        assert json.loads((out / folder / "run.json").read_text())["wall_time_s"] > 0
    lam1 = json.loads((out / "lambda/lam1/seed0/results.json").read_text())
    assert lam1["config"]["lam"] == 1.0 and lam1["config"]["guidance_scale"] == 1.0
    report = (out / "results.md").read_text()
    rows = [line for line in report.splitlines() if line.startswith("| ")]
    assert any(r.startswith("| TD3+BC | ") for r in rows)
    assert any(r.startswith("| UDAC | ") for r in rows)
    assert any(r.startswith("| UDAC (paper, quoted) | -5.8 (1.4) |") for r in rows)
    assert any(r.startswith("| CQL (paper, quoted) | ") for r in rows)
    assert report.count("`udac train --method") == 3  # the command of every run
    assert "Seeds per measured row: TD3+BC 1 (0); UDAC 1 (0)." in report
    assert f"(data digest {lam1['dataset_sha256'][:16]})." in report  # every run, one dataset
    assert "| 1 | " in report and "| 0.25 | " in report  # the lambda table
    lam1_row = next(r for r in rows if r.startswith("| 1 | "))
    assert lam1_row.endswith(f"| 1 | 0: {lam1['metrics']['cvar_0.1']:.1f} |")  # runs, each seed
    assert (out / "lambda_cvar.png").stat().st_size > 0

    # An empty --lams plans no lambda ablation.
    assert harness.main([*argv[: argv.index("--lams")], "--lams", "", "--dry-run"]) == 0
    planned = capsys.readouterr().out.splitlines()
    assert "--lam " not in "".join(planned)
    assert all(line.startswith("# kept ") for line in planned)  # every run here has finished
    assert harness.main([*argv[: argv.index("--lams")], "--lams", "", "--dry-run", "--force"]) == 0
    assert all(line.startswith("udac train ") for line in capsys.readouterr().out.splitlines())

    # A second call keeps the finished runs and only rewrites the report, keeping what was
    # written by hand after its last generated line.
    assert report.endswith(harness.HAND_WRITTEN + "\n")
    (out / "results.md").write_text(report + "## Notes\n\nBy hand.\n")
    assert harness.main(argv) == 0
    assert capsys.readouterr().out.count("kept ") == 3
    again = (out / "results.md").read_text()
    assert again.endswith(harness.HAND_WRITTEN + "\n## Notes\n\nBy hand.\n")
    assert again.count(harness.HAND_WRITTEN) == 1 and again.count("| UDAC | ") == 1


def test_runs_go_to_ray_with_logs(harness, datasets_root, tmp_path, capsys):  # noqa: F811
    pytest.importorskip("ray")
    extra = without(TINY, "--steps", "--eval-episodes") + ["--datasets-root", datasets_root]
    out = tmp_path / "grid"
    argv = ["--output", str(out), "--methods", "td3bc", "--seeds", "0,1", "--steps", "2",
            "--eval-episodes", "2", "--lams", "", "--num-cpus", "2",
            "--train-args", shlex.join([*extra, "--no-plots"])]  # fmt: skip
    assert harness.main(argv) == 0
    printed = capsys.readouterr().out.splitlines()
    progress = [line for line in printed if line.startswith("[")]
    assert sum("(output: " in line for line in progress) == 2
    # Two starts and two ends, each on its own line.
    assert sum(line.count("[") == 1 for line in progress) == 4
    for seed in (0, 1):
        folder = out / "td3bc" / f"seed{seed}"
        assert json.loads((folder / "results.json").read_text())["steps"] == 2
        assert "CVaR_0.1" in (folder / "train.log").read_text()  # the run's printed table
        record = json.loads((folder / "run.json").read_text())
        assert record["ray_resources"] == {"CPU": 1.0}  # --threads 1: one CPU per run
    # A failing run is reported with its log once every run has ended; finished runs are kept.
    bad = [*argv[: argv.index("--seeds")], "--seeds", "0,2", *argv[argv.index("--steps") :]]
    bad[bad.index("--train-args") + 1] += " --dataset-id missing/none-v0"
    with pytest.raises(RuntimeError, match="1 of 1 runs failed"):
        harness.main(bad)
    printed = capsys.readouterr().out
    assert "kept " in printed and "train.log" in printed
    assert "missing/none-v0" in (out / "td3bc" / "seed2" / "train.log").read_text()
    # A flag `udac train` refuses stops the grid before anything runs.
    bad[bad.index("--train-args") + 1] += " --label bogus"
    with pytest.raises(ValueError, match="refused"):
        harness.main(bad)
    with pytest.raises(SystemExit, match="--in-process"):
        harness.main([*argv, "--in-process"])


def test_an_interrupted_run_resumes_from_its_checkpoint(harness, datasets_root, tmp_path, capsys):  # noqa: F811
    from torchrl_udac.cli import main as udac

    extra = without(TINY, "--steps", "--eval-episodes") + ["--datasets-root", datasets_root]
    grid = ["--methods", "td3bc", "--seeds", "0", "--steps", "4", "--eval-episodes", "2",
            "--lams", "", "--in-process", "--train-args", shlex.join([*extra, "--no-plots"])]  # fmt: skip
    whole, cut = tmp_path / "whole", tmp_path / "cut"
    assert harness.main(["--output", str(whole), *grid]) == 0
    # An attempt that stopped after 2 of the 4 steps: its checkpoint, no results.
    (planned,) = harness.plan_runs(harness.build_parser().parse_args(["--output", str(cut), *grid]))
    argv = planned.argv
    udac([*argv[: argv.index("--steps") + 1], "2", *argv[argv.index("--steps") + 2 :]])
    (cut / "td3bc/seed0/results.json").unlink()
    capsys.readouterr()
    assert harness.main(["--output", str(cut), *grid, "--dry-run"]) == 0
    assert capsys.readouterr().out.strip().endswith("--resume  # from step 2")
    assert harness.main(["--output", str(cut), *grid]) == 0
    assert "resuming" in capsys.readouterr().out
    resumed = json.loads((cut / "td3bc/seed0/results.json").read_text())
    uninterrupted = json.loads((whole / "td3bc/seed0/results.json").read_text())
    assert resumed["steps"] == 4 and resumed["returns"] == uninterrupted["returns"]
    record = json.loads((cut / "td3bc/seed0/run.json").read_text())
    assert record["resumed_at_step"] == 2 and "--resume" not in record["command"]
    assert "(resumed at step 2)" in (cut / "results.md").read_text()
    # --force starts over instead, replacing the finished run.
    assert harness.main(["--output", str(cut), *grid, "--dry-run", "--force"]) == 0
    assert "--resume" not in capsys.readouterr().out
    assert harness.main(["--output", str(cut), *grid, "--force"]) == 0
    redone = json.loads((cut / "td3bc/seed0/results.json").read_text())
    assert redone["returns"] == uninterrupted["returns"]
    assert "resumed_at_step" not in json.loads((cut / "td3bc/seed0/run.json").read_text())


def test_a_named_run_is_reported_under_its_name(harness, datasets_root, tmp_path, capsys):  # noqa: F811
    extra = without(TINY, "--steps", "--eval-episodes") + ["--datasets-root", datasets_root]
    extra += ["--no-plots", "--name", "TD3+BC variant"]
    argv = ["--output", str(tmp_path), "--methods", "td3bc", "--seeds", "0", "--steps", "2",
            "--eval-episodes", "2", "--lams", "", "--in-process", "--train-args", shlex.join(extra)]  # fmt: skip
    assert harness.main(argv) == 0
    report = capsys.readouterr().out
    assert "| TD3+BC variant | " in report and "| TD3+BC | " not in report
    assert "Seeds per measured row: TD3+BC variant 1 (0)." in report


def test_the_report_says_when_runs_trained_on_different_data(harness):
    one, other = "0123456789abcdef" * 4, "fedcba9876543210" * 4
    assert harness.dataset_note([{"dataset_sha256": one}] * 3) == " (data digest 0123456789abcdef)"
    note = harness.dataset_note(
        [{"dataset_sha256": one}, {"dataset_sha256": other}, {"dataset_sha256": one}, {}]
    )
    assert note == (
        " (runs on different data: 0123456789abcdef 2 runs, fedcba9876543210 1 run; "
        "1 run recorded none)"
    )
    assert harness.dataset_note([{}, {}]) == ""  # runs that predate the record


def test_a_page_written_by_hand_is_not_replaced(harness, tmp_path):
    page = tmp_path / "results.md"
    page.write_text("# Summary\n\nWritten by hand.\n")
    argv = ["--output", str(tmp_path / "grid"), "--methods", "td3bc", "--seeds", "0", "--lams", ""]
    with pytest.raises(SystemExit, match="no line"):
        harness.main([*argv, "--doc", str(page), "--report-only"])
    with pytest.raises(SystemExit, match="no line"):
        harness.main([*argv, "--doc", str(page)])  # refused before any run starts
    assert page.read_text() == "# Summary\n\nWritten by hand.\n"
    assert not (tmp_path / "grid").exists()


def test_the_docs_grid_page_keeps_its_hand_written_part(harness, tmp_path, capsys):
    page = Path(__file__).resolve().parents[2] / "docs" / "experiments" / "pointmass-grid.md"
    text = page.read_text()
    assert text.count(harness.HAND_WRITTEN + "\n") == 1
    hand = harness.hand_written_part(page)
    assert hand.startswith("## What the runs show\n")
    copy = tmp_path / "pointmass-grid.md"
    copy.write_text(text)
    argv = ["--output", str(tmp_path / "none"), "--lams", "", "--report-only", "--doc", str(copy)]
    assert harness.main(argv) == 0
    capsys.readouterr()
    regenerated = copy.read_text()
    assert regenerated.startswith("# Risky PointMass results\n")
    assert regenerated.endswith(harness.HAND_WRITTEN + "\n" + hand)
