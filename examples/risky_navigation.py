"""UDAC on Risky PointMass or Risky Ant, in one file: dataset, training loop, evaluation, figure.

The dataset is the benchmark's recipe (the full replay buffer of an online risk-neutral SAC run
on the same risky environment): on Risky PointMass the build that ships with the package
(``docs/datasets.md``), elsewhere (or for another seed or budget) built the first time and
reused afterwards. UDAC is trained on
it with a plain loop of :class:`~torchrl_udac.trainers.UDACStepper` steps (critics, diffusion
model and classifier, actor, soft target updates), then evaluated on ``eval_episodes`` episodes:
the table gives mean, median, CVaR_0.1, violations (steps inside the risky disc) and episode
duration beside the paper's UDAC row (written to ``results.md``), and ``trajectories.png``
draws the evaluation paths.

    python examples/risky_navigation.py
    python examples/risky_navigation.py --steps 10000        # the prior work's budget
    python examples/risky_navigation.py --env-id torchrl_udac/RiskyAnt-v0 --dataset-budget 21000

Every field of :class:`Config` is a flag (``--field-name``). Budget: on a 2-core CPU a default
step (batch 256, 256-wide networks) takes about 0.2 s; the PointMass dataset ships with the
package (a local rebuild, 10 900 SAC steps, took 59 minutes on a shared 2-core CPU). The Ant's full dataset (1 000 800 steps) takes hours: pass a
smaller ``--dataset-budget`` (a multiple of 200 after 1 000 warm-up steps) for a first run.
"""

from __future__ import annotations

import time
from dataclasses import asdict, dataclass
from functools import partial
from pathlib import Path

import torch
from torchrl.envs import SerialEnv

from torchrl_udac.data import load_minari_buffer, resolve_dataset, top_return_label
from torchrl_udac.envs import NAVIGATION_TASKS, RISKY_ANT_ID, RISKY_POINTMASS_ID, make_env
from torchrl_udac.evaluation import (
    PAPER_RISKY_NAVIGATION,
    evaluate_policy,
    plot_trajectories,
    results_table,
)
from torchrl_udac.flags import parse_config
from torchrl_udac.trainers import UDACStepper, make_udac, seed_everything

#: env id -> the dataset recipe; the task's geometry comes from the library.
RECIPE = {RISKY_POINTMASS_ID: "riskypointmass", RISKY_ANT_ID: "riskyant"}


@dataclass
class Config:
    """UDAC on a risky navigation task (every field is a command-line flag)."""

    env_id: str = RISKY_POINTMASS_ID  # or torchrl_udac/RiskyAnt-v0
    dataset_id: str | None = None  # a stored Minari dataset; default: the task's recipe
    dataset_budget: int | None = None  # recipe size (None: the benchmark's)
    dataset_seed: int = 0
    datasets_root: str | None = None  # default: $MINARI_DATASETS_PATH or ~/.minari/datasets
    steps: int = 2000  # gradient steps, classifier pre-training included
    batch_size: int = 256
    seed: int = 0
    lam: float = 0.25  # perturbation scale
    distortion: str = "cvar"
    cvar_alpha: float = 0.1
    hidden: int = 256
    diffusion_steps: int = 5
    num_quantiles: int = 32
    num_tau_samples: int = 8
    guidance_scale: float = 0.0  # classifier guidance towards top-return episodes (0: off)
    classifier_pretrain_steps: int = 50
    critic_lr: float = 1e-3
    behavior_lr: float = 1e-3
    actor_lr: float = 1e-4
    tau: float = 0.005
    log_interval: int = 100
    eval_interval: int = 500  # 0: only the final evaluation
    eval_interval_episodes: int = 10
    eval_episodes: int = 100
    eval_num_envs: int = 10
    eval_seed: int = 1000
    threads: int | None = None  # torch.set_num_threads
    output_dir: str = "runs/risky-navigation"


def main(argv: list[str] | None = None) -> dict:
    cfg = parse_config(Config, argv)
    if cfg.env_id not in RECIPE:
        raise ValueError(f"--env-id must be one of {sorted(RECIPE)}, got {cfg.env_id!r}.")
    if cfg.threads:
        torch.set_num_threads(cfg.threads)
    task = NAVIGATION_TASKS[cfg.env_id]
    out = Path(cfg.output_dir)
    out.mkdir(parents=True, exist_ok=True)

    # ---- data: the recipe's dataset (shipped or built once), with "top half of returns" labels
    dataset_id = cfg.dataset_id or resolve_dataset(
        RECIPE[cfg.env_id], seed=cfg.dataset_seed, budget=cfg.dataset_budget, root=cfg.datasets_root
    )
    buffer = load_minari_buffer(
        dataset_id, batch_size=cfg.batch_size, root=cfg.datasets_root, label_fn=top_return_label
    )
    print(f"dataset {dataset_id}: {len(buffer)} transitions")

    # ---- model: diffusion behaviour model + perturbation actor + twin IQN critics, and the loss
    seed_everything(cfg.seed)
    space = buffer.action_space
    actor, critic, loss = make_udac(
        buffer.data["observation"].shape[-1],
        buffer.data["action"].shape[-1],
        torch.as_tensor(space.low),
        torch.as_tensor(space.high),
        lam=cfg.lam,
        num_steps=cfg.diffusion_steps,
        hidden=cfg.hidden,
        guidance_scale=cfg.guidance_scale,
        distortion=cfg.distortion,
        distortion_params={"alpha": cfg.cvar_alpha} if cfg.distortion == "cvar" else None,
        num_quantiles=cfg.num_quantiles,
        num_target_quantiles=cfg.num_quantiles,
        num_tau_samples=cfg.num_tau_samples,
    )
    stepper = UDACStepper(
        loss,
        critic_lr=cfg.critic_lr,
        behavior_lr=cfg.behavior_lr,
        actor_lr=cfg.actor_lr,
        tau=cfg.tau,
        classifier_pretrain_steps=min(cfg.classifier_pretrain_steps, cfg.steps),
    )
    env = SerialEnv(cfg.eval_num_envs, partial(make_env, cfg.env_id))

    # ---- training: one stepper call per sampled batch
    history = []
    start = time.perf_counter()
    for step in range(1, cfg.steps + 1):
        metrics = stepper.step(None, buffer.sample())
        if step % cfg.log_interval == 0:
            losses = {k: round(float(v), 4) for k, v in metrics.items() if k.startswith("loss_")}
            print(f"step {step}: {losses}")
        if cfg.eval_interval and step % cfg.eval_interval == 0:
            result = evaluate_policy(
                env, actor, num_episodes=cfg.eval_interval_episodes, seed=cfg.eval_seed
            )
            history.append({"step": step, **result.metrics})
            print(f"step {step}: eval mean {result.metrics['mean']:.2f}")
    train_time = time.perf_counter() - start

    # ---- final evaluation: the paper's table and trajectory figure
    result = evaluate_policy(
        env, actor, num_episodes=cfg.eval_episodes, seed=cfg.eval_seed, record_observations=True
    )
    paper = {"UDAC": PAPER_RISKY_NAVIGATION[task["task"]]["UDAC"]}
    table = results_table(
        {"UDAC": [result.metrics]},
        ["mean", "median", "cvar_0.1", "violations", "duration"],
        paper=paper,
    )
    print(table.to_markdown(), end="")
    table.write(out / "results.md")
    plot_trajectories(
        result,
        out / "trajectories.png",
        risky_center=task["risky_center"],
        risky_radius=task["risky_radius"],
        goal=task["goal"],
        goal_radius=task["goal_radius"],
        bounds=task["bounds"],
        title=f"UDAC on {task['task']}",
    )
    env.close()
    return {
        "config": asdict(cfg),
        "dataset_id": dataset_id,
        "train_time_s": train_time,
        "metrics": result.metrics,
        "evaluations": history,
        "table": table,
    }


if __name__ == "__main__":
    main()
