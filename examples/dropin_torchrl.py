"""UDAC's losses inside an otherwise plain TorchRL offline script.

Everything here is standard TorchRL but the networks and the loss: the transitions go into a
``TensorDictReplayBuffer``, each network has its own ``Adam``, ``SoftUpdate`` moves the target
critics and the target perturbation network, and the loop is a plain ``for``. The only pieces
taken from ``torchrl_udac`` are UDAC's networks (``DiffusionBehaviorModel``,
``PerturbationActor``, ``make_quantile_critic``) and its loss, ``UDACLoss``, which returns the
TorchRL-style ``loss_qvalue`` / ``loss_diffusion`` / ``loss_actor`` entries; each entry sends
gradient only to its own network, so one backward pass of their sum serves all three optimisers.
The policy is then rolled out with ``env.rollout`` and summarised with the risk metrics.

The data is the Risky PointMass recipe (built the first time), read into plain tensors with
Minari's episode iterator (TorchRL 0.14's ``MinariExperienceReplay`` fills its storage with
zeros).

    python examples/dropin_torchrl.py
    python examples/dropin_torchrl.py --steps 5000 --distortion wang

Every field of :class:`Config` is a flag.
"""

from __future__ import annotations

from dataclasses import asdict, dataclass
from pathlib import Path

import torch
from torchrl.data import LazyTensorStorage, TensorDictReplayBuffer
from torchrl.envs.utils import ExplorationType, set_exploration_type
from torchrl.objectives import SoftUpdate

from torchrl_udac.data import minari_to_tensordict, resolve_dataset
from torchrl_udac.envs import RISKY_POINTMASS_ID, make_env
from torchrl_udac.evaluation import results_table, risk_metrics
from torchrl_udac.flags import parse_config
from torchrl_udac.modules import (
    DiffusionBehaviorModel,
    NoisePredictor,
    PerturbationActor,
    make_mlp,
    make_quantile_critic,
)
from torchrl_udac.objectives import UDACLoss


@dataclass
class Config:
    """UDAC's loss in a plain TorchRL loop (every field is a command-line flag)."""

    dataset_id: str | None = None  # a stored Minari dataset; default: the shipped PointMass build
    dataset_budget: int | None = None
    dataset_seed: int = 0
    datasets_root: str | None = None
    steps: int = 2000
    batch_size: int = 256
    seed: int = 0
    lam: float = 0.25
    distortion: str = "cvar"  # its parameters are the distortion's defaults (CVaR: alpha 0.1)
    hidden: int = 256  # width of the three hidden layers of every network
    diffusion_steps: int = 5
    num_quantiles: int = 32
    critic_lr: float = 1e-3
    behavior_lr: float = 1e-3
    actor_lr: float = 1e-4
    tau: float = 0.005
    log_interval: int = 100
    eval_episodes: int = 20
    eval_seed: int = 1000
    output_dir: str = "runs/dropin-torchrl"


def main(argv: list[str] | None = None) -> dict:
    cfg = parse_config(Config, argv)
    torch.manual_seed(cfg.seed)

    # ---- data: a standard TorchRL replay buffer over the transitions
    dataset_id = cfg.dataset_id or resolve_dataset(
        "riskypointmass", seed=cfg.dataset_seed, budget=cfg.dataset_budget, root=cfg.datasets_root
    )
    data = minari_to_tensordict(dataset_id, root=cfg.datasets_root)
    buffer = TensorDictReplayBuffer(storage=LazyTensorStorage(len(data)), batch_size=cfg.batch_size)
    buffer.extend(data)
    env = make_env(RISKY_POINTMASS_ID)
    obs_dim = env.observation_spec["observation"].shape[-1]
    act_dim = env.action_spec.shape[-1]
    low, high = env.action_spec.space.low, env.action_spec.space.high

    # ---- UDAC's networks and loss
    sizes = (cfg.hidden,) * 3
    behavior = DiffusionBehaviorModel(
        obs_dim,
        act_dim,
        action_low=low,
        action_high=high,
        num_steps=cfg.diffusion_steps,
        noise_predictor=NoisePredictor(obs_dim, act_dim, hidden_sizes=sizes),
    )
    # pi(s) = clip(beta + lam * a_max * tanh(xi(s, beta))), beta ~ the diffusion model
    actor = PerturbationActor(
        behavior, lam=cfg.lam, perturbation=make_mlp(obs_dim + act_dim, act_dim, sizes)
    )
    # twin IQN critics: (s, a, tau) -> [..., 2, n_tau]
    critic = make_quantile_critic(obs_dim, act_dim, feature_sizes=sizes[:2], head_sizes=sizes[2:])
    loss_module = UDACLoss(
        actor,
        critic,
        distortion=cfg.distortion,
        num_quantiles=cfg.num_quantiles,
        num_target_quantiles=cfg.num_quantiles,
    )

    # ---- standard TorchRL optimisation: Adam per network, SoftUpdate of the targets
    optimizers = {
        "loss_qvalue": torch.optim.Adam(critic.parameters(), lr=cfg.critic_lr),
        "loss_diffusion": torch.optim.Adam(behavior.parameters(), lr=cfg.behavior_lr),
        "loss_actor": torch.optim.Adam(actor.perturbation.parameters(), lr=cfg.actor_lr),
    }
    target_updater = SoftUpdate(loss_module, tau=cfg.tau)
    for step in range(1, cfg.steps + 1):
        losses = loss_module(buffer.sample())
        for optimizer in optimizers.values():
            optimizer.zero_grad()
        sum(losses[key] for key in optimizers).backward()
        for optimizer in optimizers.values():
            optimizer.step()
        target_updater.step()
        if step % cfg.log_interval == 0:
            print(f"step {step}: " + ", ".join(f"{k} {losses[k].item():.4f}" for k in optimizers))

    # ---- evaluation: plain TorchRL rollouts of the deterministic policy
    env.set_seed(cfg.eval_seed)
    returns, lengths, violations = [], [], []
    with set_exploration_type(ExplorationType.DETERMINISTIC), torch.no_grad():
        for _ in range(cfg.eval_episodes):
            rollout = env.rollout(1000, actor, break_when_any_done=True)
            returns.append(rollout["next", "reward"].sum().item())
            lengths.append(rollout.shape[0])
            violations.append(int(rollout["next", "risky"].sum()))
    metrics = risk_metrics(returns, lengths, violations)
    table = results_table({f"UDAC ({cfg.distortion})": [metrics]})
    print(table.to_markdown(), end="")
    out = Path(cfg.output_dir)
    out.mkdir(parents=True, exist_ok=True)
    table.write(out / "results.md")
    return {"config": asdict(cfg), "metrics": metrics, "table": table}


if __name__ == "__main__":
    main()
