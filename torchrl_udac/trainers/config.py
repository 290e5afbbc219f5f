"""The configuration of a training run (``udac train``): :class:`TrainConfig`, its validation
and the keyword arguments it passes to the method's builder."""

from __future__ import annotations

import json
from dataclasses import dataclass
from typing import Any

from torchrl_udac.trainers.validation import (
    _DATASET_SOURCES,
    _check_names,
    _check_numbers,
)

__all__ = [
    "DEFAULT_STEPS",
    "RESUMABLE_SETTINGS",
    "TrainConfig",
]

#: Gradient steps of a :class:`TrainConfig` built in Python without a preset (a short budget for
#: trying a setting). ``udac train`` takes its steps from its preset
#: (:mod:`~torchrl_udac.trainers.presets`: 10 000, the prior work's Risky PointMass budget, in
#: both ``default`` and ``published``).
DEFAULT_STEPS = 2000


@dataclass
class TrainConfig:
    """Configuration of ``udac train``; every field is a command-line flag (``--field-name``).

    The defaults below are the library's, the paper's UDAC at a short budget; ``udac train``
    starts from a preset instead (``--preset``, :func:`~torchrl_udac.trainers.presets.preset_config`
    from Python), which changes some of them, and "the default" below means this class's.

    Attributes:
        preset: the ``udac train --preset`` whose settings the other fields started from, as
            a record (:func:`~torchrl_udac.trainers.presets.preset_config` and the command line
            set it with them; setting it alone changes no other field). ``None``: no preset,
            the library's defaults as given.
        recipe: dataset recipe built (or reused) when ``dataset_id`` is not given.
        dataset_id: a stored Minari dataset to train on instead of the recipe's.
        dataset_budget: the recipe's budget (``None``: the benchmark's).
        dataset_seed: seed of the recipe.
        datasets_root: Minari datasets root (default ``$MINARI_DATASETS_PATH`` or ``~/.minari``).
        dataset_source: where the recipe's data come from: ``shipped`` (default) trains on the
            build that ships with the package, and builds nothing, where one ships for the
            recipe, seed and budget (Risky PointMass, seed 0, the recipe's budget), and otherwise
            builds the recipe; ``recipe`` builds the recipe locally (or reuses a local build)
            even so. See :func:`~torchrl_udac.data.resolve_dataset`.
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
        action_candidates: actions the policy chooses from when it acts (1, the default: the
            actor's own action, as published; ``n``: the best of ``n`` by the critic's distorted
            value, see :class:`~torchrl_udac.modules.ValueSelectingPolicy`). It changes how the
            trained networks act, not how they train. UDAC methods only.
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
            per step; each contributes a fixed share of the episodes). ``None`` (the default):
            on Risky PointMass and Risky Ant one per episode, so that each evaluation (the final
            100 episodes included) runs as one batch, and 10 on other tasks (see
            :func:`~torchrl_udac.evaluation.make_evaluation_env`).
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

    preset: str | None = None
    recipe: str = "riskypointmass"
    dataset_id: str | None = None
    dataset_budget: int | None = None
    dataset_seed: int = 0
    datasets_root: str | None = None
    dataset_source: str = "shipped"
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
    action_candidates: int = 1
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
    eval_num_envs: int | None = None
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
        from torchrl_udac.trainers.presets import PRESETS

        if self.preset is not None and self.preset not in PRESETS:
            raise ValueError(f"--preset must be one of {sorted(PRESETS)}, got {self.preset!r}.")
        _check_names(self)
        _check_numbers(self)
        if self.dataset_source not in _DATASET_SOURCES:
            raise ValueError(
                f"--dataset-source must be one of {_DATASET_SOURCES}, got {self.dataset_source!r}."
            )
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
        if baseline and self.action_candidates != 1:
            raise ValueError(
                f"--action-candidates applies to the UDAC methods; {method}'s policy acts "
                "with its own action. Leave --action-candidates at 1."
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

    def builder_kwargs(self) -> dict[str, Any]:
        """Keyword arguments of the method's builder,
        :func:`~torchrl_udac.baselines.make_method`: :meth:`baseline_kwargs` for a TorchRL
        baseline, :meth:`model_kwargs`, :meth:`policy_kwargs` and :meth:`step_kwargs` for a
        UDAC method."""
        from torchrl_udac.baselines import is_baseline

        if is_baseline(self.method_key):
            return self.baseline_kwargs()
        return {**self.model_kwargs(), **self.policy_kwargs(), **self.step_kwargs()}

    def policy_kwargs(self) -> dict[str, Any]:
        """Keyword arguments of UDAC's policy (see :func:`~torchrl_udac.trainers.udac_policy`)."""
        return {"action_candidates": self.action_candidates}

    def step_kwargs(self) -> dict[str, Any]:
        """Keyword arguments of UDAC's gradient step (see
        :func:`~torchrl_udac.trainers.build_udac`)."""
        return {
            "classifier_pretrain_steps": self.pretrain_steps,
            "actor_warmup_steps": self.actor_warmup_steps,
            "critic_lr": self.critic_lr,
            "behavior_lr": self.behavior_lr,
            "actor_lr": self.actor_lr,
            "tau": self.tau,
            "clip_grad_norm": self.clip_grad_norm,
            "check_finite_every": self.check_finite_every,
        }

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
    "action_candidates",
    "log_interval",
    "checkpoint_interval",
    "check_finite_every",
    "output_dir",
    "resume",
    "overwrite",
    "progress",
    "plots",
)
