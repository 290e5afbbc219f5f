"""Risky PointMass: rewards, terminations, the risky disc, starts, penalties and seeding."""

from __future__ import annotations

import math

import gymnasium
import numpy as np
import pytest
from gymnasium.utils.env_checker import check_env

import torchrl_udac.envs  # noqa: F401  (registers the ids)
from torchrl_udac.envs import RISKY_POINTMASS_ID, RiskyPointMassEnv, inside_disc

ZERO = np.zeros(2)


def _at(position, **kwargs) -> RiskyPointMassEnv:
    env = RiskyPointMassEnv(**kwargs)
    env.reset(seed=0, options={"position": position})
    return env


@pytest.mark.parametrize(
    "position, expected_reward, expected_terminated",
    [
        ((0.9, 0.1), -0.9, False),  # distance 0.8
        ((0.1, 0.4), -0.4, False),  # distance 0.3
        ((0.1, 0.9), -0.9, False),  # distance 0.8
        ((0.14, 0.14), -(math.hypot(0.04, 0.04) + 0.1), False),  # distance 0.0566 >= 0.05
        ((0.12, 0.13), -(math.hypot(0.02, 0.03) + 0.1), True),  # distance 0.036 < 0.05
        ((0.1, 0.1), -0.1, True),
    ],
)
def test_reward_and_termination_at_hand_picked_positions(
    position, expected_reward, expected_terminated
):
    env = _at(position)
    assert not inside_disc(position, (0.5, 0.5), 0.3)
    _, reward, terminated, truncated, info = env.step(ZERO)
    assert reward == pytest.approx(expected_reward, abs=1e-12)
    assert terminated is expected_terminated
    assert truncated is False
    assert info["risky"] is False and info["penalty"] is False


def test_reward_and_termination_use_the_pre_move_position():
    env = _at((0.12, 0.1))  # 0.02 from the goal; the move takes it away
    obs, reward, terminated, _, _ = env.step(np.array([0.1, 0.1]))
    assert terminated is True
    assert reward == pytest.approx(-0.02 - 0.1)
    np.testing.assert_allclose(obs[:2], [0.22, 0.2], atol=1e-6)

    env = _at((0.2, 0.2))  # the move lands on the goal: not yet terminal
    obs, reward, terminated, _, _ = env.step(np.array([-0.1, -0.1]))
    assert terminated is False
    assert reward == pytest.approx(-math.hypot(0.1, 0.1) - 0.1)
    _, reward, terminated, _, _ = env.step(ZERO)
    assert terminated is True
    assert reward == pytest.approx(-0.1, abs=1e-9)


def test_actions_are_clipped_and_positions_stay_in_the_unit_square():
    env = _at((0.95, 0.15))
    obs, *_ = env.step(np.array([1.0, -5.0]))
    np.testing.assert_allclose(obs, [1.0, 0.05, 0.1, 0.1], atol=1e-6)
    assert obs.dtype == np.float32
    assert env.observation_space.contains(obs)
    obs, *_ = env.step(np.array([0.05, -0.1]))
    np.testing.assert_allclose(obs[:2], [1.0, 0.0], atol=1e-6)


def test_risky_flag_is_tested_on_the_pre_move_position():
    # Moving into the disc: the move itself is not risky, the following step is.
    env = _at((0.5, 0.85), risk_probability=1.0)
    _, reward, _, _, info = env.step(np.array([0.0, -0.1]))  # to (0.5, 0.75), inside
    assert info["risky"] is False and info["penalty"] is False
    assert reward == pytest.approx(-math.hypot(0.4, 0.75) - 0.1)
    _, reward, _, _, info = env.step(np.array([0.0, 0.1]))  # back out to (0.5, 0.85)
    assert info["risky"] is True and info["penalty"] is True
    assert reward == pytest.approx(-math.hypot(0.4, 0.65) - 0.1 - 50.0)
    _, _, _, _, info = env.step(ZERO)
    assert info["risky"] is False


def test_disc_boundary_is_inside():
    assert inside_disc((0.5, 0.2), (0.5, 0.5), 0.3)  # squared distance 0.09 (to rounding)
    assert inside_disc((0.7, 0.7), (0.5, 0.5), 0.3)  # squared distance 0.08
    assert not inside_disc((0.72, 0.72), (0.5, 0.5), 0.3)  # squared distance 0.0968


def test_start_states_are_outside_the_disc_for_many_seeds():
    env = RiskyPointMassEnv()
    starts = np.array([env.reset(seed=seed)[0][:2] for seed in range(2000)], dtype=np.float64)
    squared = ((starts - 0.5) ** 2).sum(axis=1)
    assert (squared > 0.09 - 1e-6).all()  # float32 observation of a float64 position
    assert (starts >= 0.1 - 1e-6).all() and (starts <= 0.9 + 1e-6).all()
    # The rejection is a real one: starts reach the rim of the disc and all four corners.
    assert squared.min() < 0.095
    for sx in (-1, 1):
        for sy in (-1, 1):
            assert (((starts[:, 0] - 0.5) * sx > 0.3) & ((starts[:, 1] - 0.5) * sy > 0.3)).any()


def test_penalty_frequency_inside_the_disc_matches_the_probability():
    env = _at((0.5, 0.5))
    n, p = 20_000, 0.1
    penalties = 0
    for _ in range(n):
        _, reward, _, _, info = env.step(ZERO)
        assert info["risky"] is True
        expected = -math.hypot(0.4, 0.4) - 0.1 - (50.0 if info["penalty"] else 0.0)
        assert reward == pytest.approx(expected)
        penalties += info["penalty"]
    bound = 5 * math.sqrt(n * p * (1 - p))
    assert abs(penalties - n * p) <= bound, (penalties, n * p, bound)


def _trajectory(seed: int, steps: int = 300):
    env = gymnasium.make(RISKY_POINTMASS_ID)
    actions = np.random.default_rng(1234).uniform(-0.1, 0.1, size=(steps, 2))
    obs, _ = env.reset(seed=seed)
    rows = [obs]
    rewards, penalties = [], []
    for action in actions:
        obs, reward, terminated, truncated, info = env.step(action)
        rows.append(obs)
        rewards.append(reward)
        penalties.append(info["penalty"])
        if terminated or truncated:
            obs, _ = env.reset()
            rows.append(obs)
    return np.array(rows), np.array(rewards), np.array(penalties)


def test_identical_seeds_give_identical_trajectories():
    a, b, c = _trajectory(7), _trajectory(7), _trajectory(8)
    for x, y in zip(a, b):
        np.testing.assert_array_equal(x, y)
    assert not np.array_equal(a[0][0], c[0][0])


def test_registered_horizon_is_a_truncation():
    env = gymnasium.make(RISKY_POINTMASS_ID)
    env.reset(seed=0, options={"position": (0.9, 0.9)})
    for step in range(1, 101):
        _, _, terminated, truncated, _ = env.step(ZERO)
        assert terminated is False
        assert truncated is (step == 100)


def test_bad_inputs_raise_clear_errors():
    env = RiskyPointMassEnv()
    with pytest.raises(RuntimeError, match="reset"):
        env.step(ZERO)
    with pytest.raises(ValueError, match="position"):
        env.reset(options={"position": (1.5, 0.2)})
    env.reset(seed=0)
    with pytest.raises(ValueError, match="2 entries"):
        env.step(np.zeros(3))
    with pytest.raises(ValueError, match="finite"):
        env.step(np.array([np.nan, 0.0]))
    with pytest.raises(ValueError, match="risk_probability"):
        RiskyPointMassEnv(risk_probability=1.5)


def test_passes_the_gymnasium_env_checker():
    check_env(RiskyPointMassEnv(), skip_render_check=True)


@pytest.mark.parametrize("name", ["risk_penalty", "risk_radius", "goal_radius"])
@pytest.mark.parametrize("value", [-1.0, math.nan])
def test_negative_or_nan_magnitudes_raise(name, value):
    # A negative penalty would silently turn the risky disc into a bonus region, a negative goal
    # radius would silently make the goal unreachable.
    with pytest.raises(ValueError, match=f"{name} must be a non-negative number"):
        RiskyPointMassEnv(**{name: value})


def test_inside_disc_rejects_a_nan_radius():
    with pytest.raises(ValueError, match="radius must be non-negative"):
        inside_disc((0.5, 0.5), (0.5, 0.5), math.nan)
