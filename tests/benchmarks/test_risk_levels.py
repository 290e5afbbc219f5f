"""The risk-level evidence harness: a tiny grid end to end, its table against the runs' results."""

from __future__ import annotations

import json
import math
import shlex

import pytest

from tests.baselines.test_pointmass_results import without
from tests.benchmark_scripts import imported_benchmark
from tests.test_cli import TINY, datasets_root  # noqa: F401  (the tiny dataset fixture)

EPISODES = 4


@pytest.fixture(scope="module")
def harness():
    with imported_benchmark("risk_levels") as module:
        yield module


def hand_cvar(returns: list[float], alpha: float) -> float:
    """The mean of the floor(alpha * M) lowest returns, at least one."""
    k = max(1, math.floor(alpha * len(returns)))
    return sum(sorted(returns)[:k]) / k


def rows_of(report: str, alpha: str) -> dict[str, list[str]]:
    """The table of level ``alpha``: its cells by metric."""
    section = report.split(f"## alpha = {alpha}\n", 1)[1].split("\n## ", 1)[0]
    rows = [line.strip("|").split(" | ") for line in section.splitlines() if line.startswith("| ")]
    return {cells[0].strip(): [c.strip() for c in cells[1:]] for cells in rows[1:]}


def test_bad_flags_are_refused_before_any_run(harness, tmp_path):
    out = tmp_path / "grid"
    with pytest.raises(SystemExit, match=r"--alphas 0.01 lie outside --range \[0.05, 1\]"):
        harness.main(["--output", str(out), "--alphas", "0.01,0.5", "--in-process"])
    with pytest.raises(SystemExit, match="--seeds is empty"):
        harness.main(["--output", str(out), "--seeds", "", "--in-process"])
    with pytest.raises(SystemExit, match="--train-args may not set --distortion-params"):
        harness.main(["--output", str(out), "--train-args", "--distortion-params {}"])
    with pytest.raises(SystemExit, match="0 < lo < hi <= 1"):
        harness.main(["--output", str(out), "--range", "0.5,0.1"])
    assert not out.exists()


def test_tiny_grid_reports_both_sides_at_each_level(harness, datasets_root, tmp_path, capsys):  # noqa: F811
    extra = without(TINY, "--steps", "--eval-episodes")
    extra += ["--eval-episodes", str(EPISODES), "--datasets-root", datasets_root, "--no-plots"]
    out = tmp_path / "grid"
    argv = ["--output", str(out), "--seeds", "0", "--alphas", "0.5,1", "--range", "0.05,1",
            "--steps", "3", "--in-process", "--train-args", shlex.join(extra)]  # fmt: skip
    assert harness.main(argv) == 0
    printed = capsys.readouterr().out
    conditioned = out / "conditioned" / "seed0"
    fixed = {a: out / "fixed" / f"alpha{a}" / "seed0" for a in ("0.5", "1")}
    results = {a: json.loads((f / "results.json").read_text()) for a, f in fixed.items()}
    results["conditioned"] = json.loads((conditioned / "results.json").read_text())
    for name, summary in results.items():
        assert summary["steps"] == 3 and len(summary["returns"]) == EPISODES, name
    assert results["1"]["config"]["distortion_params"] == '{"alpha": 1.0}'
    assert results["conditioned"]["config"]["distortion_params"] == '{"alpha": [0.05, 1.0]}'
    evaluations = {}
    for alpha in ("0.5", "1"):
        evaluation = json.loads((conditioned / f"evaluation-risk-{alpha}/results.json").read_text())
        assert evaluation["risk_level"] == float(alpha) and len(evaluation["returns"]) == EPISODES
        evaluations[alpha] = evaluation["returns"]

    report = (out / "risk_levels.md").read_text()
    assert report in printed
    record = json.loads((out / "risk_levels.json").read_text())
    for index, alpha in enumerate(("0.5", "1")):
        level = float(alpha)
        own = results[alpha]["returns"]
        want = {
            "fixed": {"cvar": hand_cvar(own, level), "mean": sum(own) / EPISODES},
            "conditioned": {
                "cvar": hand_cvar(evaluations[alpha], level),
                "mean": sum(evaluations[alpha]) / EPISODES,
            },
        }
        rows = rows_of(report, alpha)
        for key, name in (("cvar", f"CVaR_{alpha}"), ("mean", "mean")):
            f_value, c_value = want["fixed"][key], want["conditioned"][key]
            inside = "yes" if math.isclose(c_value, f_value) else "no"  # one seed: min = max
            assert rows[name] == [f"{f_value:.2f}", f"[{f_value:.2f}, {f_value:.2f}]",
                                  f"{c_value:.2f}", inside]  # fmt: skip
            saved = record["levels"][index]
            assert saved["fixed"]["seeds"]["0"][key] == pytest.approx(f_value)
            assert saved["conditioned"][key]["mean"] == pytest.approx(c_value)
    assert hand_cvar(own, 1.0) == pytest.approx(sum(own) / EPISODES)  # CVaR_1 is the mean
    fixed_s = sum(results[a]["train_wall_time_s"] for a in ("0.5", "1"))
    cond_s = results["conditioned"]["train_wall_time_s"]
    assert f"| fixed | 2 | {fixed_s:.1f} |" in report
    assert f"| conditioned | 1 | {cond_s:.1f} |" in report
    assert f"Ratio conditioned / fixed: {cond_s / fixed_s:.3f} " in report
    assert (out / "risk_levels.png").stat().st_size > 0
    assert "(risk_levels.png)" in report

    # A second call keeps every run and every evaluation; a removed run and a removed
    # evaluation are redone, and only those.
    assert harness.main([*argv[: argv.index("--in-process")], "--dry-run"]) == 0
    assert all(line.startswith("# kept ") for line in capsys.readouterr().out.splitlines())
    stamp = (conditioned / "evaluation-risk-1/results.json").stat().st_mtime_ns
    for path in (fixed["0.5"], conditioned / "evaluation-risk-0.5"):
        for item in sorted(path.rglob("*"), reverse=True):
            item.rmdir() if item.is_dir() else item.unlink()
        path.rmdir()
    assert harness.main(argv) == 0
    printed = capsys.readouterr().out
    assert printed.count("] kept ") == 2 and "evaluating " in printed
    assert f"kept {conditioned / 'evaluation-risk-1'}" in printed
    assert (conditioned / "evaluation-risk-1/results.json").stat().st_mtime_ns == stamp
    assert (conditioned / "evaluation-risk-0.5/results.json").is_file()
    assert (fixed["0.5"] / "results.json").is_file()


def test_the_figure_is_skipped_without_matplotlib(harness, tmp_path, monkeypatch, capsys):
    monkeypatch.setattr(harness, "plotting_available", lambda notice=True: False)
    argv = ["--output", str(tmp_path / "grid"), "--seeds", "0", "--alphas", "1", "--report-only"]
    assert harness.main(argv) == 0
    printed = capsys.readouterr().out
    assert printed.count("matplotlib is not installed: risk_levels.png skipped.") == 1
    assert "Missing runs (not finished, not in the tables): 2." in printed
    assert not (tmp_path / "grid" / "risk_levels.png").exists()
    assert (tmp_path / "grid" / "risk_levels.json").is_file()
