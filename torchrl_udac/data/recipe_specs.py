"""The recipes' names and what each one builds: its dataset id, default budget, environment
and SAC schedule (see :mod:`torchrl_udac.data.recipes`)."""

from __future__ import annotations

from dataclasses import dataclass
from functools import partial

from torchrl_udac.data.store import validate_dataset_id
from torchrl_udac.envs import RISKY_ANT_ID, RISKY_POINTMASS_ID

__all__ = [
    "DSAC_PUBLISHED_QUANTILES",
    "DSAC_QUANTILES",
    "MUJOCO_ENVS",
    "recipe_dataset_id",
    "recipe_env_id",
    "sac_schedule",
]

#: Recipe prefix -> Gymnasium id of the MuJoCo recipes.
MUJOCO_ENVS = {"halfcheetah": "HalfCheetah-v5", "hopper": "Hopper-v5", "walker2d": "Walker2d-v5"}
_LEVELS = ("medium", "expert", "mixed")
#: Quantile levels per sample of the distributional behaviour policy's critic loss. DSAC's IQN
#: critics use 32; with 256-wide layers per level that is about 1.3 updates/s on one CPU thread
#: (a 10 900-step run of about two hours; 43 minutes on two), and 8 keep it near ten minutes on
#: two threads.
DSAC_QUANTILES = 8
#: DSAC's own number of quantile levels per sample, used by ``riskypointmass-dsac32``.
DSAC_PUBLISHED_QUANTILES = 32


@dataclass(frozen=True)
class _Spec:
    """Where a recipe writes its dataset, its default budget and the environment it runs on;
    ``epoch`` > 0 marks a SAC replay recipe (epoch length, critic kind and its quantile levels).
    """

    namespace: str
    name: str
    default_budget: int
    env_id: str
    epoch: int = 0
    critic: str = "q"
    num_quantiles: int = DSAC_QUANTILES

    @property
    def behaviour(self) -> str:
        """The behaviour policy of a replay recipe: ``"SAC"`` or ``"distributional SAC"``."""
        return "distributional SAC" if self.critic == "quantile" else "SAC"


def _specs() -> dict[str, _Spec]:
    pointmass = partial(
        _Spec,
        "torchrl_udac/riskypointmass",
        default_budget=10_900,
        env_id=RISKY_POINTMASS_ID,
        epoch=100,
    )
    specs = {
        "riskypointmass": pointmass("sac-replay"),
        "riskypointmass-dsac": pointmass("dsac-replay", critic="quantile"),
        "riskypointmass-dsac32": pointmass(
            "dsac32-replay", critic="quantile", num_quantiles=DSAC_PUBLISHED_QUANTILES
        ),
        "riskyant": _Spec(
            "torchrl_udac/riskyant", "sac-replay", 1_000_800, RISKY_ANT_ID, epoch=200
        ),
    }
    for env, env_id in MUJOCO_ENVS.items():
        for level in _LEVELS:
            specs[f"{env}-{level}"] = _Spec(f"torchrl_udac/{env}", level, 1_000_000, env_id)
    return specs


_SPECS = _specs()


def recipe_dataset_id(recipe: str, *, seed: int = 0, budget: int | None = None) -> str:
    """The Minari id a recipe writes for a seed and budget.

    The default budget gives ``<namespace>/<name>-seed<seed>-v0``; any other budget adds
    ``-budget<budget>`` so that small test datasets never shadow the full ones.

    Examples:
        >>> recipe_dataset_id("riskypointmass", seed=0)
        'torchrl_udac/riskypointmass/sac-replay-seed0-v0'
        >>> recipe_dataset_id("halfcheetah-medium", seed=1, budget=5000)
        'torchrl_udac/halfcheetah/medium-budget5000-seed1-v0'
    """
    spec = _spec(recipe)
    parts = [spec.name]
    if budget is not None and int(budget) != spec.default_budget:
        parts.append(f"budget{int(budget)}")
    parts.append(f"seed{int(seed)}")
    return validate_dataset_id(f"{spec.namespace}/{'-'.join(parts)}-v0")


def _spec(recipe: str) -> _Spec:
    if recipe not in _SPECS:
        raise KeyError(f"Unknown recipe {recipe!r}; known recipes: {', '.join(sorted(_SPECS))}.")
    return _SPECS[recipe]


def recipe_env_id(recipe: str) -> str:
    """The Gymnasium id of the environment a recipe's data comes from, where its policies are
    evaluated.

    Examples:
        >>> recipe_env_id("riskypointmass-dsac")
        'torchrl_udac/RiskyPointMass-v0'
        >>> recipe_env_id("hopper-medium")
        'Hopper-v5'
    """
    return _spec(recipe).env_id


def sac_schedule(budget: int, random_steps: int, epoch: int) -> tuple[int, int]:
    """Warm-up and epoch lengths for a SAC run of ``budget`` steps.

    Full budgets keep the recipe's ``random_steps`` and ``epoch`` (``budget - random_steps``
    must be a multiple of ``epoch``); a budget below ``random_steps + epoch`` (tests) must be a
    multiple of 10 and uses epochs of ``budget // 10`` steps and two epochs of warm-up.

    Examples:
        >>> sac_schedule(10_900, 1_000, 100)
        (1000, 100)
        >>> sac_schedule(50, 1_000, 100)
        (10, 5)
    """
    budget = int(budget)
    if budget >= random_steps + epoch:
        if (budget - random_steps) % epoch:
            raise ValueError(
                f"budget {budget} must be {random_steps} warm-up steps plus a whole number of "
                f"{epoch}-step epochs (e.g. {random_steps + epoch * ((budget - random_steps) // epoch)})."
            )
        return random_steps, epoch
    if budget < 10 or budget % 10:
        raise ValueError(
            f"A small budget ({budget} < {random_steps + epoch}) must be a positive multiple of 10."
        )
    small_epoch = budget // 10
    return 2 * small_epoch, small_epoch
