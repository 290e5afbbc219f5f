"""The fast update computes what the straightforward one computes, to float rounding."""

from __future__ import annotations

import pytest
import torch

from tests.trainers.trainer_helpers import tiny_dataset, tiny_udac
from torchrl_udac import fast_path
from torchrl_udac.objectives import fused_quantile_huber_loss, quantile_huber_loss
from torchrl_udac.trainers import seed_everything
from torchrl_udac.trainers.stepper import UDACStepper, make_adam

#: float32 tolerance of the comparison: sums in another order, Adam's fused kernel
RTOL, ATOL = 1e-4, 1e-6


def _run(fast: bool, steps: int, **model) -> tuple[list[dict], dict, dict]:
    """``steps`` UDAC steps on a fixed batch from a fixed seed: per-step outputs, the last
    gradients and the final parameters."""
    previous = fast_path.enabled()
    fast_path.set_enabled(fast)
    try:
        _, _, loss = tiny_udac(0, hidden=16, **model)
        stepper = UDACStepper(loss, classifier_pretrain_steps=1)
        batch = tiny_dataset(32)
        seed_everything(1)
        outputs = [stepper.step(None, batch).to_dict() for _ in range(steps)]
        grads = {n: p.grad.clone() for n, p in loss.named_parameters() if p.grad is not None}
        params = {n: p.detach().clone() for n, p in loss.named_parameters()}
        return outputs, grads, params
    finally:
        fast_path.set_enabled(previous)


@pytest.mark.parametrize("guidance_scale", [0.0, 1.0])
def test_fast_step_gives_the_straightforward_losses_gradients_and_parameters(guidance_scale):
    fast = _run(True, 4, guidance_scale=guidance_scale)
    slow = _run(False, 4, guidance_scale=guidance_scale)
    for out_fast, out_slow in zip(fast[0], slow[0], strict=True):
        assert out_fast.keys() == out_slow.keys()
        for key in out_fast:
            torch.testing.assert_close(out_fast[key], out_slow[key], rtol=RTOL, atol=ATOL)
    assert fast[1].keys() == slow[1].keys() and fast[1]
    for name in fast[1]:
        torch.testing.assert_close(fast[1][name], slow[1][name], rtol=RTOL, atol=ATOL)
    moved = 0
    for name, value in fast[2].items():
        torch.testing.assert_close(value, slow[2][name], rtol=RTOL, atol=ATOL)
        moved += not torch.equal(value, _run_initial_params()[name])
    assert moved > 10  # the comparison is of trained parameters, not of the initial ones


_INITIAL: dict = {}


def _run_initial_params() -> dict:
    if not _INITIAL:
        _, _, loss = tiny_udac(0, hidden=16)
        _INITIAL.update({n: p.detach().clone() for n, p in loss.named_parameters()})
    return _INITIAL


def test_the_two_paths_differ_in_their_implementation():
    """The switch really changes the code that runs (else the comparison above proves nothing)."""
    params = [torch.nn.Parameter(torch.zeros(2))]
    assert make_adam(params, 1e-3).defaults["fused"] is True
    with fast_path.straightforward():
        assert not fast_path.enabled()
        assert not make_adam(params, 1e-3).defaults["fused"]
    assert fast_path.enabled()


@pytest.mark.parametrize("kappa", [0.5, 1.0, 3.0])
def test_fused_quantile_huber_matches_the_reference_on_both_branches(kappa):
    gen = torch.Generator().manual_seed(0)
    pred = (3 * torch.randn(5, 2, 7, generator=gen, dtype=torch.float64)).requires_grad_()
    target = 3 * torch.randn(5, 2, 9, generator=gen, dtype=torch.float64)
    tau = torch.rand(5, 2, 7, generator=gen, dtype=torch.float64)
    delta = target.unsqueeze(-2) - pred.detach().unsqueeze(-1)
    assert (delta.abs() > kappa).any() and (delta.abs() < kappa).any()  # both Huber branches
    for reduction in ("none", "mean", "sum"):
        ref = quantile_huber_loss(pred, target, tau, kappa, reduction)
        fused = fused_quantile_huber_loss(pred, target, tau, kappa, reduction)
        torch.testing.assert_close(fused, ref)
        weights = torch.rand(ref.shape, generator=gen, dtype=torch.float64)
        (g_ref,) = torch.autograd.grad((ref * weights).sum(), pred)
        (g_fused,) = torch.autograd.grad((fused * weights).sum(), pred)
        torch.testing.assert_close(g_fused, g_ref)


def test_fused_quantile_huber_refuses_what_the_reference_refuses():
    pred, tau = torch.zeros(2, 3), torch.zeros(2, 3)
    with pytest.raises(ValueError, match="same shape"):
        fused_quantile_huber_loss(pred, torch.zeros(2, 4), torch.zeros(2, 4))
    with pytest.raises(ValueError, match="kappa"):
        fused_quantile_huber_loss(pred, torch.zeros(2, 4), tau, kappa=0.0)
    with pytest.raises(ValueError, match="reduction"):
        fused_quantile_huber_loss(pred, torch.zeros(2, 4), tau, reduction="max")
