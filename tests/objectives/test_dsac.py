"""Distributional SAC: its soft targets and actor objective by hand, where its gradients go, and
the quantiles its critic learns of a known return distribution."""

from __future__ import annotations

import copy
import math

import pytest
import torch
from tensordict import TensorDict
from torch import nn
from torchrl.envs.utils import ExplorationType, set_exploration_type
from torchrl.objectives import SoftUpdate
from toy_critics import as_critic, assert_learns_mixture_quantiles

from torchrl_udac.data import make_dsac_critic, make_sac_actor
from torchrl_udac.objectives import DistributionalSACLoss

ALPHA, GAMMA = 0.2, 0.9


class LevelFree(nn.Module):
    """``Z_k(s, a; tau) = offset_k + a . w_k`` at every level: two critics whose minimum switches
    with ``a``, so targets and the actor's objective are known without the random levels."""

    def __init__(self) -> None:
        super().__init__()
        self.offsets = nn.Parameter(torch.tensor([0.0, 0.1]))
        self.w = nn.Parameter(torch.tensor([[1.0, -2.0], [3.0, 0.5]]))

    def forward(self, observation, action, tau):
        value = (action.unsqueeze(-2) * self.w).sum(-1) + self.offsets  # [..., 2]
        return value.unsqueeze(-1).expand(*value.shape, tau.shape[-1])


def batch(n: int = 4, terminated=None) -> TensorDict:
    terminated = torch.zeros(n, 1, dtype=torch.bool) if terminated is None else terminated
    return TensorDict(
        {
            "observation": torch.rand(n, 3),
            "action": torch.rand(n, 2) * 2 - 1,
            ("next", "observation"): torch.rand(n, 3),
            ("next", "reward"): torch.arange(n, dtype=torch.float32).view(n, 1),
            ("next", "done"): terminated.clone(),
            ("next", "terminated"): terminated,
        },
        batch_size=[n],
    )


def toy_loss(**kwargs) -> DistributionalSACLoss:
    actor = make_sac_actor(3, -torch.ones(2), torch.ones(2), (8,))
    return DistributionalSACLoss(actor, as_critic(LevelFree()), alpha=ALPHA, gamma=GAMMA, **kwargs)


def fixed_sampler(actions: torch.Tensor, log_probs: torch.Tensor):
    def sample(observation):
        return actions, log_probs

    return sample


def test_targets_are_soft_min_over_critics_and_stop_at_termination():
    loss = toy_loss(num_target_quantiles=3)
    actions = torch.tensor([[0.5, 0.0], [0.0, 0.5], [-0.5, 0.5], [0.2, -0.4]])
    log_probs = torch.tensor([1.0, -2.0, 0.5, 0.0])
    loss.sample_action = fixed_sampler(actions, log_probs)
    td = batch(terminated=torch.tensor([[False], [False], [True], [False]]))
    target = loss.target_quantiles(td)
    # min over (a . (1, -2) + 0, a . (3, 0.5) + 0.1) for each row, by hand
    q_min = torch.tensor([min(0.5, 1.6), min(-1.0, 0.35), min(-1.5, -1.15), min(1.0, 0.5)])
    expected = torch.arange(4.0) + GAMMA * torch.tensor([1, 1, 0, 1.0]) * (
        q_min - ALPHA * log_probs
    )
    assert target.shape == (4, 3)
    torch.testing.assert_close(target, expected.view(4, 1).expand(4, 3))


def test_actor_loss_is_alpha_log_pi_minus_the_mean_of_the_critics_minimum():
    loss = toy_loss(num_quantiles=5)
    actions = torch.tensor([[0.5, 0.0], [0.0, 0.5], [-0.5, 0.5], [0.2, -0.4]])
    log_probs = torch.tensor([1.0, -2.0, 0.5, 0.0])
    loss.sample_action = fixed_sampler(actions, log_probs)
    value, meta = loss.actor_loss(batch())
    q_min = torch.tensor([0.5, -1.0, -1.5, 0.5])
    assert value.item() == pytest.approx((ALPHA * log_probs - q_min).mean().item(), abs=1e-6)
    assert meta["entropy"].item() == pytest.approx(-log_probs.mean().item())


def test_actions_are_sampled_even_under_deterministic_exploration():
    torch.manual_seed(0)
    loss = toy_loss()
    obs = torch.rand(64, 3)
    with set_exploration_type(ExplorationType.DETERMINISTIC):
        a1, lp1 = loss.sample_action(obs)
        a2, _ = loss.sample_action(obs)
    assert not torch.allclose(a1, a2)
    assert lp1.shape == (64,) and a1.abs().max() <= 1.0


def test_each_loss_trains_only_its_own_network():
    torch.manual_seed(0)
    actor = make_sac_actor(3, -torch.ones(2), torch.ones(2), (8,))
    loss = DistributionalSACLoss(actor, make_dsac_critic(3, 2, (8, 8)), num_quantiles=4)
    out = loss(batch())
    actor_params = list(loss.actor_network_params.values(True, True))
    critic_params = list(loss.qvalue_network_params.values(True, True))

    def grads(params):
        return [p.grad for p in params]

    out["loss_actor"].backward(retain_graph=True)
    assert all(g is not None and g.abs().sum() > 0 for g in grads(actor_params))
    assert all(g is None or g.abs().sum() == 0 for g in grads(critic_params))
    for p in actor_params:
        p.grad = None
    out["loss_qvalue"].backward()
    assert all(g is None or g.abs().sum() == 0 for g in grads(actor_params))
    assert any(g is not None and g.abs().sum() > 0 for g in grads(critic_params))
    assert out["alpha"].item() == pytest.approx(0.2)


def test_soft_update_moves_only_the_critic_targets():
    torch.manual_seed(0)
    actor = make_sac_actor(3, -torch.ones(2), torch.ones(2), (8,))
    loss = DistributionalSACLoss(actor, make_dsac_critic(3, 2, (8, 8)), num_quantiles=4)
    updater = SoftUpdate(loss, tau=0.5)
    before = loss.target_qvalue_network_params.clone()
    optim = torch.optim.SGD(loss.qvalue_network_params.values(True, True), lr=0.1)
    loss(batch())["loss_qvalue"].backward()
    optim.step()
    updater.step()
    live, target = loss.qvalue_network_params, loss.target_qvalue_network_params
    for key, value in target.items(True, True):
        expected = 0.5 * before.get(key) + 0.5 * live.get(key).data
        torch.testing.assert_close(value.data, expected)


def test_critic_learns_the_quantiles_of_a_known_reward_distribution():
    """One-step episodes (terminated): the target is the reward, drawn from
    0.3 N(-4, 0.5^2) + 0.7 N(2, 0.5^2), whatever the policy and its entropy."""
    torch.manual_seed(0)
    actor = make_sac_actor(1, -torch.ones(1), torch.ones(1), (8,))
    critic = make_dsac_critic(1, 1, (32, 32))
    loss = DistributionalSACLoss(actor, critic, num_quantiles=32, num_target_quantiles=8, kappa=0.1)
    assert_learns_mixture_quantiles(loss, critic)


@pytest.mark.parametrize(
    "kwargs, message",
    [
        ({"alpha": 0.0}, "alpha"),
        ({"alpha": math.inf}, "alpha"),
        ({"num_quantiles": 0}, "num_quantiles"),
        ({"kappa": 0.0}, "kappa"),
        ({"gamma": 1.5}, "gamma"),
        ({"reduction": "avg"}, "reduction must be one of"),
    ],
)
def test_bad_arguments_raise_at_construction(kwargs, message):
    actor = make_sac_actor(3, -torch.ones(2), torch.ones(2), (8,))
    with pytest.raises(ValueError, match=message):
        DistributionalSACLoss(actor, as_critic(LevelFree()), **kwargs)


def test_only_td0_targets():
    loss = toy_loss()
    loss.make_value_estimator(gamma=0.5)
    assert loss.gamma == 0.5
    with pytest.raises(NotImplementedError, match="TD0"):
        from torchrl.objectives.utils import ValueEstimators

        loss.make_value_estimator(ValueEstimators.GAE)


# ------------------------------------------------------------- TorchRL's loss-module conventions


def small_loss(**kwargs) -> DistributionalSACLoss:
    torch.manual_seed(0)
    actor = make_sac_actor(3, -torch.ones(2), torch.ones(2), (8,))
    return DistributionalSACLoss(actor, make_dsac_critic(3, 2, (8, 8)), num_quantiles=4, **kwargs)


def total(out: TensorDict) -> torch.Tensor:
    return out["loss_actor"] + out["loss_qvalue"]


def test_a_deep_copy_trains_its_own_networks():
    loss = small_loss()
    copied = copy.deepcopy(loss)
    params = list(copied.parameters())
    assert len(params) == len(list(loss.parameters()))
    assert not {p.data_ptr() for p in params} & {p.data_ptr() for p in loss.parameters()}
    total(copied(batch(8))).backward()
    assert all(p.grad is not None for p in params)
    before = [p.detach().clone() for p in loss.parameters()]
    torch.optim.SGD(params, lr=0.1).step()
    assert all(torch.equal(p, b) for p, b in zip(loss.parameters(), before))
    assert all(not torch.equal(p, b) for p, b in zip(params, before))


def test_soft_update_built_after_a_forward_pass():
    loss = small_loss()
    total(loss(batch(8))).backward()
    updater = SoftUpdate(loss, tau=0.5)
    with torch.no_grad():
        for p in loss.parameters():
            p.add_(1.0)
    old = loss.target_qvalue_network_params.detach().clone()
    updater.step()
    for key, value in loss.target_qvalue_network_params.items(True, True):
        live = loss.qvalue_network_params[key].detach()
        torch.testing.assert_close(value, 0.5 * (old[key] + live), msg=str(key))


def test_tensordict_free_call_returns_the_out_keys():
    loss = small_loss()
    data = batch(8)
    torch.manual_seed(1)
    expected = loss(data)
    torch.manual_seed(1)
    values = loss(
        observation=data["observation"],
        action=data["action"],
        next_observation=data["next", "observation"],
        next_reward=data["next", "reward"],
        next_done=data["next", "done"],
        next_terminated=data["next", "terminated"],
    )
    assert len(values) == len(loss.out_keys)
    for key, value in zip(loss.out_keys, values, strict=True):
        torch.testing.assert_close(value, expected[key], msg=key)


def test_reduction_none_mask_and_prioritized_samples():
    assert small_loss(reduction=None).reduction == "mean"
    loss = small_loss(reduction="none")
    data = batch(6)
    valid = torch.tensor([True, False, True, True, False, True])
    data["collector", "mask"] = valid
    data["priority_weight"] = torch.tensor([0.5, 1.0, 2.0, 1.0, 1.0, 0.25])
    unweighted = data.exclude("priority_weight", ("collector", "mask"))
    torch.manual_seed(2)
    weighted = loss(data)
    torch.manual_seed(2)
    plain = loss(unweighted)
    for entry in ("loss_actor", "loss_qvalue"):
        expected = torch.where(valid, plain[entry] * data["priority_weight"], 0.0)
        torch.testing.assert_close(weighted[entry], expected)
    assert "td_error" not in unweighted.keys()  # only a prioritized sample receives TD errors
    assert data["td_error"].shape == (6,) and (data["td_error"] > 0).all()
