"""Risk changes the decision: on a one-step offline "risky bandit", the neutral actor picks the
high-mean region with a heavy left tail and the CVaR(0.1) actor picks the safe region.

Actions lie in [-1, 1] (uniform in the data). ``a > 0`` pays +1 with probability 0.9 and -5 with
probability 0.1 (mean 0.4, CVaR_0.1 = -5); ``a <= 0`` pays 0.2 + 0.05 N(0, 1) (mean 0.2, CVaR_0.1
about 0.11). Only the distortion passed to the loss differs between the two runs.

One risk-conditioned model, trained once over CVaR levels in [0.05, 1], makes both choices, by
the level it is fixed at. Its bandit has a milder tail, -2 instead of -5: the high-mean region's
CVaR_alpha is then 1 - 0.3 / alpha (alpha >= 0.1), above the safe region's 0.2 from alpha = 0.375,
so that a third of the log-uniformly drawn levels ask for it. With the -5 tail the switch lies at
alpha = 0.75, only a tenth of the levels ask for the high-mean region, with far weaker
gradients than the risk-averse levels', and the same training leaves the model in the safe
region at every level.
"""

from __future__ import annotations

import pytest
import torch
from tensordict import TensorDict
from torch import nn
from torchrl.objectives import SoftUpdate

from torchrl_udac.distortions import CVaR, Neutral, make_risk_range
from torchrl_udac.modules import (
    DiffusionBehaviorModel,
    NoisePredictor,
    PerturbationActor,
    make_mlp,
    make_quantile_critic,
)
from torchrl_udac.objectives import UDACLoss


def bandit_batch(n: int, tail: float = -5.0) -> TensorDict:
    action = torch.rand(n, 1) * 2 - 1
    risky = action > 0
    in_tail = torch.rand(n, 1) < 0.1
    reward = torch.where(risky, torch.where(in_tail, tail, 1.0), 0.2 + 0.05 * torch.randn(n, 1))
    zeros = torch.zeros(n, 1)
    return TensorDict(
        {
            "observation": zeros,
            "action": action,
            ("next", "observation"): zeros,
            ("next", "reward"): reward,
            ("next", "done"): torch.ones(n, 1, dtype=torch.bool),
            ("next", "terminated"): torch.ones(n, 1, dtype=torch.bool),
        },
        batch_size=[n],
    )


def train(
    distortion,
    distortion_params=None,
    seed: int = 0,
    steps: int = 500,
    tail: float = -5.0,
) -> PerturbationActor:
    """The actor of UDAC trained on the bandit whose risky region loses ``tail`` (risk-conditioned
    when ``distortion_params`` holds a range)."""
    torch.manual_seed(seed)
    behavior = DiffusionBehaviorModel(
        1,
        1,
        num_steps=3,
        noise_predictor=NoisePredictor(1, 1, hidden_sizes=(32, 32), activation=nn.ReLU),
    )
    params = distortion_params or {}
    ranged = any(isinstance(v, tuple) for v in params.values())
    risk_range = make_risk_range(distortion, **params) if ranged else None
    actor = PerturbationActor(
        behavior,
        lam=1.0,
        perturbation=make_mlp(2 + ranged, 1, (32, 32), activation=nn.ReLU),
        risk_range=risk_range,
    )
    critic = make_quantile_critic(1, 1, feature_sizes=(32,), head_sizes=(32,), activation=nn.ReLU)
    loss = UDACLoss(
        actor,
        critic,
        distortion=distortion,
        distortion_params=distortion_params,
        num_tau_samples=16,
        num_quantiles=16,
    )
    updater = SoftUpdate(loss, tau=0.005)
    opt_critic = torch.optim.Adam(critic.parameters(), lr=3e-3)
    opt_behavior = torch.optim.Adam(behavior.parameters(), lr=1e-3)
    opt_actor = torch.optim.Adam(actor.perturbation.parameters(), lr=1e-3)
    for step in range(steps):
        out = loss(bandit_batch(256, tail))
        for opt in (opt_critic, opt_behavior, opt_actor):
            opt.zero_grad()
        total = out["loss_qvalue"] + out["loss_diffusion"]
        if step >= 3 * steps // 5:  # let the critic learn the return distribution first
            total = total + out["loss_actor"]
        total.backward()
        for opt in (opt_critic, opt_behavior, opt_actor):
            opt.step()
        updater.step()
    return actor


def train_and_act(distortion, seed: int = 0, steps: int = 500) -> torch.Tensor:
    actor = train(distortion, seed=seed, steps=steps)
    with torch.no_grad():
        obs = torch.zeros(1000, 1)
        return actor.perturb(obs, actor.sample_behavior(obs))


@pytest.mark.parametrize("seed", [0])
def test_distortion_alone_changes_the_chosen_region(seed):
    neutral_actions = train_and_act(Neutral(), seed=seed)
    cvar_actions = train_and_act(CVaR(0.1), seed=seed)
    assert (neutral_actions > 0).float().mean().item() > 0.9
    assert (cvar_actions <= 0).float().mean().item() > 0.9


@pytest.mark.parametrize("seed", [0])
def test_one_risk_conditioned_model_chooses_by_the_level_it_is_fixed_at(seed):
    actor = train("cvar", {"alpha": (0.05, 1.0)}, seed=seed, steps=1000, tail=-2.0)
    data = TensorDict({"observation": torch.zeros(1000, 1)}, batch_size=[1000])
    with torch.no_grad():
        averse = actor.at_level(0.1)(data.clone())["action"]
        neutral = actor.at_level(1.0)(data.clone())["action"]
    assert (averse <= 0).float().mean().item() > 0.9
    assert (neutral > 0).float().mean().item() > 0.9
