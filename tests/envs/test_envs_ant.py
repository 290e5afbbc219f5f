"""Risky Ant: model edits, the 113-d observation, starts, rewards, the post-move risky test."""

from __future__ import annotations

import math

import gymnasium
import numpy as np
import pytest
from gymnasium.utils.env_checker import check_env

from torchrl_udac.envs import RISKY_ANT_ID, RiskyAntEnv, ant_reward

ZERO = np.zeros(8)


def test_model_and_spaces():
    env = RiskyAntEnv()
    assert env.model.opt.timestep == pytest.approx(0.02)
    assert env.frame_skip == 5 and env.dt == pytest.approx(0.1)
    np.testing.assert_array_equal(env.model.actuator_gear[:, 0], np.ones(8))
    np.testing.assert_array_equal(env.model.actuator_ctrlrange, np.tile([-30.0, 30.0], (8, 1)))
    assert env.action_space.shape == (8,)
    np.testing.assert_array_equal(env.action_space.low, -30.0)
    np.testing.assert_array_equal(env.action_space.high, 30.0)
    assert env.observation_space.shape == (113,)
    assert env.model.nbody == 14  # world + 13 Ant bodies


def test_observation_layout():
    env = RiskyAntEnv()
    obs, _ = env.reset(seed=3)
    obs, *_ = env.step(env.action_space.sample())
    assert obs.shape == (113,) and obs.dtype == np.float32
    np.testing.assert_allclose(obs[:15], env.data.qpos, rtol=1e-6, atol=1e-6)
    np.testing.assert_allclose(obs[15:29], env.data.qvel, rtol=1e-6, atol=1e-6)
    contact = np.clip(env.data.cfrc_ext, -1.0, 1.0).ravel()
    np.testing.assert_allclose(obs[29:], contact, rtol=1e-6, atol=1e-6)
    assert np.abs(obs[29:]).max() <= 1.0
    np.testing.assert_array_equal(obs[29:35], 0.0)  # the world body's row


def test_start_positions_are_outside_the_disc_and_noisy():
    env = RiskyAntEnv()
    xy = []
    for seed in range(200):
        obs, info = env.reset(seed=seed)
        assert info["risky"] is False and info["penalty"] is False
        xy.append(obs[:2].astype(np.float64))
        assert np.abs(env.data.qpos[2:] - env.init_qpos[2:]).max() <= 0.1 + 1e-9
    xy = np.array(xy)
    squared = ((xy - 5.0) ** 2).sum(axis=1)
    assert (squared > 9.0 - 1e-4).all()
    assert (xy >= -1e-6).all() and (xy <= 7.0 + 1e-6).all()
    assert squared.min() < 9.5  # starts reach the rim: the rejection is real


def test_ant_reward_at_hand_picked_moves():
    reward, reached = ant_reward(np.array([0.0, 4.0]), np.array([0.0, 5.0]), 0.1, goal=(10.0, 5.0))
    assert reward == pytest.approx(-10.0 + 0.1 * 10.0) and reached is False
    reward, reached = ant_reward(np.array([9.5, 9.4]), np.array([9.5, 9.5]), 0.1)
    assert reached is True
    assert reward == pytest.approx(-math.hypot(0.5, 0.5) + 0.1 * 1.0 + 1.0)
    reward, reached = ant_reward(np.array([2.0, 2.0]), np.array([2.0, 2.0]), 0.1)
    assert reward == pytest.approx(-math.hypot(8.0, 8.0)) and reached is False


def test_step_reward_uses_the_post_move_position():
    env = RiskyAntEnv()
    env.reset(seed=0, options={"position": (1.0, 2.0)})
    before = env.xy
    _, reward, terminated, truncated, info = env.step(np.full(8, 30.0))
    after = env.xy
    expected, _ = ant_reward(before, after, env.dt)
    assert reward == pytest.approx(expected)
    assert info["planar_speed"] == pytest.approx(np.linalg.norm(after - before) / 0.1)
    assert (terminated, truncated, info["risky"]) == (False, False, False)


def test_goal_reached_gives_bonus_and_terminates():
    env = RiskyAntEnv()
    env.reset(seed=0, options={"position": (9.8, 9.8)})
    before = env.xy
    _, reward, terminated, _, info = env.step(ZERO)
    after = env.xy
    assert terminated is True and info["reached_goal"] is True
    distance = np.linalg.norm(after - np.array([10.0, 10.0]))
    speed = np.linalg.norm(after - before) / 0.1
    assert reward == pytest.approx(-distance + 0.1 * speed + 1.0)


def _one_step_positions(seed: int, action: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    env = RiskyAntEnv()
    env.reset(seed=seed, options={"position": (1.0, 1.0)})
    before = env.xy
    env.step(action)
    return before, env.xy


def test_risky_flag_is_tested_on_the_post_move_position():
    action = np.full(8, 30.0)
    before, after = _one_step_positions(5, action)
    moved = float(np.linalg.norm(after - before))
    assert moved > 1e-3
    radius = 0.5 * moved
    # A disc around the post-move position only: risky.
    env = RiskyAntEnv(risk_centre=tuple(after), risk_radius=radius, risk_probability=1.0)
    env.reset(seed=5, options={"position": (1.0, 1.0)})
    _, reward, _, _, info = env.step(action)
    assert info["risky"] is True and info["penalty"] is True
    assert reward == pytest.approx(ant_reward(before, after, 0.1)[0] - 90.0)
    # A disc around the pre-move position only: not risky.
    env = RiskyAntEnv(risk_centre=tuple(before), risk_radius=radius, risk_probability=1.0)
    env.reset(seed=5, options={"position": (1.0, 1.0)})
    _, _, _, _, info = env.step(action)
    assert info["risky"] is False and info["penalty"] is False


def test_penalty_frequency_inside_the_disc_matches_the_probability():
    env = RiskyAntEnv()
    env.reset(seed=11, options={"position": (5.0, 5.0)})
    n, p = 1000, 0.05
    penalties = 0
    for _ in range(n):
        _, _, _, _, info = env.step(ZERO)
        assert info["risky"] is True
        penalties += info["penalty"]
    bound = 5 * math.sqrt(n * p * (1 - p))
    assert abs(penalties - n * p) <= bound, (penalties, n * p, bound)


def _trajectory(seed: int, steps: int = 40) -> np.ndarray:
    env = RiskyAntEnv()
    actions = np.random.default_rng(0).uniform(-30, 30, size=(steps, 8))
    rows = [env.reset(seed=seed)[0]]
    rows += [env.step(a)[0] for a in actions]
    return np.array(rows)


def test_identical_seeds_give_identical_trajectories():
    a, b, c = _trajectory(2), _trajectory(2), _trajectory(3)
    np.testing.assert_array_equal(a, b)
    assert not np.array_equal(a, c)


def test_registered_horizon_is_a_truncation():
    env = gymnasium.make(RISKY_ANT_ID)
    env.reset(seed=0, options={"position": (0.5, 0.5)})
    for step in range(1, 201):
        _, _, terminated, truncated, _ = env.step(ZERO)
        assert terminated is False
        assert truncated is (step == 200)


def test_bad_actions_raise():
    env = RiskyAntEnv()
    env.reset(seed=0)
    with pytest.raises(ValueError, match="8 entries"):
        env.step(np.zeros(3))
    with pytest.raises(ValueError, match="finite"):
        env.step(np.full(8, np.inf))


@pytest.mark.filterwarnings("ignore:.*(symmetric and normalized|infinity).*")
def test_passes_the_gymnasium_env_checker():
    check_env(RiskyAntEnv(), skip_render_check=True)


@pytest.mark.parametrize("name", ["risk_penalty", "risk_radius", "goal_radius"])
def test_negative_magnitudes_raise(name):
    with pytest.raises(ValueError, match=f"{name} must be a non-negative number"):
        RiskyAntEnv(**{name: -1.0})


def test_metadata_lists_the_render_modes_mujoco_env_checks():
    # MujocoEnv.__init__ of Gymnasium 1.0 and 1.1 asserts that the metadata lists exactly the
    # modes of its renderer, those of Gymnasium's own Ant.
    from gymnasium.envs.mujoco.ant_v5 import AntEnv

    assert RiskyAntEnv.metadata["render_modes"] == AntEnv.metadata["render_modes"]
    assert RiskyAntEnv().metadata["render_modes"] == AntEnv.metadata["render_modes"]
