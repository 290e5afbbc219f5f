"""Risky Ant: the MuJoCo Ant walks to a goal past a disc where penalties strike at random.

After the environment of the CODAC paper (Ma et al., 2021, https://arxiv.org/abs/2107.06106).
The protocol followed here:

* Gymnasium's Ant geometry (``ant.xml``) with timestep 0.02 (instead of 0.01), frame skip 5 (so
  ``dt = 0.1``), and every motor with control range ``±30`` and gear 1 (instead of ``±1`` and
  gear 150): the action space is ``[−30, 30]^8``. No healthy termination.
* Observation (113-d, float32): ``qpos`` (15, torso ``x`` and ``y`` included), ``qvel`` (14), and
  the external contact forces ``cfrc_ext`` clipped to ``[−1, 1]`` for **all 14 bodies including
  the world body** (14 × 6 = 84). The world body's row is always zero; it is kept because that is
  the convention that gives 113 dimensions (the old Gym Ant layout); Gymnasium's Ant-v5 drops it.
* Start: Ant-v5's reset noise (``qpos += U(−0.1, 0.1)``, ``qvel += 0.1 · N(0, 1)``), then the
  torso ``(x, y)`` replaced by a uniform draw in ``[0, 7]^2``, rejected until outside the disc.
* Reward: ``−‖xy − (10, 10)‖ + 0.1 · planar speed`` on the position **after** the move (planar
  speed = ``‖xy_after − xy_before‖ / dt``); within distance 1 of the goal, ``+1`` and the episode
  terminates.
* Risky region: closed disc of centre ``(5, 5)`` and radius 3, tested on the position **after**
  the move; inside, ``−90`` with probability 0.05 per step.
* Horizon 200 steps, a time-out added by the registration (``torchrl_udac/RiskyAnt-v0``).

All randomness comes from the environment's seeded ``self.np_random`` (one uniform draw per step).
"""

from __future__ import annotations

import xml.etree.ElementTree as ET
from typing import Any

import mujoco
import numpy as np
from gymnasium import utils
from gymnasium.envs.mujoco.ant_v5 import AntEnv
from gymnasium.envs.mujoco.mujoco_env import MujocoEnv, expand_model_path
from gymnasium.spaces import Box

from torchrl_udac.envs.regions import check_non_negative, inside_disc, sample_outside_disc

TIMESTEP = 0.02
FRAME_SKIP = 5
CTRL_LIMIT = 30.0
GEAR = 1.0
GOAL = (10.0, 10.0)
GOAL_RADIUS = 1.0
GOAL_BONUS = 1.0
SPEED_WEIGHT = 0.1
RISK_CENTRE = (5.0, 5.0)
RISK_RADIUS = 3.0
RISK_PENALTY = 90.0
RISK_PROBABILITY = 0.05
START_LOW = 0.0
START_HIGH = 7.0
RESET_NOISE_SCALE = 0.1
CONTACT_FORCE_RANGE = (-1.0, 1.0)
HORIZON = 200
OBSERVATION_DIM = 113
#: The render modes of Gymnasium's own Ant. ``MujocoEnv.__init__`` of Gymnasium 1.0 and 1.1
#: asserts that an environment's metadata lists exactly its renderer's modes (1.1 adds
#: ``"rgbd_tuple"``); later versions check nothing. Risky Ant itself is not rendered
#: (``render_mode`` stays ``None``).
RENDER_MODES = list(AntEnv.metadata["render_modes"])


def risky_ant_xml(
    *, timestep: float = TIMESTEP, ctrl_limit: float = CTRL_LIMIT, gear: float = GEAR
) -> str:
    """Gymnasium's ``ant.xml`` with the integration timestep and the motors changed.

    Args:
        timestep: MuJoCo integration timestep.
        ctrl_limit: every motor's control range becomes ``[−ctrl_limit, ctrl_limit]``.
        gear: every motor's gear.

    Returns:
        The modified MJCF model as a string.

    Examples:
        >>> xml = risky_ant_xml()
        >>> 'timestep="0.02"' in xml, 'ctrlrange="-30 30"' in xml, 'gear="1"' in xml
        (True, True, True)
    """
    if timestep <= 0 or ctrl_limit <= 0 or gear <= 0:
        raise ValueError(
            f"timestep, ctrl_limit and gear must be positive, got {timestep}, {ctrl_limit}, {gear}."
        )
    root = ET.parse(expand_model_path("ant.xml")).getroot()
    option = root.find("option")
    if option is None:
        raise RuntimeError("Gymnasium's ant.xml has no <option> element; its layout changed.")
    option.set("timestep", f"{timestep:g}")
    motors = root.findall("./actuator/motor")
    if len(motors) != 8:
        raise RuntimeError(f"Expected 8 motors in Gymnasium's ant.xml, found {len(motors)}.")
    for motor in motors:
        motor.set("ctrllimited", "true")
        motor.set("ctrlrange", f"{-ctrl_limit:g} {ctrl_limit:g}")
        motor.set("gear", f"{gear:g}")
    return ET.tostring(root, encoding="unicode")


def ant_reward(
    xy_before: np.ndarray,
    xy_after: np.ndarray,
    dt: float,
    *,
    goal: tuple[float, float] | np.ndarray = GOAL,
    goal_radius: float = GOAL_RADIUS,
    goal_bonus: float = GOAL_BONUS,
    speed_weight: float = SPEED_WEIGHT,
) -> tuple[float, bool]:
    """The penalty-free Risky Ant reward of one move, and whether the goal was reached.

    Args:
        xy_before: torso position before the move.
        xy_after: torso position after the move.
        dt: duration of the move (timestep × frame skip).

    Keyword Args:
        goal: goal position.
        goal_radius: reaching distance.
        goal_bonus: bonus added on reaching the goal.
        speed_weight: weight of the planar speed.

    Returns:
        ``(reward, reached)`` with ``reward = −‖xy_after − goal‖ + speed_weight · ‖xy_after −
        xy_before‖ / dt (+ goal_bonus if reached)`` and ``reached = ‖xy_after − goal‖ < goal_radius``.

    Examples:
        >>> ant_reward(np.array([0.0, 4.0]), np.array([0.0, 5.0]), 0.1, goal=np.array([10.0, 5.0]))
        (-9.0, False)
        >>> ant_reward(np.array([9.0, 9.0]), np.array([9.5, 9.5]), 0.1)[1]
        True
    """
    xy_before = np.asarray(xy_before, dtype=np.float64)
    xy_after = np.asarray(xy_after, dtype=np.float64)
    distance = float(np.linalg.norm(xy_after - np.asarray(goal, dtype=np.float64)))
    speed = float(np.linalg.norm(xy_after - xy_before)) / float(dt)
    reached = distance < goal_radius
    reward = -distance + speed_weight * speed + (goal_bonus if reached else 0.0)
    return reward, reached


class RiskyAntEnv(MujocoEnv, utils.EzPickle):
    """Risky Ant (CODAC's Ant navigation task with a stochastic penalty disc).

    See the module docstring for the protocol. The ``info`` dict of every ``reset`` and ``step``
    carries ``"risky"`` (the post-move torso position is inside the disc; ``False`` at reset) and
    ``"penalty"`` (the −90 penalty was drawn on this step; ``False`` at reset), plus
    ``"x_position"``, ``"y_position"``, ``"distance"`` (to the goal) and, on steps,
    ``"planar_speed"`` and ``"reached_goal"``.

    ``reset(options={"position": (x, y)})`` places the torso at a chosen planar position
    (possibly inside the disc) instead of a random one.

    Keyword Args:
        goal, goal_radius, goal_bonus, speed_weight: the navigation reward (see :func:`ant_reward`).
        risk_centre, risk_radius, risk_penalty, risk_probability: the risky disc.
        start_low, start_high: the uniform start square of the torso ``(x, y)``.
        reset_noise_scale: scale of the joint position and velocity noise at reset.
        timestep, ctrl_limit, gear, frame_skip: the simulation (see :func:`risky_ant_xml`).

    Examples:
        >>> env = RiskyAntEnv()
        >>> obs, info = env.reset(seed=0)
        >>> obs.shape, obs.dtype, env.action_space.low.min(), env.action_space.high.max()
        ((113,), dtype('float32'), np.float32(-30.0), np.float32(30.0))
    """

    metadata = {
        "render_modes": RENDER_MODES,
        "render_fps": int(round(1.0 / (TIMESTEP * FRAME_SKIP))),
    }

    def __init__(
        self,
        *,
        goal: tuple[float, float] = GOAL,
        goal_radius: float = GOAL_RADIUS,
        goal_bonus: float = GOAL_BONUS,
        speed_weight: float = SPEED_WEIGHT,
        risk_centre: tuple[float, float] = RISK_CENTRE,
        risk_radius: float = RISK_RADIUS,
        risk_penalty: float = RISK_PENALTY,
        risk_probability: float = RISK_PROBABILITY,
        start_low: float = START_LOW,
        start_high: float = START_HIGH,
        reset_noise_scale: float = RESET_NOISE_SCALE,
        timestep: float = TIMESTEP,
        ctrl_limit: float = CTRL_LIMIT,
        gear: float = GEAR,
        frame_skip: int = FRAME_SKIP,
    ) -> None:
        arguments = {name: value for name, value in locals().items() if name != "self"}
        if not 0.0 <= risk_probability <= 1.0:
            raise ValueError(f"risk_probability must lie in [0, 1], got {risk_probability}.")
        if frame_skip < 1:
            raise ValueError(f"frame_skip must be at least 1, got {frame_skip}.")
        check_non_negative(
            goal_radius=goal_radius, risk_radius=risk_radius, risk_penalty=risk_penalty
        )
        utils.EzPickle.__init__(self, **arguments)
        self.goal = np.asarray(goal, dtype=np.float64)
        self.goal_radius = float(goal_radius)
        self.goal_bonus = float(goal_bonus)
        self.speed_weight = float(speed_weight)
        self.risk_centre = np.asarray(risk_centre, dtype=np.float64)
        self.risk_radius = float(risk_radius)
        self.risk_penalty = float(risk_penalty)
        self.risk_probability = float(risk_probability)
        self.start_low = float(start_low)
        self.start_high = float(start_high)
        self.reset_noise_scale = float(reset_noise_scale)
        self._xml = risky_ant_xml(timestep=timestep, ctrl_limit=ctrl_limit, gear=gear)
        # The instance metadata must agree with dt (MujocoEnv checks render_fps against it).
        self.metadata = {
            "render_modes": list(RENDER_MODES),
            "render_fps": int(round(1.0 / (timestep * frame_skip))),
        }
        MujocoEnv.__init__(self, "ant.xml", int(frame_skip), observation_space=None)
        if self.model.nbody * 6 + self.model.nq + self.model.nv != OBSERVATION_DIM:
            raise RuntimeError(
                f"Unexpected Ant model: nbody={self.model.nbody}, nq={self.model.nq}, "
                f"nv={self.model.nv} do not give a {OBSERVATION_DIM}-d observation."
            )
        self.observation_space = Box(-np.inf, np.inf, shape=(OBSERVATION_DIM,), dtype=np.float32)

    def _initialize_simulation(self) -> tuple[mujoco.MjModel, mujoco.MjData]:
        # Built from the edited XML string; ``self.fullpath`` still names Gymnasium's ant.xml.
        model = mujoco.MjModel.from_xml_string(self._xml)
        model.vis.global_.offwidth = max(model.vis.global_.offwidth, self.width)
        model.vis.global_.offheight = max(model.vis.global_.offheight, self.height)
        return model, mujoco.MjData(model)

    @property
    def xy(self) -> np.ndarray:
        """Torso planar position (a copy)."""
        return self.data.qpos[:2].copy()

    def _get_obs(self) -> np.ndarray:
        contact = np.clip(self.data.cfrc_ext, *CONTACT_FORCE_RANGE).ravel()
        return np.concatenate([self.data.qpos.ravel(), self.data.qvel.ravel(), contact]).astype(
            np.float32
        )

    def reset_model(self) -> np.ndarray:
        scale = self.reset_noise_scale
        qpos = self.init_qpos + self.np_random.uniform(-scale, scale, size=self.model.nq)
        qvel = self.init_qvel + scale * self.np_random.standard_normal(self.model.nv)
        options = getattr(self, "_reset_options", None) or {}
        if "position" in options:
            position = np.asarray(options["position"], dtype=np.float64)
            if position.shape != (2,) or not np.all(np.isfinite(position)):
                raise ValueError(
                    f"options['position'] must be a finite pair (x, y), got {options['position']!r}."
                )
        else:
            position = sample_outside_disc(
                self.np_random, self.start_low, self.start_high, self.risk_centre, self.risk_radius
            )
        qpos[:2] = position
        self.set_state(qpos, qvel)
        return self._get_obs()

    def reset(
        self, *, seed: int | None = None, options: dict[str, Any] | None = None
    ) -> tuple[np.ndarray, dict[str, Any]]:
        self._reset_options = options
        try:
            return super().reset(seed=seed, options=options)
        finally:
            self._reset_options = None

    def _get_reset_info(self) -> dict[str, Any]:
        xy = self.xy
        return {
            "risky": False,
            "penalty": False,
            "x_position": float(xy[0]),
            "y_position": float(xy[1]),
            "distance": float(np.linalg.norm(xy - self.goal)),
        }

    def step(self, action: np.ndarray) -> tuple[np.ndarray, float, bool, bool, dict[str, Any]]:
        action = np.asarray(action, dtype=np.float64).reshape(-1)
        if action.shape != (self.model.nu,):
            raise ValueError(f"The action must have {self.model.nu} entries, got {action.shape}.")
        if not np.all(np.isfinite(action)):
            raise ValueError(f"The action must be finite, got {action}.")
        low, high = self.model.actuator_ctrlrange.T
        xy_before = self.xy
        self.do_simulation(np.clip(action, low, high), self.frame_skip)
        xy_after = self.xy
        reward, reached = ant_reward(
            xy_before,
            xy_after,
            self.dt,
            goal=self.goal,
            goal_radius=self.goal_radius,
            goal_bonus=self.goal_bonus,
            speed_weight=self.speed_weight,
        )
        risky = inside_disc(xy_after, self.risk_centre, self.risk_radius)
        draw = self.np_random.random()
        penalty = bool(risky and draw < self.risk_probability)
        if penalty:
            reward -= self.risk_penalty
        info = {
            "risky": risky,
            "penalty": penalty,
            "x_position": float(xy_after[0]),
            "y_position": float(xy_after[1]),
            "distance": float(np.linalg.norm(xy_after - self.goal)),
            "planar_speed": float(np.linalg.norm(xy_after - xy_before)) / self.dt,
            "reached_goal": reached,
        }
        return self._get_obs(), float(reward), bool(reached), False, info
