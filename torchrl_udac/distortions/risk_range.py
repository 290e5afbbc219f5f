"""Ranges of risk levels: one distortion's parameter over ``[low, high]``, the levels a
risk-conditioned actor is trained on and can act at."""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass

import torch

from torchrl_udac.distortions.maps import _REGISTRY, Distortion, DistortionLike, as_distortion

__all__ = ["RANGED_PARAMETERS", "RiskRange", "distortion_or_range", "make_risk_range"]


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
