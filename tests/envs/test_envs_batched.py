"""BatchedRiskyEnv: many copies of a risky task as one batch, episodes identical to SerialEnv's."""

from __future__ import annotations

from functools import partial

import numpy as np
import pytest
import torch
from tensordict.nn import TensorDictModule
from torchrl.envs import SerialEnv
from torchrl.envs.utils import check_env_specs

from torchrl_udac.envs import RISKY_ANT_ID, RISKY_POINTMASS_ID, BatchedRiskyEnv, make_env
from torchrl_udac.evaluation import evaluate_policy


def _wobbly_policy(scale: float = 0.1) -> TensorDictModule:
    """Heads for the goal with a state-dependent wobble: episodes of many lengths, some in the
    disc, each row computed on its own (no batch effects)."""

    def act(obs: torch.Tensor) -> torch.Tensor:
        offset = obs[..., 2:4] - obs[..., :2]
        distance = offset.norm(dim=-1, keepdim=True)
        wobble = 0.5 * torch.sin(40.0 * obs[..., :2]) * (2.0 * distance).clamp(max=1.0)
        return scale * (offset / distance.clamp(min=1e-6) + wobble).clamp(-1.0, 1.0)

    return TensorDictModule(act, ["observation"], ["action"])


def _same(a, b):
    np.testing.assert_array_equal(a.returns, b.returns)
    np.testing.assert_array_equal(a.lengths, b.lengths)
    np.testing.assert_array_equal(a.terminated, b.terminated)
    np.testing.assert_array_equal(a.violations, b.violations)
    np.testing.assert_array_equal(a.penalties, b.penalties)
    assert len(a.observations) == len(b.observations)
    for x, y in zip(a.observations, b.observations):
        np.testing.assert_array_equal(x, y)


def test_specs_hold():
    check_env_specs(BatchedRiskyEnv(RISKY_POINTMASS_ID, 3))


@pytest.mark.parametrize("num_envs, episodes", [(4, 4), (4, 11)])
def test_pointmass_episodes_equal_those_of_a_serial_env(num_envs, episodes):
    policy = _wobbly_policy()
    batched = evaluate_policy(
        BatchedRiskyEnv(RISKY_POINTMASS_ID, num_envs),
        policy,
        num_episodes=episodes,
        seed=7,
        record_observations=True,
    )
    serial_env = SerialEnv(num_envs, partial(make_env, RISKY_POINTMASS_ID))
    serial = evaluate_policy(
        serial_env, policy, num_episodes=episodes, seed=7, record_observations=True
    )
    serial_env.close()
    _same(batched, serial)
    assert len(set(batched.lengths.tolist())) > 1  # episodes of several lengths were compared
    assert batched.violations.sum() > 0


def test_ant_episodes_equal_those_of_a_serial_env():
    policy = TensorDictModule(
        lambda obs: 30.0 * torch.sin(3.0 * obs[..., 15:23]), ["observation"], ["action"]
    )
    kwargs = dict(num_episodes=2, seed=1, max_steps=4, record_observations=True)
    batched = evaluate_policy(BatchedRiskyEnv(RISKY_ANT_ID, 2), policy, **kwargs)
    serial_env = SerialEnv(2, partial(make_env, RISKY_ANT_ID))
    serial = evaluate_policy(serial_env, policy, **kwargs)
    serial_env.close()
    _same(batched, serial)


def test_partial_reset_leaves_the_other_sub_environments_running():
    env = BatchedRiskyEnv(RISKY_POINTMASS_ID, 3)
    env.set_seed(0)
    td = env.reset()
    td["action"] = torch.full((3, 2), -0.05)
    _, td = env.step_and_maybe_reset(td)
    before = td["observation"].clone()
    td["_reset"] = torch.tensor([[False], [True], [False]])
    after = env.reset(td)["observation"]
    torch.testing.assert_close(after[[0, 2]], before[[0, 2]])
    assert not torch.equal(after[1], before[1])


def test_bad_arguments_are_refused():
    with pytest.raises(ValueError, match="SerialEnv"):
        BatchedRiskyEnv("Pendulum-v1", 2)
    with pytest.raises(ValueError, match="positive integer"):
        BatchedRiskyEnv(RISKY_POINTMASS_ID, 0)
