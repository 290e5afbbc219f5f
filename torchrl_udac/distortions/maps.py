"""The distortion maps: each risk measure's sampling function ``g(u)`` and weight form ``w``, their
registry, and the fixed-quantile weights of a distortion (see :mod:`torchrl_udac.distortions`)."""

from __future__ import annotations

import math
from collections.abc import Callable

import torch

_SQRT2 = math.sqrt(2.0)
_EPS = 1e-6

__all__ = [
    "CPW",
    "CVaR",
    "CallableDistortion",
    "Distortion",
    "DistortionLike",
    "Neutral",
    "Pow",
    "Wang",
    "as_distortion",
    "fixed_quantile_weights",
    "make_distortion",
]


def _normal_cdf(x: torch.Tensor) -> torch.Tensor:
    return 0.5 * (1.0 + torch.erf(x / _SQRT2))


def _normal_icdf(p: torch.Tensor) -> torch.Tensor:
    return _SQRT2 * torch.erfinv(2.0 * p - 1.0)


def _normal_pdf(x: torch.Tensor) -> torch.Tensor:
    return torch.exp(-0.5 * x * x) / math.sqrt(2.0 * math.pi)


def _check_finite(name: str, value: float | torch.Tensor) -> float | torch.Tensor:
    """A finite parameter: a number, or a tensor of per-sample values (shaped to broadcast
    against the levels ``u``, e.g. ``[batch, 1]``)."""
    if isinstance(value, torch.Tensor):
        if not value.is_floating_point():
            value = value.float()
        if not bool(torch.isfinite(value).all()):
            raise ValueError(f"{name} must hold finite numbers, got {value}.")
        return value
    if isinstance(value, (tuple, list)):
        raise TypeError(
            f"{name} got the range {tuple(value)}: a range of levels trains a risk-conditioned "
            "actor; pass it to make_udac, UDACLoss or DistortedActorLoss (distortion_params), "
            "or build it with make_risk_range."
        )
    value = float(value)
    if not math.isfinite(value):
        raise ValueError(f"{name} must be a finite number, got {value}.")
    return value


def _all(condition: bool | torch.Tensor) -> bool:
    return bool(condition.all()) if isinstance(condition, torch.Tensor) else bool(condition)


class Distortion:
    """Base class of a distortion risk measure.

    Subclasses implement :meth:`sample_map` (``u -> tau``). :meth:`weight` (the density of
    ``tau``) defaults to a numerical inversion of the sampling map followed by automatic
    differentiation, which is exact up to the bisection tolerance for any monotone,
    differentiable map; it is 0 outside the map's range ``[g(0), g(1)]`` (a map onto
    ``[0, alpha]`` puts no weight above ``alpha``). Subclasses with a closed form override it.
    """

    name: str = "distortion"

    def sample_map(self, u: torch.Tensor) -> torch.Tensor:
        """Maps uniform samples ``u`` in ``[0, 1]`` to quantile levels ``tau``."""
        raise NotImplementedError(f"{type(self).__name__} must implement sample_map(u).")

    def __call__(self, u: torch.Tensor) -> torch.Tensor:
        return self.sample_map(u)

    def inverse_map(self, tau: torch.Tensor, iterations: int = 60) -> torch.Tensor:
        """Inverse of the sampling map by bisection (the map must be non-decreasing)."""
        lo = torch.zeros_like(tau)
        hi = torch.ones_like(tau)
        with torch.no_grad():
            for _ in range(iterations):
                mid = 0.5 * (lo + hi)
                below = self.sample_map(mid) < tau
                lo = torch.where(below, mid, lo)
                hi = torch.where(below, hi, mid)
        return 0.5 * (lo + hi)

    def weight(self, tau: torch.Tensor) -> torch.Tensor:
        """Density of ``tau = g(U)`` at ``tau`` (the weight of the fixed-quantile estimator).

        Examples:
            >>> import torch
            >>> CallableDistortion(lambda u: 0.5 * u).weight(torch.tensor([0.25, 0.75]))
            tensor([2., 0.])
        """
        u = self.inverse_map(tau.detach()).clamp(_EPS, 1 - _EPS).requires_grad_(True)
        with torch.enable_grad():
            (grad,) = torch.autograd.grad(self.sample_map(u).sum(), u)
        with torch.no_grad():  # per element: a tensor parameter gives each sample its ends
            low, high = (
                self.sample_map(torch.zeros_like(tau)),
                self.sample_map(torch.ones_like(tau)),
            )
        inside = (tau >= low) & (tau <= high)
        return torch.where(inside, 1.0 / grad.clamp_min(1e-12), torch.zeros_like(grad))

    def __repr__(self) -> str:
        params = ", ".join(f"{k}={v}" for k, v in vars(self).items())
        return f"{type(self).__name__}({params})"


class Neutral(Distortion):
    """The risk-neutral expectation: ``g(u) = u``.

    Examples:
        >>> import torch
        >>> Neutral()(torch.tensor([0.25]))
        tensor([0.2500])
    """

    name = "neutral"

    def sample_map(self, u: torch.Tensor) -> torch.Tensor:
        return u

    def weight(self, tau: torch.Tensor) -> torch.Tensor:
        return torch.ones_like(tau)


class CVaR(Distortion):
    """Conditional value at risk: the mean of the lowest ``alpha`` fraction, ``g(u) = alpha u``.

    Args:
        alpha (float or Tensor): the fraction of the worst outcomes averaged, in ``(0, 1]``.
            ``alpha = 1`` is the risk-neutral mean. A tensor gives each sample its own level
            (shaped to broadcast against ``u``, e.g. ``[batch, 1]`` for levels ``[batch, n]``).

    Examples:
        >>> import torch
        >>> CVaR(0.25)(torch.tensor([1.0]))
        tensor([0.2500])
        >>> CVaR(0.25).weight(torch.tensor([0.1, 0.3]))
        tensor([4., 0.])
        >>> CVaR(torch.tensor([[0.1], [1.0]]))(torch.tensor([[0.5, 1.0], [0.5, 1.0]]))
        tensor([[0.0500, 0.1000],
                [0.5000, 1.0000]])
    """

    name = "cvar"

    def __init__(self, alpha: float | torch.Tensor = 0.1) -> None:
        alpha = _check_finite("CVaR alpha", alpha)
        if not _all((alpha > 0.0) & (alpha <= 1.0)):
            raise ValueError(
                f"CVaR alpha must lie in (0, 1] (the fraction of worst outcomes averaged), got {alpha}."
            )
        self.alpha = alpha

    def sample_map(self, u: torch.Tensor) -> torch.Tensor:
        return self.alpha * u

    def weight(self, tau: torch.Tensor) -> torch.Tensor:
        return (tau <= self.alpha).to(tau.dtype) / self.alpha


class Wang(Distortion):
    """Wang's transform ``g(u) = Phi(Phi^-1(u) + eta)``; ``eta < 0`` is risk-averse.

    Args:
        eta (float or Tensor): the shift in standard-normal units (IQN uses ``-0.75``); a
            tensor gives each sample its own shift (as :class:`CVaR`'s ``alpha``).

    Examples:
        >>> import torch
        >>> Wang(0.0)(torch.tensor([0.3])).round(decimals=4)
        tensor([0.3000])
    """

    name = "wang"

    def __init__(self, eta: float | torch.Tensor = -0.75) -> None:
        self.eta = _check_finite("Wang eta", eta)

    def sample_map(self, u: torch.Tensor) -> torch.Tensor:
        u = u.clamp(_EPS, 1 - _EPS)
        return _normal_cdf(_normal_icdf(u) + self.eta)

    def weight(self, tau: torch.Tensor) -> torch.Tensor:
        z = _normal_icdf(tau.clamp(_EPS, 1 - _EPS))
        return _normal_pdf(z - self.eta) / _normal_pdf(z)


class CPW(Distortion):
    """Cumulative probability weighting (Tversky and Kahneman, 1992).

    ``g(u) = u^eta / (u^eta + (1 - u)^eta)^(1 / eta)``.

    Args:
        eta (float or Tensor): curvature, in ``[0.28, inf)`` where the map is monotone (IQN
            uses 0.71); a tensor gives each sample its own (as :class:`CVaR`'s ``alpha``).

    Examples:
        >>> import torch
        >>> CPW(1.0)(torch.tensor([0.3]))
        tensor([0.3000])
    """

    name = "cpw"
    MIN_ETA = 0.28

    def __init__(self, eta: float | torch.Tensor = 0.71) -> None:
        eta = _check_finite("CPW eta", eta)
        if not _all(eta >= self.MIN_ETA):
            raise ValueError(
                f"CPW eta must be at least {self.MIN_ETA}: below it u -> tau is not monotone and is "
                f"no valid distortion; got {eta}. The usual value is 0.71."
            )
        self.eta = eta

    def sample_map(self, u: torch.Tensor) -> torch.Tensor:
        u = u.clamp(0.0, 1.0)
        ue = u.pow(self.eta)
        return ue / (ue + (1.0 - u).pow(self.eta)).pow(1.0 / self.eta)


class Pow(Distortion):
    """Power distortion: ``u^(1/(1+|eta|))`` for ``eta >= 0`` (risk-seeking), else
    ``1 - (1 - u)^(1/(1+|eta|))`` (risk-averse).

    Args:
        eta (float or Tensor): the power's parameter (``-2`` is the usual risk-averse
            choice); a tensor gives each sample its own (as :class:`CVaR`'s ``alpha``).

    Examples:
        >>> import torch
        >>> Pow(-1.0)(torch.tensor([0.75]))
        tensor([0.5000])
    """

    name = "pow"

    def __init__(self, eta: float | torch.Tensor = -2.0) -> None:
        self.eta = _check_finite("Pow eta", eta)

    def sample_map(self, u: torch.Tensor) -> torch.Tensor:
        u = u.clamp(0.0, 1.0)
        if not isinstance(self.eta, torch.Tensor):
            exponent = 1.0 / (1.0 + abs(self.eta))
            return u.pow(exponent) if self.eta >= 0 else 1.0 - (1.0 - u).pow(exponent)
        exponent = 1.0 / (1.0 + self.eta.abs())
        return torch.where(self.eta >= 0, u.pow(exponent), 1.0 - (1.0 - u).pow(exponent))

    def weight(self, tau: torch.Tensor) -> torch.Tensor:
        tau = tau.clamp(0.0, 1.0)
        if not isinstance(self.eta, torch.Tensor):
            k = 1.0 + abs(self.eta)
            return k * (tau if self.eta >= 0 else 1.0 - tau).pow(k - 1.0)
        k = 1.0 + self.eta.abs()
        return k * torch.where(self.eta >= 0, tau, 1.0 - tau).pow(k - 1.0)


class CallableDistortion(Distortion):
    """Wraps any callable ``u -> tau`` (a torch function of a tensor) as a distortion.

    Its :meth:`weight` uses the numerical inverse of the base class, so it requires the
    callable to be non-decreasing and differentiable by autograd.

    Examples:
        >>> import torch
        >>> d = CallableDistortion(lambda u: u * u)
        >>> d(torch.tensor([0.5]))
        tensor([0.2500])
    """

    name = "callable"

    def __init__(self, fn: Callable[[torch.Tensor], torch.Tensor]) -> None:
        if not callable(fn):
            raise TypeError(f"A distortion must be callable u -> tau, got {type(fn).__name__}.")
        self.fn = fn

    def sample_map(self, u: torch.Tensor) -> torch.Tensor:
        return self.fn(u)


_REGISTRY: dict[str, type[Distortion]] = {
    "neutral": Neutral,
    "cvar": CVaR,
    "wang": Wang,
    "cpw": CPW,
    "pow": Pow,
}

DistortionLike = str | Distortion | Callable[[torch.Tensor], torch.Tensor]


def make_distortion(name: str, **params: float) -> Distortion:
    """Builds a distortion from its name (``neutral``, ``cvar``, ``wang``, ``cpw``, ``pow``).

    Examples:
        >>> make_distortion("CVaR", alpha=0.1)
        CVaR(alpha=0.1)
    """
    key = name.lower().replace("-", "").replace("_", "")
    if key not in _REGISTRY:
        raise ValueError(f"Unknown distortion {name!r}; choose one of {sorted(_REGISTRY)}.")
    try:
        return _REGISTRY[key](**params)
    except TypeError as err:
        raise TypeError(f"Bad parameters {params} for distortion {name!r}: {err}") from err


def as_distortion(spec: DistortionLike, **params: float) -> Distortion:
    """Turns a name (with parameters), a :class:`Distortion` or a callable into a distortion.

    Examples:
        >>> as_distortion("wang", eta=-0.75)
        Wang(eta=-0.75)
        >>> as_distortion(CVaR(0.2))
        CVaR(alpha=0.2)
    """
    if isinstance(spec, str):
        return make_distortion(spec, **params)
    if params:
        raise TypeError("Distortion parameters are only accepted with a distortion name.")
    if isinstance(spec, Distortion):
        return spec
    if callable(spec):
        return CallableDistortion(spec)
    raise TypeError(
        f"Expected a distortion name, a Distortion or a callable u -> tau, got {type(spec).__name__}."
    )


def fixed_quantile_weights(
    distortion: Distortion, num_quantiles: int, *, device=None, dtype=torch.float32
) -> tuple[torch.Tensor, torch.Tensor]:
    """Quantile levels ``tau_i = (i - 1/2) / n`` and normalised weights ``w(tau_i) / sum w``.

    ``sum_i weights_i * Z(tau_i)`` is the fixed-quantile estimate of the distorted expectation.

    Examples:
        >>> taus, weights = fixed_quantile_weights(CVaR(0.5), 4)
        >>> taus
        tensor([0.1250, 0.3750, 0.6250, 0.8750])
        >>> weights
        tensor([0.5000, 0.5000, 0.0000, 0.0000])
    """
    if num_quantiles < 1:
        raise ValueError(f"num_quantiles must be at least 1, got {num_quantiles}.")
    taus = (torch.arange(num_quantiles, device=device, dtype=dtype) + 0.5) / num_quantiles
    weights = distortion.weight(taus)
    total = weights.sum()
    if not torch.isfinite(total) or total <= 0:
        raise ValueError(
            f"{distortion!r} puts no weight on the {num_quantiles} grid levels; use more quantiles."
        )
    return taus, weights / total
