"""Dataset relabelling: seeded, lossless, terminating where the rule says, and in agreement with
the environment transform."""

from __future__ import annotations

import dataclasses
import math

import pytest
import torch
from tensordict import TensorDict

from torchrl_udac.envs import (
    get_reward_rule,
    make_env,
    penalty_generator,
    relabel_rewards,
    split_episode_ids,
)


def _dataset(obs: torch.Tensor, episode: torch.Tensor | None = None) -> TensorDict:
    n = obs.shape[0]
    data = {
        "observation": torch.zeros_like(obs),
        "action": torch.zeros(n, 3),
        "next": {
            "observation": obs,
            "reward": torch.arange(n, dtype=torch.float32).unsqueeze(-1),
            "terminated": torch.zeros(n, 1, dtype=torch.bool),
            "truncated": torch.zeros(n, 1, dtype=torch.bool),
            "done": torch.zeros(n, 1, dtype=torch.bool),
        },
    }
    if episode is not None:
        data["episode"] = episode
    return TensorDict(data, batch_size=[n])


def _cheetah_obs(velocities) -> torch.Tensor:
    obs = torch.zeros(len(velocities), 17)
    obs[:, 8] = torch.tensor(velocities, dtype=torch.float32)
    return obs


def test_relabel_writes_flags_and_keeps_the_original_reward():
    data = _dataset(_cheetah_obs([5.0, 5.0, 5.0, 1.0, 1.0, 9.0]))
    before = data.clone()
    out = relabel_rewards(data, "halfcheetah-medium-v2", "paper", seed=5)
    u = penalty_generator(5).random(6)
    risky = [True, True, True, False, False, True]
    penalty = [r and x < 0.1 for r, x in zip(risky, u)]
    assert out["next", "risky"].squeeze(-1).tolist() == risky
    assert out["next", "penalty"].squeeze(-1).tolist() == penalty
    expected = [i - 70.0 * p for i, p in enumerate(penalty)]
    assert out["next", "reward"].squeeze(-1).tolist() == pytest.approx(expected)
    assert torch.equal(out["next", "reward_original"], before["next", "reward"])
    assert out["next", "risky"].dtype == torch.bool and out["next", "risky"].shape == (6, 1)
    # The input is untouched and the terminations too (no pitch rule for HalfCheetah).
    assert set(data.keys(True)) == set(before.keys(True))
    assert torch.equal(data["next", "reward"], before["next", "reward"])
    assert torch.equal(out["next", "done"], before["next", "done"])


def test_relabel_is_seeded():
    data = _dataset(_cheetah_obs([5.0] * 500))
    a = relabel_rewards(data, "HalfCheetah-v5", "paper", seed=1)
    b = relabel_rewards(data, "HalfCheetah-v5", "paper", seed=1)
    c = relabel_rewards(data, "HalfCheetah-v5", "paper", seed=2)
    assert torch.equal(a["next", "penalty"], b["next", "penalty"])
    assert torch.equal(a["next", "reward"], b["next", "reward"])
    assert not torch.equal(a["next", "penalty"], c["next", "penalty"])


@pytest.mark.parametrize("preset, p", [("paper", 0.1), ("oraac", 0.05)])
def test_relabel_penalty_frequency_is_binomial(preset, p):
    n = 20_000
    out = relabel_rewards(_dataset(_cheetah_obs([6.0] * n)), "HalfCheetah-v5", preset, seed=0)
    k = int(out["next", "penalty"].sum())
    assert abs(k - n * p) <= 5 * math.sqrt(n * p * (1 - p)), (k, n * p)
    gap = (out["next", "reward_original"] - out["next", "reward"]).squeeze(-1)
    penalty = out["next", "penalty"].squeeze(-1)
    magnitude = 70.0 if preset == "paper" else 70.0 + 6.0  # O-RAAC also removes the forward reward
    assert torch.allclose(gap[penalty], torch.full((k,), magnitude))
    assert bool((gap[~penalty] == 0).all())


def test_pitch_termination_marks_terminal_transitions_and_splits_episodes():
    obs = torch.zeros(7, 11)
    obs[:, 0] = 1.2
    obs[:, 1] = torch.tensor([0.0, 0.05, 0.3, 0.0, 0.0, -0.25, 0.0])
    episode = torch.tensor([4, 4, 4, 4, 4, 9, 9])
    data = _dataset(obs, episode)
    data["next", "terminated"][4] = True  # the base environment ended episode 4 here
    data["next", "done"][4] = True
    out = relabel_rewards(data, "Hopper-v5", "paper", seed=0)
    assert out.batch_size == data.batch_size  # nothing deleted
    ends = [False, False, True, False, True, True, False]
    assert out["next", "terminated"].squeeze(-1).tolist() == ends
    assert out["next", "done"].squeeze(-1).tolist() == ends
    assert torch.equal(out["next", "terminated_original"], data["next", "terminated"])
    assert out["episode"].tolist() == [0, 0, 0, 1, 1, 2, 3]
    assert torch.equal(out["episode_original"], episode)
    assert out["next", "risky"].squeeze(-1).tolist() == [
        False,
        False,
        True,
        False,
        False,
        True,
        False,
    ]
    # Without splitting, the ids stay.
    kept = relabel_rewards(data, "Hopper-v5", "paper", seed=0, split_episodes=False)
    assert torch.equal(kept["episode"], episode) and "episode_original" not in kept.keys()


def test_oraac_pitch_rules_leave_terminations_alone():
    obs = torch.zeros(3, 17)
    obs[:, 0] = 1.2
    obs[:, 1] = torch.tensor([0.0, 0.7, 1.5])
    data = _dataset(obs, torch.zeros(3, dtype=torch.int64))
    out = relabel_rewards(data, "Walker2d-v5", "oraac", seed=0)
    assert torch.equal(out["next", "terminated"], data["next", "terminated"])
    assert "episode_original" not in out.keys()
    assert out["next", "risky"].squeeze(-1).tolist() == [False, True, True]
    assert out["next", "penalty"][2].item() is False  # |pitch| > 1: unhealthy, no penalty


def test_split_episode_ids():
    ids = split_episode_ids(torch.tensor([3, 3, 3, 5, 5]), torch.tensor([1, 0, 0, 0, 1]).bool())
    assert ids.tolist() == [0, 1, 1, 2, 2]
    assert split_episode_ids(torch.zeros(0, dtype=torch.int64), torch.zeros(0)).numel() == 0


def test_bad_input_raises():
    data = _dataset(_cheetah_obs([5.0, 1.0]))
    out = relabel_rewards(data, "HalfCheetah-v5", "paper", seed=0)
    with pytest.raises(ValueError, match="already"):
        relabel_rewards(out, "HalfCheetah-v5", "paper", seed=0)
    with pytest.raises(ValueError, match="size 11"):
        relabel_rewards(data, "Hopper-v5", "paper", seed=0)
    with pytest.raises(ValueError, match="observation"):
        relabel_rewards(data.exclude(("next", "observation")), "HalfCheetah-v5", "paper", seed=0)
    bad = data.clone()
    bad["next"].batch_size = []
    bad["next", "reward"] = torch.zeros(2)
    bad.batch_size = [2]
    with pytest.raises(ValueError, match="shape"):
        relabel_rewards(bad, "HalfCheetah-v5", "paper", seed=0)
    with pytest.raises(TypeError, match="integer"):
        relabel_rewards(data, "HalfCheetah-v5", "paper", seed=1.5)


# ------------------------------------------------------------------ transform vs relabelling


class _Replay:
    """A policy that plays a fixed action sequence."""

    def __init__(self, actions: torch.Tensor) -> None:
        self.actions = actions
        self.index = 0

    def __call__(self, td):
        td.set("action", self.actions[self.index])
        self.index += 1
        return td


def _rollout(env, actions, *, stop_at_done: bool):
    return env.rollout(actions.shape[0], policy=_Replay(actions), break_when_any_done=stop_at_done)


def test_transform_and_relabelling_agree_on_halfcheetah():
    # Velocity threshold 0 so that about half the steps are risky under random actions.
    rule = dataclasses.replace(get_reward_rule("HalfCheetah-v5", "paper"), risky_high=0.0)
    steps, seed = 1000, 21
    actions = torch.rand(steps, 6, generator=torch.Generator().manual_seed(0)) * 2 - 1
    env = make_env("HalfCheetah-v5", seed=seed, reward_preset=rule)
    live = _rollout(env, actions, stop_at_done=False)
    plain = make_env("HalfCheetah-v5", seed=seed, max_episode_steps=rule.horizon)
    offline = _rollout(plain, actions, stop_at_done=False)
    assert torch.equal(live["next", "observation"], offline["next", "observation"])

    # Same rule and same seed: identical flags and rewards, transition by transition.
    same = relabel_rewards(offline, "HalfCheetah-v5", rule, seed=seed)
    assert torch.equal(same["next", "risky"], live["next", "risky"])
    assert torch.equal(same["next", "penalty"], live["next", "penalty"])
    assert torch.equal(same["next", "reward"], live["next", "reward"])

    # Another seed: the same risky steps, penalty rates equal up to binomial noise.
    other = relabel_rewards(offline, "HalfCheetah-v5", rule, seed=seed + 1)
    assert torch.equal(other["next", "risky"], live["next", "risky"])
    risky = live["next", "risky"]
    n = int(risky.sum())
    assert 0.2 * steps < n < 0.8 * steps
    rate_live = float(live["next", "penalty"][risky].float().mean())
    rate_other = float(other["next", "penalty"][risky].float().mean())
    p = rule.probability
    assert abs(rate_live - rate_other) <= 5 * math.sqrt(p * (1 - p) * 2 / n)
    for rate in (rate_live, rate_other):
        assert abs(rate - p) <= 5 * math.sqrt(p * (1 - p) / n)
    assert not (live["next", "penalty"] & ~risky).any()


def test_transform_and_relabelling_agree_on_hopper_terminations():
    actions = torch.rand(300, 3, generator=torch.Generator().manual_seed(1)) * 2 - 1
    live = _rollout(
        make_env("Hopper-v5", seed=4, reward_preset="paper"), actions, stop_at_done=True
    )
    offline = _rollout(make_env("Hopper-v5", seed=4), actions, stop_at_done=True)
    # The pitch termination can end the episode before the base environment does.
    assert live.shape[0] <= offline.shape[0]
    offline = offline[: live.shape[0]]
    assert torch.equal(live["next", "observation"], offline["next", "observation"])
    out = relabel_rewards(offline, "Hopper-v5", "paper", seed=4)
    for key in ("risky", "penalty", "terminated", "done", "reward"):
        assert torch.equal(out["next", key], live["next", key]), key
    assert bool(live["next", "done"][-1])


def test_pitch_termination_without_a_done_entry_keeps_the_time_outs():
    obs = torch.zeros(4, 11)
    obs[:, 0] = 1.2
    obs[:, 1] = torch.tensor([0.0, 0.3, 0.0, 0.0])  # a pitch termination at 1
    data = _dataset(obs, torch.tensor([0, 0, 0, 1])).exclude(("next", "done"))
    data["next", "truncated"][2] = True  # episode 0 timed out at 2
    out = relabel_rewards(data, "Hopper-v5", "paper", seed=0)
    assert out["next", "done"].squeeze(-1).tolist() == [False, True, True, False]
    assert out["next", "terminated"].squeeze(-1).tolist() == [False, True, False, False]
    assert out["episode"].tolist() == [0, 0, 1, 2]
