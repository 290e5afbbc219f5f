"""Multi-step transitions against a hand-computed example and a plain loop over the episodes."""

from __future__ import annotations

import pytest
import torch
from tensordict import TensorDict

from torchrl_udac.data import STEPS_KEY, load_minari_buffer, n_step_transitions_
from torchrl_udac.data.labels import top_return_label
from torchrl_udac.data.minari import prepare_transitions_


def _column(values, dtype=torch.float32):
    return torch.tensor(values, dtype=dtype).unsqueeze(-1)


def _two_episodes() -> TensorDict:
    """A terminated episode of 3 steps, then a truncated one of 2; observations count up."""
    obs = [[0.0], [1.0], [2.0], [10.0], [11.0]]
    next_obs = [[1.0], [2.0], [3.0], [11.0], [12.0]]
    return TensorDict(
        {
            "observation": torch.tensor(obs),
            "action": torch.zeros(5, 1),
            "episode": torch.tensor([0, 0, 0, 1, 1]),
            "guidance_label": torch.tensor([1, 1, 1, 0, 0]),
            ("next", "observation"): torch.tensor(next_obs),
            ("next", "reward"): _column([1.0, 2.0, 4.0, 8.0, 16.0]),
            ("next", "terminated"): _column([0, 0, 1, 0, 0], torch.bool),
            ("next", "truncated"): _column([0, 0, 0, 0, 1], torch.bool),
            ("next", "done"): _column([0, 0, 1, 0, 1], torch.bool),
            ("next", "risky"): _column([0, 1, 0, 1, 0], torch.bool),
        },
        batch_size=[5],
    )


def test_two_steps_by_hand():
    td = n_step_transitions_(_two_episodes(), 2, gamma=0.5)
    flat = {key: td[key].squeeze(-1).tolist() for key in td.keys(True, True)}
    assert flat[STEPS_KEY] == [2, 2, 1, 2, 1]
    assert flat["next", "reward"] == [1 + 0.5 * 2, 2 + 0.5 * 4, 4, 8 + 0.5 * 16, 16]
    assert flat["next", "observation"] == [2.0, 3.0, 3.0, 12.0, 12.0]
    # The termination is reached from steps 1 and 2; the truncated episode never terminates.
    assert flat["next", "terminated"] == [False, True, True, False, False]
    assert flat["next", "truncated"] == [False, False, False, True, True]
    assert flat["next", "done"] == [False, True, True, True, True]
    assert flat["next", "risky"] == [True, False, False, False, False]
    # What is not under "next" stays as it was.
    assert flat["observation"] == [0.0, 1.0, 2.0, 10.0, 11.0]
    assert flat["guidance_label"] == [1, 1, 1, 0, 0]


def test_one_step_changes_nothing_but_adds_the_steps():
    before = _two_episodes()
    after = n_step_transitions_(before.clone(), 1, gamma=0.9)
    assert after[STEPS_KEY].squeeze(-1).tolist() == [1] * 5
    assert (after.exclude(STEPS_KEY) == before).all()


def _loop(data: TensorDict, n: int, gamma: float) -> dict[str, list]:
    """The n-step transitions by a plain walk over each episode."""
    rewards, next_obs, terminated, steps = [], [], [], []
    episode = data["episode"].tolist()
    for t in range(len(episode)):
        total, m = 0.0, 0
        while m < n and t + m < len(episode) and episode[t + m] == episode[t]:
            total += gamma**m * float(data["next", "reward"][t + m])
            m += 1
        rewards.append(total)
        next_obs.append(data["next", "observation"][t + m - 1].tolist())
        terminated.append(bool(data["next", "terminated"][t + m - 1]))
        steps.append(m)
    return {"reward": rewards, "observation": next_obs, "terminated": terminated, "steps": steps}


@pytest.mark.parametrize("n", [2, 3, 7])
def test_a_loaded_dataset_matches_a_plain_loop(n, write_tiny, root):
    expected = _loop(load_minari_buffer(write_tiny(), root=root).data, n, 0.9)
    buffer = load_minari_buffer("test/tiny-v0", root=root, batch_size=4, n_steps=n, gamma=0.9)
    data = buffer.data
    torch.testing.assert_close(data["next", "reward"].squeeze(-1), torch.tensor(expected["reward"]))
    torch.testing.assert_close(data["next", "observation"], torch.tensor(expected["observation"]))
    assert data["next", "terminated"].squeeze(-1).tolist() == expected["terminated"]
    assert data[STEPS_KEY].squeeze(-1).tolist() == expected["steps"]
    assert max(expected["steps"]) == min(n, 5)  # the longest episode has 5 steps
    assert STEPS_KEY in buffer.sample().keys()


def test_bad_input_is_refused():
    with pytest.raises(ValueError, match="at least 1"):
        n_step_transitions_(_two_episodes(), 0, 0.9)
    with pytest.raises(ValueError, match="at least 1"):
        n_step_transitions_(_two_episodes(), 2.5, 0.9)
    with pytest.raises(ValueError, match=r"\[0, 1\]"):
        n_step_transitions_(_two_episodes(), 2, 1.5)
    twice = n_step_transitions_(_two_episodes(), 2, 0.9)
    with pytest.raises(ValueError, match="multi-step already"):
        n_step_transitions_(twice, 2, 0.9)
    shuffled = _two_episodes()[torch.tensor([1, 0, 2, 3, 4])]
    with pytest.raises(ValueError, match="Transition 0's next observation .* trajectory order"):
        n_step_transitions_(shuffled, 2, 0.9)


def test_out_of_order_error_names_the_dataset_episode_id():
    td = _two_episodes()
    td["episode"] = torch.tensor([5, 5, 5, 9, 9])
    swapped = td[torch.tensor([0, 2, 1, 3, 4])]  # the first episode's steps 1 and 2 swapped
    with pytest.raises(ValueError, match=r"Transition 0's .* \(id 5\)"):
        n_step_transitions_(swapped, 2, 0.9)


@pytest.mark.parametrize("n_steps, gamma", [(0, 0.9), (2, 1.5)])
def test_bad_multistep_arguments_leave_the_data_untouched(n_steps, gamma):
    # The checks run before labels, scaling and normalisation change the data in place: a
    # buffer sharing these tensors (relabel_buffer) must not be left half-transformed.
    td = _two_episodes().exclude("guidance_label")
    before = td.clone()
    with pytest.raises(ValueError, match=r"at least 1|\[0, 1\]"):
        prepare_transitions_(
            td,
            label_fn=top_return_label,
            reward_scale=2.0,
            normalize_observations=True,
            n_steps=n_steps,
            gamma=gamma,
        )
    assert (td == before).all() and "guidance_label" not in td.keys()
