"""The critic loss's conservative term: the gap against a plain loop and closed forms, the
module's term against hand-computed numbers, its gradient routing, and its effect on a critic."""

from __future__ import annotations

import math

import pytest
import torch
from tensordict import TensorDict
from torch import nn
from toy_critics import LinearInAction, as_critic

from torchrl_udac import fast_path
from torchrl_udac.objectives import QuantileCriticLoss, conservative_gap
from torchrl_udac.trainers import UDACStepper, make_udac


def reference_gap(data, sampled, temperature):
    """Plain-Python ``mean_i [T log((1 / M) sum_m exp(z_mi / T)) - d_i]`` for one sample."""
    levels, num = len(data), len(sampled)
    total = 0.0
    for i in range(levels):
        mean_exp = sum(math.exp(sampled[m][i] / temperature) for m in range(num)) / num
        total += temperature * math.log(mean_exp) - data[i]
    return total / levels


@pytest.mark.parametrize("temperature", [0.5, 1.0, 3.0])
def test_gap_matches_a_plain_loop(temperature):
    gen = torch.Generator().manual_seed(0)
    data = torch.randn(4, 2, 6, generator=gen)  # [B, E, N]
    sampled = 2 * torch.randn(5, 4, 2, 6, generator=gen)  # [M, B, E, N]
    gap = conservative_gap(data, sampled, temperature)
    assert gap.shape == (4, 2)
    for b in range(4):
        for k in range(2):
            expected = reference_gap(data[b, k].tolist(), sampled[:, b, k].tolist(), temperature)
            assert gap[b, k].item() == pytest.approx(expected, rel=1e-5, abs=1e-6)


def test_gap_closed_forms_and_bounds():
    data = torch.tensor([[0.3, -1.0]])
    # Every sampled action reads as the data's: no gap, at any temperature.
    same = data.expand(4, 1, 2)
    for temperature in (0.1, 1.0, 10.0):
        torch.testing.assert_close(conservative_gap(data, same, temperature), torch.zeros(1))
    # Two actions at 0 and log(3) (data 0): log((1 + 3) / 2) = log 2 at T = 1.
    two = torch.tensor([[[0.0]], [[math.log(3.0)]]])
    torch.testing.assert_close(
        conservative_gap(torch.zeros(1, 1), two), torch.tensor([math.log(2.0)])
    )
    # Between the mean (Jensen) and the maximum of the sampled actions, minus the data.
    gen = torch.Generator().manual_seed(1)
    sampled = torch.randn(6, 1, 2, generator=gen)
    gap = conservative_gap(data, sampled)
    assert (sampled.mean(0) - data).mean() <= gap <= (sampled.max(0).values - data).mean()
    # A cold soft maximum tends to the maximum.
    torch.testing.assert_close(
        conservative_gap(data, sampled, 1e-3),
        (sampled.max(0).values - data).mean(-1),
        atol=1e-2,
        rtol=0,
    )


def test_gap_gradient_is_softmax_weights_and_minus_one():
    data = torch.tensor([[0.2, 0.4]], requires_grad=True)
    sampled = torch.tensor([[[0.0, 1.0]], [[1.0, 1.0]], [[2.0, -1.0]]], requires_grad=True)
    conservative_gap(data, sampled, 0.5).sum().backward()
    weights = torch.softmax(sampled.detach() / 0.5, dim=0)
    torch.testing.assert_close(sampled.grad, weights / 2)  # mean over the two levels
    torch.testing.assert_close(data.grad, torch.full((1, 2), -0.5))


def test_gap_rejects_bad_input():
    with pytest.raises(ValueError, match="temperature must be positive"):
        conservative_gap(torch.zeros(2, 3), torch.zeros(4, 2, 3), 0.0)
    with pytest.raises(ValueError, match=r"\[M, \.\.\., N\]"):
        conservative_gap(torch.zeros(2, 3), torch.zeros(2, 3))


# ------------------------------------------------------------------------------ the module


def conservative_loss(make_networks, critic=None, **kwargs):
    nets = make_networks()
    kwargs = {"num_quantiles": 4, "num_target_quantiles": 5, **kwargs}
    return QuantileCriticLoss(nets.actor, critic or nets.critic, **kwargs)


def test_term_is_the_weighted_gap_of_each_critic(make_networks, make_batch, monkeypatch):
    """A critic linear in the action: the levels cancel and the gap of critic ``k`` is
    ``T log mean_m exp(a_m . w_k / T) - a . w_k``, summed over the critics."""
    module = LinearInAction()
    loss = conservative_loss(
        make_networks,
        as_critic(module),
        conservative_weight=0.5,
        conservative_temperature=2.0,
        num_conservative_actions=2,
        num_conservative_quantiles=3,
    )
    data = make_batch(6)
    fixed = torch.tensor([[0.5, 0.0], [-0.5, 0.5], [0.0, -1.0], [1.0, 1.0]])  # [2 M, act]
    monkeypatch.setattr(
        loss, "conservative_actions", lambda obs: fixed[:, None].expand(4, *obs.shape[:-1], 2)
    )
    out = loss(data)
    w = module.w.detach()  # [E, act]
    soft = 2.0 * (torch.logsumexp(fixed @ w.T / 2.0, dim=0) - math.log(4))  # [E]
    gap = soft - data["action"] @ w.T  # [B, E]
    torch.testing.assert_close(out["loss_conservative"], 0.5 * gap.sum(-1).mean())
    torch.testing.assert_close(out["conservative_gap"], gap.mean())


def test_term_is_off_by_default_and_leaves_the_td_loss_alone(make_networks, make_batch):
    data = make_batch(8)
    plain = conservative_loss(make_networks)
    assert plain.out_keys == ["loss_qvalue", "quantile_mean", "target_quantile_mean", "td_error"]
    torch.manual_seed(5)
    out = plain(data)
    assert "loss_conservative" not in out.keys()
    weighted = conservative_loss(make_networks, conservative_weight=0.2)
    assert weighted.out_keys[-2:] == ["loss_conservative", "conservative_gap"]
    torch.manual_seed(5)
    out_weighted = weighted(data)
    assert set(weighted.out_keys) == set(out_weighted.keys())
    # The term draws its actions after the TD loss's draws: the TD loss is the same.
    torch.testing.assert_close(out_weighted["loss_qvalue"], out["loss_qvalue"])
    assert out_weighted["loss_conservative"] != 0


def test_actions_are_uniform_then_the_current_policy(make_networks, monkeypatch):
    loss = conservative_loss(
        make_networks, conservative_weight=0.1, num_conservative_actions=3, num_policy_actions=2
    )
    actor = loss.actor_network
    obs = torch.randn(400, 3)
    beta = torch.rand(2, 400, 2) * 2 - 1
    monkeypatch.setattr(actor, "sample_behavior", lambda o, **kw: beta)
    actions = loss.conservative_actions(obs)
    assert actions.shape == (5, 400, 2) and not actions.requires_grad
    uniform, policy = actions[:3], actions[3:]
    low, high = actor.behavior.action_low, actor.behavior.action_high
    assert ((uniform >= low) & (uniform <= high)).all()
    # U(-1, 1): mean 0, standard deviation 1 / sqrt(3), over 1 200 draws per dimension
    torch.testing.assert_close(uniform.mean((0, 1)), torch.zeros(2), atol=0.06, rtol=0)
    torch.testing.assert_close(uniform.std((0, 1)), torch.full((2,), 3**-0.5), atol=0.03, rtol=0)
    with torch.no_grad():
        expected = actor.perturb(obs.expand(2, 400, 3), beta)
    torch.testing.assert_close(policy, expected)
    loss.num_policy_actions = 0
    assert loss.conservative_actions(obs).shape == (3, 400, 2)
    loss.num_conservative_actions, loss.num_policy_actions = 0, 2  # the policy's actions only
    torch.testing.assert_close(loss.conservative_actions(obs), expected)


def test_term_trains_only_the_critic_and_reduces_per_sample(make_networks, make_batch):
    nets = make_networks()
    data = make_batch(8)
    outs = {}
    for reduction in ("none", "mean", "sum"):
        loss = QuantileCriticLoss(
            nets.actor, nets.critic, num_quantiles=4, conservative_weight=0.1, reduction=reduction
        )
        torch.manual_seed(2)
        outs[reduction] = loss(data)
    per_sample = outs["none"]["loss_conservative"]
    assert per_sample.shape == (8,) and per_sample.unique().numel() > 1
    torch.testing.assert_close(per_sample.mean(), outs["mean"]["loss_conservative"])
    torch.testing.assert_close(outs["sum"]["loss_conservative"], 8 * per_sample.mean())
    groups = nets.groups()
    for params in groups.values():
        for p in params:
            p.grad = None
    outs["mean"]["loss_conservative"].backward()
    touched = {
        name
        for name, params in groups.items()
        if any(p.grad is not None and p.grad.abs().sum() > 0 for p in params)
    }
    assert touched == {"critic"}
    for key, value in loss.target_qvalue_network_params.items(True, True):
        assert value.grad is None, key


@pytest.mark.parametrize(
    "kwargs,match",
    [
        ({"conservative_weight": -0.1}, r"conservative_weight must lie in \[0, 1\)"),
        ({"conservative_weight": 1.0}, "grow without bound"),
        ({"num_policy_actions": -1}, "num_policy_actions must be >= 0"),
        ({"num_conservative_actions": 0, "num_policy_actions": 0}, "at least one action"),
        ({"num_conservative_quantiles": 0}, "num_conservative_quantiles"),
        ({"conservative_temperature": 0.0}, "conservative_temperature must be positive"),
    ],
)
def test_bad_conservative_arguments_raise(kwargs, match, make_networks):
    with pytest.raises(ValueError, match=match):
        conservative_loss(make_networks, **kwargs)


# ----------------------------------------------------------------------------- the effect


def one_action_data(n: int = 64) -> TensorDict:
    """One state, one action (0.5, 0.5), reward 1, terminal: every quantile's target is 1."""
    return TensorDict(
        {
            "observation": torch.ones(n, 3),
            "action": torch.full((n, 2), 0.5),
            ("next", "observation"): torch.ones(n, 3),
            ("next", "reward"): torch.ones(n, 1),
            ("next", "done"): torch.ones(n, 1, dtype=torch.bool),
            ("next", "terminated"): torch.ones(n, 1, dtype=torch.bool),
        },
        batch_size=[n],
    )


def critic_means(loss, actions) -> torch.Tensor:
    """The critics' mean quantile (over 64 levels and both critics) at each action."""
    obs = torch.ones(len(actions), 3)
    tau = torch.linspace(0.01, 0.99, 64).expand(len(actions), 64)
    td = TensorDict({"observation": obs, "action": actions, "tau": tau}, [len(actions)])
    with torch.no_grad():
        return loss.qvalue_network(td)["quantiles"].mean((-2, -1))


@pytest.mark.parametrize("weight", [0.0, 0.1])
def test_the_stepper_makes_the_critic_pessimistic_away_from_the_data(weight):
    """Trained through ``UDACStepper`` on a single data action, the conservative critic reads
    actions far from it below it; the critic without the term does not."""
    torch.manual_seed(0)
    # On the straightforward path, whose arithmetic this seed was chosen on: at critic_lr 1e-2
    # the far actions' values run to about -2000 and the data action's value after 150 steps
    # moves with float rounding (0.24 to 1.71 over seeds 0-4 on either path). That the fast
    # path computes the same steps is tests/trainers/test_fast_path.py's check.
    with fast_path.straightforward():
        _, _, loss = make_udac(
            3,
            2,
            hidden=16,
            critic_hidden=16,
            num_steps=2,
            num_classes=None,
            conservative_weight=weight,
        )
        stepper = UDACStepper(loss, critic_lr=1e-2)
        data = one_action_data()
        for _ in range(150):
            out = stepper.step(None, data)
    assert ("loss_conservative" in out.keys()) == (weight > 0)
    far = torch.tensor([[-0.5, -0.5], [-1.0, 1.0], [1.0, -1.0]])
    means = critic_means(loss, torch.cat([torch.tensor([[0.5, 0.5]]), far]))
    assert means[0] == pytest.approx(1.0, abs=0.25)  # the data action's value: its reward
    if weight > 0:
        assert (means[1:] < means[0] - 0.5).all(), means
    else:
        assert (means[1:] - means[0]).abs().max() < 0.5, means


class TabularInLevel(nn.Module):
    """One critic, ``Z(s, a; tau) = theta_a[bin(tau)]`` over ``bins`` equal bins of the levels,
    with one table at the data action and one everywhere else."""

    def __init__(self, data_action, bins: int = 10) -> None:
        super().__init__()
        self.register_buffer("data_action", torch.as_tensor(data_action))
        self.bins = bins
        self.at_data = nn.Parameter(torch.full((bins,), 0.5))
        self.elsewhere = nn.Parameter(torch.full((bins,), 0.5))

    def forward(self, observation, action, tau):
        index = (tau * self.bins).long().clamp(max=self.bins - 1)
        is_data = ((action - self.data_action).abs() < 1e-6).all(-1, keepdim=True)
        return torch.where(is_data, self.at_data[index], self.elsewhere[index]).unsqueeze(-2)


@pytest.mark.parametrize("weight", [0.0, 0.2])
def test_the_term_shifts_the_data_actions_levels_by_its_weight(weight, make_networks):
    """Terminal transitions with rewards ``U(0, 1)`` at one action: the quantile at level ``tau``
    is ``tau``. With TD errors beyond ``kappa``, the conservative critic learns level
    ``tau + weight`` there instead (bins whose shifted level stays below 1)."""
    torch.manual_seed(0)
    data_action = torch.tensor([0.5, 0.5])
    module = TabularInLevel(data_action)
    loss = QuantileCriticLoss(
        make_networks().actor,
        as_critic(module),
        kappa=1e-3,
        conservative_weight=weight,
        num_policy_actions=0,
    )
    optimizer = torch.optim.Adam(module.parameters(), lr=0.01)
    n = 256
    for step in range(600):
        if step == 400:
            optimizer.param_groups[0]["lr"] = 0.002
        data = one_action_data(n)  # its action is data_action
        data["next", "reward"] = torch.rand(n, 1)
        out = loss(data)
        optimizer.zero_grad()
        (out["loss_qvalue"] + out.get("loss_conservative", 0.0)).backward()
        optimizer.step()
    centers = (torch.arange(10) + 0.5) / 10
    held = centers + weight < 0.95
    learned = module.at_data.detach()[held]
    torch.testing.assert_close(learned, centers[held] + weight, atol=0.04, rtol=0)
    if weight > 0:  # the actions away from the data read well below every reward
        assert (module.elsewhere.detach() < -0.5).all()
