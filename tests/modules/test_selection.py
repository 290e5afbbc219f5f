"""Acting with the best of several candidate actions: one candidate is the actor itself, the
chosen action is the candidates' best by the value, a risk-conditioned actor's level reaches
both the candidates and the value, and UDAC's builder and checkpoints carry the choice."""

from __future__ import annotations

import pytest
import torch
from tensordict import TensorDict

from torchrl_udac.distortions import make_risk_range
from torchrl_udac.modules import (
    DiffusionBehaviorModel,
    NoisePredictor,
    PerturbationActor,
    ValueSelectingPolicy,
    at_risk_level,
)
from torchrl_udac.trainers import build_udac, make_udac

CVAR_RANGE = make_risk_range("cvar", alpha=(0.05, 1.0))


def actor(**kwargs) -> PerturbationActor:
    torch.manual_seed(0)
    behavior = DiffusionBehaviorModel(3, 2, noise_predictor=NoisePredictor(3, 2, hidden_sizes=(8,)))
    return PerturbationActor(behavior, lam=0.5, **kwargs)


def observations(n: int = 6) -> TensorDict:
    return TensorDict(
        {"observation": torch.randn(n, 3, generator=torch.Generator().manual_seed(1))}, [n]
    )


def rightmost(observation, action, level):
    return action[..., 0]


def test_one_candidate_acts_exactly_as_the_actor():
    base = actor(sampling="stochastic")
    policy = ValueSelectingPolicy(base, rightmost, 1)
    torch.manual_seed(3)
    selected = policy(observations())
    torch.manual_seed(3)
    own = base(observations())
    torch.testing.assert_close(selected["action"], own["action"], rtol=0, atol=0)
    torch.testing.assert_close(selected["behavior_action"], own["behavior_action"], rtol=0, atol=0)


def test_the_chosen_action_is_the_best_candidate_and_candidate_zero_is_the_actors_own():
    base = actor(sampling="deterministic")
    policy = ValueSelectingPolicy(base, rightmost, 12)
    data = observations()
    torch.manual_seed(5)
    actions, beta, levels = policy.candidates(data.clone())
    assert actions.shape == (6, 12, 2) and beta.shape == (6, 12, 2) and levels is None
    own = base(data.clone())
    torch.testing.assert_close(actions[:, 0], own["action"])  # the deterministic action
    torch.testing.assert_close(beta[:, 0], own["behavior_action"])
    assert not torch.allclose(actions[:, 1], actions[:, 2])  # the others are noisy samples
    torch.manual_seed(5)
    td = policy(data.clone())
    best = actions[..., 0].argmax(-1)
    torch.testing.assert_close(td["action"], actions[torch.arange(6), best])
    torch.testing.assert_close(td["behavior_action"], beta[torch.arange(6), best])
    assert bool((td["action"][:, 0] >= own["action"][:, 0]).all())  # never worse than its own
    assert not torch.allclose(td["action"], own["action"])


def test_a_risk_conditioned_actor_acts_and_is_valued_at_the_level():
    seen = []

    def value(observation, action, level):
        seen.append(level)
        return -action.abs().sum(-1)

    base = actor(risk_range=CVAR_RANGE)
    policy = ValueSelectingPolicy(base, value, 4)
    at = at_risk_level(policy, 0.25)
    assert isinstance(at, ValueSelectingPolicy) and at.level == 0.25 and at.num_candidates == 4
    td = at(observations())
    assert td["action"].shape == (6, 2)
    assert seen[-1].shape == (6, 4, 1) and bool((seen[-1] == 0.25).all())
    policy(observations())  # no level given: the range's default
    assert bool((seen[-1] == CVAR_RANGE.default).all())
    with pytest.raises(ValueError, match="outside the range"):
        policy.at_level(0.01)
    with pytest.raises(ValueError, match="trained at one risk level"):
        ValueSelectingPolicy(actor(), value, 4).at_level(0.1)


@pytest.mark.parametrize("bad", [0, -2, 1.5, True])
def test_a_wrong_number_of_candidates_is_refused(bad):
    with pytest.raises(ValueError, match="num_candidates"):
        ValueSelectingPolicy(actor(), rightmost, bad)
    with pytest.raises(TypeError, match="PerturbationActor"):
        ValueSelectingPolicy(torch.nn.Linear(3, 2), rightmost, 4)


def test_udacs_selection_value_is_the_distorted_value_at_fixed_levels():
    _, _, loss = make_udac(3, 2, hidden=8, num_steps=2, num_tau_samples=4)
    obs, action = torch.randn(5, 3), torch.rand(5, 2) * 2 - 1
    first = loss.actor_objective.selection_value(obs, action)
    torch.testing.assert_close(loss.actor_objective.selection_value(obs, action), first)
    u = (torch.arange(4) + 0.5) / 4
    tau = loss.actor_objective.distortion(u).expand(5, 4)
    expected = loss.actor_objective.critic_quantiles(obs, action, tau).mean(-1)
    torch.testing.assert_close(first, expected)
    assert first.shape == (5,)


def test_build_udac_wraps_the_actor_and_records_the_count():
    plain = build_udac(3, 2, hidden=8, num_steps=2)
    assert plain.policy is plain.loss.actor_network
    chosen = build_udac(3, 2, hidden=8, num_steps=2, action_candidates=5)
    assert isinstance(chosen.policy, ValueSelectingPolicy)
    assert chosen.policy.actor is chosen.loss.actor_network
    assert chosen.policy.num_candidates == 5 and chosen.config["action_candidates"] == 5
    td = chosen.policy(observations())
    assert td["action"].shape == (6, 2)
    assert bool((td["action"].abs() <= 1).all())
