"""The planned shortest safe path of Risky PointMass: its values against hand-computed paths,
its greedy policy in the environment, and the script end to end."""

from __future__ import annotations

import math

import numpy as np
import pytest
import torch

from tests.benchmark_scripts import imported_benchmark
from torchrl_udac.envs.regions import inside_disc
from torchrl_udac.envs.risky_pointmass import RISK_CENTRE, RISK_RADIUS, RiskyPointMassEnv

GRID = 41  # lattice step 0.025: the test positions and the 0.1 moves fall on lattice points


@pytest.fixture(scope="module")
def script():
    with imported_benchmark("pointmass_safe_path") as module:
        yield module


@pytest.fixture(scope="module")
def forbid(script):
    return script.value_iteration(GRID, "forbid")[0]


def _at(values, x, y):
    return values[round(x * (GRID - 1)), round(y * (GRID - 1))]


def test_interpolation_is_exact_on_a_plane(script):
    axis = np.linspace(0.0, 1.0, 5)
    values = 2.0 * axis[:, None] - 3.0 * axis[None, :] + 1.0
    points = np.array([[0.1, 0.7], [1.0, 1.0], [0.0, 0.33], [1.4, -0.2]])  # the last: clipped
    expected = 2.0 * np.clip(points[:, 0], 0, 1) - 3.0 * np.clip(points[:, 1], 0, 1) + 1.0
    np.testing.assert_allclose(script.interpolate(values, points), expected)


def test_values_of_paths_computed_by_hand(script, forbid):
    # straight down from (0.1, 0.5): pre-move distances 0.4, 0.3, 0.2, 0.1, then 0 ends it
    assert _at(forbid, 0.1, 0.5) == pytest.approx(0.5 + 0.4 + 0.3 + 0.2 + 0.1)
    # straight left from (0.9, 0.1), 0.4 from the disc's centre: distances 0.8, 0.7, ..., 0
    assert _at(forbid, 0.9, 0.1) == pytest.approx(sum(0.1 * k + 0.1 for k in range(9)))
    assert _at(forbid, 0.5, 0.5) == script.BLOCKED  # the disc is out of bounds
    # the diagonal from (0.9, 0.9) crosses the disc: the way round is longer than it
    diagonal = sum(0.1 * math.sqrt(2) * k + 0.1 for k in range(9))
    assert _at(forbid, 0.9, 0.9) > diagonal + 1.0
    # with the expected penalty, the centre leaves along the diagonal: (0.5, 0.5), (0.4, 0.4)
    # and (0.3, 0.3) lie in the disc, three steps at 50 * 0.1 each
    expected = script.value_iteration(GRID, "expected")[0]
    centre = sum(0.1 * math.sqrt(2) * k + 0.1 for k in range(5)) + 3 * 5.0
    assert _at(expected, 0.5, 0.5) == pytest.approx(centre)


def test_the_greedy_policy_goes_round_the_disc_in_the_environment(script, forbid):
    policy = script.GreedyPolicy(forbid)
    env = RiskyPointMassEnv()
    obs, _ = env.reset(seed=0, options={"position": (0.9, 0.9)})
    total, steps, done = 0.0, 0, False
    while not done:
        assert not inside_disc(obs[:2], RISK_CENTRE, RISK_RADIUS)
        action = policy(torch.as_tensor(obs, dtype=torch.float32)).numpy()
        obs, reward, done, truncated, info = env.step(action)
        total, steps = total + reward, steps + 1
        assert not truncated and not info["risky"]
    # the return the planner promised, up to the lattice's interpolation
    assert total == pytest.approx(-_at(forbid, 0.9, 0.9), abs=0.2)
    assert steps < 20


def test_the_script_evaluates_the_policy_like_the_harness(script, capsys):
    assert script.main(["--grid", str(GRID), "--episodes", "20", "--num-envs", "2"]) == 0
    out = capsys.readouterr().out
    assert "20 episodes, seed 1000" in out and "cvar_0.1" in out
    assert "violations (steps in the disc) in all 0;" in out
    assert len([line for line in out.splitlines() if line.startswith("| planned | 1 |")]) == 1
    with pytest.raises(SystemExit):
        script.main(["--grid", "2"])
