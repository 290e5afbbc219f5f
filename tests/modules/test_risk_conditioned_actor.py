"""The risk-conditioned perturbation actor: the level reaches the perturbation network, a level
is fixed for rollouts and checked against the range, and the actor without a range is UDAC's."""

from __future__ import annotations

import pytest
import torch
from tensordict import TensorDict

from torchrl_udac.distortions import make_risk_range
from torchrl_udac.modules import (
    DiffusionBehaviorModel,
    FixedRiskPolicy,
    NoisePredictor,
    PerturbationActor,
    at_risk_level,
)

CVAR_RANGE = make_risk_range("cvar", alpha=(0.05, 1.0))


def behavior() -> DiffusionBehaviorModel:
    torch.manual_seed(0)
    return DiffusionBehaviorModel(3, 2, noise_predictor=NoisePredictor(3, 2, hidden_sizes=(8,)))


def observations(n: int = 5) -> TensorDict:
    return TensorDict({"observation": torch.randn(n, 3)}, batch_size=[n])


def test_the_level_is_an_input_of_the_perturbation_network():
    actor = PerturbationActor(behavior(), lam=1.0, risk_range=CVAR_RANGE)
    assert actor.perturbation[0].in_features == 3 + 2 + 1
    obs, beta = torch.randn(5, 3), torch.rand(5, 2) * 2 - 1
    low = actor.perturb(obs, beta, torch.full((5, 1), 0.05))
    high = actor.perturb(obs, beta, torch.full((5, 1), 1.0))
    assert not torch.allclose(low, high)
    # per-sample levels: row i acts as at its own level
    mixed = actor.perturb(obs, beta, torch.tensor([[0.05], [1.0], [0.05], [1.0], [0.05]]))
    torch.testing.assert_close(mixed[1], high[1])
    torch.testing.assert_close(mixed[2], low[2])
    with pytest.raises(ValueError, match="needs a level"):
        actor.perturb(obs, beta)


def test_at_level_is_a_policy_at_that_level_sharing_the_networks():
    actor = PerturbationActor(behavior(), risk_range=CVAR_RANGE, sampling="deterministic")
    policy = actor.at_level(0.2)
    assert isinstance(policy, FixedRiskPolicy) and policy.out_keys == ["action", "behavior_action"]
    data = observations()
    td = policy(data.clone())
    expected = actor.perturb(td["observation"], td["behavior_action"], torch.full((5, 1), 0.2))
    torch.testing.assert_close(td["action"], expected)
    assert {id(p) for p in policy.parameters()} == {id(p) for p in actor.parameters()}
    # the actor itself acts at an input's "risk_level", else at the range's default (0.1)
    given = actor(data.clone().set("risk_level", torch.full((5, 1), 0.2)))
    torch.testing.assert_close(given["action"], td["action"])
    default = actor(data.clone())
    torch.testing.assert_close(default["action"], actor.at_level(0.1)(data.clone())["action"])
    assert not torch.allclose(default["action"], td["action"])


@pytest.mark.parametrize("level", [0.01, 1.5])
def test_a_level_outside_the_range_is_refused(level):
    actor = PerturbationActor(behavior(), risk_range=CVAR_RANGE)
    with pytest.raises(ValueError, match=r"outside the range \[0.05, 1.0\]"):
        actor.at_level(level)
    with pytest.raises(ValueError, match="outside the range"):
        at_risk_level(actor, level)


def test_without_a_range_the_actor_takes_no_level():
    actor = PerturbationActor(behavior())
    assert actor.perturbation[0].in_features == 3 + 2 and not actor.risk_conditioned
    assert actor.sample_risk_levels(torch.Size([4])) is None
    with pytest.raises(ValueError, match="trained at one risk level"):
        actor.at_level(0.1)
    with pytest.raises(ValueError, match="takes no risk level"):
        actor.perturb(torch.randn(2, 3), torch.zeros(2, 2), torch.full((2, 1), 0.1))
    with pytest.raises(ValueError, match="risk-conditioned UDAC actor"):
        at_risk_level(torch.nn.Linear(2, 2), 0.1)
    with pytest.raises(TypeError, match="must be a RiskRange"):
        PerturbationActor(behavior(), risk_range=("cvar", 0.05, 1.0))


def test_sampled_levels_lie_in_the_range_one_per_sample():
    actor = PerturbationActor(behavior(), risk_range=CVAR_RANGE)
    levels = actor.sample_risk_levels(torch.Size([7, 3]))
    assert levels.shape == (7, 3, 1)
    assert bool(((levels >= 0.05) & (levels <= 1.0)).all())
