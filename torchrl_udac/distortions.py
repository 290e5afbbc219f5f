"""Distortion risk measures for distributional actor losses.

A distortion risk measure ``D`` of a return distribution ``Z`` is estimated the way
IQN does it (Dabney et al., 2018, "Implicit Quantile Networks for Distributional
Reinforcement Learning"): draw ``u ~ U(0, 1)``, map it through the distortion's
*sampling function* ``tau = g(u)``, and average the return quantiles ``Z(tau)``::

    D(Z) = E_u[ Z(g(u)) ] = integral of Z(tau) w(tau) d tau,   w = d g^{-1} / d tau.

``w`` is the *weight form* (the density of ``tau = g(U)``), used by the fixed-quantile
estimator ``sum_i w(tau_i) Z(tau_i) / sum_i w(tau_i)`` on a grid of quantile levels.

Conventions (those of the IQN paper, which this module follows exactly):

===========  =============================================================  ===========
name         sampling function ``g(u)``                                      risk-averse
===========  =============================================================  ===========
neutral      ``u``                                                           --
cvar(a)      ``a * u``                                                       ``a = 0.1``
wang(eta)    ``Phi(Phi^-1(u) + eta)``                                        ``eta < 0``
cpw(eta)     ``u^eta / (u^eta + (1 - u)^eta)^(1 / eta)``                     ``eta = 0.71``
pow(eta)     ``u^(1/(1+|eta|))`` if ``eta >= 0`` else ``1 - (1-u)^(1/(1+|eta|))``  ``eta < 0``
===========  =============================================================  ===========

Mapping to other code bases: a Wang distortion written with ``+eta`` as risk-averse equals
``Wang(-eta)`` here; a "CPW" implemented as the inverse of the map above is not this one;
a CVaR whose weights are clamped (e.g. at 5) optimises a different quantity than
``CVaR(alpha)`` here, which averages exactly the lowest ``alpha`` fraction.

Examples:
    >>> import torch
    >>> from torchrl_udac.distortions import make_distortion
    >>> cvar = make_distortion("cvar", alpha=0.1)
    >>> cvar(torch.tensor([0.0, 0.5, 1.0]))
    tensor([0.0000, 0.0500, 0.1000])
    >>> make_distortion("wang", eta=-0.75)(torch.tensor([0.5])).round(decimals=4)
    tensor([0.2266])
"""

from __future__ import annotations

import math
from collections.abc import Callable, Sequence
from dataclasses import dataclass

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
    "RiskRange",
    "Wang",
    "as_distortion",
    "distortion_or_range",
    "fixed_quantile_weights",
    "make_distortion",
    "make_risk_range",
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


#: The parameter of each distortion that a risk-conditioned actor can take as an input, and how
#: training draws it from its range: CVaR's ``alpha`` log-uniformly (the distorted value
#: changes as ``1 / alpha``: from ``[0.05, 1]`` a uniform draw would put 5 % of the samples
#: below 0.1 and a log-uniform one 23 %, as much as on each other factor of 2), the shifts and
#: curvatures of the others uniformly.
RANGED_PARAMETERS: dict[str, tuple[str, str]] = {
    "cvar": ("alpha", "log"),
    "wang": ("eta", "linear"),
    "cpw": ("eta", "linear"),
    "pow": ("eta", "linear"),
}


@dataclass(frozen=True)
class RiskRange:
    """A range of one distortion's parameter: the risk levels of a risk-conditioned actor.

    Training draws each sample's level from ``[low, high]`` (:meth:`sample`, log-uniformly for
    CVaR's ``alpha``, uniformly otherwise, see :data:`RANGED_PARAMETERS`); the actor sees the
    level through :meth:`feature`, its position in the range mapped to ``[-1, 1]``; the loss
    reads the critic at :meth:`distortion`'s levels, one distortion per sample. Built from a
    name and a range by :func:`make_risk_range`, as :func:`make_distortion` builds one level.

    Attributes:
        name (str): the distortion (``"cvar"``, ``"wang"``, ``"cpw"`` or ``"pow"``).
        param (str): its parameter (``"alpha"`` or ``"eta"``).
        low (float): the range's lower end.
        high (float): its upper end (``> low``).
        scale (str): ``"log"`` or ``"linear"``: how levels are drawn and fed to the actor.

    Examples:
        >>> import torch
        >>> levels = make_risk_range("cvar", alpha=(0.05, 1.0))
        >>> levels
        RiskRange(name='cvar', param='alpha', low=0.05, high=1.0, scale='log')
        >>> levels.feature(torch.tensor([0.05, 1.0]))
        tensor([-1.,  1.])
        >>> levels.distortion(torch.tensor([[0.1], [1.0]]))(torch.tensor([[1.0], [1.0]]))
        tensor([[0.1000],
                [1.0000]])
        >>> levels.default
        0.1
    """

    name: str
    param: str
    low: float
    high: float
    scale: str

    def _coordinate(self, value: torch.Tensor | float) -> torch.Tensor | float:
        if self.scale == "log":
            return torch.log(value) if isinstance(value, torch.Tensor) else math.log(value)
        return value

    def feature(self, level: torch.Tensor) -> torch.Tensor:
        """The actor's input for ``level``: its position in the range, in ``[-1, 1]`` (on the
        log scale for a log-scaled range)."""
        low, high = self._coordinate(self.low), self._coordinate(self.high)
        return 2.0 * (self._coordinate(level) - low) / (high - low) - 1.0

    def sample(
        self,
        shape: Sequence[int],
        *,
        device: torch.device | str | None = None,
        dtype: torch.dtype | None = None,
        generator: torch.Generator | None = None,
    ) -> torch.Tensor:
        """``shape`` levels drawn from the range (log-uniformly or uniformly, per ``scale``)."""
        u = torch.rand(*shape, device=device, dtype=dtype, generator=generator)
        low, high = self._coordinate(self.low), self._coordinate(self.high)
        value = low + (high - low) * u
        value = value.exp() if self.scale == "log" else value
        return value.clamp(self.low, self.high)  # the exp's last bit may step outside

    def check(self, level: float) -> float:
        """``level`` as a float, or a clear error when it lies outside the range."""
        level = float(level)
        if not self.low <= level <= self.high:
            raise ValueError(
                f"Risk level {self.param}={level} lies outside the range [{self.low}, "
                f"{self.high}] this {self.name} actor was trained on; choose a level in it."
            )
        return level

    @property
    def default(self) -> float:
        """The level a risk-conditioned actor acts at when none is fixed: the distortion's own
        default (CVaR 0.1, Wang -0.75, CPW 0.71, Pow -2), moved into the range if outside."""
        usual = _REGISTRY[self.name]().__dict__[self.param]
        return min(max(usual, self.low), self.high)

    def distortion(self, level: float | torch.Tensor) -> Distortion:
        """The distortion at ``level``: a number (checked against the range) or a tensor of
        per-sample levels drawn by :meth:`sample` (valid by construction and not checked
        again, which would synchronise an accelerator at every step)."""
        cls = _REGISTRY[self.name]
        if not isinstance(level, torch.Tensor):
            return cls(**{self.param: self.check(level)})
        distortion = cls.__new__(cls)
        setattr(distortion, self.param, level)
        return distortion


def _range_ends(value) -> tuple[float, float] | None:
    if isinstance(value, (tuple, list)):
        if len(value) != 2:
            raise ValueError(
                f"A range of risk levels is (low, high), two numbers; got {tuple(value)}."
            )
        return float(value[0]), float(value[1])
    return None


def make_risk_range(name: str, **params) -> RiskRange:
    """Builds a :class:`RiskRange` from a distortion's name and one parameter's ``(low, high)``.

    Both ends must be valid parameters of the distortion, and ``low < high``.

    Examples:
        >>> make_risk_range("wang", eta=(-1.5, 0.0))
        RiskRange(name='wang', param='eta', low=-1.5, high=0.0, scale='linear')
    """
    key = name.lower().replace("-", "").replace("_", "")
    if key not in _REGISTRY:
        raise ValueError(f"Unknown distortion {name!r}; choose one of {sorted(_REGISTRY)}.")
    if key not in RANGED_PARAMETERS:
        raise ValueError(
            f"Distortion {name!r} has no parameter to condition the actor on; a range applies "
            f"to {sorted(RANGED_PARAMETERS)}."
        )
    param, scale = RANGED_PARAMETERS[key]
    if set(params) != {param}:
        raise TypeError(
            f"A range of {name!r} levels is given for its parameter {param!r} alone, as "
            f"{{{param!r}: (low, high)}}; got {params}."
        )
    ends = _range_ends(params[param])
    if ends is None:
        raise TypeError(f"{name} {param} must be a range (low, high), got {params[param]!r}.")
    low, high = ends
    for end in ends:
        _REGISTRY[key](**{param: end})  # each end a valid parameter, or its own clear error
    if not low < high:
        raise ValueError(
            f"The range of {name} {param} must have low < high, got ({low}, {high}); for one "
            "level pass a number."
        )
    return RiskRange(key, param, low, high, scale)


def distortion_or_range(spec: DistortionLike, params: dict | None = None) -> Distortion | RiskRange:
    """What a loss's ``distortion`` and ``distortion_params`` arguments describe: a
    :class:`RiskRange` when a parameter is a range ``(low, high)`` (a risk-conditioned actor),
    else the distortion (:func:`as_distortion`).

    Examples:
        >>> distortion_or_range("cvar", {"alpha": 0.1})
        CVaR(alpha=0.1)
        >>> distortion_or_range("cvar", {"alpha": [0.05, 1.0]}).scale
        'log'
    """
    params = dict(params or {})
    if any(isinstance(value, (tuple, list)) for value in params.values()):
        if not isinstance(spec, str):
            raise TypeError(
                "A range of risk levels is given with a distortion name, e.g. "
                "distortion='cvar', distortion_params={'alpha': (0.05, 1.0)}."
            )
        return make_risk_range(spec, **params)
    return as_distortion(spec, **params)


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
