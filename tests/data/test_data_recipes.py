"""Recipe ids, budgets, caching, and the shared SAC run of the MuJoCo levels."""

from __future__ import annotations

import minari
import pytest
from minari.dataset.minari_dataset import parse_dataset_id

from torchrl_udac.data import recipes
from torchrl_udac.data.minari import load_minari_buffer


def test_every_recipe_has_a_valid_distinct_minari_id():
    ids = {recipes.recipe_dataset_id(name, seed=0) for name in recipes.RECIPES}
    assert len(ids) == len(recipes.RECIPES) == 13
    for dataset_id in ids:
        namespace, _, version = parse_dataset_id(dataset_id)
        assert namespace.startswith("torchrl_udac/") and version == 0
    assert recipes.recipe_dataset_id("riskypointmass", seed=2, budget=10_900) == (
        "torchrl_udac/riskypointmass/sac-replay-seed2-v0"
    )
    with pytest.raises(KeyError, match="known recipes"):
        recipes.build_dataset("pointmass")


def test_schedules_match_the_benchmark_recipes():
    assert recipes.sac_schedule(10_900, 1_000, 100) == (1_000, 100)  # 1 000 + 99 x 100
    assert recipes.sac_schedule(1_000_800, 1_000, 200) == (1_000, 200)  # 1 000 + 5 000 x 200
    with pytest.raises(ValueError, match="whole number of 100-step epochs"):
        recipes.sac_schedule(10_950, 1_000, 100)
    with pytest.raises(ValueError, match="multiple of 10"):
        recipes.sac_schedule(55, 1_000, 100)


def test_medium_checkpoint_is_closest_to_half_the_final_return():
    cks = [{"step": s, "eval_return": r} for s, r in [(1, -50.0), (2, 30.0), (3, 61.0), (4, 100.0)]]
    assert recipes.medium_checkpoint(cks)["step"] == 3
    with pytest.raises(ValueError, match="two checkpoints"):
        recipes.medium_checkpoint(cks[-1:])


def test_pointmass_recipe_builds_once_then_is_cached(root, monkeypatch):
    dataset_id = recipes.build_dataset("riskypointmass", seed=0, budget=50, root=root)
    assert dataset_id == "torchrl_udac/riskypointmass/sac-replay-budget50-seed0-v0"
    rb = load_minari_buffer(dataset_id, root=root)
    assert len(rb) == 50  # the whole replay buffer
    meta = rb.metadata["torchrl_udac"]
    assert meta["recipe"] == "riskypointmass" and meta["budget"] == 50
    assert meta["sac_config"]["alpha"] == 0.2 and meta["sac_config"]["random_steps"] == 10
    assert {"risky", "penalty"} <= set(rb.data["next"].keys())

    def no_training(*args, **kwargs):
        raise AssertionError("the cached dataset should have been reused")

    monkeypatch.setattr(recipes, "train_sac", no_training)
    assert recipes.build_dataset("riskypointmass", seed=0, budget=50, root=root) == dataset_id
    with pytest.raises(AssertionError, match="reused"):
        recipes.build_dataset("riskypointmass", seed=0, budget=50, root=root, force=True)
    assert minari.load_dataset(dataset_id).total_steps == 50  # the failed rebuild left it intact


@pytest.mark.parametrize(
    "recipe, name, levels",
    [
        ("riskypointmass-dsac", "dsac-replay", recipes.DSAC_QUANTILES),
        ("riskypointmass-dsac32", "dsac32-replay", recipes.DSAC_PUBLISHED_QUANTILES),
    ],
)
def test_distributional_pointmass_recipe_records_its_behaviour_policy(root, recipe, name, levels):
    dataset_id = recipes.build_dataset(recipe, seed=0, budget=50, root=root)
    assert dataset_id == f"torchrl_udac/riskypointmass/{name}-budget50-seed0-v0"
    rb = load_minari_buffer(dataset_id, root=root)
    assert len(rb) == 50
    meta = rb.metadata["torchrl_udac"]
    assert meta["behavior_policy"].startswith("online distributional SAC")
    assert meta["sac_config"]["critic"] == "quantile"
    assert meta["sac_config"]["num_quantiles"] == levels
    plain = recipes.build_dataset("riskypointmass", seed=0, budget=50, root=root)
    assert (
        load_minari_buffer(plain, root=root).metadata["torchrl_udac"]["sac_config"]["critic"] == "q"
    )


def test_mujoco_levels_share_one_sac_run(root, monkeypatch):
    mixed = recipes.build_dataset("hopper-mixed", seed=0, budget=100, root=root)
    runs = list((root / ".torchrl_udac-sac").iterdir())
    assert [p.name for p in runs] == ["hopper-budget100-seed0"]

    def no_training(*args, **kwargs):
        raise AssertionError("the SAC run should have been reused")

    monkeypatch.setattr(recipes, "train_sac", no_training)
    medium = recipes.build_dataset("hopper-medium", seed=0, budget=100, root=root)
    mixed_meta = load_minari_buffer(mixed, root=root).metadata["torchrl_udac"]
    medium_rb = load_minari_buffer(medium, root=root)
    medium_meta = medium_rb.metadata["torchrl_udac"]
    step = medium_meta["medium_checkpoint"]["step"]
    assert mixed_meta["num_transitions"] == step  # the replay buffer up to that checkpoint
    assert medium_meta["behavior_policy"].startswith(f"SAC checkpoint at step {step}")
    assert medium_rb.data["observation"].shape[-1] == 11
