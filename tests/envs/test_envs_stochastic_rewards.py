"""Stochastic MuJoCo rewards: preset rules, the pure rule, the transform and ``make_env``."""

from __future__ import annotations

import dataclasses
import math

import numpy as np
import pytest
import torch
from tensordict import TensorDict
from torchrl.envs import TransformedEnv
from torchrl.envs.transforms import StepCounter
from torchrl.envs.utils import check_env_specs

from torchrl_udac.envs import (
    RISKY_ANT_ID,
    RISKY_POINTMASS_ID,
    RewardRule,
    StochasticRewardTransform,
    apply_reward_rule,
    env_family,
    get_reward_rule,
    make_env,
    penalty_generator,
    reward_level,
)


def _obs(dim: int, **entries: float) -> torch.Tensor:
    obs = torch.zeros(dim)
    for index, value in entries.items():
        obs[int(index[1:])] = value
    return obs


def _apply(rule: RewardRule, obs: torch.Tensor, u: float):
    out = apply_reward_rule(rule, obs.unsqueeze(0), torch.tensor([u], dtype=torch.float64))
    return (
        bool(out.risky[0]),
        bool(out.penalty[0]),
        float(out.reward_delta[0]),
        bool(out.terminated[0]),
    )


# ------------------------------------------------------------------ preset table


@pytest.mark.parametrize(
    "env, preset, level, fields",
    [
        ("HalfCheetah-v5", "paper", "medium", dict(risky_high=4.0, penalty=70.0, probability=0.1)),
        ("HalfCheetah-v5", "paper", "mixed", dict(risky_high=4.0, penalty=70.0, probability=0.1)),
        ("HalfCheetah-v5", "paper", "expert", dict(risky_high=10.0, penalty=70.0, probability=0.1)),
        ("HalfCheetah-v5", "oraac", "medium", dict(risky_high=4.0, penalty=70.0, probability=0.05)),
        (
            "HalfCheetah-v5",
            "oraac",
            "expert",
            dict(risky_high=10.0, penalty=60.0, probability=0.05),
        ),
        ("Hopper-v5", "paper", "medium", dict(risky_low=-0.1, risky_high=0.1, penalty=50.0)),
        ("Hopper-v5", "oraac", "expert", dict(risky_low=-0.15, risky_high=0.1, penalty=50.0)),
        ("Walker2d-v5", "paper", "medium", dict(risky_low=-0.5, risky_high=0.5, penalty=30.0)),
        ("Walker2d-v5", "oraac", "medium", dict(risky_low=-0.5, risky_high=0.5, penalty=30.0)),
    ],
)
def test_preset_table(env, preset, level, fields):
    rule = get_reward_rule(env, preset, level)
    for name, value in fields.items():
        assert getattr(rule, name) == value, name
    family = env_family(env)
    assert rule.horizon == (200 if family == "halfcheetah" else 500)
    assert rule.signal_index == (8 if family == "halfcheetah" else 1)
    assert rule.obs_dim == (11 if family == "hopper" else 17)
    paper_pitch = preset == "paper" and family != "halfcheetah"
    assert rule.terminates is paper_pitch
    if paper_pitch:
        assert rule.terminate_abs == pytest.approx(2 * rule.risky_high)
    assert rule.health_gated is (preset == "oraac" and family != "halfcheetah")
    assert (rule.forward_index == 8) is (preset == "oraac" and family == "halfcheetah")


def test_names_are_recognised_and_bad_names_raise():
    assert env_family("mujoco/halfcheetah/expert-v0") == "halfcheetah"
    assert env_family("walker2d-medium-replay-v2") == "walker2d"
    with pytest.raises(ValueError, match="HalfCheetah, Hopper and Walker2d"):
        env_family("Ant-v5")
    with pytest.raises(ValueError, match="preset"):
        get_reward_rule("Hopper-v5", "strict")
    with pytest.raises(ValueError, match="level"):
        get_reward_rule("Hopper-v5", "paper", level="novice")
    with pytest.raises(ValueError, match="probability"):
        dataclasses.replace(get_reward_rule("Hopper-v5", "paper"), probability=2.0)
    with pytest.raises(ValueError, match="signal_index"):
        dataclasses.replace(get_reward_rule("Hopper-v5", "paper"), signal_index=11)


def test_the_level_is_read_from_a_dataset_name_unless_given():
    assert reward_level("halfcheetah-expert") == "expert"
    assert reward_level("halfcheetah-medium-expert-v2") == "medium"
    assert reward_level("hopper-medium-replay-v2") == "mixed"
    assert reward_level("mujoco/walker2d/medium-v0") == "medium"
    assert reward_level("HalfCheetah-v5") == "medium"
    assert reward_level("halfcheetah-expert-v2", "medium") == "medium"  # given wins
    # The threshold follows the name: the expert data's fast running is not penalised.
    assert get_reward_rule("halfcheetah-expert-v2", "paper").risky_high == 10.0
    assert get_reward_rule("mujoco/halfcheetah/expert-v0", "oraac").penalty == 60.0
    assert get_reward_rule("halfcheetah-medium-v2", "paper").risky_high == 4.0
    with pytest.raises(ValueError, match="Unknown dataset level 'novice'"):
        reward_level("halfcheetah-expert-v2", "novice")


# ------------------------------------------------------------------ rules at hand-picked states


def test_paper_halfcheetah_rule():
    medium = get_reward_rule("HalfCheetah-v5", "paper", "medium")
    expert = get_reward_rule("HalfCheetah-v5", "paper", "expert")
    assert _apply(medium, _obs(17, i8=4.5), 0.09) == (True, True, -70.0, False)
    assert _apply(medium, _obs(17, i8=4.5), 0.11) == (True, False, 0.0, False)
    assert _apply(medium, _obs(17, i8=3.9), 0.0) == (False, False, 0.0, False)
    assert _apply(medium, _obs(17, i8=-9.0), 0.0) == (False, False, 0.0, False)
    assert _apply(expert, _obs(17, i8=4.5), 0.0) == (False, False, 0.0, False)
    assert _apply(expert, _obs(17, i8=10.5), 0.0) == (True, True, -70.0, False)
    # Only index 8 matters: another entry above the threshold is not the velocity.
    assert _apply(medium, _obs(17, i9=50.0), 0.0)[0] is False


def test_paper_hopper_and_walker_rules():
    hopper = get_reward_rule("Hopper-v5", "paper")
    assert _apply(hopper, _obs(11, i0=1.2, i1=0.05), 0.0) == (False, False, 0.0, False)
    assert _apply(hopper, _obs(11, i0=1.2, i1=0.15), 0.05) == (True, True, -50.0, False)
    assert _apply(hopper, _obs(11, i0=1.2, i1=-0.15), 0.5) == (True, False, 0.0, False)
    assert _apply(hopper, _obs(11, i0=1.2, i1=-0.25), 0.5) == (True, False, 0.0, True)
    walker = get_reward_rule("Walker2d-v5", "paper")
    assert _apply(walker, _obs(17, i0=1.2, i1=0.4), 0.0) == (False, False, 0.0, False)
    assert _apply(walker, _obs(17, i0=1.2, i1=-0.6), 0.0) == (True, True, -30.0, False)
    assert _apply(walker, _obs(17, i0=1.2, i1=1.1), 0.0) == (True, True, -30.0, True)
    # The paper's rule does not look at the height.
    assert _apply(walker, _obs(17, i0=0.1, i1=0.6), 0.0)[1] is True


def test_oraac_halfcheetah_rule_also_removes_the_forward_reward():
    medium = get_reward_rule("HalfCheetah-v5", "oraac", "medium")
    expert = get_reward_rule("HalfCheetah-v5", "oraac", "expert")
    assert _apply(medium, _obs(17, i8=5.0), 0.049) == (True, True, -75.0, False)
    assert _apply(medium, _obs(17, i8=5.0), 0.051) == (True, False, 0.0, False)
    assert _apply(expert, _obs(17, i8=11.0), 0.0) == (True, True, -71.0, False)


def test_oraac_hopper_and_walker_rules_only_penalise_while_healthy():
    hopper = get_reward_rule("Hopper-v5", "oraac")
    assert _apply(hopper, _obs(11, i0=1.2, i1=-0.12), 0.0)[0] is False  # safe range is asymmetric
    assert _apply(hopper, _obs(11, i0=1.2, i1=0.12), 0.0) == (True, True, -50.0, False)
    assert _apply(hopper, _obs(11, i0=1.2, i1=-0.16), 0.0) == (True, True, -50.0, False)
    assert _apply(hopper, _obs(11, i0=0.6, i1=0.12), 0.0) == (True, False, 0.0, False)  # fallen
    assert _apply(hopper, _obs(11, i0=1.2, i1=0.25), 0.0) == (True, False, 0.0, False)  # tilted
    wild = _obs(11, i0=1.2, i1=0.12)
    wild[5] = 150.0  # a state entry outside (-100, 100): unhealthy
    assert _apply(hopper, wild, 0.0) == (True, False, 0.0, False)
    walker = get_reward_rule("Walker2d-v5", "oraac")
    assert _apply(walker, _obs(17, i0=1.2, i1=0.7), 0.0) == (True, True, -30.0, False)
    assert _apply(walker, _obs(17, i0=0.5, i1=0.7), 0.0) == (True, False, 0.0, False)
    assert _apply(walker, _obs(17, i0=1.2, i1=1.2), 0.0) == (True, False, 0.0, False)


def test_rule_rejects_wrong_shapes():
    rule = get_reward_rule("Hopper-v5", "paper")
    with pytest.raises(ValueError, match="size 11"):
        apply_reward_rule(rule, torch.zeros(3, 17), torch.zeros(3))
    with pytest.raises(ValueError, match="one uniform draw per transition"):
        apply_reward_rule(rule, torch.zeros(3, 11), torch.zeros(4))


# ------------------------------------------------------------------ the transform


def _next_td(obs: torch.Tensor) -> TensorDict:
    n = obs.shape[0]
    return TensorDict(
        observation=obs,
        reward=torch.ones(n, 1),
        terminated=torch.zeros(n, 1, dtype=torch.bool),
        done=torch.zeros(n, 1, dtype=torch.bool),
        batch_size=[n],
    )


def test_transform_step_applies_the_rule_with_its_seeded_draws():
    rule = get_reward_rule("Hopper-v5", "paper")
    obs = torch.zeros(5, 11)
    obs[:, 1] = torch.tensor([0.0, 0.15, 0.15, 0.3, -0.3])
    transform = StochasticRewardTransform(rule, seed=42)
    out = transform._step(TensorDict(batch_size=[5]), _next_td(obs))
    u = penalty_generator(42).random(5)
    risky = [False, True, True, True, True]
    penalty = [r and x < 0.1 for r, x in zip(risky, u)]
    assert out["risky"].squeeze(-1).tolist() == risky
    assert out["penalty"].squeeze(-1).tolist() == penalty
    expected_reward = [1.0 - 50.0 * flag for flag in penalty]
    assert out["reward"].squeeze(-1).tolist() == pytest.approx(expected_reward)
    assert out["terminated"].squeeze(-1).tolist() == [False, False, False, True, True]
    assert out["done"].squeeze(-1).tolist() == [False, False, False, True, True]


def test_transform_keeps_existing_terminations_and_draws_per_step():
    rule = dataclasses.replace(get_reward_rule("Hopper-v5", "paper"), probability=1.0)
    transform = StochasticRewardTransform(rule, seed=0)
    nxt = _next_td(torch.zeros(2, 11))
    nxt["terminated"][0] = True
    nxt["done"][0] = True
    out = transform._step(TensorDict(batch_size=[2]), nxt)
    assert out["terminated"].squeeze(-1).tolist() == [True, False]
    assert out["penalty"].squeeze(-1).tolist() == [False, False]  # pitch 0 is not risky


def test_transform_refuses_to_relabel_stored_data():
    transform = StochasticRewardTransform(get_reward_rule("Hopper-v5", "paper"), seed=0)
    with pytest.raises(RuntimeError, match="relabel_rewards"):
        transform(TensorDict(batch_size=[]))


# ------------------------------------------------------------------ make_env


@pytest.mark.parametrize(
    "env_id, preset",
    [("HalfCheetah-v5", "paper"), ("Hopper-v5", "paper"), ("Walker2d-v5", "oraac")],
)
def test_make_env_with_preset_has_the_keys_and_valid_specs(env_id, preset):
    env = make_env(env_id, seed=0, reward_preset=preset)
    check_env_specs(env)
    td = env.rollout(5)
    for key in ("risky", "penalty", "terminated", "done", "truncated"):
        assert td["next", key].dtype == torch.bool and td["next", key].shape == (td.shape[0], 1)
    assert td["observation"].dtype == torch.float32
    assert td["next", "reward"].shape == (td.shape[0], 1)


def test_make_env_uses_the_benchmark_horizon():
    env = make_env("HalfCheetah-v5", seed=0, reward_preset="paper")
    td = env.rollout(250)
    assert td.shape[0] == 200
    assert td["next", "truncated"][-1].item() and not td["next", "terminated"].any()


def _always_risky_cheetah() -> RewardRule:
    return dataclasses.replace(get_reward_rule("HalfCheetah-v5", "paper"), risky_high=-1e9)


def _penalties(env, steps: int = 60) -> torch.Tensor:
    torch.manual_seed(0)
    return env.rollout(steps)["next", "penalty"].squeeze(-1)


def test_make_env_seeds_the_penalty_draws():
    rule = _always_risky_cheetah()
    a = _penalties(make_env("HalfCheetah-v5", seed=3, reward_preset=rule))
    b = _penalties(make_env("HalfCheetah-v5", seed=3, reward_preset=rule))
    c = _penalties(make_env("HalfCheetah-v5", seed=4, reward_preset=rule))
    assert torch.equal(a, b)
    assert not torch.equal(a, c)
    u = penalty_generator(3).random(60)
    assert a.tolist() == (u < 0.1).tolist()
    # env.set_seed re-seeds the draws, also through a further TransformedEnv around it.
    env = TransformedEnv(make_env("HalfCheetah-v5", reward_preset=rule), StepCounter())
    env.set_seed(3)
    assert torch.equal(_penalties(env), a)


def test_make_env_without_preset_and_the_risky_envs():
    env = make_env("Hopper-v5", seed=0)
    td = env.rollout(3)
    assert ("next", "risky") not in td.keys(True)
    assert td["observation"].dtype == torch.float32
    for env_id in (RISKY_POINTMASS_ID, RISKY_ANT_ID):
        env = make_env(env_id, seed=1)
        check_env_specs(env)
        a, b = make_env(env_id, seed=1).rollout(4), make_env(env_id, seed=1).reset()
        assert torch.equal(a["observation"][0], b["observation"])
        assert a["next", "risky"].shape == (4, 1) and a["next", "penalty"].dtype == torch.bool


def test_make_env_rejects_bad_combinations():
    with pytest.raises(ValueError, match="own risky region"):
        make_env(RISKY_POINTMASS_ID, reward_preset="paper")
    with pytest.raises(ValueError, match="HalfCheetah, Hopper and Walker2d"):
        make_env("Ant-v5", reward_preset="paper")
    with pytest.raises(ValueError, match="rule is for"):
        make_env("Hopper-v5", reward_preset=get_reward_rule("Walker2d-v5", "paper"))


def test_collector_reads_the_risk_keys():
    from torchrl.collectors import Collector

    collector = Collector(
        make_env("Hopper-v5", seed=0, reward_preset="paper"),
        policy=None,
        frames_per_batch=32,
        total_frames=64,
    )
    batches = list(collector)
    collector.shutdown()
    assert len(batches) == 2
    for batch in batches:
        assert batch["next", "risky"].shape == (32, 1)
        # A terminated step in the batch is where the pitch or the base env ended an episode.
        ended = batch["next", "terminated"].squeeze(-1)
        pitch = batch["next", "observation"][:, 1].abs()
        assert bool((pitch[~ended] <= 0.2 + 1e-6).all())


def test_penalty_frequency_of_the_transform_is_binomial():
    rule = _always_risky_cheetah()
    env = make_env("HalfCheetah-v5", seed=9, reward_preset=rule, max_episode_steps=1000)
    torch.manual_seed(0)
    td = env.rollout(1000)
    n, p = td.shape[0], 0.1
    k = int(td["next", "penalty"].sum())
    assert abs(k - n * p) <= 5 * math.sqrt(n * p * (1 - p))
    np.testing.assert_array_equal(td["next", "risky"].numpy(), True)
