"""The settings and the result of an online SAC run (see :mod:`torchrl_udac.data.sac`)."""

from __future__ import annotations

from dataclasses import dataclass, field
from pathlib import Path

from tensordict import TensorDictBase
from torchrl.modules import ProbabilisticActor

__all__ = ["CRITICS", "CheckpointInfo", "SACConfig", "SACResult"]

#: Critic kinds of :class:`SACConfig`.
CRITICS = ("q", "quantile")


@dataclass
class SACConfig:
    """Settings of an online SAC run.

    Attributes:
        total_steps: environment steps in all, warm-up included.
        random_steps: uniform-random warm-up steps first (no updates during them).
        steps_per_epoch: steps collected between two rounds of updates (the collector's
            ``frames_per_batch``); ``random_steps`` must be a multiple of it.
        updates_per_step: gradient updates per environment step after the warm-up.
        batch_size: replay batch size.
        hidden_sizes: hidden layers of the actor and of each critic.
        actor_lr, critic_lr, alpha_lr: Adam learning rates.
        gamma: discount.
        tau: soft target update rate.
        alpha: fixed entropy weight; ``None`` learns it (target entropy ``-act_dim``).
        alpha_init: initial entropy weight when it is learned.
        critic: ``"q"`` (TorchRL's ``SACLoss`` over two Q networks) or ``"quantile"``
            (:class:`~torchrl_udac.objectives.DistributionalSACLoss` over twin implicit
            quantile networks, :func:`make_dsac_critic`; needs a fixed ``alpha``).
        num_quantiles: quantile levels per sample of the ``"quantile"`` critic's loss (its
            predicted and target levels, and the actor's estimate).
        checkpoint_every: save a checkpoint every this many steps after the warm-up (and at
            the end), when a checkpoint folder is given; ``None`` saves only the final one.
        eval_episodes: deterministic evaluation episodes at each checkpoint (needs an
            evaluation environment; 0 skips evaluation).
        eval_max_steps: step limit of an evaluation episode.
        seed: seeds torch and the environments.
        device: device of the networks and of the updates.
        log_every: print a progress line every this many steps (0: never).
    """

    total_steps: int = 10_900
    random_steps: int = 1_000
    steps_per_epoch: int = 100
    updates_per_step: float = 1.0
    batch_size: int = 256
    hidden_sizes: tuple[int, ...] = (256, 256)
    actor_lr: float = 3e-4
    critic_lr: float = 3e-4
    alpha_lr: float = 3e-4
    gamma: float = 0.99
    tau: float = 0.005
    alpha: float | None = 0.2
    alpha_init: float = 1.0
    critic: str = "q"
    num_quantiles: int = 32
    checkpoint_every: int | None = None
    eval_episodes: int = 0
    eval_max_steps: int = 1000
    seed: int = 0
    device: str = "cpu"
    log_every: int = 1000

    def __post_init__(self) -> None:
        if self.total_steps < 1 or self.steps_per_epoch < 1:
            raise ValueError("total_steps and steps_per_epoch must be positive.")
        if not 0 <= self.random_steps <= self.total_steps:
            raise ValueError(
                f"random_steps ({self.random_steps}) must lie in [0, total_steps = "
                f"{self.total_steps}]."
            )
        if self.random_steps % self.steps_per_epoch or self.total_steps % self.steps_per_epoch:
            raise ValueError(
                f"random_steps ({self.random_steps}) and total_steps ({self.total_steps}) must "
                f"be multiples of steps_per_epoch ({self.steps_per_epoch}) so that the warm-up "
                "and the run have exactly the requested lengths."
            )
        if self.alpha is not None and self.alpha <= 0:
            raise ValueError(f"alpha must be positive or None (learned), got {self.alpha}.")
        if self.critic not in CRITICS:
            raise ValueError(f"critic must be one of {CRITICS}, got {self.critic!r}.")
        if self.critic == "quantile" and self.alpha is None:
            raise ValueError(
                "The distributional (critic='quantile') SAC uses a fixed entropy weight; pass "
                "alpha > 0 (e.g. 0.2, the CODAC recipe) or use critic='q' to learn it."
            )
        if self.num_quantiles < 1:
            raise ValueError(f"num_quantiles must be at least 1, got {self.num_quantiles}.")


@dataclass
class CheckpointInfo:
    """A saved checkpoint: where, at which step, and how well it did."""

    path: Path
    step: int
    eval_return: float | None = None
    train_return: float | None = None


@dataclass
class SACResult:
    """What :func:`train_sac` returns.

    Attributes:
        replay: every collected transition in order (``[total_steps]``), with
            ``("collector", "traj_ids")``; cut it into episodes with
            :func:`~torchrl_udac.data.episodes.split_episodes` (``incomplete="truncate"``).
        actor: the final stochastic actor.
        checkpoints: the saved checkpoints, in order.
        episode_returns: training episode returns in order of completion.
        episode_end_steps: the step count at which each of those episodes ended.
        updates: number of gradient updates done.
        wall_time: seconds.
        alpha: the entropy weight at the end of the run.
    """

    replay: TensorDictBase
    actor: ProbabilisticActor
    checkpoints: list[CheckpointInfo] = field(default_factory=list)
    episode_returns: list[float] = field(default_factory=list)
    episode_end_steps: list[int] = field(default_factory=list)
    updates: int = 0
    wall_time: float = 0.0
    alpha: float = 0.0

    @property
    def updates_per_second(self) -> float:
        return self.updates / self.wall_time if self.wall_time > 0 else 0.0
