"""Risky PointMass: a point navigates to a goal past a disc where penalties strike at random.

After the environment of the CODAC paper (Ma et al., 2021, "Conservative Offline Distributional
Reinforcement Learning", https://arxiv.org/abs/2107.06106). The exact protocol followed here:

* state ``(x, y, g_x, g_y)`` in ``[0, 1]^4`` with the goal ``g = (0.1, 0.1)`` fixed;
* action in ``[−0.1, 0.1]^2`` (clipped), deterministic dynamics ``p' = clip(p + a, 0, 1)``;
* reward ``−‖p − g‖ − 0.1`` on the position **before** the move; the episode terminates when that
  pre-move distance is below 0.05;
* risky region: the closed disc of centre ``(0.5, 0.5)`` and radius 0.3, tested on the pre-move
  position; inside it the reward gets ``−50`` with probability 0.1 per step;
* start uniform in ``[0.1, 0.9]^2``, rejected until outside the disc;
* horizon 100 steps, a time-out (truncation) added by the registration
  (``gymnasium.make("torchrl_udac/RiskyPointMass-v0")``), not by the class itself.

All randomness (start positions, penalty draws) comes from the environment's own seeded
``self.np_random``: one uniform draw per step, whether or not the step is risky, so the penalty
stream stays aligned with the step count.
"""

from __future__ import annotations

from typing import Any

import gymnasium as gym
import numpy as np
from gymnasium import spaces

from torchrl_udac.envs.regions import check_non_negative, inside_disc, sample_outside_disc

GOAL = (0.1, 0.1)
GOAL_RADIUS = 0.05
STEP_COST = 0.1
MAX_ACTION = 0.1
RISK_CENTRE = (0.5, 0.5)
RISK_RADIUS = 0.3
RISK_PENALTY = 50.0
RISK_PROBABILITY = 0.1
START_LOW = 0.1
START_HIGH = 0.9
HORIZON = 100


def pointmass_reward(position: np.ndarray, goal: np.ndarray, step_cost: float = STEP_COST) -> float:
    """The penalty-free reward ``−‖p − g‖ − step_cost`` of a (pre-move) position.

    Examples:
        >>> round(pointmass_reward(np.array([0.4, 0.5]), np.array([0.1, 0.1])), 6)
        -0.6
    """
    return float(-np.linalg.norm(np.asarray(position, dtype=np.float64) - goal) - step_cost)


class RiskyPointMassEnv(gym.Env):
    """Risky PointMass (CODAC's 2-D navigation task with a stochastic penalty disc).

    See the module docstring for the protocol. The ``info`` dict of every ``reset`` and ``step``
    carries ``"risky"`` (the step's pre-move position was inside the disc; ``False`` at reset)
    and ``"penalty"`` (the −50 penalty was drawn on this step; ``False`` at reset), plus
    ``"distance"`` (the pre-move distance to the goal; at reset, the start distance).

    Args:
        goal: the goal position.
        goal_radius: the episode terminates when the pre-move distance to the goal is below it.
        step_cost: constant cost per step.
        max_action: actions are clipped to ``[−max_action, max_action]^2``.
        risk_centre: centre of the risky disc.
        risk_radius: radius of the risky disc.
        risk_penalty: magnitude of the random penalty (subtracted from the reward).
        risk_probability: probability of the penalty per step inside the disc.
        start_low: lower bound of the uniform start square.
        start_high: upper bound of the uniform start square.

    ``reset(options={"position": (x, y)})`` starts from a chosen position in ``[0, 1]^2``
    (possibly inside the disc) instead of a random one.

    Examples:
        >>> env = RiskyPointMassEnv()
        >>> obs, info = env.reset(seed=0)
        >>> obs.shape, obs.dtype, info["risky"], info["penalty"]
        ((4,), dtype('float32'), False, False)
        >>> obs, reward, terminated, truncated, info = env.step(np.array([-0.1, -0.1]))
        >>> sorted(info)
        ['distance', 'penalty', 'risky']
    """

    metadata = {"render_modes": []}

    def __init__(
        self,
        *,
        goal: tuple[float, float] = GOAL,
        goal_radius: float = GOAL_RADIUS,
        step_cost: float = STEP_COST,
        max_action: float = MAX_ACTION,
        risk_centre: tuple[float, float] = RISK_CENTRE,
        risk_radius: float = RISK_RADIUS,
        risk_penalty: float = RISK_PENALTY,
        risk_probability: float = RISK_PROBABILITY,
        start_low: float = START_LOW,
        start_high: float = START_HIGH,
    ) -> None:
        if not 0.0 <= risk_probability <= 1.0:
            raise ValueError(f"risk_probability must lie in [0, 1], got {risk_probability}.")
        if max_action <= 0:
            raise ValueError(f"max_action must be positive, got {max_action}.")
        check_non_negative(
            goal_radius=goal_radius, risk_radius=risk_radius, risk_penalty=risk_penalty
        )
        if not 0.0 <= start_low < start_high <= 1.0:
            raise ValueError(
                f"The start square must satisfy 0 <= start_low < start_high <= 1, got "
                f"start_low={start_low}, start_high={start_high}."
            )
        self.goal = np.asarray(goal, dtype=np.float64)
        self.goal_radius = float(goal_radius)
        self.step_cost = float(step_cost)
        self.max_action = float(max_action)
        self.risk_centre = np.asarray(risk_centre, dtype=np.float64)
        self.risk_radius = float(risk_radius)
        self.risk_penalty = float(risk_penalty)
        self.risk_probability = float(risk_probability)
        self.start_low = float(start_low)
        self.start_high = float(start_high)
        self.observation_space = spaces.Box(0.0, 1.0, shape=(4,), dtype=np.float32)
        self.action_space = spaces.Box(
            -self.max_action, self.max_action, shape=(2,), dtype=np.float32
        )
        self._position: np.ndarray | None = None

    @property
    def position(self) -> np.ndarray:
        """The current position ``(x, y)`` (a copy)."""
        if self._position is None:
            raise RuntimeError("Call reset() before reading the position.")
        return self._position.copy()

    def _observation(self) -> np.ndarray:
        return np.concatenate([self._position, self.goal]).astype(np.float32)

    def reset(
        self, *, seed: int | None = None, options: dict[str, Any] | None = None
    ) -> tuple[np.ndarray, dict[str, Any]]:
        super().reset(seed=seed)
        options = options or {}
        if "position" in options:
            position = np.asarray(options["position"], dtype=np.float64)
            if position.shape != (2,) or not np.all((0.0 <= position) & (position <= 1.0)):
                raise ValueError(
                    f"options['position'] must be a pair (x, y) in [0, 1]^2, got {options['position']!r}."
                )
            self._position = position.copy()
        else:
            self._position = sample_outside_disc(
                self.np_random, self.start_low, self.start_high, self.risk_centre, self.risk_radius
            )
        distance = float(np.linalg.norm(self._position - self.goal))
        return self._observation(), {"risky": False, "penalty": False, "distance": distance}

    def step(self, action: np.ndarray) -> tuple[np.ndarray, float, bool, bool, dict[str, Any]]:
        if self._position is None:
            raise RuntimeError("Call reset() before step().")
        action = np.asarray(action, dtype=np.float64).reshape(-1)
        if action.shape != (2,):
            raise ValueError(f"The action must have 2 entries, got shape {np.shape(action)}.")
        if not np.all(np.isfinite(action)):
            raise ValueError(f"The action must be finite, got {action}.")
        before = self._position
        distance = float(np.linalg.norm(before - self.goal))
        reward = pointmass_reward(before, self.goal, self.step_cost)
        risky = inside_disc(before, self.risk_centre, self.risk_radius)
        draw = self.np_random.random()
        penalty = bool(risky and draw < self.risk_probability)
        if penalty:
            reward -= self.risk_penalty
        terminated = distance < self.goal_radius
        clipped = np.clip(action, -self.max_action, self.max_action)
        self._position = np.clip(before + clipped, 0.0, 1.0)
        info = {"risky": risky, "penalty": penalty, "distance": distance}
        return self._observation(), reward, bool(terminated), False, info
