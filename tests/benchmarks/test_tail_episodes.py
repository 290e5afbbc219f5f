"""The tail-episodes diagnostic: a hand-made evaluation's tail, and a tiny run end to end."""

from __future__ import annotations

import numpy as np
import pytest
import torch

import torchrl_udac.evaluation
import torchrl_udac.trainers.reload
from tests.benchmark_scripts import imported_benchmark, tiny_checkpoint
from tests.test_cli import (
    datasets_root,  # noqa: F401  (the tiny dataset fixture)
    record_evaluation_threads,
)
from torchrl_udac.evaluation import EvaluationResult


@pytest.fixture(scope="module")
def script():
    with imported_benchmark("tail_episodes") as module:
        yield module


def _path(*points):
    return np.array([[x, y, 0.1, 0.1] for x, y in points])


def test_tail_rows_of_a_known_evaluation(script):
    result = EvaluationResult(
        returns=np.array([-5.0, -100.5, -12.0, -3.0]),
        lengths=np.array([4, 100, 9, 3]),
        terminated=np.array([True, False, True, True]),
        violations=np.array([0, 0, 2, 0]),
        penalties=np.array([0, 0, 1, 0]),
        observations=[
            _path((0.3, 0.1), (0.2, 0.1)),
            _path((0.6, 0.8), (0.05, 1.0), (0.0, 1.0), (0.0, 1.0)),  # held in the corner
            _path((0.9, 0.9), (0.5, 0.5), (0.12, 0.09)),
            _path((0.2, 0.2), (0.1, 0.1)),
        ],
    )
    # alpha 0.5 of 4 episodes: the two lowest returns, lowest first
    rows = script.tail_rows(result, 0.5)
    assert [row["return"] for row in rows] == [-100.5, -12.0]
    assert [(row["steps"], row["violations"], row["penalties"]) for row in rows] == [
        (100, 0, 0),
        (9, 2, 1),
    ]
    assert rows[0]["start"] == (0.6, 0.8) and rows[0]["end"] == (0.0, 1.0)
    assert rows[0]["last_move"] == 0.0
    assert rows[1]["last_move"] == pytest.approx(np.hypot(0.38, 0.41))
    (line,) = script.format_rows("run", rows[:1])
    assert line == "| run | 1 | -100.5 | 100 | 0 | 0 | (0.60, 0.80) | (0.00, 1.00) | 0.0000 |"
    with pytest.raises(ValueError, match="record observations"):
        script.tail_rows(EvaluationResult(result.returns, result.lengths, result.terminated), 0.1)


def test_time_outs_are_counted_where_they_end(script):
    ends = [(0.0, 1.0), (0.1, 0.001), (0.004, 0.996), (0.5, 0.5)]
    result = EvaluationResult(
        returns=np.array([-100.0, -10.0, -99.0, -30.0, -2.0]),
        lengths=np.array([100, 100, 100, 100, 7]),
        terminated=np.array([False, False, False, False, True]),
        observations=[_path((0.3, 0.3), end) for end in ends] + [_path((0.2, 0.2), (0.1, 0.1))],
    )
    found = script.time_out_ends(result)
    assert found == [((0.0, 1.0), 2), ((0.1, 0.0), 1), ((0.5, 0.5), 1)]
    assert script.format_ends(found) == (
        "4 time-outs: 2 at (0.00, 1.00), 1 at (0.10, 0.00), 1 at (0.50, 0.50)"
    )
    assert script.format_ends([]) == "no time-out"
    with pytest.raises(ValueError, match="record observations"):
        script.time_out_ends(EvaluationResult(result.returns, result.lengths, result.terminated))


def test_repeats_a_trained_run_evaluation(script, datasets_root, tmp_path, capsys):  # noqa: F811
    checkpoint = tiny_checkpoint(datasets_root, tmp_path / "run")
    capsys.readouterr()
    assert script.main([checkpoint, "--alpha", "0.5"]) == 0
    out = capsys.readouterr().out
    rows = [r for r in out.splitlines() if r.startswith(f"| {checkpoint} |")]
    assert [r.split(" | ")[1] for r in rows] == ["1"]  # 2 evaluation episodes, alpha 0.5
    assert "The returns equal those of" in out  # the run's own final evaluation, repeated
    assert script.main([checkpoint, "--seed", "12345", "--episodes", "3"]) == 0
    out = capsys.readouterr().out
    assert "3 episodes, seed 12345; " in out and "The returns" not in out  # not the run's
    with pytest.raises(SystemExit):
        script.main([checkpoint, "--alpha", "0"])
    normalised = tiny_checkpoint(datasets_root, tmp_path / "normalised", "--normalize-observations")
    with pytest.raises(SystemExit):
        script.main([normalised])


def test_evaluates_on_the_run_thread_count(script, datasets_root, tmp_path, monkeypatch, capsys):  # noqa: F811
    checkpoint = tiny_checkpoint(datasets_root, tmp_path / "run", "--threads", "2")
    assert torch.get_num_threads() == 1
    counts = record_evaluation_threads(monkeypatch, torchrl_udac.evaluation)
    envs, evaluation_env = [], torchrl_udac.trainers.reload.evaluation_env

    def recording(payload, **kwargs):
        envs.append(evaluation_env(payload, **kwargs))
        return envs[-1]

    monkeypatch.setattr(torchrl_udac.trainers.reload, "evaluation_env", recording)
    capsys.readouterr()
    assert script.main([checkpoint]) == 0
    assert counts == [2] and torch.get_num_threads() == 1
    assert len(envs) == 1 and envs[0].is_closed  # closed by the script, not left to the collector
    assert "The returns equal those of" in capsys.readouterr().out
