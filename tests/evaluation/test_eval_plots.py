"""Figures are valid PNG files of a sensible size, and trajectories are extracted correctly."""

from __future__ import annotations

import csv
import os
import struct

import numpy as np
import pytest
import torch
from eval_toy_envs import LineEnv, mode_policy
from tensordict import TensorDict

from torchrl_udac.evaluation import (
    evaluate_policy,
    plot_learning_curves,
    plot_return_histogram,
    plot_trajectories,
    xy_trajectories,
)

pytest.importorskip("matplotlib")

PNG_SIGNATURE = b"\x89PNG\r\n\x1a\n"


def _png_size(path) -> tuple[int, int]:
    """Width and height from the PNG header, after checking the signature and the IHDR chunk."""
    with open(path, "rb") as file:
        head = file.read(24)
    assert head[:8] == PNG_SIGNATURE
    assert head[12:16] == b"IHDR"
    return struct.unpack(">II", head[16:24])


def _check_png(path, width: int, height: int) -> None:
    assert _png_size(path) == (width, height)
    assert os.path.getsize(path) > 5_000  # axes, text and data, not an empty canvas
    assert [name for name in os.listdir(os.path.dirname(path)) if name.startswith(".")] == []


def test_learning_curves_from_csv_with_seeds(tmp_path):
    source = tmp_path / "eval.csv"
    with open(source, "w", newline="") as file:
        writer = csv.writer(file)
        writer.writerow(["step", "seed", "mean", "cvar_0.1", "phase"])
        for step in (0, 1000, 2000, 3000):
            for seed in (0, 1):
                writer.writerow([step, seed, -20 + step / 200 + seed, -60 + step / 100, "eval"])
    path = plot_learning_curves(source, tmp_path / "curves.png", title="PointMass")
    _check_png(path, 900, 350)


def test_learning_curves_several_runs_from_records(tmp_path):
    runs = {
        "UDAC": [{"step": s, "mean": -s / 10, "cvar_0.1": -s / 5} for s in range(5)],
        "CODAC": [{"step": s, "mean": -s / 8, "cvar_0.1": -s / 4} for s in range(5)],
    }
    path = plot_learning_curves(runs, tmp_path / "runs.png", keys=["cvar_0.1"])
    _check_png(path, 450, 350)
    with pytest.raises(ValueError, match="nothing to plot"):
        plot_learning_curves([{"step": 1}], tmp_path / "empty.png")
    assert not (tmp_path / "empty.png").exists()


def test_return_histogram(tmp_path):
    returns = np.random.default_rng(0).normal(-6.0, 3.0, size=100)
    returns[:7] -= 50.0  # penalised episodes in the tail
    path = plot_return_histogram(returns, tmp_path / "hist.png", alpha=0.1)
    _check_png(path, 600, 400)
    with pytest.raises(ValueError, match="finite"):
        plot_return_histogram([1.0, float("nan")], tmp_path / "bad.png")


def test_trajectories_figure_and_overwrite(tmp_path):
    angles = np.linspace(0, 2 * np.pi, 12, endpoint=False)
    starts = 0.5 + 0.4 * np.stack([np.cos(angles), np.sin(angles)], axis=1)
    paths = [np.linspace(start, [0.1, 0.1], 30) for start in np.clip(starts, 0.05, 0.95)]
    target = tmp_path / "traj.png"
    target.write_bytes(b"old")
    kwargs = {"risky_center": (0.5, 0.5), "risky_radius": 0.3, "goal": (0.1, 0.1)}
    plot_trajectories(paths, target, bounds=(0.0, 1.0), goal_radius=0.05, **kwargs)
    _check_png(target, 500, 500)
    with pytest.raises(ValueError, match="bounds"):
        plot_trajectories(paths, tmp_path / "bad.png", bounds=(1.0, 0.0), **kwargs)


def test_a_long_title_stays_inside_the_figure(tmp_path, monkeypatch):
    from torchrl_udac.evaluation import plots

    drawn = []
    save = plots.atomic_save_figure
    monkeypatch.setattr(plots, "atomic_save_figure", lambda f, p: (drawn.append(f), save(f, p)))
    title = "UDAC + 10-step targets + pre-tanh penalty 0.01 on torchrl_udac/RiskyPointMass-v0"
    paths = [np.linspace([0.9, 0.9], [0.1, 0.1], 10)]
    kwargs = {"risky_center": (0.5, 0.5), "risky_radius": 0.3, "goal": (0.1, 0.1)}
    plot_trajectories(paths, tmp_path / "t.png", bounds=(0.0, 1.0), title=title, **kwargs)
    plot_return_histogram(np.linspace(-10, 0, 20), tmp_path / "h.png", title=title)
    for figure in drawn:
        renderer = figure.canvas.get_renderer()
        figure.draw(renderer)
        text = figure.axes[0].title
        box = text.get_window_extent(renderer)
        assert 0 <= box.x0 and box.x1 <= figure.bbox.x1, (box, figure.bbox)
        assert text.get_text().replace("\n", " ") == title  # wrapped, not shortened


def test_xy_trajectories_from_an_evaluation():
    result = evaluate_policy(
        LineEnv(goal=2.0), mode_policy(), num_episodes=2, record_observations=True
    )
    paths = xy_trajectories(result)
    assert len(paths) == 2
    np.testing.assert_allclose(paths[0], [[0, 0], [1, 1], [2, 2]])
    assert xy_trajectories(result, dims=(1, 0))[1][:, 0].tolist() == [0.0, 1.0, 2.0]
    without = evaluate_policy(LineEnv(goal=2.0), mode_policy(), num_episodes=1)
    with pytest.raises(ValueError, match="record_observations"):
        xy_trajectories(without)


def test_xy_trajectories_split_a_rollout_on_done():
    # A [B=1, T=5] rollout: an episode ends at t=1, the second is unfinished at t=4.
    obs = torch.arange(5, dtype=torch.float32)[:, None].repeat(1, 3)
    rollout = TensorDict(
        {
            "observation": obs,
            "next": {
                "observation": obs + 0.5,
                "done": torch.tensor([False, True, False, False, False])[:, None],
            },
        },
        batch_size=[5],
    )
    first, second = xy_trajectories(rollout)
    np.testing.assert_allclose(first[:, 0], [0.0, 1.0, 1.5])
    np.testing.assert_allclose(second[:, 0], [2.0, 3.0, 4.0, 4.5])
    with pytest.raises(ValueError, match="obs_dim"):
        xy_trajectories([np.zeros((3, 1))])
