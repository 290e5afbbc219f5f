"""``udac train --preset``: what each preset sets, and that any flag overrides it."""

from __future__ import annotations

import contextlib
import io
from dataclasses import asdict, fields

import pytest

from torchrl_udac.cli import build_parser, train_config
from torchrl_udac.sweep_grid import grid_axes, plan_cells
from torchrl_udac.trainers import CheckpointError, TrainConfig
from torchrl_udac.trainers.presets import (
    DEFAULT_PRESET,
    PRESETS,
    Preset,
    preset_config,
    preset_values,
)

PLAIN = {f.name: f.default for f in fields(TrainConfig)}


def test_published_is_the_library_defaults_with_guidance_and_the_prior_budget():
    config = asdict(train_config(["train", "--preset", "published"]))
    changed = {name: value for name, value in config.items() if PLAIN[name] != value}
    assert changed == {"preset": "published", "steps": 10_000, "guidance_scale": 1.0}
    assert config["lam"] == 0.25 and config["n_step"] == 1 and config["perturbation_penalty"] == 0


def test_the_default_preset_is_what_udac_train_runs():
    assert DEFAULT_PRESET == "default"
    config = train_config(["train"])
    assert config == train_config(["train", "--preset", "default"]) == preset_config()
    assert (config.n_step, config.perturbation_penalty, config.lam) == (10, 0.01, 1.0)
    assert (config.actor_lr, config.diffusion_steps, config.guidance_scale) == (3e-4, 3, 0.0)
    assert (config.label, config.steps, config.preset) == ("none", 10_000, "default")
    assert (config.action_candidates, config.eval_interval, config.checkpoint_interval) == (
        30,
        500,
        500,
    )


def test_every_flag_overrides_its_preset():
    config = train_config(["train", "--lam", "0.5", "--steps", "12", "--n-step", "3"])
    assert (config.lam, config.steps, config.n_step) == (0.5, 12, 3)
    assert config.perturbation_penalty == 0.01  # the preset's, not overridden
    # the preset may come after the flags it does not set
    config = train_config(["train", "--lam", "0.5", "--preset", "published"])
    assert (config.lam, config.n_step, config.steps) == (0.5, 1, 10_000)
    assert preset_config("published", lam=0.75).lam == 0.75


@pytest.mark.parametrize("method", ["iql", "CQL", "td3bc"])
def test_a_baseline_takes_only_the_shared_settings(method):
    config = train_config(["train", "--method", method])
    assert config.steps == PRESETS["default"].common["steps"]
    assert (config.n_step, config.lam, config.perturbation_penalty) == (1, 0.25, 0.0)
    config.validate()  # the UDAC-only settings would be refused for a baseline


def test_an_unknown_preset_is_refused_before_any_work():
    err = io.StringIO()
    with contextlib.redirect_stderr(err), pytest.raises(SystemExit):
        train_config(["train", "--preset", "paper"])
    assert "--preset" in err.getvalue() and "published" in err.getvalue()
    with pytest.raises(ValueError, match="Unknown preset 'paper'"):
        preset_values("paper")
    with pytest.raises(ValueError, match="Unknown preset"):
        preset_config("paper")


def test_help_lists_what_the_default_changes_and_why():
    out = io.StringIO()
    with contextlib.redirect_stdout(out), pytest.raises(SystemExit):
        build_parser().parse_args(["train", "--help"])
    text = " ".join(out.getvalue().split())
    for name in PRESETS["default"].udac:
        assert f"--{name.replace('_', '-')}" in text
    for why in PRESETS["default"].reasons.values():
        assert " ".join(why.split()) in text
    # the help's defaults are the preset's
    published = io.StringIO()
    with contextlib.redirect_stdout(published), pytest.raises(SystemExit):
        build_parser("published").parse_args(["train", "--help"])
    assert "--lam LAM default: 0.25" in " ".join(published.getvalue().split())
    assert "--lam LAM default: 1.0" in text


def test_a_preset_names_only_config_fields():
    with pytest.raises(TypeError, match="not TrainConfig fields"):
        Preset(summary="x", udac={"lamda": 1.0})


def test_a_sweep_grid_may_set_the_preset(tmp_path):
    axes, fixed = grid_axes({"preset": ["published", "default"], "steps": 10})
    cells = plan_cells(axes, fixed, tmp_path)
    configs = {cell.values["preset"]: train_config(cell.argv) for cell in cells}
    assert (configs["published"].lam, configs["published"].n_step) == (0.25, 1)
    assert (configs["default"].lam, configs["default"].n_step) == (1.0, 10)
    assert configs["published"].steps == configs["default"].steps == 10


def test_the_run_records_its_preset_and_resume_names_it(tmp_path):
    from torchrl_udac.trainers.resume import _check_resumable

    saved = asdict(preset_config("published"))
    with pytest.raises(
        CheckpointError, match="--preset 'default' \\(the checkpoint's: 'published'\\)"
    ):
        _check_resumable(tmp_path / "checkpoint.pt", saved, 5, preset_config("default"))
    older = {k: v for k, v in saved.items() if k != "preset"}  # before presets were recorded
    _check_resumable(tmp_path / "checkpoint.pt", older, 5, preset_config("published"))
    with pytest.raises(ValueError, match="--preset must be one of"):
        TrainConfig(preset="paper").validate()
