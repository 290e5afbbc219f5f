"""The fast Mish against PyTorch's: values, gradients, and where the networks use it."""

import pytest
import torch
import torch.nn.functional as F

from torchrl_udac.modules import Mish, NoisePredictor, QuantileCritic, mish
from torchrl_udac.modules.activations import SMALL_TENSOR, SMALL_TENSOR_GRAD
from torchrl_udac.modules.mlp import make_mlp
from torchrl_udac.trainers import make_udac


def wide_range() -> torch.Tensor:
    """Every regime: saturated negative, the bend around 0, linear positive, and signed zeros."""
    return torch.cat(
        [torch.linspace(-100, 100, 200_001), torch.tensor([0.0, -0.0, 1e-8, -1e-8, 1e-30])]
    )


def test_values_match_pytorch_mish_to_float32_rounding():
    x = wide_range()
    with torch.no_grad():
        ours = mish(x)
    assert torch.equal(ours, mish(x))
    error = (ours - F.mish(x)).abs()
    assert (error <= 1e-6 * x.abs().clamp(min=1.0)).all(), error.max()
    # hand values: mish(0) = 0, mish(1) = tanh(log(1 + e)), mish(x) = x for large x
    hand = torch.tensor([0.0, 1.0, 50.0]).repeat(SMALL_TENSOR)
    assert mish(hand)[:3].tolist() == pytest.approx([0.0, 0.8650983882673103, 50.0], rel=1e-6)


def test_gradient_matches_pytorch_and_finite_differences():
    x = wide_range().requires_grad_()
    (ours,) = torch.autograd.grad(mish(x).sum(), x)
    (theirs,) = torch.autograd.grad(F.mish(x).sum(), x)
    assert (ours - theirs).abs().max() <= 3e-6
    x64 = (torch.randn(SMALL_TENSOR_GRAD, dtype=torch.float64) * 8).requires_grad_()
    assert torch.autograd.gradcheck(mish, (x64,), fast_mode=True)


def test_no_grad_path_equals_autograd_path_and_leaves_input_alone():
    x = torch.randn(SMALL_TENSOR_GRAD, 2) * 5
    before = x.clone()
    with torch.no_grad():
        plain = mish(x)
    tracked = mish(x.clone().requires_grad_())
    assert torch.equal(plain, tracked.detach())
    assert not torch.equal(plain, F.mish(x))  # both ran this module's arithmetic, not PyTorch's
    assert torch.equal(x, before)


def test_second_derivative_matches_pytorch():
    x = (torch.randn(SMALL_TENSOR_GRAD, dtype=torch.float64) * 4).requires_grad_()
    assert torch.autograd.gradgradcheck(mish, (x,), fast_mode=True)
    x32 = x.detach().float().requires_grad_()
    (g_ours,) = torch.autograd.grad(mish(x32).sum(), x32, create_graph=True)
    (h_ours,) = torch.autograd.grad(g_ours.sum(), x32)
    (g_theirs,) = torch.autograd.grad(F.mish(x32).sum(), x32, create_graph=True)
    (h_theirs,) = torch.autograd.grad(g_theirs.sum(), x32)
    torch.testing.assert_close(h_ours, h_theirs, rtol=1e-5, atol=1e-6)


def test_module_matches_torch_module_in_a_network():
    torch.manual_seed(0)
    ours = make_mlp(5, 3, (16, 16), activation=Mish)
    theirs = make_mlp(5, 3, (16, 16), activation=torch.nn.Mish)
    theirs.load_state_dict(ours.state_dict())
    for rows in (10, SMALL_TENSOR_GRAD):  # PyTorch's kernel for small tensors, ours above
        x = torch.randn(rows, 5)
        torch.testing.assert_close(ours(x), theirs(x), rtol=1e-5, atol=1e-6)


def test_networks_default_to_the_fast_mish():
    for net in (
        make_mlp(3, 1, (4,)),
        NoisePredictor(3, 2, hidden_sizes=(4,)),
        QuantileCritic(3, 2),
    ):
        kinds = {type(m) for m in net.modules()}
        assert Mish in kinds and torch.nn.Mish not in kinds


def test_make_udac_critic_width():
    _, critic, _ = make_udac(3, 2, hidden=16, num_steps=2)
    assert critic.module.embedding_size == 64  # the paper's critic width by default
    _, critic, _ = make_udac(3, 2, hidden=16, num_steps=2, critic_hidden=None)
    assert critic.module.embedding_size == 16
    with pytest.raises(ValueError, match="critic_hidden"):
        make_udac(3, 2, critic_hidden=0)


def test_critic_quantiles_match_the_torch_mish_critic():
    torch.manual_seed(0)
    ours = QuantileCritic(4, 2, feature_sizes=(32, 32), head_sizes=(32,))
    theirs = QuantileCritic(
        4, 2, feature_sizes=(32, 32), head_sizes=(32,), activation=torch.nn.Mish
    )
    theirs.load_state_dict(ours.state_dict())
    obs, act, tau = torch.randn(512, 4), torch.rand(512, 2), torch.rand(512, 8)
    torch.testing.assert_close(ours(obs, act, tau), theirs(obs, act, tau), rtol=1e-5, atol=1e-6)


def test_under_vmap_with_autograd_like_torchrl_ensembles():
    weights = torch.randn(2, 6, 5, requires_grad=True)
    x = torch.randn(SMALL_TENSOR_GRAD, 6)

    def member(w, fn):
        return fn(x @ w).sum()

    ours = torch.func.vmap(lambda w: member(w, mish))(weights)
    theirs = torch.func.vmap(lambda w: member(w, F.mish))(weights)
    torch.testing.assert_close(ours, theirs, rtol=1e-5, atol=1e-5)
    (g_ours,) = torch.autograd.grad(ours.sum(), weights)
    (g_theirs,) = torch.autograd.grad(theirs.sum(), weights)
    torch.testing.assert_close(g_ours, g_theirs, rtol=1e-5, atol=1e-5)


def test_only_cpu_tensors_take_the_in_place_path(monkeypatch):
    calls = []
    monkeypatch.setattr(F, "mish", lambda x: calls.append(x.device.type) or x)
    with torch.no_grad():
        mish(torch.randn(SMALL_TENSOR_GRAD, device="meta"))
        mish(torch.randn(SMALL_TENSOR_GRAD))
    assert calls == ["meta"]
