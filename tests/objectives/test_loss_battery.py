"""TorchRL's loss-module checks, applied to UDAC's four losses.

Every loss module (``QuantileCriticLoss``, ``GuidedDiffusionBCLoss``, ``DistortedActorLoss`` and
``UDACLoss``) is checked the way TorchRL checks its own: the input is not mutated, each ``loss_*``
entry sends gradient to its own network only, targets get no gradient and follow ``SoftUpdate``,
keys are renamable, the reductions agree, the state dict round-trips, and the numbers are exact on
tiny constant networks whose losses can be worked out by hand.
"""

from __future__ import annotations

import copy
import math
from dataclasses import fields

import pytest
import torch
from tensordict import TensorDict
from tensordict.utils import unravel_key
from torch import nn
from torchrl.data import LazyTensorStorage, TensorDictReplayBuffer
from torchrl.objectives import HardUpdate, SoftUpdate, ValueEstimators
from toy_critics import LinearInAction, as_critic

from torchrl_udac.objectives import (
    DistortedActorLoss,
    GuidedDiffusionBCLoss,
    QuantileCriticLoss,
    UDACLoss,
)

LOSS_NAMES = ("critic", "diffusion", "actor", "udac")
ENTRIES = {
    "critic": ("loss_qvalue",),
    "diffusion": ("loss_diffusion", "loss_classifier"),
    "actor": ("loss_actor",),
    "udac": ("loss_qvalue", "loss_diffusion", "loss_classifier", "loss_actor"),
}
# The network each entry trains (the perturbation network's loss also trains the noise predictor
# when ``behavior_grad=True``).
OWNER = {
    "loss_qvalue": "critic",
    "loss_diffusion": "noise_predictor",
    "loss_classifier": "classifier",
    "loss_actor": "perturbation",
}
WITH_TARGETS = ("critic", "udac")


def make_loss(name: str, nets, **kwargs):
    """One of the four loss modules on ``nets``, with few quantile levels to stay fast."""
    if name == "critic":
        kwargs = {"num_quantiles": 4, "num_target_quantiles": 5, **kwargs}
        return QuantileCriticLoss(nets.actor, nets.critic, **kwargs)
    if name == "diffusion":
        return GuidedDiffusionBCLoss(nets.behavior, **kwargs)
    if name == "actor":
        kwargs = {"num_tau_samples": 4, **kwargs}
        return DistortedActorLoss(nets.actor, nets.critic, **kwargs)
    if name == "udac":
        kwargs = {"num_quantiles": 4, "num_target_quantiles": 5, "num_tau_samples": 4, **kwargs}
        return UDACLoss(nets.actor, nets.critic, **kwargs)
    raise ValueError(name)


def total_loss(out: TensorDict) -> torch.Tensor:
    return sum(out[k] for k in out.keys() if k.startswith("loss_"))


def next_key(key):
    return ("next", *key) if isinstance(key, tuple) else ("next", key)


# --------------------------------------------------------------------------- constant networks


class ConstantQuantiles(nn.Module):
    """``Z_k(s, a; tau) = c_k`` for every input; records the values, actions and levels of each call.

    The recorded values tell the live call (the critic's own parameters) from the target call
    (the target parameters, set to other constants by the tests).
    """

    def __init__(self, values) -> None:
        super().__init__()
        self.values = nn.Parameter(torch.as_tensor(values, dtype=torch.float32))
        self.calls: list[tuple[torch.Tensor, torch.Tensor, torch.Tensor]] = []

    def forward(self, observation, action, tau):
        self.calls.append((self.values.detach().clone(), action.detach().clone(), tau.clone()))
        return self.values.view(-1, 1).expand(*tau.shape[:-1], -1, tau.shape[-1])


class QuantileIsLevel(nn.Module):
    """``Z_k(s, a; tau) = tau + offset_k``: the quantile function of ``U(offset_k, offset_k + 1)``."""

    def __init__(self, offsets) -> None:
        super().__init__()
        self.offsets = nn.Parameter(torch.as_tensor(offsets, dtype=torch.float32))
        self.calls: list[torch.Tensor] = []

    def forward(self, observation, action, tau):
        self.calls.append(action.detach().clone())
        return tau.unsqueeze(-2) + self.offsets.view(-1, 1)


def hand_huber(delta: torch.Tensor, kappa: float) -> torch.Tensor:
    a = delta.abs()
    return torch.where(a <= kappa, 0.5 * delta**2, kappa * (a - 0.5 * kappa))


def hand_critic_loss(y: torch.Tensor, c: torch.Tensor, tau: torch.Tensor, kappa: float):
    """Per-sample loss, summed over critics, when every target quantile of sample b is ``y[b]`` and
    critic k predicts ``c[k]`` at every level ``tau[b, i]``."""
    delta = y[:, None] - c[None, :]  # [B, E]
    weight = (tau[:, None, :] - (delta < 0).float()[..., None]).abs().mean(-1)  # [B, E]
    return (weight * hand_huber(delta, kappa) / kappa).sum(-1)


# ------------------------------------------------------------------------------- the battery


@pytest.mark.parametrize("name", LOSS_NAMES)
def test_input_not_mutated(name, make_networks, make_batch):
    loss = make_loss(name, make_networks(guidance_scale=1.0))
    data = make_batch(8)
    before = data.clone()
    out = loss(data)
    assert set(data.keys(True, True)) == set(before.keys(True, True))
    assert (data == before).all()
    assert set(ENTRIES[name]) <= set(out.keys())


ROUTES = [
    (name, entry, behavior_grad)
    for name in LOSS_NAMES
    for entry in ENTRIES[name]
    for behavior_grad in ((False, True) if entry == "loss_actor" else (False,))
]


@pytest.mark.parametrize("guidance_scale", [0.0, 1.0])
@pytest.mark.parametrize("name,entry,behavior_grad", ROUTES)
def test_each_entry_trains_only_its_own_network(
    name, entry, behavior_grad, guidance_scale, make_networks, make_batch
):
    nets = make_networks(guidance_scale=guidance_scale)
    kwargs = {"behavior_grad": True} if behavior_grad else {}
    loss = make_loss(name, nets, **kwargs)
    groups = nets.groups()
    owned = {id(p) for params in groups.values() for p in params}
    assert {id(p) for p in loss.parameters()} <= owned, "a loss parameter outside the networks"
    for params in groups.values():
        for p in params:
            p.grad = None
    out = loss(make_batch(16))
    out[entry].backward()
    touched = {
        group
        for group, params in groups.items()
        if any(p.grad is not None and p.grad.abs().sum() > 0 for p in params)
    }
    expected = {OWNER[entry]} | ({"noise_predictor"} if behavior_grad else set())
    assert touched == expected


@pytest.mark.parametrize("name", WITH_TARGETS)
def test_target_parameters_get_no_gradient(name, make_networks, make_batch):
    nets = make_networks(guidance_scale=1.0)
    loss = make_loss(name, nets, behavior_grad=True) if name == "udac" else make_loss(name, nets)
    SoftUpdate(loss, tau=0.1)
    total_loss(loss(make_batch(8))).backward()
    assert any(p.grad is not None for p in nets.critic.parameters())
    for target in (loss.target_qvalue_network_params, loss.target_actor_network_params):
        for key, value in target.items(True, True):
            assert value.grad is None, key
    # targets are buffers of the loss, never parameters an optimizer would step
    target_buffers = {n for n, _ in loss.named_buffers() if "target_" in n}
    assert any("target_qvalue_network_params" in n for n in target_buffers)
    assert not any("target_" in n for n, _ in loss.named_parameters())


@pytest.mark.parametrize("cast", [False, True], ids=["as-built", "cast"])
@pytest.mark.parametrize("name", WITH_TARGETS)
def test_soft_update_moves_targets_and_shares_the_behavior_model(name, cast, make_networks):
    loss = make_loss(name, make_networks())
    if cast:  # a cast (as a move to a GPU) keeps the behaviour model shared
        loss.double()
    tau = 0.25
    updater = SoftUpdate(loss, tau=tau)
    live_q, target_q = loss.qvalue_network_params, loss.target_qvalue_network_params
    live_a, target_a = loss.actor_network_params, loss.target_actor_network_params
    if name == "udac":  # the critic loss inside must use the very targets SoftUpdate moves
        assert loss.critic_loss.target_qvalue_network_params is target_q
        assert loss.critic_loss.target_actor_network_params is target_a
    for live, target in ((live_q, target_q), (live_a["perturbation"], target_a["perturbation"])):
        for key, value in target.items(True, True):
            assert torch.equal(value, live[key]), key
            assert value.data_ptr() != live[key].data_ptr(), f"{key} is not a separate copy"
    with torch.no_grad():
        for p in loss.parameters():
            p.add_(torch.randn_like(p))
    old_q = target_q.detach().clone()
    old_p = target_a["perturbation"].detach().clone()
    updater.step()
    for live, target, old in (
        (live_q, target_q, old_q),
        (live_a["perturbation"], target_a["perturbation"], old_p),
    ):
        for key, value in target.items(True, True):
            expected = old[key] + tau * (live[key].detach() - old[key])
            torch.testing.assert_close(value, expected, msg=f"{key}")
            assert not torch.equal(value, live[key].detach())
    behavior_keys = list(target_a["behavior"].keys(True, True))
    assert any(k[-1] == "weight" for k in behavior_keys)
    for key in behavior_keys:
        target, live = target_a["behavior"][key], live_a["behavior"][key]
        assert torch.equal(target, live), key
        assert target.data_ptr() == live.data_ptr(), f"{key} is not shared with the live model"


FLAT_NAMES = {
    "observation": "obs",
    "action": "act",
    "reward": "rew",
    "done": "finished",
    "terminated": "term",
    "tau": "levels",
    "quantiles": "z",
    "label": "lbl",
    "steps_to_next_obs": "n",
    "priority": "prio",
    "priority_weight": "is_weight",
}
NESTED_NAMES = {
    "observation": ("agent", "obs"),
    "action": ("agent", "act"),
    "reward": ("agent", "rew"),
    "done": ("agent", "done"),
    "terminated": ("agent", "terminated"),
    "tau": ("critic", "levels"),
    "quantiles": ("critic", "z"),
    "label": ("agent", "label"),
    "steps_to_next_obs": ("agent", "steps"),
    "priority": ("replay", "td_error"),
    "priority_weight": ("replay", "weight"),
}


@pytest.mark.parametrize("names", [FLAT_NAMES, NESTED_NAMES], ids=["flat", "nested"])
@pytest.mark.parametrize("name", LOSS_NAMES)
def test_every_key_is_renamable(name, names, make_networks, make_batch):
    nets = make_networks(keys=names, guidance_scale=1.0)
    loss = make_loss(name, nets)
    accepted = {f.name for f in fields(loss._AcceptedKeys)}
    loss.set_keys(**{k: v for k, v in names.items() if k in accepted})
    data = make_batch(8, keys=names)
    for default in ("observation", "action", ("next", "reward"), ("next", "terminated")):
        assert default not in data.keys(True)
    out = loss(data)
    for entry in ENTRIES[name]:
        assert torch.isfinite(out[entry]), entry
    for field in accepted:
        assert getattr(loss.tensor_keys, field) == names[field]
    in_keys = {unravel_key(k) for k in loss.in_keys}
    assert unravel_key(names["observation"]) in in_keys
    if name in WITH_TARGETS:
        assert next_key(names["reward"]) in in_keys
        assert next_key(names["terminated"]) in in_keys
    if name in ("diffusion", "udac"):
        assert unravel_key(names["label"]) in in_keys
    assert set(data.select(*loss.in_keys).keys(True, True)) == in_keys
    if name == "udac":
        for sub in loss.losses:
            for field in {f.name for f in fields(sub._AcceptedKeys)}:
                assert getattr(sub.tensor_keys, field) == names[field]


@pytest.mark.parametrize("name", LOSS_NAMES)
def test_unknown_key_raises(name, make_networks):
    loss = make_loss(name, make_networks())
    with pytest.raises(ValueError, match="not an accepted tensordict key"):
        loss.set_keys(not_a_key="x")


@pytest.mark.parametrize("name", ["critic", "actor", "udac"])
def test_a_critic_reading_other_keys_than_the_loss_gives_it_is_named(
    name, make_networks, make_batch
):
    loss = make_loss(name, make_networks())  # the critic reads "observation"
    loss.set_keys(observation="obs")
    data = make_batch(8, keys={"observation": "obs"})
    with pytest.raises(KeyError, match=r"The quantile critic reads \['observation'\].*set_keys"):
        loss(data)


@pytest.mark.parametrize("name", LOSS_NAMES)
def test_reductions_agree(name, make_networks, make_batch):
    nets = make_networks(guidance_scale=1.0)
    data = make_batch(8)
    outs = {}
    for reduction in ("none", "mean", "sum"):
        loss = make_loss(name, nets, reduction=reduction)
        torch.manual_seed(3)
        outs[reduction] = loss(data)
    for entry in ENTRIES[name]:
        per_sample = outs["none"][entry]
        assert per_sample.shape == (8,), entry
        assert per_sample.unique().numel() > 1, entry
        assert outs["mean"][entry].shape == (), entry
        assert outs["sum"][entry].shape == (), entry
        torch.testing.assert_close(outs["sum"][entry], 8 * outs["mean"][entry])
        torch.testing.assert_close(per_sample.mean(), outs["mean"][entry])


@pytest.mark.parametrize("name", LOSS_NAMES)
def test_state_dict_round_trip(name, make_networks, make_batch):
    data = make_batch(8)
    nets = make_networks(seed=0, guidance_scale=1.0)
    actor_kwargs = {"estimator": "weights", "num_tau_samples": 20}
    loss = make_loss(name, nets, **actor_kwargs) if name == "actor" else make_loss(name, nets)
    updater = SoftUpdate(loss, tau=0.5) if name in WITH_TARGETS else None
    with torch.no_grad():  # live parameters away from the targets, targets half-way after them
        for p in loss.parameters():
            p.add_(0.1 * torch.randn_like(p))
    if updater is not None:
        updater.step()
    fresh_nets = make_networks(seed=1, guidance_scale=1.0)
    fresh = (
        make_loss(name, fresh_nets, **actor_kwargs)
        if name == "actor"
        else make_loss(name, fresh_nets)
    )

    def run(module):
        torch.manual_seed(5)
        return module(data)

    reference = run(loss)
    assert not all(torch.equal(run(fresh)[e], reference[e]) for e in ENTRIES[name])
    fresh.load_state_dict(loss.state_dict())
    loaded = run(fresh)
    for key in reference.keys():
        assert torch.equal(loaded[key], reference[key]), key
    fresh_params = list(fresh.parameters())
    assert {id(p) for p in fresh_params} <= {
        id(p) for params in fresh_nets.groups().values() for p in params
    }
    for p, q in zip(loss.parameters(), fresh_params, strict=True):
        assert torch.equal(p, q)
    if name in WITH_TARGETS:
        assert (fresh.target_qvalue_network_params == loss.target_qvalue_network_params).all()
        target_b = fresh.target_actor_network_params["behavior"]
        live_b = fresh.actor_network_params["behavior"]
        for key, value in target_b.items(True, True):
            assert value.data_ptr() == live_b[key].data_ptr(), key


# ---------------------------------------------------------------- exact numbers: the critic


REWARDS = torch.tensor([0.5, -3.0, 2.0, 1.2, -0.4, 4.0])
LIVE = [0.1, -0.3]
TARGET = [0.7, 0.2]


def constant_critic_batch(make_batch, terminated: torch.Tensor) -> TensorDict:
    data = make_batch(len(REWARDS), terminated=terminated.view(-1, 1))
    data["next", "reward"] = REWARDS.view(-1, 1).clone()
    return data


def constant_critic_loss(make_networks, **kwargs):
    nets = make_networks()
    module = ConstantQuantiles(LIVE)
    loss = QuantileCriticLoss(nets.actor, as_critic(module), **kwargs)
    loss.target_qvalue_network_params["module", "values"].data.copy_(torch.tensor(TARGET))
    return loss, module


def live_levels(module: ConstantQuantiles) -> torch.Tensor:
    """The levels of the one call made with the live constants."""
    live = [tau for values, _, tau in module.calls if torch.equal(values, torch.tensor(LIVE))]
    assert len(live) == 1
    return live[0]


@pytest.mark.parametrize("kappa", [1.0, 2.0])
@pytest.mark.parametrize("terminal", ["all", "none", "mixed"])
def test_critic_loss_of_constant_critics_is_exact(terminal, kappa, make_networks, make_batch):
    terminated = {
        "all": torch.ones(6, dtype=torch.bool),
        "none": torch.zeros(6, dtype=torch.bool),
        "mixed": torch.tensor([True, False, True, False, False, True]),
    }[terminal]
    gamma = 0.9
    loss, module = constant_critic_loss(
        make_networks,
        num_quantiles=7,
        num_target_quantiles=3,
        gamma=gamma,
        kappa=kappa,
        reduction="none",
    )
    data = constant_critic_batch(make_batch, terminated)
    out = loss(data)
    y = REWARDS + gamma * (~terminated).float() * min(TARGET)
    expected = hand_critic_loss(y, torch.tensor(LIVE), live_levels(module), kappa)
    torch.testing.assert_close(out["loss_qvalue"], expected)


def test_critic_loss_with_many_levels_is_half_the_huber_loss(make_networks, make_batch):
    # terminated: the target is r; sum_k mean_i |tau_i - 1{r < c_k}| H(r - c_k) ~ sum_k H / 2
    loss, _ = constant_critic_loss(
        make_networks, num_quantiles=20000, num_target_quantiles=2, reduction="none"
    )
    torch.manual_seed(0)
    out = loss(constant_critic_batch(make_batch, torch.ones(6, dtype=torch.bool)))
    delta = REWARDS[:, None] - torch.tensor(LIVE)[None, :]
    expected = (hand_huber(delta, 1.0) / 2).sum(-1)
    torch.testing.assert_close(out["loss_qvalue"], expected, rtol=0.01, atol=0.0)


@pytest.mark.parametrize("gamma_from", ["constructor", "value_estimator"])
@pytest.mark.parametrize("flag", ["terminated", "done"])
def test_target_quantiles_are_exact(flag, gamma_from, make_networks, make_batch):
    terminated = torch.tensor([True, False, True, False, False, True])
    if gamma_from == "constructor":
        loss, _ = constant_critic_loss(make_networks, num_target_quantiles=4, gamma=0.8)
    else:
        loss, _ = constant_critic_loss(make_networks, num_target_quantiles=4, gamma=0.3)
        loss.make_value_estimator(ValueEstimators.TD0, gamma=0.8)
    data = constant_critic_batch(make_batch, terminated)
    # truncated rows are done but not terminated: they must still bootstrap
    data["next", "done"] = terminated.view(-1, 1) | torch.tensor([0, 1, 0, 1, 0, 0]).bool()[:, None]
    if flag == "done":  # without a termination flag, done stops bootstrapping (renamed here)
        del data["next", "terminated"]
        data["next", "finished"] = terminated.view(-1, 1).clone()
        del data["next", "done"]
        loss.set_keys(done="finished")
    target = loss.target_quantiles(data)
    expected = (REWARDS + 0.8 * (~terminated).float() * min(TARGET)).view(-1, 1).expand(6, 4)
    torch.testing.assert_close(target, expected)


@pytest.mark.parametrize("key", ["steps_to_next_obs", ("agent", "steps")])
def test_multi_step_targets_discount_by_gamma_to_the_steps(key, make_networks, make_batch):
    terminated = torch.tensor([True, False, True, False, False, True])
    steps = torch.tensor([1, 2, 3, 1, 5, 2])
    loss, _ = constant_critic_loss(make_networks, num_target_quantiles=4, gamma=0.8)
    if key != "steps_to_next_obs":
        loss.set_keys(steps_to_next_obs=key)
    data = constant_critic_batch(make_batch, terminated)
    data[key] = steps.view(-1, 1)
    target = loss.target_quantiles(data)
    discount = torch.tensor([0.8, 0.64, 0.512, 0.8, 0.32768, 0.64])
    expected = (REWARDS + discount * (~terminated).float() * min(TARGET)).view(-1, 1).expand(6, 4)
    torch.testing.assert_close(target, expected)


def test_value_estimator_other_than_td0_is_refused(make_networks):
    loss = make_loss("critic", make_networks())
    with pytest.raises(NotImplementedError, match="TD0"):
        loss.make_value_estimator(ValueEstimators.TDLambda)


# ----------------------------------------------------------------- exact numbers: the actor


def _cpw_mean(eta: float) -> float:
    u = (torch.arange(200000, dtype=torch.float64) + 0.5) / 200000
    return float((u**eta / (u**eta + (1 - u) ** eta) ** (1 / eta)).mean())


# E[g(U)] for U ~ U(0, 1): the distorted expectation of Z(tau) = tau
DISTORTED_MEANS = [
    ("neutral", {}, 0.5),
    ("cvar", {"alpha": 0.1}, 0.05),
    ("cvar", {"alpha": 0.5}, 0.25),
    # Phi(U' + eta) with U' ~ N(0, 1): P(X - U' <= eta) = Phi(eta / sqrt 2)
    ("wang", {"eta": -0.75}, 0.5 * (1 + math.erf(-0.75 / 2))),
    # 1 - (1 - U)^(1/k), k = 1 + |eta| = 3: 1 - k / (k + 1)
    ("pow", {"eta": -2.0}, 0.25),
    ("cpw", {"eta": 0.71}, _cpw_mean(0.71)),
]


def level_actor_loss(make_networks, offsets, **kwargs):
    nets = make_networks()
    module = QuantileIsLevel(offsets)
    return DistortedActorLoss(nets.actor, as_critic(module), **kwargs), module


@pytest.mark.parametrize(
    "distortion,params,mean",
    DISTORTED_MEANS,
    ids=[f"{d}{list(p.values())}" for d, p, _ in DISTORTED_MEANS],
)
def test_actor_loss_sample_estimator_is_minus_the_distorted_mean(
    distortion, params, mean, make_networks
):
    loss, _ = level_actor_loss(
        make_networks,
        [0.0, 1.0],
        distortion=distortion,
        distortion_params=params,
        num_tau_samples=20000,
    )
    torch.manual_seed(0)
    out = loss(TensorDict({"observation": torch.randn(16, 3)}, batch_size=[16]))
    assert out["loss_actor"].item() == pytest.approx(-mean, rel=0.01)
    assert out["distorted_value"].item() == pytest.approx(mean, rel=0.01)


def _wang_grid_sum(eta: float, n: int) -> float:
    tau = (torch.arange(n, dtype=torch.float64) + 0.5) / n
    z = torch.special.ndtri(tau)
    weight = torch.exp(-0.5 * (z - eta) ** 2) / torch.exp(-0.5 * z**2)
    return float((weight * tau).sum() / weight.sum())


@pytest.mark.parametrize(
    "distortion,params,n,grid_sum",
    [
        ("neutral", {}, 4, 0.5),
        ("cvar", {"alpha": 0.5}, 4, 0.25),  # levels .125, .375 weigh 1/2 each
        ("cvar", {"alpha": 0.1}, 20, 0.05),  # levels .025, .075 weigh 1/2 each
        ("wang", {"eta": -0.75}, 8, _wang_grid_sum(-0.75, 8)),
    ],
)
def test_actor_loss_weights_estimator_is_the_weighted_grid_sum(
    distortion, params, n, grid_sum, make_networks
):
    loss, _ = level_actor_loss(
        make_networks,
        [0.0, 1.0],
        distortion=distortion,
        distortion_params=params,
        num_tau_samples=n,
        estimator="weights",
        reduction="none",
    )
    out = loss(TensorDict({"observation": torch.randn(5, 3)}, batch_size=[5]))
    torch.testing.assert_close(out["loss_actor"], torch.full((5,), -grid_sum))


@pytest.mark.parametrize("critic_reduction,value", [("min", 0.5), ("first", 1.5)])
def test_actor_loss_critic_reduction(critic_reduction, value, make_networks):
    loss, _ = level_actor_loss(
        make_networks,
        [1.0, 0.0],
        distortion="neutral",
        num_tau_samples=4,
        estimator="weights",
        critic_reduction=critic_reduction,
    )
    out = loss(TensorDict({"observation": torch.randn(5, 3)}, batch_size=[5]))
    torch.testing.assert_close(out["loss_actor"], torch.tensor(-value))


@pytest.mark.parametrize("critic_reduction", ["min", "first"])
def test_distorted_objective_and_its_action_gradient(critic_reduction, make_networks):
    nets = make_networks()
    module = LinearInAction()
    loss = DistortedActorLoss(
        nets.actor,
        as_critic(module),
        distortion="cvar",
        distortion_params={"alpha": 0.5},
        num_tau_samples=4,
        estimator="weights",  # levels 0.125 and 0.375, half each: mean level 0.25
        critic_reduction=critic_reduction,
    )
    action = torch.tensor([[0.2, 0.0], [-0.2, 0.0]], requires_grad=True)
    value = loss.distorted_objective(torch.randn(2, 3), action)
    # Critic 0 gives 0.25 + a . (1, -2); critic 1 gives 0.35 + a . (3, 0.5).
    first = 0.25 + action.detach() @ torch.tensor([1.0, -2.0])
    second = 0.35 + action.detach() @ torch.tensor([3.0, 0.5])
    expected = torch.minimum(first, second) if critic_reduction == "min" else first
    torch.testing.assert_close(value.detach(), expected)
    (grad,) = torch.autograd.grad(value.sum(), action)
    # For "min", the first state reads critic 0 (0.45 < 0.95), the second critic 1 (-0.25 < 0.05).
    slopes = [[1.0, -2.0], [3.0, 0.5]] if critic_reduction == "min" else [[1.0, -2.0]] * 2
    torch.testing.assert_close(grad, torch.tensor(slopes))
    assert all(p.grad is None for p in module.parameters())  # the critic is read, not trained


def constant_preactivation(actor, values):
    """Makes the perturbation network output ``values`` at every input."""
    last = actor.perturbation[-1]
    with torch.no_grad():
        last.weight.zero_()
        last.bias.copy_(torch.tensor(values))
    return last


def test_perturbation_penalty_adds_the_mean_squared_preactivation(make_networks):
    nets = make_networks()
    constant_preactivation(nets.actor, [0.5, -2.0])
    kwargs = {"distortion": "neutral", "num_tau_samples": 4, "estimator": "weights"}
    module = QuantileIsLevel([0.0, 0.0])
    plain = DistortedActorLoss(nets.actor, as_critic(module), **kwargs)
    penalised = DistortedActorLoss(
        nets.actor, as_critic(module), perturbation_penalty=0.3, **kwargs
    )
    data = TensorDict({"observation": torch.randn(5, 3)}, batch_size=[5])
    out, out_penalised = plain(data), penalised(data)
    # The critic's quantile is its level: the neutral grid's mean level is 0.5 at any action.
    torch.testing.assert_close(out["loss_actor"], torch.tensor(-0.5))
    # 0.3 * mean(0.5^2, 2^2) = 0.3 * 2.125
    torch.testing.assert_close(out_penalised["loss_actor"], torch.tensor(-0.5 + 0.3 * 2.125))
    for o in (out, out_penalised):
        torch.testing.assert_close(o["perturbation_preactivation"], torch.tensor(1.25))


@pytest.mark.parametrize("penalty", [0.0, 0.05])
def test_perturbation_penalty_keeps_a_gradient_past_the_tanh_knee(penalty, make_networks):
    """At ``xi = (8, -8)`` the objective's gradient reaches ``xi`` scaled by
    ``1 - tanh(8)^2 = 4.5e-7``; the penalty's own gradient ``c * xi`` pulls it back."""
    nets = make_networks()
    last = constant_preactivation(nets.actor, [8.0, -8.0])
    loss = DistortedActorLoss(
        nets.actor,
        as_critic(LinearInAction()),
        distortion="neutral",
        num_tau_samples=4,
        estimator="weights",
        perturbation_penalty=penalty,
    )
    loss(TensorDict({"observation": torch.randn(64, 3)}, batch_size=[64]))["loss_actor"].backward()
    # d/d xi_k of c * (xi_1^2 + xi_2^2) / 2 is c * xi_k; the objective adds at most
    # |w| * lambda a_max * (1 - tanh(8)^2) = 3 * 0.5 * 4.5e-7.
    torch.testing.assert_close(
        last.bias.grad, torch.tensor([8.0, -8.0]) * penalty, atol=1e-6, rtol=0.0
    )


def test_losses_sample_behavior_stochastically(make_networks, make_batch):
    """Losses run under deterministic exploration; their behaviour samples must still vary."""
    critic_loss, critic_module = constant_critic_loss(make_networks, num_target_quantiles=2)
    data = make_batch(6)
    data["next", "observation"] = torch.zeros(6, 3)
    critic_loss(data)
    target_calls = [a for v, a, _ in critic_module.calls if torch.equal(v, torch.tensor(TARGET))]
    assert len(target_calls) == 1
    assert target_calls[0].unique(dim=0).shape[0] > 1

    nets = make_networks()

    actor_module = QuantileIsLevel([0.0, 0.0])
    actor_loss = DistortedActorLoss(nets.actor, as_critic(actor_module))
    actor_loss(TensorDict({"observation": torch.zeros(6, 3)}, batch_size=[6]))
    assert actor_module.calls[-1].unique(dim=0).shape[0] > 1


# ------------------------------------------------------- exact numbers: diffusion, classifier


def test_diffusion_loss_of_a_zero_noise_predictor_is_the_noise_energy(make_networks):
    # eps_hat = 0: the loss is E[eps^2] = 1 per action dimension (1/3 if it regressed on the
    # uniform actions instead of the noise, 2 if it summed over the two dimensions)
    nets = make_networks(classifier=False)
    last = nets.behavior.noise_predictor.net[-1]
    with torch.no_grad():
        last.weight.zero_()
        last.bias.zero_()
    loss = GuidedDiffusionBCLoss(nets.behavior)
    torch.manual_seed(0)
    data = TensorDict(
        {"observation": torch.randn(20000, 3), "action": torch.rand(20000, 2) * 2 - 1},
        batch_size=[20000],
    )
    out = loss(data)
    assert out["loss_diffusion"].item() == pytest.approx(1.0, abs=0.03)
    assert "loss_classifier" not in out.keys()


def test_classifier_loss_of_constant_logits_is_log_num_classes(make_networks, make_batch):
    nets = make_networks()
    last = nets.classifier.net[-1]
    with torch.no_grad():
        last.weight.zero_()
        last.bias.zero_()
    loss = GuidedDiffusionBCLoss(nets.behavior, reduction="none")
    data = make_batch(12)
    out = loss(data)
    torch.testing.assert_close(out["loss_classifier"], torch.full((12,), math.log(2.0)))
    # argmax of equal logits is class 0
    expected_accuracy = (data["guidance_label"] == 0).float().mean()
    torch.testing.assert_close(out["classifier_accuracy"], expected_accuracy)


# ------------------------------------------------------------------------------- bad input


@pytest.mark.parametrize("name", WITH_TARGETS)
def test_missing_reward_raises_key_error_naming_it(name, make_networks, make_batch):
    loss = make_loss(name, make_networks())
    data = make_batch(4)
    del data["next", "reward"]
    with pytest.raises(KeyError, match=r"\('next', 'reward'\)"):
        loss(data)


@pytest.mark.parametrize("name", LOSS_NAMES)
def test_missing_observation_raises_key_error_naming_it(name, make_networks, make_batch):
    loss = make_loss(name, make_networks())
    data = make_batch(4)
    del data["observation"]
    with pytest.raises(KeyError, match="observation"):
        loss(data)


@pytest.mark.parametrize("label", [2, -1])
@pytest.mark.parametrize("name", ["diffusion", "udac"])
def test_guidance_label_out_of_range_raises(name, label, make_networks, make_batch):
    loss = make_loss(name, make_networks())
    data = make_batch(4)
    data["guidance_label"][1] = label
    with pytest.raises(ValueError, match=r"Guidance labels must lie in \[0, 1\]"):
        loss(data)


@pytest.mark.parametrize(
    "name,kwargs,match",
    [
        ("critic", {"num_quantiles": 0}, "at least 1"),
        ("critic", {"kappa": 0.0}, "kappa"),
        ("critic", {"gamma": 1.5}, "gamma"),
        ("actor", {"estimator": "grid"}, "estimator"),
        ("actor", {"critic_reduction": "mean"}, "critic_reduction"),
        ("actor", {"num_tau_samples": 0}, "num_tau_samples"),
        ("actor", {"perturbation_penalty": -0.1}, "perturbation_penalty"),
        ("actor", {"distortion": "var"}, "Unknown distortion"),
        ("udac", {"estimator": "grid"}, "estimator"),
    ],
)
def test_bad_constructor_arguments_raise(name, kwargs, match, make_networks):
    with pytest.raises(ValueError, match=match):
        make_loss(name, make_networks(), **kwargs)


# ------------------------------------------------------------- TorchRL's loss-module conventions


def prioritized_sampler_or_skip():
    """TorchRL's ``PrioritizedSampler`` (a C++ extension; some TorchRL builds lack it)."""
    from torchrl.data.replay_buffers.samplers import PrioritizedSampler

    try:
        return PrioritizedSampler(32, alpha=0.7, beta=0.5)
    except RuntimeError as err:
        pytest.skip(f"TorchRL's prioritized sampler is unavailable here: {err}")


def tensordict_free_kwargs(loss, data: TensorDict) -> dict:
    """The loss's in_keys as keyword arguments, nested keys joined by ``_`` (TorchRL's names)."""
    return {
        "_".join(key) if isinstance(key, tuple) else key: data.get(key)
        for key in (unravel_key(k) for k in loss.in_keys)
    }


@pytest.mark.parametrize("name", LOSS_NAMES)
def test_a_deep_copy_trains_its_own_networks(name, make_networks, make_batch):
    loss = make_loss(name, make_networks(guidance_scale=1.0))
    data = make_batch(16)
    copied = copy.deepcopy(loss)
    originals = list(loss.parameters())
    params = list(copied.parameters())
    # one tensor per parameter (the losses of UDACLoss still share them), none the original's
    assert len(params) == len(originals)
    assert not {p.data_ptr() for p in params} & {p.data_ptr() for p in originals}
    total_loss(loss(data)).backward()
    total_loss(copied(data)).backward()
    trained = [p.grad is not None and p.grad.abs().sum() > 0 for p in params]
    assert trained == [p.grad is not None and p.grad.abs().sum() > 0 for p in originals]
    assert any(trained)
    before = [p.detach().clone() for p in originals]
    torch.optim.SGD(params, lr=0.1).step()
    assert all(torch.equal(p, b) for p, b in zip(originals, before))  # the original is untouched
    for p, q, was_trained in zip(params, originals, trained):
        assert torch.equal(p, q) != was_trained  # the copy's trained parameters moved
    torch.manual_seed(0)
    moved = total_loss(copied(data))
    torch.manual_seed(0)
    assert not torch.equal(moved, total_loss(loss(data)))  # and its forward reads them
    if name in WITH_TARGETS:
        target, live = copied.target_actor_network_params, copied.actor_network_params
        for key, value in target["behavior"].items(True, True):
            assert value.data_ptr() == live["behavior"][key].data_ptr(), key


@pytest.mark.parametrize("updater", ["soft", "hard"])
@pytest.mark.parametrize("name", WITH_TARGETS)
def test_target_updater_built_after_a_forward_pass(name, updater, make_networks, make_batch):
    loss = make_loss(name, make_networks())
    total_loss(loss(make_batch(8))).backward()
    targets = (loss.target_qvalue_network_params, loss.target_actor_network_params)
    for target in targets:  # the forward pass leaves the targets buffers, out of any graph
        for key, value in target.items(True, True):
            assert not isinstance(value, nn.Parameter), key
            assert not value.requires_grad, key
    if updater == "soft":
        target_updater = SoftUpdate(loss, tau=0.5)
    else:
        target_updater = HardUpdate(loss, value_network_update_interval=1)
    with torch.no_grad():
        for p in loss.parameters():
            p.add_(1.0)
    old = loss.target_qvalue_network_params.detach().clone()
    target_updater.step()
    if updater == "hard":  # HardUpdate copies on its interval-th step after the first
        target_updater.step()
    fraction = 0.5 if updater == "soft" else 1.0
    for key, value in loss.target_qvalue_network_params.items(True, True):
        live = loss.qvalue_network_params[key].detach()
        torch.testing.assert_close(value, old[key] + fraction * (live - old[key]), msg=str(key))


@pytest.mark.parametrize("name", LOSS_NAMES)
def test_reset_parameters_recursive_reinitialises_every_network(name, make_networks):
    nets = make_networks(guidance_scale=1.0)  # with a guidance classifier
    loss = make_loss(name, nets)
    params = list(loss.parameters())
    before = [p.detach().clone() for p in params]
    loss.reset_parameters_recursive()
    for p, b in zip(params, before, strict=True):
        assert not torch.equal(p, b)
    if name in WITH_TARGETS:  # the targets start again from the live networks
        assert (loss.target_qvalue_network_params == loss.qvalue_network_params.data).all()
        target, live = loss.target_actor_network_params, loss.actor_network_params
        assert (target["perturbation"] == live["perturbation"].data).all()
        for key, value in target["behavior"].items(True, True):
            assert value.data_ptr() == live["behavior"][key].data_ptr(), key


@pytest.mark.parametrize("name", LOSS_NAMES)
def test_value_estimator_is_td0_where_the_loss_has_targets(name, make_networks):
    loss = make_loss(name, make_networks())
    if name in WITH_TARGETS:
        assert loss.make_value_estimator(ValueEstimators.TD0, gamma=0.5) is loss
        assert loss.value_type == ValueEstimators.TD0
        critic = loss.critic_loss if name == "udac" else loss
        assert critic.gamma == 0.5
        for other in (ValueEstimators.TD1, ValueEstimators.TDLambda, ValueEstimators.GAE):
            with pytest.raises(NotImplementedError, match="TD0"):
                loss.make_value_estimator(other)
    else:
        with pytest.raises(NotImplementedError, match="reads no value estimate"):
            loss.make_value_estimator(ValueEstimators.TD0)


@pytest.mark.parametrize("name", LOSS_NAMES)
def test_tensordict_free_call_returns_the_out_keys(name, make_networks, make_batch):
    loss = make_loss(name, make_networks())
    data = make_batch(8)
    torch.manual_seed(4)
    expected = loss(data)
    torch.manual_seed(4)
    values = loss(**tensordict_free_kwargs(loss, data))
    assert isinstance(values, tuple) and len(values) == len(loss.out_keys)
    for key, value in zip(loss.out_keys, values, strict=True):
        torch.testing.assert_close(value, expected[key], msg=str(key))


@pytest.mark.parametrize("name", LOSS_NAMES)
def test_select_out_keys_trims_the_output(name, make_networks, make_batch):
    loss = make_loss(name, make_networks())
    full = list(loss.out_keys)
    chosen = [full[0], full[-1]]
    assert loss.select_out_keys(*chosen) is loss
    assert loss.out_keys == chosen
    assert sorted(loss(make_batch(8)).keys()) == sorted(chosen)
    loss.reset_out_keys()
    assert loss.out_keys == full
    assert set(loss(make_batch(8)).keys()) == set(full)


@pytest.mark.parametrize("name", LOSS_NAMES)
def test_reduction_none_is_torchrls_default(name, make_networks, make_batch):
    nets = make_networks(guidance_scale=1.0)
    data = make_batch(8)
    default, mean = make_loss(name, nets, reduction=None), make_loss(name, nets, reduction="mean")
    assert default.reduction == "mean"
    torch.manual_seed(2)
    out = default(data)
    torch.manual_seed(2)
    reference = mean(data)
    for entry in ENTRIES[name]:
        assert out[entry].shape == ()
        torch.testing.assert_close(out[entry], reference[entry])


@pytest.mark.parametrize("mask_shape", ["[B]", "[B, 1]"])
@pytest.mark.parametrize("name", LOSS_NAMES)
def test_collector_mask_excludes_invalid_transitions(name, mask_shape, make_networks, make_batch):
    nets = make_networks(guidance_scale=1.0)
    data = make_batch(8)
    valid = torch.tensor([True, False, True, True, False, True, False, True])
    data["collector", "mask"] = valid if mask_shape == "[B]" else valid.view(-1, 1)
    outs = {}
    for reduction in ("none", "mean", "sum"):
        torch.manual_seed(3)
        outs[reduction] = make_loss(name, nets, reduction=reduction)(data)
    for entry in ENTRIES[name]:
        per_sample = outs["none"][entry]
        assert per_sample.shape == (8,), entry
        assert (per_sample[~valid] == 0).all(), entry
        assert (per_sample[valid] != 0).all(), entry
        torch.testing.assert_close(outs["mean"][entry], per_sample[valid].mean())
        torch.testing.assert_close(outs["sum"][entry], per_sample[valid].sum())


@pytest.mark.parametrize("name", LOSS_NAMES)
def test_priority_weights_of_a_prioritized_sample_weight_the_losses(
    name, make_networks, make_batch
):
    nets = make_networks(guidance_scale=1.0)
    data = make_batch(8)
    weights = torch.tensor([0.5, 1.0, 0.25, 2.0, 1.0, 0.1, 0.75, 1.5])
    weighted = data.clone()
    weighted["priority_weight"] = weights
    outs = {}
    for reduction in ("none", "mean"):
        for key, batch in (("plain", data), ("weighted", weighted)):
            torch.manual_seed(6)
            outs[reduction, key] = make_loss(name, nets, reduction=reduction)(batch)
    for entry in ENTRIES[name]:
        plain = outs["none", "plain"][entry]
        torch.testing.assert_close(outs["none", "weighted"][entry], plain * weights)
        expected = (plain * weights).sum() / weights.sum()
        torch.testing.assert_close(outs["mean", "weighted"][entry], expected)


@pytest.mark.parametrize("name", WITH_TARGETS)
def test_prioritized_sample_gets_the_critics_td_errors(name, make_networks, make_batch):
    terminated = torch.tensor([True, False, True, False, False, True])
    critic_loss, module = constant_critic_loss(make_networks, num_target_quantiles=3, gamma=0.9)
    if name == "udac":  # the same constant critics inside UDACLoss
        nets = make_networks()
        loss = UDACLoss(nets.actor, as_critic(module), num_target_quantiles=3, gamma=0.9)
        loss.target_qvalue_network_params["module", "values"].data.copy_(torch.tensor(TARGET))
    else:
        loss = critic_loss
    data = constant_critic_batch(make_batch, terminated)
    plain = data.clone()
    loss(plain)
    assert "td_error" not in plain.keys()  # an input that is no prioritized sample is untouched
    data["priority_weight"] = torch.ones(6)
    data["index"] = torch.arange(6)
    loss(data)
    # every target quantile is y = r + gamma (1 - terminated) min(TARGET); critic k predicts LIVE[k]
    y = REWARDS + 0.9 * (~terminated).float() * min(TARGET)
    expected = (y[:, None] - torch.tensor(LIVE)[None, :]).abs().max(-1).values
    torch.testing.assert_close(data["td_error"], expected)
    loss.set_keys(priority=("replay", "td_error"))
    del data["td_error"]
    loss(data)
    torch.testing.assert_close(data["replay", "td_error"], expected)


@pytest.mark.parametrize("name", WITH_TARGETS)
def test_prioritized_replay_buffer_priorities_come_from_the_td_errors(
    name, make_networks, make_batch
):
    sampler = prioritized_sampler_or_skip()
    loss = make_loss(name, make_networks())
    buffer = TensorDictReplayBuffer(storage=LazyTensorStorage(32), sampler=sampler, batch_size=8)
    buffer.extend(make_batch(32))
    sample = buffer.sample()
    loss(sample)
    buffer.update_tensordict_priority(sample)
    written = (sample["td_error"] + sampler._eps) ** sampler._alpha
    for index in sample["index"].unique():  # a transition drawn twice holds one of its errors
        priority = float(sampler._sum_tree[int(index)])
        candidates = written[sample["index"] == index].tolist()
        assert any(priority == pytest.approx(c, rel=1e-5) for c in candidates), int(index)


@pytest.mark.parametrize("name", ["diffusion", "udac"])
def test_out_keys_without_a_classifier_have_no_classifier_entries(name, make_networks, make_batch):
    classifier_keys = {"loss_classifier", "classifier_accuracy"}
    loss = make_loss(name, make_networks(classifier=False))
    assert not classifier_keys & set(loss.out_keys)
    assert set(loss(make_batch(8)).keys()) == set(loss.out_keys)
    assert classifier_keys <= set(make_loss(name, make_networks()).out_keys)


@pytest.mark.parametrize("name", LOSS_NAMES)
def test_set_vmap_randomness_is_kept(name, make_networks, make_batch):
    loss = make_loss(name, make_networks())
    assert loss.vmap_randomness == "different"  # the losses draw levels, noise and samples
    loss.set_vmap_randomness("same")
    assert loss.vmap_randomness == "same"
    if name == "udac":
        assert all(sub.vmap_randomness == "same" for sub in loss.losses)
    with pytest.raises(ValueError, match="vmap randomness"):
        loss.set_vmap_randomness("sometimes")
    out = loss(make_batch(8))
    assert all(torch.isfinite(out[entry]) for entry in ENTRIES[name])
