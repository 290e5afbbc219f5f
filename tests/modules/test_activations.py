"""The fast Mish against PyTorch's: values, gradients, and where the networks use it."""

import pytest
import torch
import torch.nn.functional as F

from torchrl_udac.modules import Mish, NoisePredictor, QuantileCritic, mish
from torchrl_udac.modules.mlp import make_mlp
from torchrl_udac.trainers import make_udac


def wide_range() -> torch.Tensor:
    """Every regime: saturated negative, the bend around 0, linear positive, and signed zeros."""
    return torch.cat(
        [torch.linspace(-100, 100, 200_001), torch.tensor([0.0, -0.0, 1e-8, -1e-8, 1e-30])]
    )


def test_values_match_pytorch_mish_to_float32_rounding():
    x = wide_range()
    error = (mish(x) - F.mish(x)).abs()
    assert (error <= 1e-6 * x.abs().clamp(min=1.0)).all(), error.max()
    # hand values: mish(0) = 0, mish(1) = tanh(log(1 + e)), mish(x) = x for large x
    assert mish(torch.tensor([0.0, 1.0, 50.0])).tolist() == pytest.approx(
        [0.0, 0.8650983882673103, 50.0], rel=1e-6
    )


def test_gradient_matches_pytorch_and_finite_differences():
    x = wide_range().requires_grad_()
    (ours,) = torch.autograd.grad(mish(x).sum(), x)
    (theirs,) = torch.autograd.grad(F.mish(x).sum(), x)
    assert (ours - theirs).abs().max() <= 3e-6
    x64 = (torch.randn(300, dtype=torch.float64) * 8).requires_grad_()
    assert torch.autograd.gradcheck(mish, (x64,))


def test_no_grad_path_equals_autograd_path_and_leaves_input_alone():
    x = torch.randn(64, 32) * 5
    before = x.clone()
    plain = mish(x)
    tracked = mish(x.clone().requires_grad_())
    assert torch.equal(plain, tracked.detach())
    assert torch.equal(x, before)


def test_second_derivative_matches_pytorch():
    x = (torch.randn(50, dtype=torch.float64) * 4).requires_grad_()
    assert torch.autograd.gradgradcheck(mish, (x,))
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
    x = torch.randn(10, 5)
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
    obs, act, tau = torch.randn(16, 4), torch.rand(16, 2), torch.rand(16, 8)
    torch.testing.assert_close(ours(obs, act, tau), theirs(obs, act, tau), rtol=1e-5, atol=1e-6)
