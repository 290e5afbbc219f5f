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
import time
from collections.abc import Callable
from dataclasses import asdict
from pathlib import Path
from typing import Any

import torch
from tensordict import TensorDictBase
from torchrl.collectors import Collector
from torchrl.data import LazyTensorStorage, TensorDictReplayBuffer
from torchrl.data.replay_buffers.samplers import RandomSampler
from torchrl.envs import EnvBase, ExplorationType, set_exploration_type
from torchrl.objectives import SACLoss, SoftUpdate

from torchrl_udac.data.sac_config import CRITICS, CheckpointInfo, SACConfig, SACResult
from torchrl_udac.data.sac_networks import (
    load_sac_actor,
    make_dsac_critic,
    make_sac_actor,
    make_sac_critic,
    save_sac_checkpoint,
)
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
    actor = make_sac_actor(obs_dim, low, high, cfg.hidden_sizes, device=device)
    loss = _make_sac_loss(cfg, actor, obs_dim, int(low.numel()), action_spec, device)
    step = _SACStep(loss, cfg)
    buffer, collector = _sac_collector(env, actor, cfg, device)
    result = SACResult(replay=None, actor=actor)  # type: ignore[arg-type]
    tracker = _ReturnTracker()
    steps, last_log = 0, 0
    start = time.perf_counter()

    def checkpoint() -> None:
        if checkpoint_dir is None:
            return
        path = Path(checkpoint_dir) / f"step_{steps:08d}.pt"
        info = _sac_checkpoint(path, steps, actor, cfg, eval_env, (obs_dim, low, high), log)
        info.train_return = tracker.recent()
        result.checkpoints.append(info)

    try:
        for batch in collector:
            batch = batch.reshape(-1)
            n = batch.numel()
            tracker.update(batch, steps)
            buffer.extend(batch)
            learning = steps >= cfg.random_steps
            steps += n
            if learning:
                step.run(buffer, int(round(n * cfg.updates_per_step)), device)
                collector.update_policy_weights_()
            if log is not None and cfg.log_every and steps - last_log >= cfg.log_every:
                last_log = steps
                _log_progress(log, steps, cfg.total_steps, tracker, step.rate)
            if learning and _checkpoint_due(cfg, steps, n):
                checkpoint()
    finally:
        collector.shutdown()
    checkpoint()
    return _finished(result, buffer, tracker, step, float(loss.log_alpha.detach().exp()), start)


def _checkpoint_due(cfg: SACConfig, steps: int, n: int) -> bool:
    """Whether the last ``n`` of ``steps`` crossed a multiple of ``cfg.checkpoint_every`` before
    the end of the run (the final checkpoint is written apart)."""
    every = cfg.checkpoint_every
    return bool(every) and steps // every > (steps - n) // every and steps < cfg.total_steps


def _finished(
    result: SACResult,
    buffer: Any,
    tracker: _ReturnTracker,
    step: _SACStep,
    alpha: float,
    start: float,
) -> SACResult:
    """``result`` filled in at the end of the run: the replay, the episodes' returns, the
    updates, the wall time since ``start`` and the final entropy weight."""
    result.replay = buffer.storage[: len(buffer)]
    result.episode_returns = tracker.returns
    result.episode_end_steps = tracker.end_steps
    result.updates = step.updates
    result.wall_time = time.perf_counter() - start
    result.alpha = alpha
    return result


def _make_sac_loss(
    cfg: SACConfig,
    actor: Any,
    obs_dim: int,
    act_dim: int,
    action_spec: Any,
    device: torch.device,
):
    """The SAC loss of ``cfg.critic``: TorchRL's twin-Q ``SACLoss`` or the distributional one."""
    if cfg.critic == "quantile":
        return DistributionalSACLoss(
            actor,
            make_dsac_critic(obs_dim, act_dim, cfg.hidden_sizes, device=device),
            alpha=cfg.alpha,
            num_quantiles=cfg.num_quantiles,
            num_target_quantiles=cfg.num_quantiles,
            gamma=cfg.gamma,
        )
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
    return loss


class _SACStep:
    """SAC's gradient step: one backward of the summed losses, Adam for the actor, the critics
    and (unless fixed) the entropy weight, then the soft target update."""

    def __init__(self, loss: Any, cfg: SACConfig) -> None:
        self.loss = loss
        self.target_update = SoftUpdate(loss, tau=cfg.tau)
        params = loss.actor_network_params.values(True, True)
        self.optim_actor = torch.optim.Adam(params, lr=cfg.actor_lr)
        params = loss.qvalue_network_params.values(True, True)
        self.optim_critic = torch.optim.Adam(params, lr=cfg.critic_lr)
        self.optim_alpha = (
            None if cfg.alpha is not None else torch.optim.Adam([loss.log_alpha], cfg.alpha_lr)
        )
        self.updates = 0
        self.update_time = 0.0

    @property
    def rate(self) -> float:
        """Updates per second so far."""
        return self.updates / self.update_time if self.update_time > 0 else 0.0

    def run(self, buffer: Any, count: int, device: torch.device) -> None:
        """``count`` gradient steps on batches sampled from ``buffer``."""
        t0 = time.perf_counter()
        optim_alpha = self.optim_alpha
        for _ in range(count):
            sample = buffer.sample().to(device)
            out = self.loss(sample)
            total = out["loss_actor"] + out["loss_qvalue"]
            if optim_alpha is not None:
                total = total + out["loss_alpha"]
                optim_alpha.zero_grad()
            self.optim_actor.zero_grad()
            self.optim_critic.zero_grad()
            total.backward()
            self.optim_actor.step()
            self.optim_critic.step()
            if optim_alpha is not None:
                optim_alpha.step()
            self.target_update.step()
            self.updates += 1
        self.update_time += time.perf_counter() - t0


def _sac_collector(env: EnvBase, actor: Any, cfg: SACConfig, device: torch.device):
    """The replay buffer that keeps every transition, and the collector that fills it."""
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
    return buffer, collector


def _sac_checkpoint(
    path: Path,
    steps: int,
    actor: Any,
    cfg: SACConfig,
    eval_env: EnvBase | None,
    shape: tuple[int, torch.Tensor, torch.Tensor],
    log: Callable[[str], None] | None,
) -> CheckpointInfo:
    """Evaluates the actor (when there is an ``eval_env``) and writes its checkpoint."""
    obs_dim, low, high = shape
    eval_return = None
    if eval_env is not None and cfg.eval_episodes > 0:
        rets = evaluate_policy(
            eval_env, actor, episodes=cfg.eval_episodes, max_steps=cfg.eval_max_steps
        )
        eval_return = sum(rets) / len(rets)
    info = CheckpointInfo(path, steps, eval_return)
    save_sac_checkpoint(
        info.path,
        actor,
        obs_dim=obs_dim,
        action_low=low,
        action_high=high,
        hidden_sizes=cfg.hidden_sizes,
        extra={"step": steps, "eval_return": eval_return, "config": asdict(cfg)},
    )
    if log is not None:
        shown = "n/a" if eval_return is None else f"{eval_return:.1f}"
        log(f"[sac] checkpoint step {steps}: eval return {shown} -> {info.path.name}")
    return info


def _log_progress(
    log: Callable[[str], None], steps: int, total: int, tracker: _ReturnTracker, rate: float
) -> None:
    recent = tracker.recent()
    shown = "n/a" if recent is None else f"{recent:.2f}"
    log(
        f"[sac] step {steps}/{total} | episodes {len(tracker.returns)} | "
        f"return (last 10) {shown} | updates/s {rate:.0f}"
    )
