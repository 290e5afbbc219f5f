"""The critic-calibration diagnostic: hand-computed returns and critic figures, a tiny run end to end."""

from __future__ import annotations

import math

import numpy as np
import pytest
import torch

from tests.benchmark_scripts import imported_benchmark, tiny_checkpoint
from tests.test_cli import datasets_root  # noqa: F401  (the tiny dataset fixture)
from torchrl_udac.envs.risky_pointmass import RiskyPointMassEnv


@pytest.fixture(scope="module")
def script():
    with imported_benchmark("critic_calibration") as module:
        yield module


def test_discounted_returns_of_known_paths(script):
    gamma = 0.9
    # From (0.3, 0.1), (-0.1, 0) per step: pre-move distances 0.2, 0.1, then 0 (< 0.05, the
    # episode ends), rewards -0.3, -0.2, -0.1, outside the disc, so no penalty draws matter.
    # From the corner (0, 0), (-0.1, -0.1) stays there: -(sqrt(0.02) + 0.1) for every step.
    actions = {0: [-0.1, 0.0], 1: [-0.1, -0.1]}
    out = script.discounted_rollouts(
        lambda obs: np.array([actions[0], actions[1]], dtype=np.float32),
        [RiskyPointMassEnv(), RiskyPointMassEnv()],
        [(0.3, 0.1), (0.0, 0.0)],
        gamma=gamma,
        horizon=5,
        seed=0,
    )
    corner = -(math.sqrt(0.02) + 0.1) * (1 - gamma**5) / (1 - gamma)
    np.testing.assert_allclose(out["returns"], [-0.3 - 0.2 * gamma - 0.1 * gamma**2, corner])
    assert out["lengths"].tolist() == [3, 5]  # the corner runs to the horizon
    np.testing.assert_allclose(out["obs"][:, :2], [[0.3, 0.1], [0.0, 0.0]], atol=1e-7)
    np.testing.assert_allclose(out["action"], [actions[0], actions[1]])


def test_critic_estimates_on_a_known_critic(script):
    class Objective:  # Z(s, a; tau) = tau + a_0 + a_1
        def critic_quantiles(self, observation, action, tau):
            return tau + action.sum(-1, keepdim=True)

    action = torch.tensor([[0.1, 0.2], [-0.5, 0.0]])
    mean, tail = script.critic_estimates(Objective(), torch.zeros(2, 4), action, 100)
    # The 100 midpoints average 0.5; the ten below 0.1 average 0.05.
    torch.testing.assert_close(mean, torch.tensor([0.8, 0.0]))
    torch.testing.assert_close(tail, torch.tensor([0.35, -0.45]))


def test_best_reachable_action_on_a_known_critic(script):
    class Objective:  # Z(s, a; tau) = tau - |a - c|^2, best at c
        def critic_quantiles(self, observation, action, tau):
            c = torch.tensor([0.05, -0.02])
            return tau - ((action - c) ** 2).sum(-1, keepdim=True)

    class Actor:  # clip(beta + 0.1 d, -0.1, 0.1)
        def shift(self, behavior_action, direction):
            return (behavior_action + 0.1 * direction).clamp(-0.1, 0.1)

    beta = torch.tensor([[0.0, 0.0], [0.1, 0.1]])
    best, tail = script.best_reachable_action(
        Actor(), Objective(), torch.zeros(2, 4), beta, 21, 100
    )
    # 21 points step d by 0.1, the action by 0.01: from (0, 0), c itself; from (0.1, 0.1) the
    # actor reaches [0, 0.1]^2 only, so (0.05, 0). The ten lowest of the 100 midpoints average 0.05.
    torch.testing.assert_close(best, torch.tensor([[0.05, -0.02], [0.05, 0.0]]))
    torch.testing.assert_close(tail, torch.tensor([0.05, 0.05 - 0.02**2]))


def test_positions_are_checked(script):
    assert script.parse_positions("0,0;0.2,0.8") == [(0.0, 0.0), (0.2, 0.8)]
    with pytest.raises(ValueError, match="x,y"):
        script.parse_positions("0,0,1")
    with pytest.raises(ValueError, match=r"\[0, 1\]"):
        script.parse_positions("1.5,0")


def test_reads_a_trained_checkpoint(script, datasets_root, tmp_path, capsys):  # noqa: F811
    checkpoint = tiny_checkpoint(datasets_root, tmp_path / "run")
    capsys.readouterr()
    flags = ["--positions", "0,0;0.9,0.9", "--rollouts", "3", "--horizon", "4", "--levels", "10"]
    assert script.main([checkpoint, *flags]) == 0
    rows = [r for r in capsys.readouterr().out.splitlines() if r.startswith(f"| {checkpoint} |")]
    assert [r.split(" | ")[1] for r in rows] == ["(0, 0)", "(0.9, 0.9)"]
    for row in rows:
        figures = [float(v) for v in row.rstrip(" |").split(" | ")[2:]]
        assert len(figures) == 5 and all(math.isfinite(v) for v in figures)
        assert figures[1] < 0 and figures[3] <= figures[1] and 1 <= figures[4] <= 4
    with pytest.raises(SystemExit, match="levels"):
        script.main([checkpoint, "--levels", "5"])
    with pytest.raises(SystemExit, match="--grid"):
        script.main([checkpoint, "--grid", "1"])
    baseline = tiny_checkpoint(datasets_root, tmp_path / "td3bc", "--method", "td3bc")
    with pytest.raises(SystemExit, match="td3bc checkpoint"):
        script.main([baseline])


def test_best_action_table_of_a_trained_checkpoint(script, datasets_root, tmp_path, capsys):  # noqa: F811
    checkpoint = tiny_checkpoint(datasets_root, tmp_path / "run")
    capsys.readouterr()
    flags = ["--positions", "0,0;0.9,0.9", "--rollouts", "1", "--horizon", "2", "--levels", "10"]
    assert script.main([checkpoint, *flags, "--grid", "5"]) == 0
    out = capsys.readouterr().out
    assert "| best reachable action | critic CVaR_0.1 |" in out
    rows = [r for r in out.splitlines() if r.startswith(f"| {checkpoint} |") and r.count("(") == 4]
    assert [r.split(" | ")[1] for r in rows] == ["(0, 0)", "(0.9, 0.9)"]
    for row in rows:
        cells = row.rstrip(" |").split(" | ")[2:]
        behaviour, best = float(cells[1]), float(cells[5])
        # An odd grid holds d = 0, the behaviour action itself: the best is at least as good.
        assert math.isfinite(float(cells[3])) and best >= behaviour
        actions = [float(v) for c in cells[0::2] for v in c.strip("()").split(", ")]
        assert len(actions) == 6 and all(abs(v) <= 0.1 for v in actions)  # the action bounds
