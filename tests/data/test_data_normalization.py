"""Observation statistics, in-place normalisation round trip, stored stats, reward scaling."""

from __future__ import annotations

import numpy as np
import pytest
import torch
from tensordict import TensorDict

from torchrl_udac.data import normalization as norm


def _td(n=50, dim=3, seed=0):
    gen = torch.Generator().manual_seed(seed)
    obs = torch.randn(n, dim, generator=gen) * torch.tensor([1.0, 10.0, 0.0]) + 4.0
    nxt = torch.randn(n, dim, generator=gen)
    return TensorDict(
        {
            "observation": obs,
            ("next", "observation"): nxt,
            ("next", "reward"): torch.randn(n, 1, generator=gen),
        },
        [n],
    )


def test_stats_match_numpy_population_std_plus_eps(monkeypatch):
    td = _td()
    monkeypatch.setattr(norm, "_CHUNK", 7)  # several chunks, and a ragged last one
    stats = norm.observation_stats(td, eps=1e-3)
    obs = td["observation"].double().numpy()
    np.testing.assert_allclose(stats["loc"].numpy(), obs.mean(0), rtol=1e-6)
    np.testing.assert_allclose(stats["scale"].numpy(), obs.std(0) + 1e-3, rtol=1e-6)
    assert stats["scale"][2].item() == pytest.approx(1e-3)  # constant feature stays finite
    for bad in (0.0, -1.0, float("nan"), float("inf")):
        with pytest.raises(ValueError, match="eps must be a positive finite number"):
            norm.observation_stats(td, eps=bad)


def test_normalise_then_denormalise_is_identity_on_both_keys(monkeypatch):
    td = _td()
    original = td.clone()
    stats = norm.observation_stats(td)
    monkeypatch.setattr(norm, "_CHUNK", 8)
    norm.normalize_observations_(td, stats)
    torch.testing.assert_close(
        td["observation"], (original["observation"] - stats["loc"]) / stats["scale"]
    )
    torch.testing.assert_close(
        td["next", "observation"],
        (original["next", "observation"] - stats["loc"]) / stats["scale"],
    )
    # normalised observations have mean 0 and (almost, because of eps) unit std
    torch.testing.assert_close(td["observation"][:, :2].mean(0), torch.zeros(2), atol=1e-5, rtol=0)
    norm.denormalize_observations_(td, stats)
    torch.testing.assert_close(td["observation"], original["observation"], atol=1e-5, rtol=1e-5)
    torch.testing.assert_close(td["next", "observation"], original["next", "observation"])


def test_transform_for_evaluation_matches_the_data_and_survives_saving(tmp_path):
    td = _td()
    stats = norm.observation_stats(td)
    path = norm.save_observation_stats(stats, tmp_path / "obs_stats.pt")
    loaded = norm.load_observation_stats(path)
    assert not list(tmp_path.glob(".*.tmp"))
    torch.testing.assert_close(loaded["loc"], stats["loc"])
    torch.testing.assert_close(loaded["scale"], stats["scale"])
    transform = norm.observation_norm_transform(loaded)
    expected = norm.normalize_observations_(td.clone(), stats)["observation"]
    out = transform(td.select("observation").clone())["observation"]
    torch.testing.assert_close(out, expected)
    torch.save({"other": 1}, tmp_path / "bad.pt")
    with pytest.raises(ValueError, match="not an observation-statistics file"):
        norm.load_observation_stats(tmp_path / "bad.pt")


def test_reward_scaling():
    td = _td()
    rewards = td["next", "reward"].clone()
    norm.scale_rewards_(td, 0.1)
    torch.testing.assert_close(td["next", "reward"], 0.1 * rewards)


@pytest.mark.parametrize("scale", [0.0, -1.0, float("nan"), float("inf")])
def test_reward_scaling_refuses_a_scale_that_is_not_positive_and_finite(scale):
    td = _td()
    rewards = td["next", "reward"].clone()
    with pytest.raises(ValueError, match="reward_scale must be a positive finite number"):
        norm.scale_rewards_(td, scale)
    assert torch.equal(td["next", "reward"], rewards)
