"""Pure loss functions used by the UDAC loss modules."""

from __future__ import annotations

import math

import torch

__all__ = [
    "REDUCTIONS",
    "conservative_gap",
    "fused_quantile_huber_loss",
    "huber",
    "quantile_huber_loss",
]

REDUCTIONS = ("mean", "sum", "none")


def huber(delta: torch.Tensor, kappa: float = 1.0) -> torch.Tensor:
    """Huber function ``H_k(d) = d^2 / 2`` if ``|d| <= k`` else ``k (|d| - k / 2)``.

    Examples:
        >>> huber(torch.tensor([0.5, -2.0]), kappa=1.0)
        tensor([0.1250, 1.5000])
    """
    if kappa <= 0:
        raise ValueError(f"kappa must be positive, got {kappa}.")
    abs_delta = delta.abs()
    return torch.where(abs_delta <= kappa, 0.5 * delta.pow(2), kappa * (abs_delta - 0.5 * kappa))


def quantile_huber_loss(
    prediction: torch.Tensor,
    target: torch.Tensor,
    tau: torch.Tensor,
    kappa: float = 1.0,
    reduction: str = "mean",
) -> torch.Tensor:
    """Quantile Huber loss of IQN (Dabney et al., 2018).

    With ``delta_ij = target_j - prediction_i``, the per-sample loss is
    ``(1 / (N K)) sum_i sum_j |tau_i - 1{delta_ij < 0}| H_k(delta_ij) / k``. The indicator is on
    ``target - prediction``: a predicted quantile that lies below its targets is pushed up with
    weight ``tau_i`` and one above them is pushed down with weight ``1 - tau_i``.

    Args:
        prediction (Tensor): predicted quantiles, shape ``[..., N]``.
        target (Tensor): target samples (quantiles), shape ``[..., K]``; not differentiated.
        tau (Tensor): the quantile levels of ``prediction``, shape ``[..., N]``.
        kappa (float): the Huber threshold (``> 0``). Defaults to 1.
        reduction (str): ``"mean"`` (over the batch), ``"sum"`` or ``"none"`` (shape ``[...]``).

    Examples:
        >>> pred = torch.tensor([[0.0]])
        >>> quantile_huber_loss(pred, torch.tensor([[2.0]]), torch.tensor([[0.25]]))
        tensor(0.3750)
        >>> quantile_huber_loss(pred, torch.tensor([[-2.0]]), torch.tensor([[0.25]]))
        tensor(1.1250)
    """
    _check_quantile_arguments(prediction, target, tau, kappa, reduction)
    delta = target.unsqueeze(-2) - prediction.unsqueeze(-1)  # [..., N, K]
    weight = (tau.unsqueeze(-1) - (delta.detach() < 0).to(delta.dtype)).abs()
    loss = (weight * huber(delta, kappa) / kappa).mean(dim=(-2, -1))
    return _reduce(loss, reduction)


def _check_quantile_arguments(prediction, target, tau, kappa, reduction) -> None:
    """The checks of both quantile Huber losses, which take the same arguments."""
    if reduction not in REDUCTIONS:
        raise ValueError(f"reduction must be one of {REDUCTIONS}, got {reduction!r}.")
    if kappa <= 0:
        raise ValueError(f"kappa must be positive, got {kappa}.")
    if prediction.shape != tau.shape:
        raise ValueError(
            f"prediction and tau must have the same shape [..., N], got {tuple(prediction.shape)} "
            f"and {tuple(tau.shape)}."
        )
    if prediction.shape[:-1] != target.shape[:-1]:
        raise ValueError(
            f"prediction [..., N] and target [..., K] must share batch dimensions, got "
            f"{tuple(prediction.shape)} and {tuple(target.shape)}."
        )


def _reduce(loss: torch.Tensor, reduction: str) -> torch.Tensor:
    if reduction == "mean":
        return loss.mean()
    if reduction == "sum":
        return loss.sum()
    return loss


class _FusedQuantileHuber(torch.autograd.Function):
    """The per-sample quantile Huber loss and its gradient with respect to the prediction,
    both from one pass over the ``[..., N, K]`` pairs (see :func:`fused_quantile_huber_loss`)."""

    @staticmethod
    def forward(ctx, prediction, target, tau, kappa):
        delta = target.unsqueeze(-2) - prediction.unsqueeze(-1)  # [..., N, K]
        tau = tau.unsqueeze(-1)
        weight = torch.where(delta < 0, 1.0 - tau, tau)  # |tau - 1{delta < 0}|
        slope = delta.clamp(-kappa, kappa)  # dH/d(delta)
        # H(d) = c (d - c / 2) with c = clamp(d, -k, k): d^2 / 2 inside, k (|d| - k / 2) outside
        huber_values = delta.sub_(slope, alpha=0.5).mul_(slope)
        scale = 1.0 / (delta.shape[-2] * delta.shape[-1] * kappa)
        loss = (weight * huber_values).sum((-2, -1)).mul_(scale)
        if ctx.needs_input_grad[0]:
            ctx.save_for_backward(weight.mul_(slope).sum(-1).mul_(-scale))
        return loss

    @staticmethod
    @torch.autograd.function.once_differentiable
    def backward(ctx, grad_loss):
        (grad_prediction,) = ctx.saved_tensors
        return grad_loss.unsqueeze(-1) * grad_prediction, None, None, None


def fused_quantile_huber_loss(
    prediction: torch.Tensor,
    target: torch.Tensor,
    tau: torch.Tensor,
    kappa: float = 1.0,
    reduction: str = "mean",
) -> torch.Tensor:
    """:func:`quantile_huber_loss` with its gradient computed in the same pass.

    The value is the same loss (to float rounding: the pairs are summed before the division by
    ``N K kappa``); the gradient with respect to ``prediction``,
    ``-(1 / (N K kappa)) sum_j |tau_i - 1{delta_ij < 0}| clamp(delta_ij, -kappa, kappa)``, is
    formed in the forward pass, so the ``[..., N, K]`` pairs are gone before the backward pass
    and it costs one product. ``target`` and ``tau`` are treated as constants (no gradient),
    and the gradient is not differentiable again: use :func:`quantile_huber_loss` for either.

    Examples:
        >>> pred = torch.tensor([[0.0, 1.0]], requires_grad=True)
        >>> target, tau = torch.tensor([[2.0, -2.0, 0.5]]), torch.tensor([[0.25, 0.75]])
        >>> fast = fused_quantile_huber_loss(pred, target, tau)
        >>> ref = quantile_huber_loss(pred, target, tau)
        >>> bool(torch.allclose(fast, ref))
        True
        >>> (g_fast,), (g_ref,) = torch.autograd.grad(fast, pred), torch.autograd.grad(ref, pred)
        >>> bool(torch.allclose(g_fast, g_ref))
        True
    """
    _check_quantile_arguments(prediction, target, tau, kappa, reduction)
    loss = _FusedQuantileHuber.apply(prediction, target.detach(), tau.detach(), float(kappa))
    return _reduce(loss, reduction)


def conservative_gap(
    data_quantiles: torch.Tensor,
    sampled_quantiles: torch.Tensor,
    temperature: float = 1.0,
) -> torch.Tensor:
    """The conservative gap of CQL(H) (Kumar et al., 2020) per quantile level, as in CODAC.

    CODAC (Ma et al., 2021, https://arxiv.org/abs/2107.06106) makes a quantile critic
    conservative with CQL's regulariser applied to every quantile level ``tau_i``:
    ``T log (1 / M) sum_m exp(Z(s, a_m; tau_i) / T) - Z(s, a; tau_i)``, a soft maximum over ``M``
    sampled actions ``a_m`` minus the dataset action ``a``, averaged over the levels. Minimising
    it pushes the quantiles down at the sampled actions, most at those the critic ranks highest,
    and up at the data's action. It is zero when every sampled action reads as the data's, and
    at least ``mean_m Z(s, a_m) - Z(s, a)`` (Jensen).

    Args:
        data_quantiles (Tensor): ``Z(s, a; tau)`` at the dataset actions, shape ``[..., N]``.
        sampled_quantiles (Tensor): ``Z(s, a_m; tau)`` at the same levels, ``[M, ..., N]``.
        temperature (float): ``T > 0``. Defaults to 1.

    Returns:
        the gap per sample, shape ``[...]``.

    Examples:
        >>> data = torch.zeros(1, 2)
        >>> sampled = torch.tensor([[[0.0, 1.0]], [[0.0, 1.0]]])  # two actions, two levels
        >>> conservative_gap(data, sampled)  # level 0: 0; level 1: log(e) - 0 = 1; mean 0.5
        tensor([0.5000])
    """
    if temperature <= 0:
        raise ValueError(f"temperature must be positive, got {temperature}.")
    if sampled_quantiles.shape[1:] != data_quantiles.shape:
        raise ValueError(
            "sampled_quantiles must be [M, ..., N] over data_quantiles' [..., N], got "
            f"{tuple(sampled_quantiles.shape)} and {tuple(data_quantiles.shape)}."
        )
    num = sampled_quantiles.shape[0]
    soft_max = temperature * (
        torch.logsumexp(sampled_quantiles / temperature, dim=0) - math.log(num)
    )
    return (soft_max - data_quantiles).mean(-1)
