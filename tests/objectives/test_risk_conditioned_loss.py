"""A range of risk levels in the actor loss: each sample's critic levels are its own level's,
the critic loss's policy actions take levels too, and settings that cannot train a range are
refused at construction."""

from __future__ import annotations

from statistics import NormalDist

import pytest
import torch
from tensordict import TensorDict
from torch import nn
from toy_critics import as_critic

from torchrl_udac.distortions import make_risk_range
from torchrl_udac.modules import (
    DiffusionBehaviorModel,
    NoisePredictor,
    PerturbationActor,
    make_quantile_critic,
)
from torchrl_udac.objectives import DistortedActorLoss, UDACLoss
from torchrl_udac.trainers import make_udac


class LevelCritic(nn.Module):
    """``Z(s, a; tau) = tau`` (one critic): the distorted value is ``E[g(u)]``."""

    def __init__(self) -> None:
        super().__init__()
        self.unused = nn.Parameter(torch.zeros(1))

    def forward(self, observation, action, tau):
        return tau.unsqueeze(-2) + 0.0 * self.unused


def behavior() -> DiffusionBehaviorModel:
    return DiffusionBehaviorModel(3, 2, noise_predictor=NoisePredictor(3, 2, hidden_sizes=(8,)))


@pytest.mark.parametrize(
    "name, levels, expected",
    [
        ("cvar", [0.1, 0.5, 1.0], lambda a: a / 2),  # E[alpha u]
        ("wang", [-1.5, -0.5, 0.0], lambda e: NormalDist().cdf(e / 2**0.5)),  # E[Phi(X + eta)]
    ],
)
def test_each_sample_reads_the_critic_at_its_own_levels(name, levels, expected, monkeypatch):
    torch.manual_seed(0)
    ends = (0.05, 1.0) if name == "cvar" else (-1.5, 0.0)
    param = "alpha" if name == "cvar" else "eta"
    actor = PerturbationActor(behavior(), risk_range=make_risk_range(name, **{param: ends}))
    loss = DistortedActorLoss(
        actor,
        as_critic(LevelCritic()),
        distortion=name,
        distortion_params={param: ends},
        num_tau_samples=40_000,
        reduction="none",
    )
    fixed = torch.tensor(levels).unsqueeze(-1)
    monkeypatch.setattr(actor, "sample_risk_levels", lambda batch, **kw: fixed)
    out = loss(TensorDict({"observation": torch.zeros(3, 3)}, batch_size=[3]))
    torch.testing.assert_close(
        -out["loss_actor"], torch.tensor([expected(v) for v in levels]), atol=4e-3, rtol=0
    )


def test_the_loss_and_the_actor_must_have_the_same_range():
    critic = make_quantile_critic(3, 2, feature_sizes=(8,), head_sizes=(8,))
    ranged = {"distortion": "cvar", "distortion_params": {"alpha": (0.05, 1.0)}}
    with pytest.raises(ValueError, match="actor was built with risk_range=None"):
        DistortedActorLoss(PerturbationActor(behavior()), critic, **ranged)
    conditioned = PerturbationActor(
        behavior(), risk_range=make_risk_range("cvar", alpha=(0.05, 1.0))
    )
    with pytest.raises(ValueError, match="actor is risk-conditioned"):
        DistortedActorLoss(conditioned, critic, distortion="cvar")
    with pytest.raises(ValueError, match="estimator='weights'"):
        UDACLoss(conditioned, critic, estimator="weights", **ranged)
    with pytest.raises(ValueError, match="estimator='weights'"):
        make_udac(3, 2, hidden=8, estimator="weights", distortion_params={"alpha": [0.05, 1.0]})


def test_udac_loss_trains_a_risk_conditioned_actor():
    torch.manual_seed(0)
    actor, critic, loss = make_udac(
        3, 2, hidden=8, num_steps=2, distortion="wang", distortion_params={"eta": (-1.5, 0.0)},
        conservative_weight=0.1, num_policy_actions=2,
    )  # fmt: skip
    assert actor.risk_range == make_risk_range("wang", eta=(-1.5, 0.0))
    assert loss.actor_objective.risk_range == actor.risk_range
    assert loss.actor_objective.distortion is None
    data = TensorDict(
        {
            "observation": torch.randn(8, 3),
            "action": torch.rand(8, 2) * 2 - 1,
            ("next", "observation"): torch.randn(8, 3),
            ("next", "reward"): torch.randn(8, 1),
            ("next", "done"): torch.zeros(8, 1, dtype=torch.bool),
            ("next", "terminated"): torch.zeros(8, 1, dtype=torch.bool),
        },
        batch_size=[8],
    )
    out = loss(data)
    assert {"loss_actor", "loss_qvalue", "loss_conservative"} <= set(out.keys())
    out["loss_actor"].backward()
    assert all(p.grad is not None for p in actor.perturbation.parameters())
    assert all(p.grad is None for p in critic.parameters())
