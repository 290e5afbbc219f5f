"""Distortion maps against closed forms computed independently (Python's statistics module)."""

from __future__ import annotations

import math
from statistics import NormalDist

import pytest
import torch

from torchrl_udac.distortions import (
    CPW,
    CallableDistortion,
    CVaR,
    Neutral,
    Pow,
    RiskRange,
    Wang,
    as_distortion,
    distortion_or_range,
    fixed_quantile_weights,
    make_distortion,
    make_risk_range,
)

U = torch.linspace(0.001, 0.999, 199, dtype=torch.float64)
STD = NormalDist()


def closed_forms():
    return [
        (Neutral(), lambda u: u),
        (CVaR(0.1), lambda u: 0.1 * u),
        (CVaR(0.5), lambda u: 0.5 * u),
        (Wang(-0.75), lambda u: STD.cdf(STD.inv_cdf(u) - 0.75)),
        (Wang(0.4), lambda u: STD.cdf(STD.inv_cdf(u) + 0.4)),
        (CPW(0.71), lambda u: u**0.71 / (u**0.71 + (1 - u) ** 0.71) ** (1 / 0.71)),
        (Pow(-2.0), lambda u: 1 - (1 - u) ** (1 / 3)),
        (Pow(1.5), lambda u: u ** (1 / 2.5)),
    ]


@pytest.mark.parametrize("distortion,expected", closed_forms())
def test_sampling_map_matches_closed_form(distortion, expected):
    got = distortion(U)
    want = torch.tensor([expected(u) for u in U.tolist()], dtype=torch.float64)
    torch.testing.assert_close(got, want, rtol=1e-5, atol=1e-6)


@pytest.mark.parametrize("distortion", [d for d, _ in closed_forms()])
def test_monotone_and_into_unit_interval(distortion):
    u = torch.linspace(0.0, 1.0, 1001, dtype=torch.float64)
    tau = distortion(u)
    assert (tau >= 0).all() and (tau <= 1).all()
    assert (tau[1:] - tau[:-1] >= -1e-12).all()


@pytest.mark.parametrize("distortion", [d for d, _ in closed_forms()])
def test_weight_is_density_of_tau(distortion):
    """The weight integrates to 1 and equals the finite-difference derivative of g^-1."""
    grid = torch.linspace(1e-4, 1 - 1e-4, 20001, dtype=torch.float64)
    w = distortion.weight(grid)
    integral = torch.trapezoid(w, grid).item()
    assert integral == pytest.approx(1.0, abs=2e-2)
    # density at interior points via finite differences of the (bisection) inverse map
    base = CallableDistortion(distortion.sample_map)
    pts = torch.tensor([0.03, 0.05, 0.2, 0.5, 0.8], dtype=torch.float64)
    h = 1e-4
    fd = (base.inverse_map(pts + h) - base.inverse_map(pts - h)) / (2 * h)
    support = distortion(torch.tensor([1.0], dtype=torch.float64)).item()
    inside = pts < support - 2 * h
    torch.testing.assert_close(distortion.weight(pts)[inside], fd[inside], rtol=2e-3, atol=1e-3)


def test_cvar_weight_closed_form():
    w = CVaR(0.2).weight(torch.tensor([0.05, 0.19, 0.21, 0.9]))
    torch.testing.assert_close(w, torch.tensor([5.0, 5.0, 0.0, 0.0]))


def test_callable_weight_is_zero_outside_the_range_of_its_map():
    """A callable mapping onto ``[0, alpha]`` has CVaR's density, not a uniform one."""
    callable_cvar, cvar = CallableDistortion(lambda u: 0.2 * u), CVaR(0.2)
    tau = torch.tensor([0.05, 0.19, 0.21, 0.9])
    torch.testing.assert_close(callable_cvar.weight(tau), cvar.weight(tau))
    for got, want in zip(
        fixed_quantile_weights(callable_cvar, 10), fixed_quantile_weights(cvar, 10)
    ):
        torch.testing.assert_close(got, want)
    shifted = CallableDistortion(lambda u: 0.5 + 0.5 * u)
    torch.testing.assert_close(shifted.weight(tau), torch.tensor([0.0, 0.0, 0.0, 2.0]))


def test_fixed_quantile_weights_cvar_of_gaussian():
    mu, sigma, alpha = 1.0, 2.0, 0.1
    taus, weights = fixed_quantile_weights(CVaR(alpha), 10000, dtype=torch.float64)
    quantiles = torch.tensor([mu + sigma * STD.inv_cdf(t) for t in taus.tolist()])
    estimate = (weights * quantiles).sum().item()
    closed = mu - sigma * STD.pdf(STD.inv_cdf(alpha)) / alpha
    assert estimate == pytest.approx(closed, abs=1e-2)


def test_factory_and_conversion():
    assert isinstance(make_distortion("neutral"), Neutral)
    assert make_distortion("CVaR", alpha=0.25).alpha == 0.25
    assert make_distortion("wang", eta=-0.75).eta == -0.75
    assert isinstance(as_distortion(lambda u: u**2), CallableDistortion)
    d = CVaR(0.3)
    assert as_distortion(d) is d
    with pytest.raises(ValueError, match="Unknown distortion"):
        make_distortion("var")
    with pytest.raises(TypeError, match="Bad parameters"):
        make_distortion("cvar", eta=1.0)
    with pytest.raises(TypeError):
        as_distortion(3.0)


@pytest.mark.parametrize(
    "factory",
    [
        lambda: CVaR(0.0),
        lambda: CVaR(1.5),
        lambda: CVaR(-0.1),
        lambda: CVaR(math.nan),
        lambda: CPW(0.1),
        lambda: Wang(math.inf),
        lambda: Pow(math.nan),
    ],
)
def test_out_of_range_parameters_raise(factory):
    with pytest.raises(ValueError):
        factory()


# ------------------------------------------------------------- per-sample levels and ranges
@pytest.mark.parametrize(
    "cls, values",
    [(CVaR, [0.05, 0.3, 1.0]), (Wang, [-1.5, -0.2, 0.4]), (CPW, [0.5, 0.71, 1.2]),
     (Pow, [-2.0, 0.0, 1.5])],
)  # fmt: skip
def test_a_tensor_parameter_gives_each_sample_its_own_distortion(cls, values):
    levels = torch.tensor(values, dtype=torch.float64).unsqueeze(-1)  # [3, 1]
    u = U.expand(len(values), -1)  # [3, 199]
    together = cls(levels)(u)
    for row, value in enumerate(values):
        torch.testing.assert_close(together[row], cls(value)(U))
    taus = torch.tensor([0.02, 0.5, 0.9], dtype=torch.float64)
    weights = cls(levels).weight(taus.expand(len(values), -1))
    for row, value in enumerate(values):
        torch.testing.assert_close(weights[row], cls(value).weight(taus))


def test_a_tensor_parameter_is_validated():
    with pytest.raises(ValueError, match=r"CVaR alpha must lie in \(0, 1\]"):
        CVaR(torch.tensor([[0.5], [1.5]]))
    with pytest.raises(ValueError, match="finite"):
        Wang(torch.tensor([float("nan")]))


def test_a_range_is_refused_where_one_level_is_expected():
    with pytest.raises(TypeError, match="risk-conditioned"):
        make_distortion("cvar", alpha=(0.05, 1.0))


def test_risk_range_draws_cvar_levels_log_uniformly_and_wang_levels_uniformly():
    torch.manual_seed(0)
    cvar = make_risk_range("cvar", alpha=(0.05, 1.0))
    alphas = cvar.sample((200_000,), dtype=torch.float64)
    assert alphas.min() >= 0.05 and alphas.max() <= 1.0
    # log-uniform: P(alpha < 0.1) = log(2) / log(20)
    assert (alphas < 0.1).double().mean().item() == pytest.approx(
        math.log(2) / math.log(20), abs=0.005
    )
    wang = make_risk_range("wang", eta=(-1.5, 0.0))
    etas = wang.sample((200_000,), dtype=torch.float64)
    assert (etas < -0.75).double().mean().item() == pytest.approx(0.5, abs=0.005)
    assert wang.feature(torch.tensor([-1.5, -0.75, 0.0])).tolist() == [-1.0, 0.0, 1.0]
    assert cvar.feature(torch.tensor([math.sqrt(0.05)])).item() == pytest.approx(0.0, abs=1e-6)


def test_risk_range_default_and_check():
    assert make_risk_range("cvar", alpha=(0.05, 1.0)).default == 0.1
    assert make_risk_range("cvar", alpha=(0.25, 1.0)).default == 0.25  # moved into the range
    assert make_risk_range("wang", eta=(-1.5, 0.0)).default == -0.75
    with pytest.raises(ValueError, match=r"outside the range \[-1.5, 0.0\]"):
        make_risk_range("wang", eta=(-1.5, 0.0)).check(0.5)
    levels = make_risk_range("cvar", alpha=(0.05, 1.0)).distortion(0.2)
    assert isinstance(levels, CVaR) and levels.alpha == 0.2


@pytest.mark.parametrize(
    "name, params, error, message",
    [
        ("neutral", {"alpha": (0.1, 1.0)}, ValueError, "no parameter to condition"),
        ("cvar", {"eta": (0.1, 1.0)}, TypeError, "'alpha' alone"),
        ("cvar", {"alpha": (0.0, 1.0)}, ValueError, r"alpha must lie in \(0, 1\]"),
        ("cvar", {"alpha": (0.5, 0.5)}, ValueError, "low < high"),
        ("cvar", {"alpha": (0.1, 0.5, 1.0)}, ValueError, "two numbers"),
        ("cpw", {"eta": (0.1, 1.0)}, ValueError, "at least 0.28"),
        ("nope", {"alpha": (0.1, 1.0)}, ValueError, "Unknown distortion"),
    ],
)
def test_bad_ranges_are_refused(name, params, error, message):
    with pytest.raises(error, match=message):
        distortion_or_range(name, params)


def test_distortion_or_range():
    assert isinstance(distortion_or_range("wang", {"eta": -0.5}), Wang)
    assert distortion_or_range("cvar", {"alpha": [0.05, 1.0]}) == RiskRange(
        "cvar", "alpha", 0.05, 1.0, "log"
    )
    with pytest.raises(TypeError, match="with a distortion name"):
        distortion_or_range(CVaR(0.1), {"alpha": (0.05, 1.0)})
