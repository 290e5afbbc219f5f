"""The ``udac`` command line on tiny budgets, called in-process."""

from __future__ import annotations

import gc
import json
import sys
from dataclasses import fields

import numpy as np
import pytest
import torch
import torchrl

from tests.cli_helpers import BUDGET, DATASET_ID, pointmass_root, write_pointmass
from torchrl_udac.cli import (
    DEFAULT_STEPS,
    TrainConfig,
    build_parser,
    evaluate_checkpoint,
    evaluation_env,
    load_trained,
    main,
    torch_threads,
)
from torchrl_udac.data import (
    build_environment,
    collect_episodes,
    dataset_digest,
    recipe_dataset_id,
    spaces_from_env,
    write_minari_dataset,
)
from torchrl_udac.envs import RISKY_POINTMASS_ID, make_env
from torchrl_udac.trainers import CheckpointError

TINY = [  # the library's defaults (no preset), with tiny networks and budgets
    "--preset", "none", "--steps", "4", "--batch-size", "16", "--hidden", "8", "--diffusion-steps", "2",
    "--num-quantiles", "4", "--num-tau-samples", "4", "--eval-episodes", "2",
    "--eval-interval", "2", "--eval-interval-episodes", "1", "--checkpoint-interval", "2",
    "--classifier-pretrain-steps", "1", "--log-interval", "1", "--no-progress",
    "--dataset-budget", str(BUDGET), "--eval-num-envs", "2",
]  # fmt: skip


@pytest.fixture(scope="module")
def datasets_root(tmp_path_factory):
    """A tiny random-policy Risky PointMass dataset stored under the recipe's id."""
    return pointmass_root(tmp_path_factory)


def test_every_config_field_is_a_flag():
    parser = build_parser()
    args = parser.parse_args(["train"])
    assert {f for f in vars(args)} >= set(TrainConfig.__dataclass_fields__)
    # the flags' defaults: the dataclass's, with the default preset's settings over them
    preset = {
        "preset": "default", "steps": 10_000, "n_step": 10, "perturbation_penalty": 0.01,
        "lam": 1.0, "actor_lr": 3e-4, "diffusion_steps": 3, "guidance_scale": 0.0, "label": "none",
        "action_candidates": 30, "eval_interval": 500, "checkpoint_interval": 500,
    }  # fmt: skip
    expected = {f.name: f.default for f in fields(TrainConfig)} | preset
    assert {name: getattr(args, name) for name in expected} == expected
    assert args.steps != DEFAULT_STEPS and args.distortion == "cvar"
    args = parser.parse_args(
        ["train", "--lam", "0.5", "--distortion", "wang", "--no-plots", "--dataset-id", "a/b-v0"]
    )
    assert (args.lam, args.distortion, args.plots, args.dataset_id) == (
        0.5,
        "wang",
        False,
        "a/b-v0",
    )
    with pytest.raises(SystemExit):
        parser.parse_args(["train", "--label", "bogus"])
    with pytest.raises(SystemExit):
        parser.parse_args(["train", "--estimator", "bogus"])
    with pytest.raises(SystemExit):
        parser.parse_args(["train", "--critic-reduction", "mean"])


def test_actor_flags_reach_the_actor_loss():
    from torchrl_udac import cli
    from torchrl_udac.objectives import actor
    from torchrl_udac.trainers import make_udac

    flags = ["train", "--estimator", "weights", "--critic-reduction", "first"]
    flags += ["--perturbation-penalty", "0.02"]
    args = build_parser().parse_args(flags)
    config = TrainConfig(
        estimator=args.estimator,
        critic_reduction=args.critic_reduction,
        perturbation_penalty=args.perturbation_penalty,
        hidden=8,
        critic_hidden=8,
    )
    _, _, loss = make_udac(4, 2, **config.model_kwargs())
    objective = loss.actor_objective
    assert (objective.estimator, objective.critic_reduction) == ("weights", "first")
    assert objective.perturbation_penalty == 0.02
    _, _, loss = make_udac(4, 2, **TrainConfig(hidden=8, critic_hidden=8).model_kwargs())
    objective = loss.actor_objective
    assert (objective.estimator, objective.critic_reduction) == ("sample", "min")
    assert objective.perturbation_penalty == 0.0  # off unless asked for, as published
    assert (cli._ESTIMATORS, cli._CRITIC_REDUCTIONS) == (
        actor._ESTIMATORS,
        actor._CRITIC_REDUCTIONS,
    )  # the parser offers what the loss accepts


def test_collect_reuses_a_stored_dataset(datasets_root, capsys):
    argv = ["collect", "riskypointmass", "--budget", str(BUDGET), "--datasets-root", datasets_root]
    assert main(argv) == 0
    captured = capsys.readouterr()
    assert captured.out.strip().endswith(DATASET_ID)
    digest = dataset_digest(DATASET_ID, datasets_root)
    assert f"data digest (SHA-256 of the arrays): {digest}" in captured.err
    build = build_environment()
    assert f"torch {build['torch']}, CPU kernels {build['cpu_capability']}" in captured.err


def test_train_without_matplotlib_skips_the_figures(datasets_root, tmp_path, monkeypatch, capsys):
    for name in ("matplotlib", "matplotlib.figure", "matplotlib.backends.backend_agg"):
        monkeypatch.setitem(sys.modules, name, None)  # `import matplotlib` raises ImportError
    run = tmp_path / "run"
    argv = ["train", *TINY, "--datasets-root", datasets_root, "--output-dir", str(run)]
    assert main(argv) == 0
    out = capsys.readouterr().out
    assert out.count("matplotlib is not installed: figures skipped") == 1
    assert (run / "results.json").is_file() and (run / "results.md").is_file()
    assert not list(run.glob("*.png"))
    assert main(["report", str(run), "--output-dir", str(tmp_path / "rep")]) == 0
    assert "figures skipped" in capsys.readouterr().out


def test_the_final_evaluation_runs_its_episodes_as_one_batch(datasets_root, tmp_path, monkeypatch):
    from torchrl_udac.trainers import offline

    calls = []
    real = offline.evaluate_policy

    def recording(env, policy, **kwargs):
        calls.append((tuple(env.batch_size), kwargs["num_episodes"]))
        return real(env, policy, **kwargs)

    monkeypatch.setattr(offline, "evaluate_policy", recording)
    run = tmp_path / "run"
    assert TINY[-2] == "--eval-num-envs"
    flags = TINY[:-2]  # the default: one environment per episode
    argv = ["train", *flags, "--eval-episodes", "3", "--eval-interval-episodes", "2"]
    assert main([*argv, "--datasets-root", datasets_root, "--output-dir", str(run)]) == 0
    assert calls == [((2,), 2), ((2,), 2), ((3,), 3)]  # periodic, periodic, final
    assert main(["evaluate", "--checkpoint", str(run / "checkpoint.pt"), "--no-plots"]) == 0
    evaluation = json.loads((run / "evaluation" / "results.json").read_text())
    recorded = json.loads((run / "results.json").read_text())["returns"]
    assert evaluation["returns"] == pytest.approx(recorded)


def test_train_defaults_to_the_shipped_dataset_and_builds_nothing(tmp_path, monkeypatch, capsys):
    from torchrl_udac.data import recipes, shipped_provenance

    def no_collection(*args, **kwargs):
        raise AssertionError("udac train ran the recipe's SAC collection")

    monkeypatch.setattr(recipes, "train_sac", no_collection)
    run = tmp_path / "run"
    assert TINY[-4] == "--dataset-budget"
    flags = [*TINY[:-4], "--eval-num-envs", "2"]  # the recipe's own budget: the shipped build
    argv = ["train", *flags, "--datasets-root", str(tmp_path / "datasets")]
    assert main([*argv, "--output-dir", str(run), "--no-plots"]) == 0
    assert "the build that ships with the package" in capsys.readouterr().out
    results = json.loads((run / "results.json").read_text())
    assert results["dataset_sha256"] == shipped_provenance("riskypointmass")["data_sha256"]
    assert results["dataset_id"] == "torchrl_udac/riskypointmass/shipped-sac-replay-seed0-v0"
    with pytest.raises(AssertionError, match="ran the recipe's SAC collection"):
        main([*argv, "--output-dir", str(tmp_path / "local"), "--dataset-source", "recipe"])


def test_collect_says_whether_the_rebuild_matches_the_shipped_build(tmp_path, capsys):
    from torchrl_udac.data import load_shipped_episodes, shipped_provenance

    root = str(tmp_path / "datasets")
    env = make_env(RISKY_POINTMASS_ID)
    obs_space, act_space = spaces_from_env(env)
    record = shipped_provenance("riskypointmass")

    def stored(episodes):  # as if the recipe had built these under its own id
        write_minari_dataset(
            recipe_dataset_id("riskypointmass"),
            episodes,
            observation_space=obs_space,
            action_space=act_space,
            env_id=RISKY_POINTMASS_ID,
            root=root,
            metadata={"recipe": "riskypointmass", "seed": 0},
            force=True,
        )
        assert main(["collect", "riskypointmass", "--datasets-root", root]) == 0
        return capsys.readouterr().err

    err = stored(load_shipped_episodes("riskypointmass"))
    assert f"matches the shipped riskypointmass build (digest {record['data_sha256'][:16]}" in err
    err = stored(collect_episodes(env, None, num_episodes=2, seed=0))
    assert "this build DIFFERS from the shipped riskypointmass build" in err
    assert main(["collect", "riskypointmass", "--seed", "1", "--budget", str(BUDGET),
                 "--datasets-root", str(tmp_path / "other")]) == 0  # fmt: skip
    assert "shipped" not in capsys.readouterr().err  # no build of that seed ships


def test_dataset_sources_match_the_library():
    from torchrl_udac import cli
    from torchrl_udac.data import DATASET_SOURCES

    assert cli._DATASET_SOURCES == DATASET_SOURCES
    assert TrainConfig().dataset_source == "shipped"
    with pytest.raises(SystemExit):
        build_parser().parse_args(["train", "--dataset-source", "local"])


def test_every_recipe_has_its_evaluation_environment():
    from torchrl_udac import cli
    from torchrl_udac.data import RECIPES

    envs = {recipe: cli._recipe_env(recipe) for recipe in RECIPES}
    assert {r for r, env in envs.items() if env == RISKY_POINTMASS_ID} == {
        "riskypointmass",
        "riskypointmass-dsac",
        "riskypointmass-dsac32",
    }
    assert envs["hopper-medium"] == "Hopper-v5"
    with pytest.raises(ValueError, match="pass --env-id"):
        cli._recipe_env("cartpole-medium")


def test_train_evaluate_report_end_to_end(datasets_root, tmp_path, capsys):
    run = tmp_path / "run"
    argv = ["train", *TINY, "--datasets-root", datasets_root, "--output-dir", str(run)]
    assert main(argv) == 0
    out = capsys.readouterr().out
    assert "| Mean | Median | CVaR_0.1 | Violations | Duration |" in out
    assert "UDAC (paper)" in out
    results = json.loads((run / "results.json").read_text())
    assert results["steps"] == 4 and len(results["returns"]) == 2
    assert set(results["metrics"]) >= {"mean", "median", "cvar_0.1", "violations", "duration"}
    assert [e["step"] for e in results["evaluations"]] == [2, 4]
    for name in ("trajectories.png", "return_histogram.png", "learning_curves.png"):
        assert (run / name).stat().st_size > 0, name
    assert (run / "eval_history.csv").read_text().startswith("step,")
    assert list(run.rglob("*.csv"))  # the CSVLogger's scalars

    assert main(["evaluate", "--checkpoint", str(run / "checkpoint.pt"), "--episodes", "2"]) == 0
    evaluation = json.loads((run / "evaluation" / "results.json").read_text())
    assert evaluation["step"] == 4
    # Same policy, same seed, same episodes: the checkpoint reproduces the final evaluation.
    assert evaluation["returns"] == pytest.approx(results["returns"])
    # --stochastic samples behaviour actions: other episodes than the deterministic policy's
    stochastic = tmp_path / "stochastic"
    argv = ["evaluate", "--checkpoint", str(run / "checkpoint.pt"), "--episodes", "2"]
    assert main([*argv, "--stochastic", "--output-dir", str(stochastic), "--no-plots"]) == 0
    sampled = json.loads((stochastic / "results.json").read_text())
    assert sampled["returns"] != pytest.approx(results["returns"])

    second = tmp_path / "run2"
    main(["train", *TINY, "--seed", "1", "--datasets-root", datasets_root,
          "--output-dir", str(second), "--no-plots"])  # fmt: skip
    capsys.readouterr()
    assert main(["report", str(run), str(second), "--output-dir", str(tmp_path / "rep")]) == 0
    table = capsys.readouterr().out
    line = next(row for row in table.splitlines() if row.startswith("| UDAC |"))
    assert "(" in line  # mean (std) over the two runs
    assert (tmp_path / "rep" / "report.md").is_file()
    assert (tmp_path / "rep" / "learning_curves.png").is_file()


def test_train_resumes_from_its_checkpoint(datasets_root, tmp_path, capsys):
    run = tmp_path / "run"
    base = ["train", *TINY, "--datasets-root", datasets_root, "--output-dir", str(run)]
    main([*base, "--steps", "2", "--no-plots", "--eval-interval", "0"])
    main([*base, "--resume", "--no-plots", "--eval-interval", "0"])
    out = capsys.readouterr().out
    assert "resuming" in out and "at step 2" in out
    assert "[udac] 2 steps (from step 2 to 4) in " in out  # this attempt's share
    assert json.loads((run / "results.json").read_text())["steps"] == 4


def test_commands_close_their_environments_and_keep_the_thread_count(
    datasets_root, tmp_path, monkeypatch
):
    # TorchRL's batched environments set torch's count when they close, to
    # min(count at torchrl's import, count + environments): 3 here, had torchrl seen 4 threads.
    monkeypatch.setattr(torchrl, "_THREAD_POOL_INIT", 4)
    run = tmp_path / "run"
    argv = ["train", *TINY, "--datasets-root", datasets_root, "--output-dir", str(run)]
    main([*argv, "--steps", "2", "--no-plots", "--threads", "1"])
    gc.collect()  # an environment left open would close now
    assert torch.get_num_threads() == 1
    main(["evaluate", "--checkpoint", str(run / "checkpoint.pt"), "--episodes", "2", "--no-plots"])
    gc.collect()
    assert torch.get_num_threads() == 1


def test_torch_threads_sets_the_count_for_the_block_and_restores_it():
    assert torch.get_num_threads() == 1
    with torch_threads(2):
        assert torch.get_num_threads() == 2
    assert torch.get_num_threads() == 1
    with torch_threads(None):  # None: the current count
        assert torch.get_num_threads() == 1
    with pytest.raises(RuntimeError), torch_threads(2):
        raise RuntimeError
    assert torch.get_num_threads() == 1  # restored on an error too
    with pytest.raises(ValueError, match="must be positive"), torch_threads(-2):
        pass


def record_evaluation_threads(monkeypatch, module) -> list[int]:
    """Patches ``module.evaluate_policy`` to note torch's thread count at each call; returns the
    list it appends to."""
    counts, evaluate_policy = [], module.evaluate_policy

    def recording(*args, **kwargs):
        counts.append(torch.get_num_threads())
        return evaluate_policy(*args, **kwargs)

    monkeypatch.setattr(module, "evaluate_policy", recording)
    return counts


def test_train_runs_on_its_thread_count_and_gives_the_caller_its_own_back(
    datasets_root, tmp_path, monkeypatch
):
    import torchrl_udac.trainers.offline as offline

    counts = record_evaluation_threads(monkeypatch, offline)
    run = tmp_path / "run"
    argv = ["train", *TINY, "--datasets-root", datasets_root, "--output-dir", str(run)]
    assert torch.get_num_threads() == 1
    main([*argv, "--steps", "2", "--no-plots", "--eval-interval", "0", "--threads", "2"])
    assert counts == [2]  # the final evaluation ran inside the run, on its --threads
    assert torch.get_num_threads() == 1


def test_evaluate_runs_on_the_run_thread_count(datasets_root, tmp_path, monkeypatch):
    import torchrl_udac.evaluation as evaluation

    run = tmp_path / "run"
    argv = ["train", *TINY, "--datasets-root", datasets_root, "--output-dir", str(run)]
    main([*argv, "--steps", "2", "--no-plots", "--eval-interval", "0", "--threads", "2"])
    assert torch.get_num_threads() == 1  # the caller's count is back after a run
    counts = record_evaluation_threads(monkeypatch, evaluation)
    base = ["evaluate", "--checkpoint", str(run / "checkpoint.pt"), "--episodes", "2", "--no-plots"]
    main(base)  # the run's --threads 2
    main([*base, "--threads", "1"])
    assert counts == [2, 1]
    assert torch.get_num_threads() == 1  # the caller's count is back


def test_evaluate_checkpoint_repeats_the_final_evaluation(datasets_root, tmp_path, monkeypatch):
    import torchrl_udac.evaluation as evaluation
    import torchrl_udac.trainers.reload as reload

    run = tmp_path / "run"
    argv = ["train", *TINY, "--datasets-root", datasets_root, "--output-dir", str(run)]
    main([*argv, "--no-plots", "--eval-interval", "0", "--threads", "2", "--eval-seed", "7"])
    policy, _, payload = load_trained(run / "checkpoint.pt")
    counts, envs = record_evaluation_threads(monkeypatch, evaluation), []

    def recording(payload, **kwargs):
        envs.append(evaluation_env(payload, **kwargs))
        return envs[-1]

    monkeypatch.setattr(reload, "evaluation_env", recording)
    result = evaluate_checkpoint(payload, policy)  # the run's 2 episodes from its seed 7
    recorded = json.loads((run / "results.json").read_text())["returns"]
    np.testing.assert_allclose(result.returns, recorded, rtol=1e-6, atol=1e-6)
    assert result.observations is not None and len(result.observations) == 2
    assert counts == [2] and torch.get_num_threads() == 1  # the run's count, the caller's back
    assert len(envs) == 1 and envs[0].is_closed
    other = evaluate_checkpoint(payload, policy, episodes=3, seed=8, threads=1, alpha=0.5)
    assert other.num_episodes == 3 and other.alpha == 0.5 and counts == [2, 1]


def test_resume_on_rebuilt_data_is_refused(tmp_path):
    root, run = tmp_path / "datasets", tmp_path / "run"
    write_pointmass(root, seed=0)
    base = ["train", *TINY, "--datasets-root", str(root), "--output-dir", str(run), "--no-plots"]
    main([*base, "--steps", "2", "--eval-interval", "0"])
    digest = dataset_digest(DATASET_ID, root)
    assert json.loads((run / "results.json").read_text())["dataset_sha256"] == digest
    saved = (run / "checkpoint.pt").read_bytes()
    config = (run / "config.json").read_text()
    write_pointmass(root, seed=1)  # the same id, other data
    with pytest.raises(CheckpointError, match=f"was trained on data with digest {digest}"):
        main([*base, "--resume", "--eval-interval", "0", "--steps", "6"])
    assert (run / "checkpoint.pt").read_bytes() == saved  # the run is left as it was
    assert (run / "config.json").read_text() == config  # and so is its description


def test_train_refuses_a_folder_that_holds_a_run(datasets_root, tmp_path):
    run = tmp_path / "run"
    base = ["train", *TINY, "--datasets-root", datasets_root, "--output-dir", str(run)]
    base += ["--no-plots", "--eval-interval", "0"]
    assert main([*base, "--steps", "2"]) == 0
    saved = {name: (run / name).read_bytes() for name in ("checkpoint.pt", "results.json")}
    with pytest.raises(FileExistsError, match="holds a run .*--resume.*--overwrite"):
        main([*base, "--steps", "4"])
    assert {name: (run / name).read_bytes() for name in saved} == saved
    with pytest.raises(ValueError, match="pass one"):
        main([*base, "--resume", "--overwrite"])
    assert main([*base, "--steps", "4", "--overwrite"]) == 0  # asked for: replaced
    assert json.loads((run / "results.json").read_text())["steps"] == 4


def test_n_step_targets_reach_the_training_data(datasets_root, tmp_path, capsys):
    base = ["train", *TINY, "--datasets-root", datasets_root, "--no-plots", "--eval-interval", "0"]
    assert main([*base, "--n-step", "3", "--output-dir", str(tmp_path / "udac")]) == 0
    line = next(x for x in capsys.readouterr().out.splitlines() if "3-step critic targets" in x)
    assert 2.0 < float(line.split(": ")[1].split()[0]) <= 3.0  # fewer at the episodes' ends
    assert json.loads((tmp_path / "udac" / "config.json").read_text())["n_step"] == 3


def test_conservative_flags_reach_the_critic_loss(datasets_root, tmp_path):
    from torchrl_udac.trainers import make_udac

    _, _, loss = make_udac(4, 2, **TrainConfig(hidden=8, critic_hidden=8).model_kwargs())
    assert loss.critic_loss.conservative_weight == 0.0  # off unless asked for, as published
    base = ["train", *TINY, "--datasets-root", datasets_root, "--no-plots", "--eval-interval", "0"]
    run = tmp_path / "udac"
    flags = ["--conservative-weight", "0.1", "--conservative-actions", "3"]
    assert main([*base, *flags, "--output-dir", str(run)]) == 0
    assert any(run.rglob("conservative_gap.csv"))  # the term's diagnostic is logged
    _, rebuilt, _ = load_trained(run / "checkpoint.pt")  # and the checkpoint keeps the term
    critic = rebuilt.critic_loss
    assert (critic.conservative_weight, critic.num_conservative_actions) == (0.1, 3)
    assert critic.num_policy_actions == 1
    run = tmp_path / "policy-only"  # the policy's own actions only, two of them
    flags = ["--conservative-weight", "0.1", "--conservative-actions", "0",
             "--conservative-policy-actions", "2"]  # fmt: skip
    assert main([*base, *flags, "--output-dir", str(run)]) == 0
    critic = load_trained(run / "checkpoint.pt")[1].critic_loss
    assert (critic.num_conservative_actions, critic.num_policy_actions) == (0, 2)


def test_actor_warmup_delays_the_actor_updates(datasets_root, tmp_path):
    run = tmp_path / "udac"
    base = ["train", *TINY, "--datasets-root", datasets_root, "--no-plots", "--eval-interval", "0"]
    assert main([*base, "--actor-warmup-steps", "2", "--output-dir", str(run)]) == 0

    def first_step(name):
        (path,) = run.rglob(f"train/{name}.csv")
        return int(path.read_text().splitlines()[0].split(",")[0])

    # step 1: the classifier's pre-training; steps 2 and 3: critics and behaviour model only
    assert (first_step("loss_qvalue"), first_step("loss_actor")) == (2, 4)


@pytest.mark.parametrize(
    "flags, message",
    [
        (["--method", "iql", "--n-step", "3"], "--n-step applies to the UDAC methods"),
        (["--method", "cql", "--conservative-weight", "0.1"], "--conservative-weight applies"),
        (["--conservative-actions", "0", "--conservative-policy-actions", "0"],
         "at least one action in all, got 0 and 0"),
        (["--method", "cql", "--actor-warmup-steps", "2"], "--actor-warmup-steps applies"),
        (["--actor-warmup-steps", "3"], "leaves no actor update in --steps 4"),
        (["--distortion-params", "[0.1]"], "--distortion-params must be a JSON object"),
        (["--distortion-params", "{alpha: 0.1}"], "--distortion-params must be a JSON object"),
        (["--threads", "-1"], "--threads must be positive"),
        (["--distortion-params", '{"alpha": [0.05, 1.0]}', "--estimator", "weights"],
         "cannot train a range of levels"),
        (["--distortion-params", '{"alpha": [0.5, 0.2]}'], "must have low < high"),
    ],
)  # fmt: skip
def test_bad_flags_are_refused_before_the_dataset_or_the_run_folder(tmp_path, flags, message):
    root, run = tmp_path / "datasets", tmp_path / "run"
    root.mkdir()  # empty: a dataset build would collect into it
    with pytest.raises(ValueError, match=message):
        main(["train", *TINY, "--datasets-root", str(root), "--output-dir", str(run), *flags])
    assert not any(root.iterdir()) and not run.exists()


def test_errors_are_clear(datasets_root, tmp_path):
    bad = tmp_path / "bad.pt"
    bad.write_bytes(b"garbage")
    with pytest.raises(CheckpointError, match="corrupt"):
        main(["evaluate", "--checkpoint", str(bad)])
    torch.save({"format": "torchrl_udac.checkpoint", "version": 1, "extra": {}, "config": {}}, bad)
    with pytest.raises(ValueError, match="not written by `udac train`"):
        main(["evaluate", "--checkpoint", str(bad)])
    with pytest.raises(FileNotFoundError, match="results.json"):
        main(["report", str(tmp_path)])
    with pytest.raises(ValueError, match="JSON object"):
        TrainConfig(distortion_params="[1]").model_kwargs()


def test_trajectory_figures_show_positions_when_observations_are_normalised(
    datasets_root, tmp_path, monkeypatch
):
    import torchrl_udac.evaluation as evaluation

    drawn = []
    monkeypatch.setattr(
        evaluation, "plot_trajectories", lambda result, *a, **k: drawn.append(result)
    )
    run = tmp_path / "run"
    argv = ["train", *TINY, "--datasets-root", datasets_root, "--output-dir", str(run)]
    assert main([*argv, "--normalize-observations", "--eval-interval", "0"]) == 0
    assert main(["evaluate", "--checkpoint", str(run / "checkpoint.pt"), "--episodes", "2"]) == 0
    assert len(drawn) == 2  # the run's figure and the evaluation's
    for result in drawn:
        for path in result.observations:
            # Risky PointMass: the goal (0.1, 0.1) in dims 2, 3 and positions in [0, 1]^2
            np.testing.assert_allclose(path[:, 2:], 0.1, atol=1e-5)
            assert ((0.0 <= path[:, :2]) & (path[:, :2] <= 1.0)).all()


def test_evaluate_defaults_to_the_run_episodes(datasets_root, tmp_path):
    run = tmp_path / "run"
    argv = ["train", *TINY, "--datasets-root", datasets_root, "--output-dir", str(run)]
    main([*argv, "--steps", "2", "--no-plots", "--eval-interval", "0", "--eval-seed", "3"])
    assert main(["evaluate", "--checkpoint", str(run / "checkpoint.pt"), "--no-plots"]) == 0
    evaluation = json.loads((run / "evaluation" / "results.json").read_text())
    recorded = json.loads((run / "results.json").read_text())["returns"]
    assert evaluation["returns"] == pytest.approx(recorded)  # its 2 episodes from its seed 3


def test_one_risk_conditioned_run_is_evaluated_at_any_level_of_its_range(
    datasets_root, tmp_path, monkeypatch
):
    from torchrl_udac.distortions import make_risk_range

    run = tmp_path / "run"
    argv = ["train", *TINY, "--datasets-root", datasets_root, "--output-dir", str(run)]
    assert main([*argv, "--distortion-params", '{"alpha": [0.05, 1.0]}', "--no-plots"]) == 0
    policy, loss, _ = load_trained(run / "checkpoint.pt")
    assert policy.risk_range == make_risk_range("cvar", alpha=(0.05, 1.0))
    assert loss.actor_objective.risk_range == policy.risk_range
    base = ["evaluate", "--checkpoint", str(run / "checkpoint.pt"), "--episodes", "2", "--no-plots"]
    returns = {}
    for level in ("0.05", "1"):
        assert main([*base, "--risk-level", level]) == 0
        result = json.loads((run / f"evaluation-risk-{level}" / "results.json").read_text())
        assert result["risk_level"] == float(level)
        returns[level] = result["returns"]
    assert returns["0.05"] != pytest.approx(returns["1"])  # the level reaches the actions

    import torchrl_udac.evaluation as evaluation

    def no_episodes(*args, **kwargs):
        raise AssertionError("no episode may run at a level outside the range")

    monkeypatch.setattr(evaluation, "evaluate_policy", no_episodes)
    with pytest.raises(ValueError, match=r"alpha=0.01 lies outside the range \[0.05, 1.0\]"):
        main([*base, "--risk-level", "0.01"])
    assert not (run / "evaluation-risk-0.01").exists()


def test_the_policys_action_candidates_change_how_it_acts_not_how_it_trains(
    datasets_root, tmp_path
):
    from torchrl_udac.modules import PerturbationActor, ValueSelectingPolicy

    def run(name, *extra):
        folder = tmp_path / name
        argv = ["train", *TINY, "--datasets-root", datasets_root, "--output-dir", str(folder)]
        assert main([*argv, "--no-plots", "--eval-episodes", "4", *extra]) == 0
        return folder

    plain = run("plain")
    chosen = run(
        "chosen", "--action-candidates", "6", "--eval-interval", "1", "--checkpoint-interval", "3"
    )
    trained = [torch.load(f / "checkpoint.pt", weights_only=False)["loss"] for f in (plain, chosen)]
    assert trained[0].keys() == trained[1].keys()
    for key in trained[0]:  # the same networks, whatever the evaluations choose
        torch.testing.assert_close(trained[0][key], trained[1][key], rtol=0, atol=0)
    policy, _, _ = load_trained(chosen / "checkpoint.pt")
    assert isinstance(policy, ValueSelectingPolicy) and policy.num_candidates == 6
    recorded = {f: json.loads((f / "results.json").read_text())["returns"] for f in (plain, chosen)}
    assert recorded[plain] != pytest.approx(recorded[chosen])
    base = ["evaluate", "--checkpoint", str(chosen / "checkpoint.pt"), "--no-plots"]
    assert main(base) == 0  # the run's own 6 candidates: its final evaluation repeated
    again = json.loads((chosen / "evaluation" / "results.json").read_text())["returns"]
    assert again == pytest.approx(recorded[chosen])
    assert main([*base, "--action-candidates", "1"]) == 0  # the actor alone: the plain run's
    alone = json.loads((chosen / "evaluation" / "results.json").read_text())["returns"]
    assert alone == pytest.approx(recorded[plain])
    assert isinstance(
        load_trained(chosen / "checkpoint.pt", action_candidates=1)[0], PerturbationActor
    )
    with pytest.raises(ValueError, match="num_candidates must be at least 1"):
        main([*base, "--action-candidates", "0"])
    with pytest.raises(ValueError, match="--action-candidates must be at least 1, got 0"):
        main(["train", *TINY, "--action-candidates", "0", "--output-dir", str(tmp_path / "x")])
    assert not (tmp_path / "x").exists()  # refused before any data is built


def test_action_candidates_apply_to_udac_only(datasets_root, tmp_path):
    folder = tmp_path / "td3bc"
    argv = ["train", *TINY, "--datasets-root", datasets_root, "--output-dir", str(folder)]
    assert main([*argv, "--method", "td3bc", "--no-plots", "--eval-interval", "0"]) == 0
    with pytest.raises(ValueError, match="applies to UDAC, not to td3bc"):
        load_trained(folder / "checkpoint.pt", action_candidates=4)
