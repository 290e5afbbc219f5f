"""Online SAC behaviour policies, trained the way the benchmark datasets were built.

Risk-neutral SAC with TorchRL's :class:`~torchrl.objectives.SACLoss`: a tanh-Gaussian actor and
two Q critics, each a 2 x 256 ReLU MLP (the critics are built separately, so each keeps
PyTorch's default initialisation), batch 256, one gradient update per environment step after a
uniform-random warm-up, soft target updates. The entropy weight is fixed (0.2, the CODAC
recipe) or learned (``alpha=None``). With ``critic="quantile"`` the critics are twin implicit
quantile networks and the loss is the risk-neutral distributional SAC of the prior work
(:class:`~torchrl_udac.objectives.DistributionalSACLoss`, fixed entropy weight only). The full
replay buffer (every transition, in order, with its trajectory id) is returned so it can be
saved as a "replay" dataset, and checkpoints (saved atomically) give the "medium"/"expert"
behaviour policies.
"""

from __future__ import annotations

import os
import pickle
import time
from collections.abc import Callable, Sequence
from dataclasses import asdict, dataclass, field
from pathlib import Path
from typing import Any

import torch
from tensordict import TensorDictBase
from tensordict.nn import TensorDictModule
from torch import nn
from torchrl.collectors import Collector
from torchrl.data import LazyTensorStorage, TensorDictReplayBuffer
from torchrl.data.replay_buffers.samplers import RandomSampler
from torchrl.envs import EnvBase, ExplorationType, set_exploration_type
from torchrl.modules import MLP, NormalParamExtractor, ProbabilisticActor, TanhNormal, ValueOperator
from torchrl.objectives import SACLoss, SoftUpdate

from torchrl_udac._atomic import atomic_torch_save
from torchrl_udac.modules.critic import make_quantile_critic
from torchrl_udac.objectives.dsac import DistributionalSACLoss

__all__ = [
    "CRITICS",
    "CheckpointInfo",
    "SACConfig",
    "SACResult",
    "evaluate_policy",
    "load_sac_actor",
    "make_dsac_critic",
    "make_sac_actor",
    "make_sac_critic",
    "save_sac_checkpoint",
    "train_sac",
]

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


def make_sac_actor(
    obs_dim: int,
    action_low: torch.Tensor,
    action_high: torch.Tensor,
    hidden_sizes: Sequence[int] = (256, 256),
    device: str | torch.device = "cpu",
) -> ProbabilisticActor:
    """Tanh-Gaussian actor ``observation -> action`` within ``[action_low, action_high]``.

    Examples:
        >>> from tensordict import TensorDict
        >>> actor = make_sac_actor(4, -0.1 * torch.ones(2), 0.1 * torch.ones(2), (8,))
        >>> out = actor(TensorDict({"observation": torch.zeros(3, 4)}, [3]))
        >>> out["action"].shape, bool(out["action"].abs().max() <= 0.1)
        (torch.Size([3, 2]), True)
    """
    low = torch.as_tensor(action_low, dtype=torch.float32, device=device)
    high = torch.as_tensor(action_high, dtype=torch.float32, device=device)
    act_dim = low.numel()
    net = nn.Sequential(
        MLP(
            in_features=obs_dim,
            out_features=2 * act_dim,
            num_cells=list(hidden_sizes),
            activation_class=nn.ReLU,
            device=device,
        ),
        NormalParamExtractor(),
    )
    module = TensorDictModule(net, in_keys=["observation"], out_keys=["loc", "scale"])
    return ProbabilisticActor(
        module,
        in_keys=["loc", "scale"],
        distribution_class=TanhNormal,
        distribution_kwargs={"low": low, "high": high},
        return_log_prob=True,
        default_interaction_type=ExplorationType.RANDOM,
    )


def make_sac_critic(
    obs_dim: int,
    act_dim: int,
    hidden_sizes: Sequence[int] = (256, 256),
    device: str | torch.device = "cpu",
) -> ValueOperator:
    """Q network ``(observation, action) -> state_action_value``."""
    net = MLP(
        in_features=obs_dim + act_dim,
        out_features=1,
        num_cells=list(hidden_sizes),
        activation_class=nn.ReLU,
        device=device,
    )
    return ValueOperator(net, in_keys=["observation", "action"])


def make_dsac_critic(
    obs_dim: int,
    act_dim: int,
    hidden_sizes: Sequence[int] = (256, 256),
    device: str | torch.device = "cpu",
) -> TensorDictModule:
    """Twin implicit quantile critics ``(observation, action, tau) -> quantiles [..., 2, n]``.

    The layout of DSAC's quantile network: ``hidden_sizes[:-1]`` ReLU layers embed ``(s, a)``,
    IQN's cosine embedding of ``tau`` is merged into it by an elementwise product, and one ReLU
    layer of ``hidden_sizes[-1]`` maps the result to a quantile value, with a LayerNorm before
    every activation (:class:`~torchrl_udac.modules.QuantileCritic`, whose ``tau`` embedding
    uses the same ReLU where DSAC's uses a sigmoid).

    Examples:
        >>> from tensordict import TensorDict
        >>> critic = make_dsac_critic(4, 2, (16, 16))
        >>> td = TensorDict(
        ...     {"observation": torch.zeros(3, 4), "action": torch.zeros(3, 2), "tau": torch.rand(3, 5)},
        ...     batch_size=[3],
        ... )
        >>> critic(td)["quantiles"].shape
        torch.Size([3, 2, 5])
    """
    sizes = [int(h) for h in hidden_sizes]
    if len(sizes) < 2:
        raise ValueError(
            f"The quantile critic needs two or more hidden sizes (embedding, head), got {sizes}."
        )
    return make_quantile_critic(
        obs_dim,
        act_dim,
        num_critics=2,
        feature_sizes=sizes[:-1],
        head_sizes=sizes[-1:],
        activation=nn.ReLU,
        layer_norm=True,
    ).to(device)


def save_sac_checkpoint(
    path: str | os.PathLike,
    actor: ProbabilisticActor,
    *,
    obs_dim: int,
    action_low: torch.Tensor,
    action_high: torch.Tensor,
    hidden_sizes: Sequence[int],
    extra: dict[str, Any] | None = None,
) -> Path:
    """Save the actor (weights and architecture) atomically; reload with :func:`load_sac_actor`."""
    payload = {
        "format": "torchrl_udac.sac_actor/1",
        "actor_state_dict": {k: v.detach().cpu() for k, v in actor.state_dict().items()},
        "obs_dim": int(obs_dim),
        "action_low": torch.as_tensor(action_low).detach().cpu().float(),
        "action_high": torch.as_tensor(action_high).detach().cpu().float(),
        "hidden_sizes": [int(h) for h in hidden_sizes],
        "extra": dict(extra or {}),
    }
    return atomic_torch_save(payload, path)


def load_sac_actor(path: str | os.PathLike, *, device: str | torch.device = "cpu"):
    """Rebuild the actor saved by :func:`save_sac_checkpoint`.

    The returned actor samples actions by default; run it under
    ``set_exploration_type(ExplorationType.DETERMINISTIC)`` for its deterministic action.
    """
    try:  # tensors and plain values only: nothing in the file is run
        payload = torch.load(Path(path), map_location="cpu", weights_only=True)
    except pickle.UnpicklingError as err:
        raise ValueError(
            f"{path} holds more than tensors and plain values ({err}); it was not written by "
            "save_sac_checkpoint."
        ) from err
    if not isinstance(payload, dict) or payload.get("format") != "torchrl_udac.sac_actor/1":
        raise ValueError(f"{path} is not a SAC actor checkpoint written by save_sac_checkpoint.")
    actor = make_sac_actor(
        payload["obs_dim"],
        payload["action_low"],
        payload["action_high"],
        payload["hidden_sizes"],
        device=device,
    )
    actor.load_state_dict(payload["actor_state_dict"])
    return actor


def evaluate_policy(
    env: EnvBase, policy: Callable, *, episodes: int, max_steps: int = 1000
) -> list[float]:
    """Undiscounted returns of ``episodes`` deterministic rollouts."""
    returns = []
    with torch.no_grad(), set_exploration_type(ExplorationType.DETERMINISTIC):
        for _ in range(episodes):
            td = env.rollout(max_steps, policy, break_when_any_done=True)
            returns.append(float(td["next", "reward"].sum()))
    return returns


class _ReturnTracker:
    """Running episode returns of a single-environment stream of batches."""

    def __init__(self) -> None:
        self.current = 0.0
        self.returns: list[float] = []
        self.end_steps: list[int] = []

    def update(self, batch: TensorDictBase, steps_before: int) -> None:
        rewards = batch["next", "reward"].reshape(-1).tolist()
        done = batch["next", "done"].reshape(-1).tolist()
        for i, (r, d) in enumerate(zip(rewards, done)):
            self.current += r
            if d:
                self.returns.append(self.current)
                self.end_steps.append(steps_before + i + 1)
                self.current = 0.0

    def recent(self, k: int = 10) -> float | None:
        return sum(self.returns[-k:]) / len(self.returns[-k:]) if self.returns else None


def train_sac(
    env: EnvBase,
    config: SACConfig | None = None,
    *,
    eval_env: EnvBase | None = None,
    checkpoint_dir: str | os.PathLike | None = None,
    log: Callable[[str], None] | None = print,
) -> SACResult:
    """Train SAC online in ``env`` and keep every transition.

    Args:
        env: a single TorchRL environment with a bounded continuous action spec and an
            "observation" entry.
        config: the run's settings (default :class:`SACConfig`, the CODAC PointMass recipe).

    Keyword Args:
        eval_env: environment for the checkpoint evaluations (``config.eval_episodes``).
        checkpoint_dir: where checkpoints ``step_<n>.pt`` go; ``None`` saves none.
        log: progress printer (``None`` silences it); a line every ``config.log_every`` steps
            with steps, recent episode return and updates per second.

    Returns:
        A :class:`SACResult`.
    """
    cfg = config or SACConfig()
    device = torch.device(cfg.device)
    torch.manual_seed(cfg.seed)
    env.set_seed(cfg.seed)
    if eval_env is not None:
        eval_env.set_seed(cfg.seed + 10_000)
    obs_dim = int(env.observation_spec["observation"].shape[-1])
    action_spec = env.action_spec
    low = action_spec.space.low.to(torch.float32)
    high = action_spec.space.high.to(torch.float32)
    act_dim = int(low.numel())

    actor = make_sac_actor(obs_dim, low, high, cfg.hidden_sizes, device=device)
    if cfg.critic == "quantile":
        loss = DistributionalSACLoss(
            actor,
            make_dsac_critic(obs_dim, act_dim, cfg.hidden_sizes, device=device),
            alpha=cfg.alpha,
            num_quantiles=cfg.num_quantiles,
            num_target_quantiles=cfg.num_quantiles,
            gamma=cfg.gamma,
        )
    else:
        critics = [make_sac_critic(obs_dim, act_dim, cfg.hidden_sizes, device=device) for _ in "12"]
        loss = SACLoss(
            actor,
            critics,
            loss_function="l2",
            alpha_init=cfg.alpha if cfg.alpha is not None else cfg.alpha_init,
            fixed_alpha=cfg.alpha is not None,
            action_spec=action_spec,
        )
        loss.make_value_estimator(gamma=cfg.gamma)
    target_update = SoftUpdate(loss, tau=cfg.tau)
    optim_actor = torch.optim.Adam(loss.actor_network_params.values(True, True), lr=cfg.actor_lr)
    optim_critic = torch.optim.Adam(loss.qvalue_network_params.values(True, True), lr=cfg.critic_lr)
    optim_alpha = (
        None if cfg.alpha is not None else torch.optim.Adam([loss.log_alpha], cfg.alpha_lr)
    )

    buffer = TensorDictReplayBuffer(
        storage=LazyTensorStorage(cfg.total_steps, device=device),
        sampler=RandomSampler(),
        batch_size=cfg.batch_size,
    )
    collector = Collector(
        env,
        actor,
        frames_per_batch=cfg.steps_per_epoch,
        total_frames=cfg.total_steps,
        init_random_frames=cfg.random_steps,
        exploration_type=ExplorationType.RANDOM,
        device=device,
        auto_register_policy_transforms=False,
    )
    ckpt_dir = Path(checkpoint_dir) if checkpoint_dir is not None else None
    result = SACResult(replay=None, actor=actor)  # type: ignore[arg-type]
    tracker = _ReturnTracker()
    steps, updates, last_log = 0, 0, 0
    start = time.perf_counter()
    update_time = 0.0

    def checkpoint() -> None:
        if ckpt_dir is None:
            return
        eval_return = None
        if eval_env is not None and cfg.eval_episodes > 0:
            rets = evaluate_policy(
                eval_env, actor, episodes=cfg.eval_episodes, max_steps=cfg.eval_max_steps
            )
            eval_return = sum(rets) / len(rets)
        info = CheckpointInfo(ckpt_dir / f"step_{steps:08d}.pt", steps, eval_return)
        info.train_return = tracker.recent()
        save_sac_checkpoint(
            info.path,
            actor,
            obs_dim=obs_dim,
            action_low=low,
            action_high=high,
            hidden_sizes=cfg.hidden_sizes,
            extra={"step": steps, "eval_return": eval_return, "config": asdict(cfg)},
        )
        result.checkpoints.append(info)
        if log is not None:
            shown = "n/a" if eval_return is None else f"{eval_return:.1f}"
            log(f"[sac] checkpoint step {steps}: eval return {shown} -> {info.path.name}")

    try:
        for batch in collector:
            batch = batch.reshape(-1)
            n = batch.numel()
            tracker.update(batch, steps)
            buffer.extend(batch)
            learning = steps >= cfg.random_steps
            steps += n
            if learning:
                t0 = time.perf_counter()
                for _ in range(int(round(n * cfg.updates_per_step))):
                    sample = buffer.sample().to(device)
                    out = loss(sample)
                    total = out["loss_actor"] + out["loss_qvalue"]
                    if optim_alpha is not None:
                        total = total + out["loss_alpha"]
                        optim_alpha.zero_grad()
                    optim_actor.zero_grad()
                    optim_critic.zero_grad()
                    total.backward()
                    optim_actor.step()
                    optim_critic.step()
                    if optim_alpha is not None:
                        optim_alpha.step()
                    target_update.step()
                    updates += 1
                update_time += time.perf_counter() - t0
                collector.update_policy_weights_()
            if log is not None and cfg.log_every and steps - last_log >= cfg.log_every:
                last_log = steps
                recent = tracker.recent()
                shown = "n/a" if recent is None else f"{recent:.2f}"
                rate = updates / update_time if update_time > 0 else 0.0
                log(
                    f"[sac] step {steps}/{cfg.total_steps} | episodes {len(tracker.returns)} | "
                    f"return (last 10) {shown} | updates/s {rate:.0f}"
                )
            if (
                learning
                and cfg.checkpoint_every
                and steps // cfg.checkpoint_every > (steps - n) // cfg.checkpoint_every
                and steps < cfg.total_steps
            ):
                checkpoint()
    finally:
        collector.shutdown()
    checkpoint()
    result.replay = buffer.storage[: len(buffer)]
    result.episode_returns = tracker.returns
    result.episode_end_steps = tracker.end_steps
    result.updates = updates
    result.wall_time = time.perf_counter() - start
    result.alpha = float(loss.log_alpha.detach().exp())
    return result
