"""Stochastic MuJoCo rewards ("risk-sensitive D4RL") as a rule, a TorchRL transform and presets.

The benchmark of O-RAAC (Urpí et al., 2021, "Risk-Averse Offline Reinforcement Learning",
https://arxiv.org/abs/2102.05371), used by UDAC, adds random penalties to HalfCheetah, Hopper and
Walker2d when the robot runs too fast or its torso pitches too far. One :class:`RewardRule`
describes a modification; :func:`apply_reward_rule` is the pure function that maps next
observations and uniform draws to risky flags, penalty flags, reward changes and terminations.
Both the environment transform (:class:`StochasticRewardTransform`, for evaluation) and the
dataset relabelling (:func:`torchrl_udac.envs.relabel.relabel_rewards`, for training) call it, so
they cannot disagree.

Presets (``get_reward_rule(env_name, preset, level)``):

=============  ===========================================  ==========================================
env            ``"paper"`` (the UDAC paper's text)           ``"oraac"`` (the O-RAAC code)
=============  ===========================================  ==========================================
HalfCheetah    ``−70`` w.p. 0.1 when ``v > v̄``; v̄ = 4        ``−70`` (medium) / ``−60`` (expert) w.p.
               (medium, mixed) or 10 (expert); horizon 200   0.05 when ``v > v̄``, and a drawn penalty
                                                             also removes the forward reward ``v``
Walker2d       ``−30`` w.p. 0.1 when ``|θ| > 0.5``;           ``−30`` w.p. 0.1 when ``|θ| > 0.5``, only
               terminates when ``|θ| > 1.0``; horizon 500    while the base env is healthy; horizon 500
Hopper         ``−50`` w.p. 0.1 when ``|θ| > 0.1``;           ``−50`` w.p. 0.1 when θ ∉ [−0.15, 0.1],
               terminates when ``|θ| > 0.2``; horizon 500    only while healthy; horizon 500
=============  ===========================================  ==========================================

Decisions:

* **Signals come from the next observation** (the state after the step), as in O-RAAC, which reads
  the step's velocity and the post-step pitch. The forward velocity ``v`` is **observation index
  8** (HalfCheetah's root x velocity, ``qvel[0]``), not ``info["x_velocity"]`` (a finite
  difference over the step; the two differ slightly): a dataset only stores observations, so the
  observation is what the transform and the relabelling can both read. For the same reason the
  O-RAAC forward reward that a drawn penalty removes is taken as ``obs[8]`` (its forward reward
  weight is 1). The torso pitch θ is observation index 1 for Hopper and Walker2d.
* "risky" is the signal condition alone (``v > v̄``, or θ outside the safe range); "penalty" is
  ``risky and eligible and u < p`` where ``u ~ U(0, 1)`` is drawn once per transition, risky or
  not, and "eligible" is "the base environment is healthy" for the O-RAAC Hopper/Walker rules
  (Gymnasium v5's default health ranges, evaluated on the next observation; O-RAAC's own wrapper
  checked only the angle, which differs from this only on the terminal transition) and always
  true otherwise.
* The paper's pitch termination is added on top of the base environment's own termination
  (Hopper's and Walker2d's unhealthy termination stays on in both presets).
* Boundaries: risky iff ``signal < risky_low or signal > risky_high`` (strict), terminal iff
  ``|θ| > terminate_abs`` (strict).
"""

from __future__ import annotations

import dataclasses
import math
from typing import NamedTuple

import numpy as np
import torch

ENV_FAMILIES = ("halfcheetah", "hopper", "walker2d")
PRESETS = ("paper", "oraac")
LEVELS = ("medium", "medium-replay", "mixed", "expert")
_EXPERT_LEVELS = ("expert",)
_PENALTY_SEED_SALT = 0x5EED_0F_9E7A1
_INF = math.inf


def env_family(env_name: str) -> str:
    """Maps an environment or dataset name to ``"halfcheetah"``, ``"hopper"`` or ``"walker2d"``.

    Examples:
        >>> env_family("HalfCheetah-v5"), env_family("mujoco/hopper/medium-v0")
        ('halfcheetah', 'hopper')
        >>> env_family("walker2d-medium-replay-v2")
        'walker2d'
    """
    name = str(env_name).lower()
    if "cheetah" in name:
        return "halfcheetah"
    if "hopper" in name:
        return "hopper"
    if "walker" in name:
        return "walker2d"
    raise ValueError(
        f"No stochastic-reward rule exists for {env_name!r}: only HalfCheetah, Hopper and "
        f"Walker2d environments or datasets are supported (e.g. 'HalfCheetah-v5')."
    )


def reward_level(name: str, level: str | None = None) -> str:
    """The checked dataset level of the presets; ``None`` reads it from a dataset or recipe name.

    From the name: ``"expert"`` when it says so (but not ``medium-expert``), ``"mixed"`` for a
    mixed or medium-replay dataset, ``"medium"`` otherwise (an environment id included).

    Examples:
        >>> reward_level("halfcheetah-expert-v2"), reward_level("mujoco/hopper/simple-v0")
        ('expert', 'medium')
        >>> reward_level("torchrl_udac/walker2d/mixed-seed0-v0"), reward_level("x", "Expert")
        ('mixed', 'expert')
    """
    if level is None:
        name = str(name).lower()
        if "expert" in name and "medium-expert" not in name:
            return "expert"
        return "mixed" if "mixed" in name or "replay" in name else "medium"
    level = str(level).lower()
    if level not in LEVELS:
        raise ValueError(f"Unknown dataset level {level!r}; choose one of {LEVELS}.")
    return level


@dataclasses.dataclass(frozen=True)
class RewardRule:
    """One stochastic reward modification (see the module docstring for the presets).

    Attributes:
        env_family: ``"halfcheetah"``, ``"hopper"`` or ``"walker2d"``.
        preset: a name for the rule (``"paper"``, ``"oraac"`` or anything for custom rules).
        obs_dim: expected observation size (17, 11, 17 for Gymnasium v5 and D4RL).
        signal_index: observation index of the risk signal (8: forward velocity, 1: pitch).
        risky_low: the step is risky when the signal is below this.
        risky_high: the step is risky when the signal is above this.
        penalty: magnitude subtracted from the reward when the penalty is drawn (≥ 0).
        probability: probability of the penalty on an eligible risky step.
        horizon: episode length of the benchmark (a time-out).
        forward_index: when set, a drawn penalty also removes ``obs[forward_index]`` (the forward
            reward) from the reward (O-RAAC's HalfCheetah).
        terminate_abs: when set, the transition is terminal when ``|signal| > terminate_abs``.
        healthy_z_range: the height ``obs[0]`` must lie strictly inside it for a penalty.
        healthy_angle_range: the pitch ``obs[1]`` must lie strictly inside it for a penalty.
        healthy_state_range: every ``obs[1:]`` must lie strictly inside it for a penalty.

    When any ``healthy_*`` range is set, penalties are only drawn while the base environment is
    healthy in that sense (the O-RAAC Hopper/Walker2d rules use Gymnasium v5's default ranges).
    Hopper-v5 clips velocities to ±10 in its observation, so the state-range check on
    observations cannot see velocities beyond ±100 that the environment itself would see.
    """

    env_family: str
    preset: str
    obs_dim: int
    signal_index: int
    risky_low: float
    risky_high: float
    penalty: float
    probability: float
    horizon: int
    forward_index: int | None = None
    terminate_abs: float | None = None
    healthy_z_range: tuple[float, float] | None = None
    healthy_angle_range: tuple[float, float] | None = None
    healthy_state_range: tuple[float, float] | None = None

    def __post_init__(self) -> None:
        if self.env_family not in ENV_FAMILIES:
            raise ValueError(f"env_family must be one of {ENV_FAMILIES}, got {self.env_family!r}.")
        if not 0 <= self.signal_index < self.obs_dim:
            raise ValueError(f"signal_index {self.signal_index} is outside [0, {self.obs_dim}).")
        if self.forward_index is not None and not 0 <= self.forward_index < self.obs_dim:
            raise ValueError(f"forward_index {self.forward_index} is outside [0, {self.obs_dim}).")
        if not self.risky_low <= self.risky_high:
            raise ValueError(
                f"risky_low ({self.risky_low}) must not exceed risky_high ({self.risky_high})."
            )
        if self.penalty < 0:
            raise ValueError(f"penalty is a magnitude and must be >= 0, got {self.penalty}.")
        if not 0.0 <= self.probability <= 1.0:
            raise ValueError(f"probability must lie in [0, 1], got {self.probability}.")
        if self.horizon < 1:
            raise ValueError(f"horizon must be at least 1, got {self.horizon}.")
        if self.terminate_abs is not None and self.terminate_abs < 0:
            raise ValueError(f"terminate_abs must be >= 0, got {self.terminate_abs}.")

    @property
    def terminates(self) -> bool:
        """Whether the rule adds terminations."""
        return self.terminate_abs is not None

    @property
    def health_gated(self) -> bool:
        """Whether penalties are only drawn while the base environment is healthy."""
        return any(
            r is not None
            for r in (self.healthy_z_range, self.healthy_angle_range, self.healthy_state_range)
        )


def get_reward_rule(env_name: str, preset: str, level: str | None = None) -> RewardRule:
    """The preset stochastic-reward rule of an environment.

    Args:
        env_name: environment or dataset name (``"HalfCheetah-v5"``, ``"hopper-medium-v2"``, ...).
        preset: ``"paper"`` or ``"oraac"``.
        level: dataset level, ``"medium"``, ``"medium-replay"``/``"mixed"`` or ``"expert"``; only
            HalfCheetah's velocity threshold (and O-RAAC's penalty) depends on it. ``None``
            (default) reads it from ``env_name`` (:func:`reward_level`), so an environment id
            gets ``"medium"`` and ``"halfcheetah-expert-v2"`` gets ``"expert"``.

    Returns:
        The :class:`RewardRule`. Change a field with ``dataclasses.replace(rule, ...)``.

    Examples:
        >>> rule = get_reward_rule("HalfCheetah-v5", "paper", level="expert")
        >>> rule.risky_high, rule.penalty, rule.probability, rule.horizon
        (10.0, 70.0, 0.1, 200)
        >>> get_reward_rule("Hopper-v5", "paper").terminate_abs
        0.2
    """
    family = env_family(env_name)
    level = reward_level(env_name, level)
    preset = str(preset).lower()
    if preset not in PRESETS:
        raise ValueError(f"Unknown reward preset {preset!r}; choose one of {PRESETS}.")
    expert = level in _EXPERT_LEVELS
    common = {"env_family": family, "preset": preset}
    if family == "halfcheetah":
        velocity = {"obs_dim": 17, "signal_index": 8, "risky_low": -_INF, "horizon": 200}
        threshold = 10.0 if expert else 4.0
        if preset == "paper":
            return RewardRule(
                **common, **velocity, risky_high=threshold, penalty=70.0, probability=0.1
            )
        return RewardRule(
            **common,
            **velocity,
            risky_high=threshold,
            penalty=60.0 if expert else 70.0,
            probability=0.05,
            forward_index=8,
        )
    if family == "walker2d":
        pitch = {"obs_dim": 17, "signal_index": 1, "risky_low": -0.5, "risky_high": 0.5}
        pitch.update(penalty=30.0, probability=0.1, horizon=500)
        if preset == "paper":
            return RewardRule(**common, **pitch, terminate_abs=1.0)
        return RewardRule(
            **common, **pitch, healthy_z_range=(0.8, 2.0), healthy_angle_range=(-1.0, 1.0)
        )
    pitch = {"obs_dim": 11, "signal_index": 1, "penalty": 50.0, "probability": 0.1, "horizon": 500}
    if preset == "paper":
        return RewardRule(**common, **pitch, risky_low=-0.1, risky_high=0.1, terminate_abs=0.2)
    return RewardRule(
        **common,
        **pitch,
        risky_low=-0.15,
        risky_high=0.1,
        healthy_z_range=(0.7, _INF),
        healthy_angle_range=(-0.2, 0.2),
        healthy_state_range=(-100.0, 100.0),
    )


def resolve_reward_rule(
    env_name: str, preset: str | RewardRule, level: str | None = None
) -> RewardRule:
    """A preset name or a :class:`RewardRule` → the rule, checked against ``env_name``.

    Args:
        env_name: environment or dataset name.
        preset: ``"paper"``, ``"oraac"`` or a :class:`RewardRule` (returned as is after checking
            that it was built for the environment's family).
        level: dataset level for the presets (``None``: read from ``env_name``).

    Examples:
        >>> resolve_reward_rule("hopper-expert-v2", "oraac").risky_low
        -0.15
    """
    if isinstance(preset, RewardRule):
        family = env_family(env_name)
        if family != preset.env_family:
            raise ValueError(
                f"The rule is for {preset.env_family!r} but the environment {env_name!r} is "
                f"{family!r}; pass a rule built for this environment."
            )
        return preset
    return get_reward_rule(env_name, preset, level)


class RuleOutcome(NamedTuple):
    """What a :class:`RewardRule` does to a batch of transitions (all of shape ``batch``)."""

    risky: torch.Tensor
    penalty: torch.Tensor
    reward_delta: torch.Tensor
    terminated: torch.Tensor


def _strictly_inside(x: torch.Tensor, bounds: tuple[float, float]) -> torch.Tensor:
    return (x > bounds[0]) & (x < bounds[1])


def apply_reward_rule(
    rule: RewardRule, next_observation: torch.Tensor, uniforms: torch.Tensor
) -> RuleOutcome:
    """Applies a rule to next observations, given one uniform draw per transition.

    Args:
        rule: the reward rule.
        next_observation: observations after the step, shape ``[*batch, rule.obs_dim]``.
        uniforms: draws from ``U(0, 1)``, shape ``[*batch]``; a penalty is drawn when ``u <
            rule.probability``.

    Returns:
        :class:`RuleOutcome` with ``risky``, ``penalty`` and ``terminated`` (bool) and
        ``reward_delta`` (the observation's dtype; ``−penalty`` and, for O-RAAC's HalfCheetah,
        ``−obs[8]`` where a penalty was drawn, 0 elsewhere), all of shape ``[*batch]``.

    Examples:
        >>> rule = get_reward_rule("HalfCheetah-v5", "paper")
        >>> obs = torch.zeros(3, 17)
        >>> obs[:, 8] = torch.tensor([5.0, 5.0, 3.0])
        >>> out = apply_reward_rule(rule, obs, torch.tensor([0.05, 0.5, 0.05]))
        >>> out.risky.tolist(), out.penalty.tolist(), out.reward_delta.tolist()
        ([True, True, False], [True, False, False], [-70.0, 0.0, 0.0])
    """
    next_observation = torch.as_tensor(next_observation)
    if next_observation.ndim < 1 or next_observation.shape[-1] != rule.obs_dim:
        raise ValueError(
            f"The {rule.env_family} rule expects observations of size {rule.obs_dim} in the last "
            f"dimension, got shape {tuple(next_observation.shape)}. Use Gymnasium v5 / D4RL "
            f"observations (x position excluded)."
        )
    uniforms = torch.as_tensor(uniforms, device=next_observation.device)
    if uniforms.shape != next_observation.shape[:-1]:
        raise ValueError(
            f"Need one uniform draw per transition: expected shape "
            f"{tuple(next_observation.shape[:-1])}, got {tuple(uniforms.shape)}."
        )
    signal = next_observation[..., rule.signal_index]
    risky = (signal < rule.risky_low) | (signal > rule.risky_high)
    eligible = torch.ones_like(risky)
    if rule.healthy_z_range is not None:
        eligible &= _strictly_inside(next_observation[..., 0], rule.healthy_z_range)
    if rule.healthy_angle_range is not None:
        eligible &= _strictly_inside(next_observation[..., 1], rule.healthy_angle_range)
    if rule.healthy_state_range is not None:
        eligible &= _strictly_inside(next_observation[..., 1:], rule.healthy_state_range).all(-1)
    penalty = risky & eligible & (uniforms < rule.probability)
    delta = torch.where(
        penalty,
        torch.full_like(signal, -rule.penalty),
        torch.zeros_like(signal),
    )
    if rule.forward_index is not None:
        delta = delta - torch.where(
            penalty, next_observation[..., rule.forward_index], torch.zeros_like(signal)
        )
    if rule.terminate_abs is not None:
        terminated = signal.abs() > rule.terminate_abs
    else:
        terminated = torch.zeros_like(risky)
    return RuleOutcome(risky, penalty, delta, terminated)


def penalty_generator(seed: int) -> np.random.Generator:
    """The generator of penalty draws for a seed (shared by the transform and the relabelling).

    The seed is mixed with a fixed salt so the penalty stream is independent of the stream an
    environment seeded with the same integer uses for its own resets.

    Examples:
        >>> float(penalty_generator(0).random()) == float(penalty_generator(0).random())
        True
    """
    if isinstance(seed, bool) or not isinstance(seed, (int, np.integer)):
        raise TypeError(f"seed must be an integer, got {seed!r}.")
    return np.random.default_rng(np.random.SeedSequence([int(seed) % 2**64, _PENALTY_SEED_SALT]))


def apply_rule_to_reward(
    reward: torch.Tensor, outcome: RuleOutcome
) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor]:
    """Adds a rule's outcome to rewards.

    Args:
        reward: rewards ``[*batch, 1]``.
        outcome: the rule's outcome on the same transitions (``[*batch]`` entries).

    Returns:
        ``(new_reward, risky, penalty)``, each ``[*batch, 1]``; the reward keeps its dtype.
    """
    new_reward = reward + outcome.reward_delta.unsqueeze(-1).to(reward.dtype)
    return new_reward, outcome.risky.unsqueeze(-1), outcome.penalty.unsqueeze(-1)
