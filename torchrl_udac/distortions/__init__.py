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

from torchrl_udac.distortions.maps import (
    CPW,
    CallableDistortion,
    CVaR,
    Distortion,
    DistortionLike,
    Neutral,
    Pow,
    Wang,
    as_distortion,
    fixed_quantile_weights,
    make_distortion,
)
from torchrl_udac.distortions.risk_range import (
    RANGED_PARAMETERS,
    RiskRange,
    distortion_or_range,
    make_risk_range,
)

__all__ = [
    "CPW",
    "CVaR",
    "CallableDistortion",
    "Distortion",
    "DistortionLike",
    "Neutral",
    "Pow",
    "RANGED_PARAMETERS",
    "RiskRange",
    "Wang",
    "as_distortion",
    "distortion_or_range",
    "fixed_quantile_weights",
    "make_distortion",
    "make_risk_range",
]
