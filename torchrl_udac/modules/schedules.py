"""Noise schedules of discrete diffusion models, and the closed forms built on them."""

from __future__ import annotations

import math

import torch
from torch import nn

__all__ = [
    "DiffusionSchedule",
    "cosine_beta_schedule",
    "linear_beta_schedule",
    "make_beta_schedule",
    "vp_beta_schedule",
]


def vp_beta_schedule(
    num_steps: int, beta_min: float = 0.1, beta_max: float = 10.0, dtype=torch.float32
) -> torch.Tensor:
    """Variance-preserving discretisation (Song et al., 2021), as Diffusion-QL uses it.

    ``alpha_i = exp(-beta_min / N - (beta_max - beta_min) (2 i - 1) / (2 N^2))``,
    ``beta_i = 1 - alpha_i`` for ``i = 1..N``; ``prod alpha_i = exp(-(beta_min + beta_max) / 2)``
    for every ``N`` (about 0.0064 with the defaults).

    Examples:
        >>> vp_beta_schedule(5).round(decimals=3)
        tensor([0.1960, 0.4590, 0.6360, 0.7550, 0.8350])
    """
    _check_steps(num_steps)
    i = torch.arange(1, num_steps + 1, dtype=torch.float64)
    alpha = torch.exp(
        -beta_min / num_steps - (beta_max - beta_min) * (2 * i - 1) / (2 * num_steps**2)
    )
    return (1.0 - alpha).to(dtype)


def linear_beta_schedule(
    num_steps: int, beta_start: float = 1e-4, beta_end: float = 2e-2, dtype=torch.float32
) -> torch.Tensor:
    """Linearly spaced ``beta_i`` from ``beta_start`` to ``beta_end`` (DDPM).

    Examples:
        >>> linear_beta_schedule(3, 0.1, 0.3)
        tensor([0.1000, 0.2000, 0.3000])
    """
    _check_steps(num_steps)
    return torch.linspace(beta_start, beta_end, num_steps, dtype=torch.float64).to(dtype)


def cosine_beta_schedule(num_steps: int, s: float = 0.008, dtype=torch.float32) -> torch.Tensor:
    """Cosine schedule (Nichol and Dhariwal, 2021): ``abar(t) = cos^2((t/N + s) / (1 + s) pi/2)``
    normalised by ``abar(0)``, ``beta_i = 1 - abar(i) / abar(i-1)`` clipped to ``[0, 0.999]``.

    Examples:
        >>> betas = cosine_beta_schedule(10)
        >>> bool((betas > 0).all() and (betas <= 0.999).all())
        True
    """
    _check_steps(num_steps)
    t = torch.arange(num_steps + 1, dtype=torch.float64) / num_steps
    abar = torch.cos((t + s) / (1 + s) * math.pi / 2) ** 2
    abar = abar / abar[0]
    return (1.0 - abar[1:] / abar[:-1]).clamp(0.0, 0.999).to(dtype)


_SCHEDULES = {
    "vp": vp_beta_schedule,
    "linear": linear_beta_schedule,
    "cosine": cosine_beta_schedule,
}


def make_beta_schedule(name: str, num_steps: int, **kwargs) -> torch.Tensor:
    """``beta_1..beta_N`` of the schedule named ``"vp"``, ``"linear"`` or ``"cosine"``."""
    if name not in _SCHEDULES:
        raise ValueError(f"Unknown beta schedule {name!r}; choose one of {sorted(_SCHEDULES)}.")
    return _SCHEDULES[name](num_steps, **kwargs)


def _check_steps(num_steps: int) -> None:
    if int(num_steps) != num_steps or num_steps < 1:
        raise ValueError(
            f"The number of diffusion steps must be a positive integer, got {num_steps}."
        )


class DiffusionSchedule(nn.Module):
    """The constants of a DDPM with ``betas`` (``beta_1..beta_N``), indexed by 0-based step ``t``.

    Step ``t`` (``0..N-1``) is the paper's step ``i = t + 1``; every method takes ``t`` as a
    tensor of per-sample steps or as one ``int`` shared by the batch. Holds ``alphas_cumprod``
    (``abar``), the posterior ``q(a_{t-1} | a_t, a_0)`` coefficients and variances, and the pure
    maps between noise, noisy actions and clean actions.

    Examples:
        >>> sched = DiffusionSchedule(vp_beta_schedule(5))
        >>> round(float(sched.alphas_cumprod[-1]), 4)
        0.0064
        >>> float(sched.posterior_variance[0])
        0.0
    """

    def __init__(self, betas: torch.Tensor) -> None:
        super().__init__()
        betas = betas.to(torch.float64)
        if betas.dim() != 1 or not ((betas > 0) & (betas < 1)).all():
            raise ValueError("betas must be a 1-d tensor with every value in (0, 1).")
        alphas = 1.0 - betas
        abar = torch.cumprod(alphas, 0)
        abar_prev = torch.cat([torch.ones(1, dtype=abar.dtype), abar[:-1]])
        posterior_variance = betas * (1.0 - abar_prev) / (1.0 - abar)
        buffers = {
            "betas": betas,
            "alphas_cumprod": abar,
            "alphas_cumprod_prev": abar_prev,
            "sqrt_alphas_cumprod": abar.sqrt(),
            "sqrt_one_minus_alphas_cumprod": (1.0 - abar).sqrt(),
            "sqrt_recip_alphas_cumprod": (1.0 / abar).sqrt(),
            "sqrt_recipm1_alphas_cumprod": (1.0 / abar - 1.0).sqrt(),
            "posterior_variance": posterior_variance,
            "posterior_log_variance_clipped": posterior_variance.clamp_min(1e-20).log(),
            "posterior_mean_coef1": betas * abar_prev.sqrt() / (1.0 - abar),
            "posterior_mean_coef2": (1.0 - abar_prev) * alphas.sqrt() / (1.0 - abar),
        }
        for name, value in buffers.items():
            self.register_buffer(name, value.to(torch.float32))

    @property
    def num_steps(self) -> int:
        return self.betas.shape[0]

    @staticmethod
    def _at(values: torch.Tensor, t: torch.Tensor | int, like: torch.Tensor) -> torch.Tensor:
        """``values[t]`` shaped to broadcast against ``like``: per sample for a tensor ``t``,
        one 0-d constant for an ``int`` step shared by the whole batch (the same values,
        without a gather)."""
        if isinstance(t, int):
            return values[t]
        return values[t].view(*t.shape, *([1] * (like.dim() - t.dim())))

    def q_sample(self, a0: torch.Tensor, t: torch.Tensor, noise: torch.Tensor) -> torch.Tensor:
        """``a_t = sqrt(abar_t) a_0 + sqrt(1 - abar_t) noise``."""
        return (
            self._at(self.sqrt_alphas_cumprod, t, a0) * a0
            + self._at(self.sqrt_one_minus_alphas_cumprod, t, a0) * noise
        )

    def predict_start_from_noise(
        self, a_t: torch.Tensor, t: torch.Tensor, noise: torch.Tensor
    ) -> torch.Tensor:
        """``a_0 = a_t / sqrt(abar_t) - sqrt(1 / abar_t - 1) noise``."""
        return (
            self._at(self.sqrt_recip_alphas_cumprod, t, a_t) * a_t
            - self._at(self.sqrt_recipm1_alphas_cumprod, t, a_t) * noise
        )

    def q_posterior(
        self, a0: torch.Tensor, a_t: torch.Tensor, t: torch.Tensor
    ) -> tuple[torch.Tensor, torch.Tensor]:
        """Mean and variance of ``q(a_{t-1} | a_t, a_0)``."""
        mean = (
            self._at(self.posterior_mean_coef1, t, a_t) * a0
            + self._at(self.posterior_mean_coef2, t, a_t) * a_t
        )
        return mean, self._at(self.posterior_variance, t, a_t)
