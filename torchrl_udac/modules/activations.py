"""Mish, ``x tanh(softplus(x))``, computed from one sigmoid.

PyTorch's CPU kernel for ``torch.nn.functional.mish`` evaluates a softplus and a tanh per element;
UDAC's critic applies Mish to every (sample, quantile level) pair and its diffusion chain to every
reverse step, so the activation was a large share of an update. With ``s = sigmoid(x)`` and
``b = 1 - s = sigmoid(-x)``,

    tanh(softplus(x)) = ((1 + e^x)^2 - 1) / ((1 + e^x)^2 + 1) = (1 - b^2) / (1 + b^2),

and ``1 - b^2 = s (1 + b)`` is formed without cancellation, so one transcendental function and a
few elementwise passes give it. The gradient reuses ``s`` and ``t = tanh(softplus(x))``:
``d/dx mish(x) = t + x s (1 - t^2)``, recomputed with differentiable operations when a second
derivative is asked for. Values agree with PyTorch's to float32 rounding (absolute error below
``1e-6 max(1, |x|)``). Only CPU tensors take this path: on a GPU, PyTorch's fused kernel is
already cheap.
"""

from __future__ import annotations

import torch
from torch import nn
from torch.nn import functional as F

__all__ = ["Mish", "mish"]


def _tanh_softplus(s: torch.Tensor) -> torch.Tensor:
    """``tanh(softplus(x))`` from ``s = sigmoid(x)``, as ``(1 - b^2) / (1 + b^2)``, ``b = 1 - s``."""
    numerator = torch.addcmul(s, s, torch.rsub(s, 1.0))  # s (2 - s) = 1 - b^2
    return numerator.div_(torch.rsub(numerator, 2.0))  # 1 + b^2 = 2 - (1 - b^2)


class _MishFunction(torch.autograd.Function):
    generate_vmap_rule = True  # TorchRL's losses vmap their critics over stacked parameters

    @staticmethod
    def forward(x: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor]:
        s = torch.sigmoid(x)
        t = _tanh_softplus(s)
        return x * t, s, t

    @staticmethod
    def setup_context(ctx, inputs, output) -> None:
        (x,) = inputs
        _, s, t = output
        ctx.mark_non_differentiable(s, t)
        ctx.set_materialize_grads(False)  # no zero-filled gradients for s and t
        ctx.save_for_backward(x, s, t)

    @staticmethod
    def backward(ctx, grad: torch.Tensor | None, *_) -> torch.Tensor | None:
        if grad is None:
            return None
        x, s, t = ctx.saved_tensors
        if torch.is_grad_enabled():
            # create_graph=True: a differentiable slope, recomputed from x (s and t carry no graph)
            s = torch.sigmoid(x)
            t = torch.tanh(F.softplus(x))
            return grad * (t + x * s * (1 - t * t))
        slope = torch.addcmul(s, s * t, t, value=-1.0)  # s (1 - t^2)
        return torch.addcmul(t, x, slope).mul_(grad)


#: below these many elements PyTorch's single kernel beats the few elementwise passes (their
#: launch cost), without and with autograd (which adds saved buffers and a backward pass); at
#: ``[256, 256]``, the 256-wide networks' activations, the passes take half PyTorch's time
SMALL_TENSOR = 8192
SMALL_TENSOR_GRAD = 16384


def mish(x: torch.Tensor) -> torch.Tensor:
    """Mish of ``x``, equal to :func:`torch.nn.functional.mish` up to float rounding.

    With autograd off it saves nothing for a backward pass.
    Tensors off the CPU, and tensors of fewer than ``SMALL_TENSOR`` elements
    (``SMALL_TENSOR_GRAD`` with autograd on), go to PyTorch's kernel.

    Examples:
        >>> x = torch.linspace(-10, 10, 101)
        >>> torch.allclose(mish(x), torch.nn.functional.mish(x), rtol=1e-5, atol=1e-6)
        True
    """
    if x.device.type != "cpu":
        return F.mish(x)
    if torch.is_grad_enabled():
        if x.numel() < SMALL_TENSOR_GRAD:
            return F.mish(x)
        return _MishFunction.apply(x)[0]
    if x.numel() < SMALL_TENSOR:
        return F.mish(x)
    return _tanh_softplus(torch.sigmoid(x)).mul_(x)


class Mish(nn.Module):
    """Drop-in for :class:`torch.nn.Mish` with a faster CPU path (see :func:`mish`).

    Examples:
        >>> Mish()(torch.zeros(3))
        tensor([0., 0., 0.])
    """

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        return mish(x)
