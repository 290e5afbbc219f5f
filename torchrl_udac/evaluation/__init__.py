"""Risk evaluation: metrics of the paper's protocol, policy rollouts, result tables and figures.

- :mod:`~torchrl_udac.evaluation.metrics`: :func:`cvar` and :func:`risk_metrics` (mean, median,
  CVaR, violations, penalties, duration) from per-episode results.
- :mod:`~torchrl_udac.evaluation.rollout`: :func:`evaluate_policy` runs a policy for exactly
  ``M`` episodes on a (batched) TorchRL environment and returns an :class:`EvaluationResult`.
- :mod:`~torchrl_udac.evaluation.environment`: :func:`make_evaluation_env`, the environment a
  run evaluates on (on the risky navigation tasks, every episode at once in one batch).
- :mod:`~torchrl_udac.evaluation.aggregate`: ``mean (std)`` over seeds and
  :func:`results_table` in the paper's layout (Markdown or CSV).
- :mod:`~torchrl_udac.evaluation.paper_results`: the paper's quoted numbers.
- :mod:`~torchrl_udac.evaluation.plots`: learning curves, return histograms and the navigation
  trajectory figure (needs matplotlib, imported lazily).
- :mod:`~torchrl_udac.evaluation.report`: a run's report (:func:`write_results`: the risk table,
  ``results.json`` and the figures) and :func:`report_runs` over finished runs.
"""

from __future__ import annotations

from torchrl_udac.evaluation.aggregate import (
    DEFAULT_COLUMNS,
    MeanStd,
    ResultsTable,
    aggregate_metrics,
    format_mean_std,
    format_metric,
    mean_std,
    results_table,
)
from torchrl_udac.evaluation.environment import (
    DEFAULT_SERIAL_ENVS,
    evaluation_num_envs,
    make_evaluation_env,
)
from torchrl_udac.evaluation.metrics import cvar, cvar_key, num_tail_episodes, risk_metrics
from torchrl_udac.evaluation.paper_results import (
    PAPER_RISK_NEUTRAL_D4RL,
    PAPER_RISK_SENSITIVE_D4RL,
    PAPER_RISKY_NAVIGATION,
)
from torchrl_udac.evaluation.plots import (
    NO_MATPLOTLIB_NOTICE,
    plot_learning_curves,
    plot_return_histogram,
    plot_trajectories,
    plotting_available,
    xy_trajectories,
)
from torchrl_udac.evaluation.report import report_runs, risk_table, write_results
from torchrl_udac.evaluation.rollout import EvaluationResult, episode_quotas, evaluate_policy

__all__ = [
    "DEFAULT_COLUMNS",
    "DEFAULT_SERIAL_ENVS",
    "NO_MATPLOTLIB_NOTICE",
    "PAPER_RISKY_NAVIGATION",
    "PAPER_RISK_NEUTRAL_D4RL",
    "PAPER_RISK_SENSITIVE_D4RL",
    "EvaluationResult",
    "MeanStd",
    "ResultsTable",
    "aggregate_metrics",
    "cvar",
    "cvar_key",
    "episode_quotas",
    "evaluate_policy",
    "evaluation_num_envs",
    "format_mean_std",
    "format_metric",
    "make_evaluation_env",
    "mean_std",
    "num_tail_episodes",
    "plot_learning_curves",
    "plot_return_histogram",
    "plot_trajectories",
    "plotting_available",
    "report_runs",
    "results_table",
    "risk_metrics",
    "risk_table",
    "write_results",
    "xy_trajectories",
]
