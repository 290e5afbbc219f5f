"""The ``udac`` command line: build datasets, train, evaluate and report.

* ``udac collect <recipe>``: build a dataset recipe (see :data:`torchrl_udac.data.RECIPES`).
* ``udac train``: the default job is Risky PointMass end to end: build the dataset if it is not
  cached, train UDAC (or, with ``--method``, one of its ablations ``udac-neutral`` and
  ``udac-noguidance`` or one of TorchRL's ``iql``, ``cql``, ``td3bc``), evaluate 100 episodes, print the risk table (mean, median, CVaR_0.1,
  violations, duration) and write the figures (trajectories, return histogram, learning
  curves) and ``results.json`` into ``--output-dir``. Every field of :class:`TrainConfig` is a
  flag (``--steps``, ``--seed``, ``--lam``, ``--distortion``, ``--device``, ...).
* ``udac evaluate --checkpoint FILE``: evaluate a checkpoint written by ``udac train``.
* ``udac report RUN_DIR ...``: the risk table (mean (std) over runs of the same method) and the
  learning curves of finished runs.
* ``udac sweep``: a grid of ``udac train`` runs on Ray, and its risk table (see
  :mod:`torchrl_udac.sweep`).
"""

from __future__ import annotations

import argparse
import contextlib
import csv
import io
import json
import math
import os
import signal
import sys
from collections.abc import Iterator, Mapping, Sequence
from contextlib import contextmanager
from dataclasses import asdict, dataclass, fields, replace
from functools import partial
from pathlib import Path
from typing import Any

import torch

from torchrl_udac._atomic import atomic_write_text
from torchrl_udac.flags import add_dataclass_flags, optional

__all__ = [
    "DEFAULT_STEPS",
    "RESUMABLE_SETTINGS",
    "TrainConfig",
    "build_parser",
    "evaluate_checkpoint",
    "evaluation_env",
    "load_trained",
    "main",
]

#: Default gradient steps of ``udac train``. The prior work trains 10 000 steps of batch 256 on
#: Risky PointMass. A default UDAC step (twin IQN critics of width 64 with 32 x 32 quantile pairs,
#: a 5-step diffusion chain sampled twice, batch 256) runs at about 14 steps/s on the idle 2-core
#: CPU (``benchmarks/update_throughput.py``) and at 4 to 7 steps/s on one thread beside other
#: runs; building the dataset (10 900 SAC steps) takes a few minutes. 2 000 steps keep building,
#: training and evaluating within about 15 minutes on a shared machine; pass ``--steps 10000`` for
#: the prior work's budget (25 to 40 minutes on one thread).
DEFAULT_STEPS = 2000


@dataclass
class TrainConfig:
    """Configuration of ``udac train``; every field is a command-line flag (``--field-name``).

    Attributes:
        recipe: dataset recipe built (or reused) when ``dataset_id`` is not given.
        dataset_id: a stored Minari dataset to train on instead of the recipe's.
        dataset_budget: the recipe's budget (``None``: the benchmark's).
        dataset_seed: seed of the recipe.
        datasets_root: Minari datasets root (default ``$MINARI_DATASETS_PATH`` or ``~/.minari``).
        env_id: evaluation environment (default: the recipe's environment).
        reward_preset: stochastic-reward preset (``paper`` or ``oraac``, MuJoCo tasks): the
            training data is relabelled once with it (penalties drawn with ``dataset_seed``)
            and the evaluation environment applies the same rule; the preset's level
            (``expert``, ``mixed`` or ``medium``) is read from the dataset's name.
        method: ``udac`` (default), ``udac-neutral`` (neutral distortion), ``udac-noguidance``
            (guidance scale 0), or TorchRL's ``iql``, ``cql``, ``td3bc`` (see
            :mod:`torchrl_udac.baselines`: their recipes' networks, learning rates and loss
            settings; of the flags below they use ``hidden``, ``gamma``, ``tau``,
            ``clip_grad_norm``, ``batch_size`` and the data and evaluation flags).
        name: the run's row label in tables (default: the method's, e.g. ``UDAC``, ``IQL``).
        steps: gradient steps, classifier pre-training included.
        batch_size: transitions per gradient step.
        seed: seed of the training run.
        device: torch device.
        threads: torch threads for the run, restored afterwards (``None`` or 0: the current
            count).
        lam: perturbation scale ``lambda``.
        distortion: ``cvar``, ``wang``, ``cpw``, ``pow`` or ``neutral``.
        distortion_params: JSON object of the distortion's parameters (``""``: its default,
            CVaR alpha 0.1); a range such as ``{"alpha": [0.05, 1.0]}`` trains one
            risk-conditioned model for every level in it (``udac evaluate --risk-level``
            chooses the level; the run's own evaluations act at the range's default level,
            see :class:`~torchrl_udac.distortions.RiskRange`).
        hidden: hidden width of the behaviour, classifier and perturbation networks (three
            hidden layers each), and of the baselines' networks.
        critic_hidden: hidden width of UDAC's quantile critic (three hidden layers).
        diffusion_steps: diffusion steps ``N``.
        guidance_scale: classifier guidance scale (0: no guidance at sampling).
        label: guidance labels: ``top_return``, ``no_risk`` or ``none`` (no classifier).
        label_horizon: horizon of the ``no_risk`` label.
        classifier_pretrain_steps: classifier-only steps before joint training.
        actor_warmup_steps: steps after the classifier's pre-training that train the critics and
            the behaviour model but not the actor (0, the default: none, as published). UDAC
            methods only.
        critic_lr, behavior_lr, actor_lr: Adam learning rates.
        tau: soft target update rate.
        clip_grad_norm: gradient norm clipping (``None``: none).
        gamma: discount.
        num_quantiles: quantile levels of the critic loss (``N = K``).
        num_tau_samples: levels of the distorted actor objective.
        estimator: how the actor estimates the distorted expectation: ``sample`` (levels
            ``g(u)`` for uniform ``u``) or ``weights`` (a fixed grid weighted by the
            distortion's density); see :class:`~torchrl_udac.objectives.DistortedActorLoss`.
        critic_reduction: how the actor combines the two critics' quantiles: ``min``
            (elementwise minimum, the default) or ``first`` (the first critic only).
        perturbation_penalty: weight of a penalty on the perturbation network's pre-``tanh``
            output (0, the default: none, as published); see
            :class:`~torchrl_udac.objectives.DistortedActorLoss`.
        conservative_weight: weight of CODAC's conservative term on the quantile critics (0, the
            default: none, as published); see
            :class:`~torchrl_udac.objectives.QuantileCriticLoss`. UDAC methods only.
        conservative_actions: uniform actions per sample in that term.
        conservative_policy_actions: actions of the current policy per sample in that term
            (each costs one diffusion chain); ``--conservative-actions 0`` with ``P`` here makes
            the critics pessimistic about the policy's own actions only.
        n_step: steps of the critic's targets (1, the default: one-step, as published); ``n``
            turns the training data into ``n``-step transitions
            (:func:`~torchrl_udac.data.n_step_transitions_`, after the guidance labels are
            computed). UDAC methods only.
        normalize_observations: normalise observations with the dataset's statistics.
        reward_scale: factor applied to the dataset's rewards.
        eval_episodes: episodes of the final evaluation.
        eval_interval: steps between periodic evaluations (0: none).
        eval_interval_episodes: episodes of each periodic evaluation.
        eval_seed: seed of every evaluation.
        eval_num_envs: environments stepped together during evaluation (one batched policy call
            per step; each contributes a fixed share of the episodes).
        log_interval: steps between logged training records.
        logger: TorchRL logger: ``csv`` (default, no extra install), ``tensorboard`` or ``wandb``
            (each needs its package installed).
        checkpoint_interval: steps between checkpoints (0: only the final one).
        check_finite_every: steps between two checks that the losses, gradients and
            parameters are finite (1, the default: every step; 0: never). A NaN or an infinity
            stops the run at that step, naming the loss, and the last finite checkpoint stays.
            On a GPU each check waits for the device.
        output_dir: where logs, checkpoint, results and figures go. A run holds an exclusive
            lock on it (``run.lock``): a second run into the same folder is refused.
        resume: continue from ``output_dir/checkpoint.pt`` when it exists. Refused when a
            setting differs from the checkpoint's, except those of
            :data:`RESUMABLE_SETTINGS`, and when the dataset's arrays differ from those the
            checkpoint was trained on.
        overwrite: start over in an ``output_dir`` that holds a run (its ``checkpoint.pt`` or
            ``results.json``): the old run's files are moved into ``output_dir/replaced-<n>``
            before the new run writes anything; without it or ``resume`` such a folder is
            refused.
        progress: show a progress bar.
        plots: write the figures.
    """

    recipe: str = "riskypointmass"
    dataset_id: str | None = None
    dataset_budget: int | None = None
    dataset_seed: int = 0
    datasets_root: str | None = None
    env_id: str | None = None
    reward_preset: str | None = None
    method: str = "udac"
    name: str | None = None
    steps: int = DEFAULT_STEPS
    batch_size: int = 256
    seed: int = 0
    device: str = "cpu"
    threads: int | None = None
    lam: float = 0.25
    distortion: str = "cvar"
    distortion_params: str = ""
    hidden: int = 256
    critic_hidden: int = 64
    diffusion_steps: int = 5
    guidance_scale: float = 0.0
    label: str = "top_return"
    label_horizon: int = 10
    classifier_pretrain_steps: int = 50
    actor_warmup_steps: int = 0
    critic_lr: float = 1e-3
    behavior_lr: float = 1e-3
    actor_lr: float = 1e-4
    tau: float = 0.005
    clip_grad_norm: float | None = None
    gamma: float = 0.99
    num_quantiles: int = 32
    num_tau_samples: int = 8
    estimator: str = "sample"
    critic_reduction: str = "min"
    perturbation_penalty: float = 0.0
    conservative_weight: float = 0.0
    conservative_actions: int = 10
    conservative_policy_actions: int = 1
    n_step: int = 1
    normalize_observations: bool = False
    reward_scale: float = 1.0
    eval_episodes: int = 100
    eval_interval: int = 50
    eval_interval_episodes: int = 10
    eval_seed: int = 1000
    eval_num_envs: int = 10
    log_interval: int = 10
    logger: str = "csv"
    checkpoint_interval: int = 50
    check_finite_every: int = 1
    output_dir: str = "runs/udac-riskypointmass"
    resume: bool = False
    overwrite: bool = False
    progress: bool = True
    plots: bool = True

    @property
    def method_key(self) -> str:
        """The method's command-line name (``--method`` is case-insensitive)."""
        from torchrl_udac.baselines import canonical_method

        return canonical_method(self.method)

    @property
    def display_name(self) -> str:
        """The run's row label in tables."""
        from torchrl_udac.baselines import METHODS

        return self.name or METHODS[self.method_key]

    @property
    def pretrain_steps(self) -> int:
        """The classifier's pre-training steps this run takes (none without labels)."""
        return 0 if self.label == "none" else min(self.classifier_pretrain_steps, self.steps)

    def validate(self) -> None:
        """Refuses flags that cannot train, with an error naming the flag: unknown names
        (method, recipe, distortion and its parameters, label, ...), numbers that are not
        finite, out of range or not positive, and combinations that cannot train.

        ``udac train`` calls it before the dataset is loaded or built and before anything is
        written, so a wrong flag costs no collection time and leaves no run folder.
        """
        from torchrl_udac.baselines import is_baseline

        _check_names(self)
        _check_numbers(self)
        if self.threads is not None and self.threads < 0:
            raise ValueError(
                f"--threads must be positive (or 0: keep the current count), got {self.threads}."
            )
        if self.resume and self.overwrite:
            raise ValueError(
                "--resume continues the run in --output-dir and --overwrite replaces it; pass one."
            )
        method = self.method_key
        baseline = is_baseline(method)
        if baseline and self.n_step != 1:
            raise ValueError(
                f"--n-step applies to the UDAC methods; {method} builds its own one-step "
                "targets. Leave --n-step at 1."
            )
        if baseline and self.conservative_weight:
            raise ValueError(
                f"--conservative-weight applies to the UDAC methods; {method} is not UDAC's "
                "quantile critic (CQL has its own term). Leave --conservative-weight at 0."
            )
        sampled = (self.conservative_actions, self.conservative_policy_actions)
        if min(sampled) < 0 or sum(sampled) < 1:
            raise ValueError(
                "--conservative-actions and --conservative-policy-actions must be >= 0 with at "
                f"least one action in all, got {sampled[0]} and {sampled[1]}."
            )
        if baseline and self.actor_warmup_steps:
            raise ValueError(
                f"--actor-warmup-steps applies to the UDAC methods; {method} has its own "
                "schedule. Leave --actor-warmup-steps at 0."
            )
        if baseline:
            return
        pretrain = self.pretrain_steps
        if self.actor_warmup_steps and pretrain + self.actor_warmup_steps >= self.steps:
            raise ValueError(
                f"--actor-warmup-steps {self.actor_warmup_steps} (after {pretrain} classifier "
                f"pre-training steps) leaves no actor update in --steps {self.steps}; use fewer "
                "warm-up steps or more steps."
            )

    def baseline_kwargs(self) -> dict[str, Any]:
        """Keyword arguments of the TorchRL baseline's builder (see
        :func:`~torchrl_udac.baselines.make_baseline`)."""
        return {
            "hidden": self.hidden,
            "gamma": self.gamma,
            "tau": self.tau,
            "clip_grad_norm": self.clip_grad_norm,
        }

    def parsed_distortion_params(self) -> dict[str, Any] | None:
        """``--distortion-params`` as a dict (``None`` when empty); refuses anything but a JSON
        object."""
        if not self.distortion_params:
            return None
        try:
            params = json.loads(self.distortion_params)
        except json.JSONDecodeError:
            params = None
        if not isinstance(params, dict):
            raise ValueError(
                f"--distortion-params must be a JSON object such as '{{\"alpha\": 0.1}}', got "
                f"{self.distortion_params!r}."
            )
        return params

    def model_kwargs(self) -> dict[str, Any]:
        """Keyword arguments of :func:`~torchrl_udac.trainers.make_udac` (the ``--method``
        variant's settings applied)."""
        from torchrl_udac.baselines import udac_variant_kwargs

        params = self.parsed_distortion_params()
        kwargs = {
            "lam": self.lam,
            "num_steps": self.diffusion_steps,
            "hidden": self.hidden,
            "critic_hidden": self.critic_hidden,
            "guidance_scale": self.guidance_scale,
            "num_classes": None if self.label == "none" else 2,
            "distortion": self.distortion,
            "distortion_params": params,
            "num_tau_samples": self.num_tau_samples,
            "estimator": self.estimator,
            "critic_reduction": self.critic_reduction,
            "perturbation_penalty": self.perturbation_penalty,
            "conservative_weight": self.conservative_weight,
            "num_conservative_actions": self.conservative_actions,
            "num_policy_actions": self.conservative_policy_actions,
            "num_quantiles": self.num_quantiles,
            "num_target_quantiles": self.num_quantiles,
            "gamma": self.gamma,
        }
        return udac_variant_kwargs(self.method_key, kwargs)


#: Settings of ``udac train`` that ``--resume`` lets differ from the checkpoint's: how long
#: the run goes on (``steps``, at least the checkpoint's step), what it evaluates, logs,
#: checkpoints and shows, where its folders are (the data guard compares the arrays, not the
#: path), and the thread count (the last bits of the numbers may then differ). Every other
#: setting must be the checkpoint's.
RESUMABLE_SETTINGS = (
    "steps",
    "threads",
    "datasets_root",
    "eval_episodes",
    "eval_interval",
    "log_interval",
    "checkpoint_interval",
    "check_finite_every",
    "output_dir",
    "resume",
    "overwrite",
    "progress",
    "plots",
)


def _flag(name: str) -> str:
    return "--" + name.replace("_", "-")


#: ``{field: (lowest, highest, lowest included)}``: ``None`` is no bound; the highest bound is
#: always included.
_RANGES: dict[str, tuple[float | None, float | None, bool]] = {
    "steps": (1, None, True),
    "batch_size": (1, None, True),
    "dataset_budget": (1, None, True),
    "lam": (0, 1, True),
    "hidden": (1, None, True),
    "critic_hidden": (1, None, True),
    "diffusion_steps": (1, None, True),
    "guidance_scale": (0, None, True),
    "label_horizon": (1, None, True),
    "classifier_pretrain_steps": (0, None, True),
    "actor_warmup_steps": (0, None, True),
    "critic_lr": (0, None, False),
    "behavior_lr": (0, None, False),
    "actor_lr": (0, None, False),
    "tau": (0, 1, False),
    "clip_grad_norm": (0, None, False),
    "gamma": (0, 1, True),
    "num_quantiles": (1, None, True),
    "num_tau_samples": (1, None, True),
    "perturbation_penalty": (0, None, True),
    "conservative_weight": (0, None, True),
    "n_step": (1, None, True),
    "reward_scale": (0, None, False),
    "eval_episodes": (1, None, True),
    "eval_interval": (0, None, True),
    "eval_interval_episodes": (1, None, True),
    "eval_num_envs": (1, None, True),
    "log_interval": (0, None, True),
    "checkpoint_interval": (0, None, True),
    "check_finite_every": (0, None, True),
}


def _check_numbers(config: TrainConfig) -> None:
    """Every number of ``config`` finite and in its range (:data:`_RANGES`)."""
    for field in fields(config):
        value = getattr(config, field.name)
        if isinstance(value, bool) or not isinstance(value, int | float):
            continue
        if not math.isfinite(value):
            raise ValueError(f"{_flag(field.name)} must be a finite number, got {value}.")
        if field.name not in _RANGES:
            continue
        low, high, closed = _RANGES[field.name]
        too_low = low is not None and (value < low if closed else value <= low)
        if too_low or (high is not None and value > high):
            if high is None:
                wanted = f"{'at least' if closed else 'greater than'} {low}"
            else:
                wanted = f"in {'[' if closed else '('}{low}, {high}]"
            raise ValueError(f"{_flag(field.name)} must be {wanted}, got {value}.")


def _check_names(config: TrainConfig) -> None:
    """Every name of ``config`` known: method, recipe, reward preset, distortion (built with its
    parameters), label, estimator, critic reduction, logger and device."""
    from torchrl_udac.data import RECIPES
    from torchrl_udac.envs.stochastic_rewards import PRESETS

    _ = config.method_key  # raises on an unknown method
    if config.dataset_id is None and config.recipe not in RECIPES:
        raise ValueError(
            f"Unknown --recipe {config.recipe!r}: choose one of {', '.join(RECIPES)}, or pass "
            "--dataset-id."
        )
    if config.reward_preset is not None and config.reward_preset not in PRESETS:
        raise ValueError(
            f"--reward-preset must be one of {', '.join(PRESETS)} (or none), got "
            f"{config.reward_preset!r}."
        )
    for name, allowed in (
        ("label", _LABELS),
        ("estimator", _ESTIMATORS),
        ("critic_reduction", _CRITIC_REDUCTIONS),
        ("logger", _LOGGERS),
    ):
        if getattr(config, name) not in allowed:
            raise ValueError(
                f"{_flag(name)} must be one of {', '.join(allowed)}, got {getattr(config, name)!r}."
            )
    from torchrl_udac.trainers import check_udac_distortion

    try:
        check_udac_distortion(
            config.distortion, config.parsed_distortion_params(), config.estimator
        )
    except (TypeError, ValueError) as err:
        raise ValueError(f"--distortion {config.distortion!r}: {err}") from None
    try:
        torch.device(config.device)
    except RuntimeError as err:
        raise ValueError(f"--device {config.device!r} is not a torch device: {err}") from None


def _check_resumable(
    checkpoint: Path, saved: Mapping[str, Any], step: int, config: TrainConfig
) -> None:
    """Refuses to resume the checkpoint (its ``saved`` config, at ``step``) with settings that
    differ from its own, except :data:`RESUMABLE_SETTINGS`, naming each."""
    from torchrl_udac.trainers import CheckpointError

    differ = []
    for field in fields(TrainConfig):
        if field.name in RESUMABLE_SETTINGS:
            continue
        before = saved.get(field.name, field.default)  # a setting newer than the checkpoint
        now = getattr(config, field.name)
        if field.name == "method":
            from torchrl_udac.baselines import canonical_method

            before, now = canonical_method(before), canonical_method(now)
        if before != now:
            differ.append(f"{_flag(field.name)} {now!r} (the checkpoint's: {before!r})")
    before_steps = saved.get("steps", config.steps)
    old = replace(
        config,
        steps=before_steps,
        classifier_pretrain_steps=saved.get(
            "classifier_pretrain_steps", config.classifier_pretrain_steps
        ),
    )
    if not differ and old.pretrain_steps != config.pretrain_steps:
        differ.append(
            f"--steps {config.steps} changes the classifier's pre-training from "
            f"{old.pretrain_steps} to {config.pretrain_steps} steps"
        )
    if differ:
        raise CheckpointError(
            f"--resume refuses settings that differ from those {checkpoint} was trained with: "
            f"{'; '.join(differ)}. Only {', '.join(_flag(n) for n in RESUMABLE_SETTINGS)} may "
            "change on --resume; pass the checkpoint's settings (its config.json), or start a "
            "new run in another --output-dir."
        )
    if config.steps < step:
        raise CheckpointError(
            f"{checkpoint} is at step {step}, beyond --steps {config.steps}; pass --steps "
            f"{step} or more."
        )


# ---------------------------------------------------------------------------------- parsing
_LABELS = ("top_return", "no_risk", "none")
_LOGGERS = ("csv", "tensorboard", "wandb")
_ESTIMATORS = ("sample", "weights")  # as DistortedActorLoss accepts them
_CRITIC_REDUCTIONS = ("min", "first")


def _add_config_flags(parser: argparse.ArgumentParser) -> None:
    add_dataclass_flags(
        parser,
        TrainConfig,
        choices={
            "label": _LABELS,
            "logger": _LOGGERS,
            "estimator": _ESTIMATORS,
            "critic_reduction": _CRITIC_REDUCTIONS,
        },
        help={
            "method": (
                "(udac, udac-neutral, udac-noguidance, iql, cql or td3bc; case-insensitive, "
                "table names such as UDAC or TD3+BC are accepted)"
            ),
            "threads": "(torch threads for the run; 0 or none: the current count)",
            "steps": (
                "(fewer than the prior work's 10 000: this keeps the job, dataset build "
                "included, within about 15 minutes on a shared 2-core CPU)"
            ),
            "resume": (
                "(continue the run in --output-dir; every setting must be the checkpoint's "
                f"except {', '.join(_flag(n) for n in RESUMABLE_SETTINGS)}, and the dataset's "
                "arrays must be those it was trained on)"
            ),
            "overwrite": (
                "(start over in a folder that holds a run; its files are moved into "
                "<output-dir>/replaced-<n> first)"
            ),
            "check_finite_every": (
                "(steps between two checks that losses, gradients and parameters are "
                "finite; 1: every step, 0: never; on a GPU each check waits for the device)"
            ),
        },
    )


def build_parser() -> argparse.ArgumentParser:
    """The ``udac`` argument parser.

    Examples:
        >>> args = build_parser().parse_args(["train", "--steps", "5", "--clip-grad-norm", "none"])
        >>> args.steps, args.clip_grad_norm, args.lam
        (5, None, 0.25)
    """
    parser = argparse.ArgumentParser(prog="udac", description=__doc__.split("\n\n")[0])
    sub = parser.add_subparsers(dest="command", required=True)

    collect = sub.add_parser("collect", help="build a dataset recipe")
    collect.add_argument("recipe", help="a recipe name (e.g. riskypointmass)")
    collect.add_argument("--seed", type=int, default=0)
    collect.add_argument("--budget", type=optional(int), default=None)
    collect.add_argument("--datasets-root", default=None)
    collect.add_argument("--force", action="store_true", help="rebuild a stored dataset")

    train = sub.add_parser("train", help="train UDAC, evaluate, write tables and figures")
    _add_config_flags(train)

    evaluate = sub.add_parser("evaluate", help="evaluate a checkpoint of `udac train`")
    evaluate.add_argument("--checkpoint", required=True)
    evaluate.add_argument(
        "--episodes", type=int, default=None, help="default: the run's --eval-episodes"
    )
    evaluate.add_argument("--seed", type=int, default=None, help="default: the run's eval seed")
    evaluate.add_argument("--output-dir", default=None, help="default: <run>/evaluation")
    evaluate.add_argument("--device", default="cpu")
    evaluate.add_argument(
        "--threads",
        type=optional(int),
        default=None,
        help="torch threads (default: the run's --threads, so that on the machine that trained "
        "it the run's final evaluation repeats exactly)",
    )
    evaluate.add_argument("--guidance-scale", type=optional(float), default=None)
    evaluate.add_argument(
        "--risk-level",
        type=float,
        default=None,
        help="the level (e.g. CVaR alpha) a risk-conditioned model acts at, within the range "
        "it was trained on (default: the range's default level; output in "
        "<run>/evaluation-risk-<level>)",
    )
    evaluate.add_argument("--plots", action=argparse.BooleanOptionalAction, default=True)
    evaluate.add_argument(
        "--stochastic",
        action="store_true",
        help="evaluate under TorchRL's RANDOM exploration (UDAC: sampled behaviour actions) "
        "instead of the deterministic policy",
    )

    report = sub.add_parser("report", help="tables and figures from finished runs")
    report.add_argument("runs", nargs="+", help="run directories of `udac train`")
    report.add_argument("--output-dir", default=None, help="where to write the report")
    report.add_argument("--plots", action=argparse.BooleanOptionalAction, default=True)

    from torchrl_udac.sweep import add_sweep_parser

    add_sweep_parser(sub)
    return parser


# ---------------------------------------------------------------------------------- helpers
def _recipe_env(recipe: str) -> str:
    from torchrl_udac.data import recipe_env_id

    try:
        return recipe_env_id(recipe)
    except KeyError:
        raise ValueError(f"No environment is known for recipe {recipe!r}; pass --env-id.") from None


def _label_fn(config: TrainConfig):
    from torchrl_udac.data import no_risk_label, top_return_label

    if config.label not in _LABELS:
        raise ValueError(f"--label must be one of {_LABELS}, got {config.label!r}.")
    if config.label == "top_return":
        return top_return_label
    if config.label == "no_risk":
        return partial(no_risk_label, horizon=config.label_horizon)
    return None


def _write_csv(path: Path, records: Sequence[dict[str, Any]]) -> None:
    if not records:
        return
    keys = list(records[0])
    buffer = io.StringIO()
    writer = csv.DictWriter(buffer, fieldnames=keys)
    writer.writeheader()
    writer.writerows(records)
    atomic_write_text(path, buffer.getvalue(), parents=True)


def _make_eval_env(
    env_id: str,
    reward_preset: str | None,
    device: str,
    stats: Any,
    num_envs: int = 1,
    level: str = "medium",
):
    from torchrl.envs import SerialEnv, TransformedEnv

    from torchrl_udac.data import observation_norm_transform
    from torchrl_udac.envs import make_env

    if num_envs < 1:
        raise ValueError(f"--eval-num-envs must be at least 1, got {num_envs}.")
    factory = partial(make_env, env_id, reward_preset=reward_preset, level=level, device=device)
    env = factory() if num_envs == 1 else SerialEnv(num_envs, factory)
    if stats is not None:
        env = TransformedEnv(env, observation_norm_transform(stats))
    return env


@contextmanager
def torch_threads(count: int | None) -> Iterator[None]:
    """Runs the block on ``count`` torch threads (``None`` or 0: the current count, as ``udac
    train`` reads ``--threads``), then restores the count it found. Evaluating a checkpoint on its
    run's ``--threads`` repeats the run's numbers on the machine that trained it: another count
    rounds the networks' sums differently, which can move the returns."""
    if count is not None and count < 0:
        raise ValueError(f"The torch thread count must be positive (or 0: keep it), got {count}.")
    before = torch.get_num_threads()
    if count:
        torch.set_num_threads(count)
    try:
        yield
    finally:
        torch.set_num_threads(before)


def _close_keeping_threads(env, *, quiet: bool = False) -> None:
    """Closes an evaluation environment now, not whenever it is garbage-collected, and keeps
    torch's thread count. TorchRL's batched environments (``SerialEnv``, ``ParallelEnv``) set
    the count when they close, to the smaller of the count when torchrl was imported and the
    current count plus their number of environments; left to the collector, a ``--threads 1``
    command run in a process that goes on (a notebook, the tests) would change the caller's
    count at some later moment. ``quiet``: an error of the closing itself is dropped (while
    another error is on its way, so that it is the one shown)."""
    threads = torch.get_num_threads()
    try:
        if not getattr(env, "is_closed", False):
            env.close()
    except Exception:
        if not quiet:
            raise
    finally:
        torch.set_num_threads(threads)


def _table(metrics_by_method: dict[str, list[dict[str, float]]], env_id: str):
    from torchrl_udac.envs import NAVIGATION_TASKS
    from torchrl_udac.evaluation import PAPER_RISKY_NAVIGATION, results_table

    task = NAVIGATION_TASKS.get(env_id, {}).get("task")
    paper = None
    if task in PAPER_RISKY_NAVIGATION:
        quoted = PAPER_RISKY_NAVIGATION[task]
        paper = {m: quoted[m] for m in ("UDAC", *metrics_by_method) if m in quoted}
    columns = ["mean", "median", "cvar_0.1", "violations", "duration"]
    return results_table(metrics_by_method, columns, paper=paper)


def _display_name(method: str) -> str:
    from torchrl_udac.baselines import METHODS, canonical_method

    return METHODS[canonical_method(method)]


def _env_observations(result: Any, stats: Any) -> Any:
    """``result`` with its recorded observations as the environment gives them, before the
    observation normalisation of the evaluation environment (``stats``: its ``loc`` and
    ``scale``, or ``None`` when there is none), so that the trajectory figure shows positions.

    Examples:
        >>> import numpy as np
        >>> from tensordict import TensorDict
        >>> from torchrl_udac.evaluation import EvaluationResult
        >>> result = EvaluationResult(np.zeros(1), np.ones(1, int), np.zeros(1, bool),
        ...                           observations=[np.array([[0.0, 1.0], [2.0, -1.0]])])
        >>> stats = TensorDict({"loc": torch.tensor([0.5, 1.0]),
        ...                     "scale": torch.tensor([0.25, 2.0])}, [])
        >>> _env_observations(result, stats).observations[0].tolist()
        [[0.5, 3.0], [1.0, -1.0]]
    """
    from tensordict import TensorDict

    from torchrl_udac.data import denormalize_observations_

    if stats is None or result.observations is None:
        return result
    stats = stats.cpu()
    raw = [
        denormalize_observations_(
            TensorDict({"observation": torch.from_numpy(path.copy())}, [len(path)]),
            stats,
            keys=["observation"],
        )["observation"].numpy()
        for path in result.observations
    ]
    return replace(result, observations=raw)


def _finish(
    result: Any,
    *,
    env_id: str,
    method: str,
    output_dir: Path,
    history: Sequence[dict[str, Any]],
    plots: bool,
    extra: dict[str, Any],
    observation_stats: Any = None,
) -> dict[str, Any]:
    """Prints the risk table and writes results.json, results.md and the figures.

    ``observation_stats``: the normalisation of the evaluation environment's observations, if
    any; the trajectory figure undoes it.
    """
    metrics = {k: float(v) for k, v in result.metrics.items()}
    table = _table({method: [metrics]}, env_id)
    print(table.to_markdown(), end="")
    summary = {
        "method": method,
        "env_id": env_id,
        "metrics": metrics,
        "returns": [float(r) for r in result.returns],
        "lengths": [int(n) for n in result.lengths],
        **extra,
    }
    output_dir.mkdir(parents=True, exist_ok=True)
    atomic_write_text(output_dir / "results.json", json.dumps(summary, indent=1))
    table.write(output_dir / "results.md")
    if plots:
        from torchrl_udac.envs import NAVIGATION_TASKS
        from torchrl_udac.evaluation import (
            plot_learning_curves,
            plot_return_histogram,
            plot_trajectories,
        )

        plot_return_histogram(result.returns, output_dir / "return_histogram.png", title=method)
        nav = NAVIGATION_TASKS.get(env_id)
        if nav is not None and result.observations is not None:
            plot_trajectories(
                _env_observations(result, observation_stats),
                output_dir / "trajectories.png",
                risky_center=nav["risky_center"],
                risky_radius=nav["risky_radius"],
                goal=nav["goal"],
                goal_radius=nav["goal_radius"],
                bounds=nav["bounds"],
                title=f"{method} on {nav['task']}",
            )
        if history:
            plot_learning_curves(list(history), output_dir / "learning_curves.png", title=method)
    return summary


# ---------------------------------------------------------------------------------- commands
def _collect(args: argparse.Namespace) -> int:
    from torchrl_udac.data import build_dataset

    dataset_id = build_dataset(
        args.recipe, seed=args.seed, budget=args.budget, root=args.datasets_root, force=args.force
    )
    for line in _provenance_lines(dataset_id, args.datasets_root):
        print(line, file=sys.stderr)
    print(dataset_id)
    return 0


def _provenance_lines(dataset_id: str, root: str | None) -> list[str]:
    """What a stored dataset holds (the digest of its arrays) and what built it, if recorded."""
    from minari import MinariDataset

    from torchrl_udac.data import dataset_digest, dataset_path

    lines = [f"[collect] data digest (SHA-256 of the arrays): {dataset_digest(dataset_id, root)}"]
    meta = MinariDataset(dataset_path(dataset_id, root) / "data").storage.metadata
    build = (meta.get("torchrl_udac") or {}).get("build")
    if build:
        lines.append(
            f"[collect] built with torch {build['torch']}, CPU kernels {build['cpu_capability']}, "
            f"{build['torch_threads']} torch threads (a CPU whose kernels round differently "
            "builds other data from the same seed)"
        )
    return lines


def _make_logger(kind: str, output_dir: Path):
    """The TorchRL logger named ``kind``, writing under ``output_dir/logs``."""
    from torchrl.record.loggers import get_logger

    if kind not in _LOGGERS:
        raise ValueError(f"--logger must be one of {_LOGGERS}, got {kind!r}.")
    try:
        return get_logger(kind, logger_name=str(output_dir), experiment_name="logs")
    except ImportError as err:
        raise ImportError(
            f"--logger {kind} needs its package (`pip install {kind}`); --logger csv needs none."
        ) from err


def _train(config: TrainConfig) -> dict[str, Any]:
    """``udac train``: the run on ``config.threads`` torch threads, holding the lock of its
    ``--output-dir``; the caller's count is back afterwards (a notebook or a grid run in one
    process keeps its own). A SIGTERM ends the run like a Ctrl-C (``SystemExit``), so that the
    dataset's scratch copy is removed and the lock released. Started by ``torchrun``, the run is
    data-parallel over its processes (see :mod:`torchrl_udac.trainers.distributed`); only rank 0
    holds the lock, writes files and returns the results (the other ranks return ``{}``)."""
    from torchrl_udac._run_folder import lock_run_folder
    from torchrl_udac.trainers.distributed import DataParallel

    config.validate()  # before any dataset is built or file written
    parallel = DataParallel.from_env(config.device)
    try:
        parallel.share(config.batch_size)
        lock = lock_run_folder(config.output_dir) if parallel.is_main else contextlib.nullcontext()
        with _terminate_cleanly(), torch_threads(config.threads), lock:
            return _train_validated(config, parallel)
    finally:
        parallel.close()


@contextlib.contextmanager
def _terminate_cleanly() -> Iterator[None]:
    """Within the block, SIGTERM raises ``SystemExit(143)`` in the main thread (elsewhere it is
    left alone), so that ``finally`` blocks and exit handlers run."""
    import threading

    if threading.current_thread() is not threading.main_thread():
        yield
        return

    def _exit(signum: int, frame: Any) -> None:
        raise SystemExit(128 + signum)

    before = signal.signal(signal.SIGTERM, _exit)
    try:
        yield
    finally:
        signal.signal(signal.SIGTERM, before)


def _train_validated(config: TrainConfig, parallel: Any = None) -> dict[str, Any]:
    from torchrl_udac._run_folder import set_aside
    from torchrl_udac.baselines import is_baseline, make_baseline
    from torchrl_udac.data import (
        STEPS_KEY,
        build_dataset,
        check_dataset_matches_env,
        dataset_digest,
        load_minari_buffer,
    )
    from torchrl_udac.data.relabel_buffer import relabel_buffer
    from torchrl_udac.trainers import OfflineTrainer, load_checkpoint, make_udac, seed_everything
    from torchrl_udac.trainers.distributed import DataParallel

    parallel = parallel or DataParallel()
    main_rank = parallel.is_main
    device = parallel.device(config.device)
    method = config.method_key
    baseline = is_baseline(method)
    output_dir = Path(config.output_dir)
    held = [name for name in ("checkpoint.pt", "results.json") if (output_dir / name).is_file()]
    if held and not (config.resume or config.overwrite) and main_rank:
        raise FileExistsError(
            f"{output_dir} holds a run ({', '.join(held)}); pass --resume to continue it, "
            "--overwrite to start over and replace it, or another --output-dir."
        )
    checkpoint = output_dir / "checkpoint.pt"
    resuming = config.resume and checkpoint.is_file()
    trained_on = None
    if resuming:  # before any data is built: the checkpoint's settings and its digest
        payload = load_checkpoint(checkpoint)
        _check_resumable(checkpoint, payload["config"], payload["step"], config)
        trained_on = payload["extra"].get("dataset_sha256")
        del payload
    with parallel.main_first():  # rank 0 builds the data the others read
        dataset_id = config.dataset_id or build_dataset(
            config.recipe,
            seed=config.dataset_seed,
            budget=config.dataset_budget,
            root=config.datasets_root,
        )
    from torchrl_udac.envs import reward_level

    env_id = config.env_id or _recipe_env(config.recipe)
    level = reward_level(config.dataset_id or config.recipe)
    prepare = {
        "normalize_observations": config.normalize_observations,
        "reward_scale": config.reward_scale,
        "label_fn": None if baseline else _label_fn(config),
        "n_steps": config.n_step,
        "gamma": config.gamma,
    }
    raw = config.reward_preset is not None
    buffer = load_minari_buffer(
        dataset_id,
        batch_size=parallel.share(config.batch_size),
        root=config.datasets_root,
        device=device,
        **({} if raw else prepare),
    )
    if raw:  # the same rule as the evaluation environment, drawn once before training
        buffer = relabel_buffer(
            buffer, env_id, config.reward_preset, seed=config.dataset_seed, level=level, **prepare
        )
        penalties = int(buffer.data["next", "penalty"].sum())
        print(
            f"[udac] relabelled {len(buffer)} transitions ({config.reward_preset}, {level}): "
            f"{penalties} penalties drawn"
        )
    # from the stored arrays, not the metadata's record: data changed in place are caught
    digest = dataset_digest(dataset_id, config.datasets_root, recompute=True)
    if resuming:
        _check_same_data(checkpoint, trained_on, dataset_id, digest)
    data = buffer.data
    if config.n_step != 1:
        steps = data[STEPS_KEY].float().mean()
        print(f"[udac] {config.n_step}-step critic targets: {steps:.2f} steps per transition")
    obs_dim, act_dim = data["observation"].shape[-1], data["action"].shape[-1]
    space = buffer.action_space
    low = torch.as_tensor(space.low, dtype=torch.float32) if space is not None else -1.0
    high = torch.as_tensor(space.high, dtype=torch.float32) if space is not None else 1.0
    stats = buffer.observation_stats
    env = None  # rank 0 alone evaluates
    if main_rank:
        env = _make_eval_env(
            env_id, config.reward_preset, device, stats, config.eval_num_envs, level
        )
    try:
        if env is not None:  # before any network is built or step taken (rank 0 checks)
            check_dataset_matches_env(buffer, env)
        seed_everything(config.seed)
        if baseline:
            model_kwargs = config.baseline_kwargs()
            algorithm = make_baseline(method, obs_dim, act_dim, low, high, **model_kwargs)
            algorithm.stepper.check_finite_every = config.check_finite_every
            loss = algorithm.loss.to(device)
            model_kwargs = {"method": method, **algorithm.config}
            method_kwargs: dict[str, Any] = {
                "stepper": algorithm.stepper,
                "policy": algorithm.policy.to(device),
            }
        else:
            model_kwargs = config.model_kwargs()
            _, _, loss = make_udac(obs_dim, act_dim, low, high, **model_kwargs)
            loss = loss.to(device)
            method_kwargs = {
                "classifier_pretrain_steps": config.pretrain_steps,
                "actor_warmup_steps": config.actor_warmup_steps,
                "critic_lr": config.critic_lr,
                "behavior_lr": config.behavior_lr,
                "actor_lr": config.actor_lr,
                "tau": config.tau,
                "clip_grad_norm": config.clip_grad_norm,
                "check_finite_every": config.check_finite_every,
            }
        parallel.broadcast(loss)  # every rank starts from rank 0's networks
        if config.overwrite and main_rank:  # the old run's files go before the new run's
            moved = set_aside(output_dir)
            if moved is not None:
                print(f"[udac] --overwrite: the previous run's files are now in {moved}")
        history_file = output_dir / "eval_history.csv"
        trainer = OfflineTrainer(
            loss,
            buffer,
            total_steps=config.steps,
            **method_kwargs,
            seed=parallel.seed(config.seed),
            device=device,
            logger=_make_logger(config.logger, output_dir) if main_rank else None,
            log_interval=config.log_interval,
            eval_env=env,
            eval_interval=config.eval_interval if main_rank else 0,
            eval_episodes=config.eval_interval_episodes,
            eval_seed=config.eval_seed,
            checkpoint_path=checkpoint if main_rank else None,  # rank 0 alone writes
            checkpoint_interval=config.checkpoint_interval,
            config=asdict(config),
            extra={
                "model": {
                    "observation_dim": obs_dim,
                    "action_dim": act_dim,
                    "action_low": torch.as_tensor(low).expand(act_dim).clone(),
                    "action_high": torch.as_tensor(high).expand(act_dim).clone(),
                    **model_kwargs,
                },
                "dataset_id": dataset_id,
                "dataset_sha256": digest,
                "env_id": env_id,
                "reward_level": level,
                "observation_stats": None if stats is None else stats.to_dict(),
            },
            progress_bar=config.progress and main_rank,
            on_evaluation=lambda step, result: _write_csv(history_file, trainer.evaluations),
        )
        parallel.attach(trainer.stepper)  # gradients averaged over the ranks before each step
        if resuming:
            print(f"[udac] resuming {checkpoint} at step {trainer.resume(checkpoint)}")
            if parallel.world_size > 1:  # each rank's own stream again, from the step resumed at
                seed_everything(parallel.seed(config.seed, trainer.step))
        if main_rank:  # once a resume has been accepted, so that it describes the checkpoint
            atomic_write_text(output_dir / "config.json", json.dumps(asdict(config), indent=1))
        start_step = trainer.step
        run = trainer.train()
        if not main_rank:
            return {}
        rate = run["updates_per_second"]
        steps = f"{run['step']} steps"
        if start_step:  # a resumed run: this attempt's steps, time and rate
            steps = f"{run['step'] - start_step} steps (from step {start_step} to {run['step']})"
        print(f"[udac] {steps} in {run['wall_time']:.1f} s ({rate:.2f} updates/s)")
        result = trainer.evaluate(config.eval_episodes, record_observations=True)
    except BaseException:
        if env is not None:  # the error that stopped the run is the one shown
            _close_keeping_threads(env, quiet=True)
        raise
    if env is not None:
        _close_keeping_threads(env)
    return _finish(
        result,
        env_id=env_id,
        method=config.display_name,
        output_dir=output_dir,
        history=trainer.evaluations,
        plots=config.plots,
        observation_stats=stats,
        extra={
            "dataset_id": dataset_id,
            "dataset_sha256": digest,
            "algorithm": method,
            "seed": config.seed,
            "steps": run["step"],
            "train_wall_time_s": run["wall_time"],
            "updates_per_second": rate,
            "config": asdict(config),
            "evaluations": trainer.evaluations,
        },
    )


def _check_same_data(
    checkpoint: Path, trained_on: str | None, dataset_id: str, digest: str
) -> None:
    """Refuses to resume a run on other data than it was trained on (a rebuilt dataset, or
    arrays changed in place): ``trained_on`` is the checkpoint's digest, ``digest`` the one
    computed from the stored arrays now."""
    from torchrl_udac.trainers import CheckpointError

    if trained_on is not None and trained_on != digest:
        raise CheckpointError(
            f"{checkpoint} was trained on data with digest {trained_on}, but {dataset_id!r} "
            f"now holds data with digest {digest} (computed from its arrays): the dataset was "
            "rebuilt or changed, and another machine's kernels build other data from the same "
            "seed. Resume with the data it was trained on, or start a new run in another "
            "--output-dir."
        )


def load_trained(
    path: str | os.PathLike,
    *,
    device: str | torch.device = "cpu",
    guidance_scale: float | None = None,
) -> tuple[Any, Any, dict[str, Any]]:
    """Rebuilds the policy and the loss module of a ``udac train`` checkpoint.

    Returns ``(policy, loss, payload)``: the policy and the loss carry the checkpoint's weights
    (on ``device``), and ``payload`` is the checkpoint (see :mod:`torchrl_udac.trainers`), whose
    ``"config"`` is the run's :class:`TrainConfig` as a dictionary. ``guidance_scale`` replaces the
    run's classifier guidance scale (UDAC only).
    """
    from torchrl_udac.baselines import is_baseline, make_baseline
    from torchrl_udac.trainers import check_state_dict_matches, load_checkpoint, make_udac

    path = Path(path)
    payload = load_checkpoint(path, map_location=device)
    extra = payload["extra"]
    if "model" not in extra or "env_id" not in extra:
        raise ValueError(f"{path} was not written by `udac train` (no model/env description).")
    model = dict(extra["model"])
    method = model.pop("method", "udac")
    obs_dim, act_dim = model.pop("observation_dim"), model.pop("action_dim")
    low, high = model.pop("action_low"), model.pop("action_high")
    if is_baseline(method):
        if guidance_scale is not None:
            raise ValueError(f"guidance_scale (--guidance-scale) applies to UDAC, not to {method}.")
        algorithm = make_baseline(method, obs_dim, act_dim, low, high, **model)
        policy, loss = algorithm.policy, algorithm.loss
    else:
        if guidance_scale is not None:
            model["guidance_scale"] = guidance_scale
        policy, _, loss = make_udac(obs_dim, act_dim, low, high, **model)
    check_state_dict_matches(loss, payload["loss"], what=f"checkpoint {path}")
    loss.load_state_dict(payload["loss"])
    loss.to(device)
    policy.to(device)
    return policy, loss, payload


def _observation_stats(extra: Mapping[str, Any]):
    """The observation normalisation (``loc``, ``scale``) a checkpoint's run used, or ``None``."""
    from tensordict import TensorDict

    stats = extra.get("observation_stats")
    return None if stats is None else TensorDict(stats, batch_size=[])


def evaluation_env(payload: Mapping[str, Any], *, device: str | torch.device = "cpu"):
    """The evaluation environment of a ``udac train`` checkpoint (the ``payload`` that
    :func:`load_trained` returns), built as the run built it: same task, reward preset, batch of
    environments and observation normalisation. ``udac evaluate`` uses it."""
    extra, config = payload["extra"], payload["config"]
    return _make_eval_env(
        extra["env_id"],
        config.get("reward_preset"),
        str(device),
        _observation_stats(extra),
        config.get("eval_num_envs", 1),
        extra.get("reward_level", "medium"),
    )


def evaluate_checkpoint(
    payload: Mapping[str, Any],
    policy,
    *,
    episodes: int | None = None,
    seed: int | None = None,
    threads: int | None = None,
    deterministic: bool = True,
    alpha: float = 0.1,
    device: str | torch.device = "cpu",
):
    """Evaluates ``policy`` as the ``udac train`` run of ``payload`` (what :func:`load_trained`
    returns) evaluated it, with observations recorded: on :func:`evaluation_env`, over
    ``episodes`` episodes from ``seed`` (``None``: the run's ``--eval-episodes`` and
    ``--eval-seed``), on ``threads`` torch threads (``None``: the run's ``--threads``). The
    environment is closed before it returns and the caller's thread count is kept. With the
    defaults this repeats the run's final evaluation, the returns of its ``results.json``.

    Returns the :class:`~torchrl_udac.evaluation.EvaluationResult`. ``udac evaluate`` uses it.
    """
    from torchrl_udac.evaluation import evaluate_policy

    config = payload["config"]
    episodes = episodes if episodes is not None else config.get("eval_episodes", 100)
    seed = seed if seed is not None else config.get("eval_seed", 0)
    threads = threads if threads is not None else config.get("threads")
    with torch_threads(threads):  # closing the environment inside keeps the caller's count
        env = evaluation_env(payload, device=device)
        try:
            return evaluate_policy(
                env,
                policy,
                num_episodes=episodes,
                seed=seed,
                deterministic=deterministic,
                alpha=alpha,
                record_observations=True,
            )
        finally:
            env.close()


def _evaluate(args: argparse.Namespace) -> dict[str, Any]:
    path = Path(args.checkpoint)
    actor, _, payload = load_trained(path, device=args.device, guidance_scale=args.guidance_scale)
    extra, config = payload["extra"], payload["config"]
    if args.risk_level is not None:  # before any episode: a level outside the range is refused
        from torchrl_udac.modules import at_risk_level

        actor = at_risk_level(actor, args.risk_level)
    result = evaluate_checkpoint(
        payload,
        actor,
        episodes=args.episodes,
        seed=args.seed,
        threads=args.threads,
        deterministic=not args.stochastic,
        device=args.device,
    )
    folder = "evaluation" if args.risk_level is None else f"evaluation-risk-{args.risk_level:g}"
    output_dir = Path(args.output_dir) if args.output_dir else path.parent / folder
    return _finish(
        result,
        env_id=extra["env_id"],
        method=config.get("name") or _display_name(config.get("method", "udac")),
        output_dir=output_dir,
        history=extra.get("evaluations", []),
        plots=args.plots,
        observation_stats=_observation_stats(extra),
        extra={
            "checkpoint": str(path),
            "step": payload["step"],
            "seed": config.get("seed"),
            "risk_level": args.risk_level,
        },
    )


def _report(args: argparse.Namespace) -> str:
    rows: dict[str, list[dict[str, float]]] = {}
    curves: dict[str, list[dict[str, Any]]] = {}
    env_ids = set()
    for run in args.runs:
        file = Path(run) / "results.json"
        if not file.is_file():
            raise FileNotFoundError(
                f"{run} holds no results.json; is it the --output-dir of a finished `udac train`?"
            )
        summary = json.loads(file.read_text())
        rows.setdefault(summary["method"], []).append(summary["metrics"])
        env_ids.add(summary["env_id"])
        if summary.get("evaluations"):
            curves[Path(run).name] = summary["evaluations"]
    env_id = env_ids.pop() if len(env_ids) == 1 else ""
    table = _table(rows, env_id)
    text = table.to_markdown()
    print(text, end="")
    output_dir = Path(args.output_dir) if args.output_dir else None
    if output_dir is not None:
        output_dir.mkdir(parents=True, exist_ok=True)
        table.write(output_dir / "report.md")
        if args.plots and curves:
            from torchrl_udac.evaluation import plot_learning_curves

            plot_learning_curves(curves, output_dir / "learning_curves.png")
    return text


def main(argv: Sequence[str] | None = None) -> int:
    """Entry point of the ``udac`` console script; returns the exit status."""
    parser = build_parser()
    args = parser.parse_args(argv)
    if args.command == "collect":
        return _collect(args)
    if args.command == "train":
        values = {f.name: getattr(args, f.name) for f in fields(TrainConfig)}
        _train(TrainConfig(**values))
        return 0
    if args.command == "evaluate":
        _evaluate(args)
        return 0
    if args.command == "sweep":
        from torchrl_udac.sweep import run_sweep

        return run_sweep(args)
    _report(args)
    return 0


if __name__ == "__main__":
    sys.exit(main())
