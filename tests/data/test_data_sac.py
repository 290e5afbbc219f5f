"""A tiny online SAC run: progress, replay buffer, checkpoints, and the dataset it makes."""

from __future__ import annotations

import pytest
import torch
from tensordict import TensorDict

from torchrl_udac.data.episodes import split_episodes
from torchrl_udac.data.minari import load_minari_buffer
from torchrl_udac.data.sac import SACConfig, load_sac_actor, make_dsac_critic, train_sac
from torchrl_udac.data.writer import spaces_from_env, write_minari_dataset
from torchrl_udac.envs import make_env

POINTMASS = "torchrl_udac/RiskyPointMass-v0"


def test_tiny_sac_run_writes_a_dataset_that_loads_back(root, tmp_path):
    env = make_env(POINTMASS)
    config = SACConfig(
        total_steps=60,
        random_steps=20,
        steps_per_epoch=20,
        batch_size=32,
        hidden_sizes=(32, 32),
        checkpoint_every=40,
        eval_episodes=1,
        eval_max_steps=5,
        log_every=20,
        seed=0,
    )
    lines = []
    run = train_sac(
        env, config, eval_env=make_env(POINTMASS), checkpoint_dir=tmp_path, log=lines.append
    )
    assert run.replay.batch_size == (60,)
    assert run.updates == 40  # one per step after the 20 warm-up steps
    assert any("updates/s" in line and "step 60/60" in line for line in lines)
    # warm-up actions are uniform over the box, the rest come from the tanh-Gaussian actor
    assert run.replay["action"].abs().max() <= 0.1 + 1e-6
    assert [c.step for c in run.checkpoints] == [40, 60]
    assert all(c.eval_return is not None for c in run.checkpoints)
    assert not list(tmp_path.glob(".*.tmp"))

    final = load_sac_actor(run.checkpoints[-1].path)
    obs = TensorDict({"observation": torch.rand(5, 4)}, [5])
    torch.testing.assert_close(final(obs.clone())["loc"], run.actor(obs.clone())["loc"])

    episodes = split_episodes(run.replay, incomplete="truncate")
    assert sum(len(e) for e in episodes) == 60  # the whole replay buffer
    obs_space, act_space = spaces_from_env(env)
    write_minari_dataset(
        "test/sac/replay-v0",
        episodes,
        observation_space=obs_space,
        action_space=act_space,
        env_id=POINTMASS,
        root=root,
    )
    rb = load_minari_buffer("test/sac/replay-v0", root=root)
    data = rb.data
    assert len(rb) == 60
    torch.testing.assert_close(data["observation"], run.replay["observation"])
    torch.testing.assert_close(data["next", "reward"], run.replay["next", "reward"])
    assert torch.equal(data["next", "terminated"], run.replay["next", "terminated"])
    assert torch.equal(data["next", "penalty"], run.replay["next", "penalty"])
    # the last, unfinished episode is stored as truncated by the end of the run
    assert bool(data["next", "truncated"][-1]) and bool(data["next", "done"][-1])


def test_config_validation():
    with pytest.raises(ValueError, match="multiples of steps_per_epoch"):
        SACConfig(total_steps=1050, random_steps=1000, steps_per_epoch=100)
    with pytest.raises(ValueError, match="random_steps"):
        SACConfig(total_steps=100, random_steps=200, steps_per_epoch=100)
    with pytest.raises(ValueError, match="alpha"):
        SACConfig(alpha=0.0)


def test_fixed_alpha_stays_fixed_and_learned_alpha_moves():
    env = make_env(POINTMASS)
    common = dict(
        total_steps=20,
        random_steps=10,
        steps_per_epoch=10,
        batch_size=16,
        hidden_sizes=(16,),
        log_every=0,
    )
    fixed = train_sac(env, SACConfig(alpha=0.2, **common), log=None)
    assert fixed.updates == 10 and fixed.alpha == pytest.approx(0.2, abs=1e-7)
    learned = train_sac(env, SACConfig(alpha=None, alpha_init=1.0, **common), log=None)
    assert learned.updates == 10 and learned.alpha != pytest.approx(1.0, abs=1e-6)


def test_distributional_sac_run_keeps_its_fixed_alpha_and_every_transition():
    env = make_env(POINTMASS)
    config = SACConfig(
        total_steps=20,
        random_steps=10,
        steps_per_epoch=10,
        batch_size=16,
        hidden_sizes=(16, 16),
        critic="quantile",
        num_quantiles=4,
        log_every=0,
    )
    run = train_sac(env, config, log=None)
    assert run.replay.batch_size == (20,) and run.updates == 10
    assert run.alpha == pytest.approx(0.2, abs=1e-7)
    assert run.replay["action"].abs().max() <= 0.1 + 1e-6


def test_distributional_config_validation():
    with pytest.raises(ValueError, match="critic must be one of"):
        SACConfig(critic="ensemble")
    with pytest.raises(ValueError, match="fixed entropy weight"):
        SACConfig(critic="quantile", alpha=None)
    with pytest.raises(ValueError, match="num_quantiles"):
        SACConfig(critic="quantile", num_quantiles=0)
    with pytest.raises(ValueError, match="two or more hidden sizes"):
        make_dsac_critic(4, 2, (16,))


class _NotAWeight:
    """A pickled object that ``weights_only`` loading refuses to build."""


def test_a_sac_file_holding_objects_is_refused_unrun(tmp_path):
    path = tmp_path / "actor.pt"
    torch.save({"format": "torchrl_udac.sac_actor/1", "object": _NotAWeight()}, path)
    with pytest.raises(ValueError, match="holds more than tensors and plain values"):
        load_sac_actor(path)
