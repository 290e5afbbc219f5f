"""UDAC's losses as drop-ins of a plain TorchRL offline training loop.

A ``TensorDictReplayBuffer`` over a ``LazyTensorStorage`` holds random transitions in the shared
key layout; ``SoftUpdate`` moves the targets; one Adam per network (critic, behaviour model,
perturbation network) with the paper's learning rates. The rewards are drawn once from a fixed
distribution per state, so the critic has something to fit and its loss must come down.
"""

from __future__ import annotations

import pytest
import torch
from tensordict import TensorDict
from torchrl.data import LazyTensorStorage, TensorDictReplayBuffer
from torchrl.objectives import SoftUpdate

from torchrl_udac.objectives import (
    DistortedActorLoss,
    GuidedDiffusionBCLoss,
    QuantileCriticLoss,
    UDACLoss,
)

NUM_TRANSITIONS = 1024
BATCH = 64
STEPS = 150
WINDOW = 20


def offline_dataset(n: int, obs_dim: int, act_dim: int, seed: int = 0) -> TensorDict:
    """Transitions whose reward is ``N(mu(s), 0.3^2)`` with a fixed ``mu``, drawn once."""
    gen = torch.Generator().manual_seed(seed)
    obs = torch.rand(n, obs_dim, generator=gen) * 2 - 1
    action = torch.rand(n, act_dim, generator=gen) * 2 - 1
    next_obs = (obs + 0.1 * torch.randn(n, obs_dim, generator=gen)).clamp(-1, 1)
    mean = 2.0 * obs[:, :1] - obs[:, 1:2]
    reward = mean + 0.3 * torch.randn(n, 1, generator=gen)
    terminated = torch.rand(n, 1, generator=gen) < 0.1
    truncated = (torch.rand(n, 1, generator=gen) < 0.05) & ~terminated
    risky = obs[:, :1].abs() < 0.3
    return TensorDict(
        {
            "observation": obs,
            "action": action,
            "episode": torch.arange(n, dtype=torch.int64) // 50,
            "guidance_label": (reward.squeeze(-1) > reward.median()).long(),
            "next": {
                "observation": next_obs,
                "reward": reward,
                "done": terminated | truncated,
                "terminated": terminated,
                "truncated": truncated,
                "risky": risky,
                "penalty": risky & (torch.rand(n, 1, generator=gen) < 0.1),
            },
        },
        batch_size=[n],
    )


def build_losses(kind: str, nets):
    """The loss modules of one training step, and the one that owns the targets."""
    if kind == "udac":
        loss = UDACLoss(
            nets.actor, nets.critic, distortion="cvar", distortion_params={"alpha": 0.1}
        )
        return [loss], loss
    critic_loss = QuantileCriticLoss(nets.actor, nets.critic)
    behavior_loss = GuidedDiffusionBCLoss(nets.behavior)
    actor_loss = DistortedActorLoss(
        nets.actor, nets.critic, distortion="cvar", distortion_params={"alpha": 0.1}
    )
    return [critic_loss, behavior_loss, actor_loss], critic_loss


KINDS = ("udac", "separate")


def train(kind: str, make_networks) -> dict:
    """The loop a TorchRL user writes; returns the loss histories and the target parameters."""
    nets = make_networks(seed=0, hidden=32, num_steps=5, guidance_scale=0.5)
    obs_dim, act_dim = nets.behavior.observation_dim, nets.behavior.action_dim
    buffer = TensorDictReplayBuffer(storage=LazyTensorStorage(NUM_TRANSITIONS), batch_size=BATCH)
    buffer.extend(offline_dataset(NUM_TRANSITIONS, obs_dim, act_dim))
    losses, target_owner = build_losses(kind, nets)
    updater = SoftUpdate(target_owner, tau=0.005)
    optimizers = [
        torch.optim.Adam(nets.critic.parameters(), lr=1e-3),
        torch.optim.Adam(nets.behavior.parameters(), lr=1e-3),
        torch.optim.Adam(nets.actor.perturbation.parameters(), lr=1e-4),
    ]
    initial_target = target_owner.target_qvalue_network_params.detach().clone()

    torch.manual_seed(0)
    history: dict[str, list[float]] = {}
    for _ in range(STEPS):
        batch = buffer.sample()
        out = {}
        for loss in losses:
            out.update(loss(batch).items())
        entries = {k: v for k, v in out.items() if k.startswith("loss_")}
        for name, value in entries.items():
            history.setdefault(name, []).append(value.item())
        for optimizer in optimizers:
            optimizer.zero_grad()
        sum(entries.values()).backward()
        for optimizer in optimizers:
            optimizer.step()
        updater.step()
    return {
        "history": {k: torch.tensor(v) for k, v in history.items()},
        "initial_target": initial_target,
        "target": target_owner.target_qvalue_network_params.detach().clone(),
        "live": target_owner.qvalue_network_params.detach().clone(),
    }


@pytest.fixture(scope="module")
def runs(make_networks):
    return {kind: train(kind, make_networks) for kind in KINDS}


@pytest.mark.parametrize("kind", KINDS)
def test_every_loss_is_finite_at_every_step(kind, runs):
    history = runs[kind]["history"]
    assert set(history) == {"loss_qvalue", "loss_diffusion", "loss_classifier", "loss_actor"}
    for name, values in history.items():
        assert values.shape == (STEPS,), name
        bad = (~torch.isfinite(values)).nonzero().flatten().tolist()
        assert not bad, f"{name} is not finite at steps {bad}"


@pytest.mark.parametrize("kind", KINDS)
def test_critic_loss_decreases(kind, runs):
    critic = runs[kind]["history"]["loss_qvalue"]
    first, last = critic[:WINDOW].mean().item(), critic[-WINDOW:].mean().item()
    assert last < 0.6 * first, f"critic loss went from {first:.4f} to {last:.4f}"


@pytest.mark.parametrize("kind", KINDS)
def test_targets_follow_the_critic_slowly(kind, runs):
    run = runs[kind]
    assert not (run["target"] == run["initial_target"]).all()
    assert not (run["target"] == run["live"]).all()
    # with tau = 0.005 over 150 steps the targets moved less than the critic did
    moved = (run["target"] - run["initial_target"]).abs().sum()
    learned = (run["live"] - run["initial_target"]).abs().sum()
    for key, value in moved.items(True, True):
        assert value < learned[key], key


def test_udac_loss_is_the_three_losses_together(runs):
    """Same networks, data and seed: UDACLoss and its three parts train identically."""
    for name, values in runs["udac"]["history"].items():
        torch.testing.assert_close(values, runs["separate"]["history"][name], msg=name)
