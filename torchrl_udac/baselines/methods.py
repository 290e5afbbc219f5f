"""The offline methods of the Risky PointMass comparison, by command-line name.

``"udac"`` is UDAC as configured; ``"udac-neutral"`` and ``"udac-noguidance"`` are its ablations
(configurations of :func:`~torchrl_udac.trainers.make_udac`: the neutral distortion, and
classifier guidance switched off at sampling); ``"iql"``, ``"cql"`` and ``"td3bc"`` are TorchRL's
own offline losses built by :func:`make_baseline`.
"""

from __future__ import annotations

from collections.abc import Callable, Mapping
from typing import Any

from torchrl_udac.baselines.algorithm import OfflineAlgorithm
from torchrl_udac.baselines.cql import make_cql
from torchrl_udac.baselines.iql import make_iql
from torchrl_udac.baselines.td3bc import make_td3bc

__all__ = [
    "BASELINES",
    "METHODS",
    "UDAC_VARIANTS",
    "canonical_method",
    "is_baseline",
    "make_baseline",
    "make_method",
    "udac_variant_kwargs",
]

#: Command-line name of each method and its name in tables.
METHODS: dict[str, str] = {
    "udac": "UDAC",
    "udac-neutral": "UDAC-neutral",
    "udac-noguidance": "UDAC-noguidance",
    "iql": "IQL",
    "cql": "CQL",
    "td3bc": "TD3+BC",
}

#: Builders of TorchRL's offline losses.
BASELINES: dict[str, Callable[..., OfflineAlgorithm]] = {
    "iql": make_iql,
    "cql": make_cql,
    "td3bc": make_td3bc,
}

#: What each UDAC variant sets in :func:`~torchrl_udac.trainers.make_udac`'s arguments.
UDAC_VARIANTS: dict[str, dict[str, Any]] = {
    "udac": {},
    "udac-neutral": {"distortion": "neutral", "distortion_params": None},
    "udac-noguidance": {"guidance_scale": 0.0},
}


def canonical_method(name: str) -> str:
    """The command-line name of a method, from either of its names (case-insensitive).

    Examples:
        >>> canonical_method("UDAC"), canonical_method("TD3+BC"), canonical_method("iql")
        ('udac', 'td3bc', 'iql')
    """
    lowered = str(name).strip().lower()
    for key, label in METHODS.items():
        if lowered in (key, label.lower()):
            return key
    raise ValueError(f"Unknown method {name!r}: choose one of {', '.join(METHODS)}.")


def is_baseline(name: str) -> bool:
    """Whether ``name`` is one of TorchRL's losses (not a UDAC variant).

    Examples:
        >>> is_baseline("cql"), is_baseline("udac-neutral")
        (True, False)
    """
    return canonical_method(name) in BASELINES


def udac_variant_kwargs(name: str, kwargs: Mapping[str, Any]) -> dict[str, Any]:
    """``make_udac`` keyword arguments of the UDAC variant ``name``: ``kwargs`` with the
    variant's settings applied over them.

    Examples:
        >>> udac_variant_kwargs("udac-noguidance", {"guidance_scale": 2.0, "lam": 0.25})
        {'guidance_scale': 0.0, 'lam': 0.25}
    """
    key = canonical_method(name)
    if key not in UDAC_VARIANTS:
        raise ValueError(f"{name!r} is not a UDAC variant ({', '.join(UDAC_VARIANTS)}).")
    return {**dict(kwargs), **UDAC_VARIANTS[key]}


def make_baseline(
    name: str,
    observation_dim: int,
    action_dim: int,
    action_low: Any,
    action_high: Any,
    **kwargs: Any,
) -> OfflineAlgorithm:
    """Builds the TorchRL baseline ``name`` (``"iql"``, ``"cql"`` or ``"td3bc"``).

    Examples:
        >>> make_baseline("TD3+BC", 4, 2, -0.1, 0.1, hidden=8).name
        'TD3+BC'
    """
    key = canonical_method(name)
    if key not in BASELINES:
        raise ValueError(
            f"{name!r} is not a TorchRL baseline; choose one of {', '.join(BASELINES)} (UDAC "
            "variants are built by torchrl_udac.trainers.make_udac)."
        )
    return BASELINES[key](observation_dim, action_dim, action_low, action_high, **kwargs)


def make_method(
    name: str,
    observation_dim: int,
    action_dim: int,
    action_low: Any,
    action_high: Any,
    **kwargs: Any,
) -> OfflineAlgorithm:
    """Builds the method ``name`` (any of :data:`METHODS`) as an :class:`OfflineAlgorithm`: a UDAC
    variant with :func:`~torchrl_udac.trainers.build_udac` (``kwargs`` are then its arguments,
    the variant's settings already applied, see :func:`udac_variant_kwargs`), a baseline with
    :func:`make_baseline`. The bundle is named after the method.

    Examples:
        >>> make_method("udac-neutral", 4, 2, -0.1, 0.1, hidden=8, num_steps=2).name
        'UDAC-neutral'
        >>> make_method("iql", 4, 2, -0.1, 0.1, hidden=8).name
        'IQL'
    """
    key = canonical_method(name)
    if key in BASELINES:
        return make_baseline(key, observation_dim, action_dim, action_low, action_high, **kwargs)
    from torchrl_udac.trainers.builder import build_udac

    algorithm = build_udac(observation_dim, action_dim, action_low, action_high, **kwargs)
    algorithm.name = METHODS[key]
    return algorithm
