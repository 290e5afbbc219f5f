"""The dataset-statistics script: a hand-made dataset's figures, and a stored dataset's row."""

from __future__ import annotations

import numpy as np
import pytest
import torch
from minari import MinariDataset
from tensordict import TensorDict

from tests.benchmark_scripts import imported_benchmark
from tests.test_cli import BUDGET, datasets_root  # noqa: F401  (the tiny dataset fixture)
from torchrl_udac.data import dataset_digest, dataset_path, recipe_dataset_id


@pytest.fixture(scope="module")
def script():
    with imported_benchmark("pointmass_dataset") as module:
        yield module


def _transitions():
    """Two episodes (ids 3 and 7) of 3 and 2 transitions."""
    xy = [(0.02, 0.01), (0.5, 0.5), (0.04, 0.97), (0.98, 0.99), (0.5, 0.3)]
    action = [(-0.1, -0.1), (0.1, 0.0), (-0.05, 0.1), (0.0, 0.02), (0.06, -0.04)]
    obs = torch.tensor([[x, y, 0.1, 0.1] for x, y in xy])
    column = lambda values: torch.tensor(values).reshape(-1, 1)  # noqa: E731
    return TensorDict(
        {
            "observation": obs,
            "action": torch.tensor(action),
            "episode": torch.tensor([3, 3, 3, 7, 7]),
            "next": {
                "observation": obs,
                "reward": column([-1.0, -51.0, -2.0, -0.5, -1.5]),
                "terminated": column([False, False, True, False, False]),
                "truncated": column([False, False, False, False, True]),
                "risky": column([False, True, False, False, True]),
                "penalty": column([False, True, False, False, False]),
            },
        },
        batch_size=[5],
    )


def test_figures_of_a_known_dataset(script):
    stats = script.dataset_stats(_transitions(), random_steps=2)
    assert (stats["transitions"], stats["episodes"]) == (5, 2)
    assert (stats["terminated"], stats["truncated"]) == (1, 1)
    assert stats["return"] == pytest.approx((-54.0 + -2.0) / 2)
    # disc steps in both episodes, one penalty
    assert (stats["disc_steps"], stats["disc_episodes"], stats["penalties"]) == (2, 2, 1)
    # the last three actions, population std
    after = np.array([(-0.05, 0.1), (0.0, 0.02), (0.06, -0.04)])
    assert stats["action_mean"] == pytest.approx(after.mean(0).tolist())
    assert stats["action_std"] == pytest.approx(after.std(0).tolist())
    corners = stats["squares"]
    assert corners[(0.0, 0.0)][0] == 1 and corners[(0.0, 0.0)][1] == pytest.approx([-0.1, -0.1])
    assert corners[(0.0, 1.0)][0] == 1 and corners[(0.0, 1.0)][1] == pytest.approx([-0.05, 0.1])
    assert corners[(1.0, 0.0)] == (0, None)
    assert corners[(1.0, 1.0)][0] == 1
    # a narrower square drops (0.04, 0.97)
    assert script.dataset_stats(_transitions(), corner=0.03)["squares"][(0.0, 1.0)] == (0, None)
    # squares round other points: (0.5, 0.5) and (0.5, 0.3) within 0.25 of (0.5, 0.4)
    squares = script.dataset_stats(_transitions(), points=[(0.5, 0.4)], corner=0.25)["squares"]
    assert list(squares) == [(0.5, 0.4)]
    assert squares[(0.5, 0.4)][0] == 2
    assert squares[(0.5, 0.4)][1] == pytest.approx([(0.1 + 0.06) / 2, (0.0 - 0.04) / 2])

    row = script.format_row("data", "ab" * 32, stats)
    cells = [c.strip() for c in row.strip("|").split("|")]
    assert cells[:10] == [
        "data", "ab" * 8, "2", "1", "1", "-28.0", "2", "2", "1",
        "(0.003, 0.027); (0.045, 0.057)",
    ]  # fmt: skip
    assert cells[10:] == ["1 (-0.100, -0.100)", "1 (-0.050, 0.100)", "0", "1 (0.000, 0.020)"]
    assert len(cells) == script.header().splitlines()[0].count("|") - 1


def test_without_flags_and_bad_random_steps(script):
    td = _transitions()
    del td["next", "risky"]
    del td["next", "penalty"]
    stats = script.dataset_stats(td)
    assert (stats["disc_steps"], stats["disc_episodes"], stats["penalties"]) == (None, None, None)
    assert "| - | - | - |" in script.format_row("data", "0" * 64, stats)
    with pytest.raises(ValueError, match=r"random_steps must lie in \[0, 5\)"):
        script.dataset_stats(td, random_steps=5)


def test_row_of_a_stored_dataset(script, datasets_root, capsys):  # noqa: F811
    dataset_id = recipe_dataset_id("riskypointmass", budget=BUDGET)
    assert script.main([dataset_id, "--datasets-root", datasets_root]) == 0
    (row,) = [r for r in capsys.readouterr().out.splitlines() if r.startswith(f"| {dataset_id}")]
    cells = [c.strip() for c in row.strip("|").split("|")]
    # independently: the Minari reader's episodes and the provenance digest
    stored = MinariDataset(dataset_path(dataset_id, datasets_root) / "data")
    episodes = list(stored.iterate_episodes())
    returns = [float(np.sum(e.rewards, dtype=np.float64)) for e in episodes]
    risky = [np.asarray(e.infos["risky"])[1:] for e in episodes]
    assert cells[1] == dataset_digest(dataset_id, datasets_root)[:16]
    assert int(cells[2]) == stored.total_episodes == len(episodes)
    assert int(cells[3]) + int(cells[4]) == len(episodes)  # each episode ends one way
    assert float(cells[5]) == pytest.approx(np.mean(returns), abs=0.05)
    assert int(cells[6]) == sum(int(r.sum()) for r in risky)


def test_point_columns_of_a_stored_dataset(script, datasets_root, capsys):  # noqa: F811
    dataset_id = recipe_dataset_id("riskypointmass", budget=BUDGET)
    argv = [dataset_id, "--datasets-root", datasets_root, "--corner", "0.2"]
    assert script.main([*argv, "--point", "0.5,0.5", "--point", "0.1,0.1"]) == 0
    out = capsys.readouterr().out.splitlines()
    assert out[0].endswith("| near (0.5, 0.5) | near (0.1, 0.1) |")
    (row,) = [r for r in out if r.startswith(f"| {dataset_id}")]
    cells = [c.strip() for c in row.strip("|").split("|")]
    assert len(cells) == out[0].count("|") - 1 == 16
    # independently: the Minari reader's observations in the square round (0.5, 0.5)
    stored = MinariDataset(dataset_path(dataset_id, datasets_root) / "data")
    xy = np.concatenate([np.asarray(e.observations)[:-1, :2] for e in stored.iterate_episodes()])
    count = int(np.all(np.abs(xy - 0.5) < 0.2, axis=1).sum())
    assert count > 0 and int(cells[14].split()[0]) == count

    # a repeated point, or a corner given as a point, keeps the header and the row aligned
    assert script.main([*argv, "--point", "0.5,0.5", "--point", "0.5,0.5", "--point", "0,0"]) == 0
    out = capsys.readouterr().out.splitlines()
    (row,) = [r for r in out if r.startswith(f"| {dataset_id}")]
    assert out[0].count("|") == row.count("|") == 16
    assert out[0].endswith("| near (1, 1) | near (0.5, 0.5) |")


def test_refuses_no_dataset_and_a_missing_one(script, tmp_path, capsys):
    for argv, message in [
        ([], "at least one dataset id"),
        (["--seeds", "0", "--datasets-root", str(tmp_path)], "udac collect"),
        (["--seeds", "zero"], "comma-separated integers"),
        (["--seeds", "0", "--corner", "0.5"], "--corner must lie in (0, 0.5)"),
        (["--seeds", "0", "--point", "0.1"], "--point takes X,Y, two numbers"),
        (["--seeds", "0", "--point", "0.1,y"], "--point takes X,Y, two numbers"),
        (["--seeds", "0", "--point", "0.1,1.5"], "--point must lie in the unit square"),
    ]:
        with pytest.raises(SystemExit):
            script.main(argv)
        assert message in capsys.readouterr().err
