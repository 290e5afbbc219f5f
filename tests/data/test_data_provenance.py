"""Dataset provenance: the digest of a dataset's arrays and the build environment in its
metadata."""

from __future__ import annotations

import dataclasses
import hashlib

import minari
import numpy as np
import pytest
import torch
from tiny_episodes import make_episodes

from torchrl_udac.data.episodes import Episode
from torchrl_udac.data.provenance import build_environment, dataset_digest, episodes_digest


def _one_step_episode():
    return Episode(
        observations=np.array([[0.5], [0.25]], np.float32),
        actions=np.array([[-1.0]], np.float32),
        rewards=np.array([2.0], np.float32),
        terminations=np.array([True]),
        truncations=np.array([False]),
        infos={"risky": np.array([True])},
    )


def test_digest_of_one_step_by_hand():
    h = hashlib.sha256()
    h.update(b"episode0")
    h.update(b"observations(2, 1)" + np.array([0.5, 0.25], "<f8").tobytes())
    h.update(b"actions(1, 1)" + np.array([-1.0], "<f8").tobytes())
    h.update(b"rewards(1,)" + np.array([2.0], "<f8").tobytes())
    h.update(b"terminations(1,)" + np.array([1], "<i8").tobytes())
    h.update(b"truncations(1,)" + np.array([0], "<i8").tobytes())
    h.update(b"infos[risky](1,)" + np.array([1], "<i8").tobytes())
    assert episodes_digest([_one_step_episode()]) == h.hexdigest()


def test_digest_sees_one_ulp_a_flag_and_the_order():
    episodes = make_episodes()
    base = episodes_digest(episodes)
    nudged = make_episodes()
    nudged[2].actions[1, 0] = np.nextafter(nudged[2].actions[1, 0], np.float32(2))
    assert episodes_digest(nudged) != base
    flipped = make_episodes()
    flipped[0].infos["penalty"][0] = ~flipped[0].infos["penalty"][0]
    assert episodes_digest(flipped) != base
    assert episodes_digest(episodes[::-1]) != base
    assert episodes_digest(make_episodes()) == base


def test_digest_ignores_the_float_width():
    narrow = make_episodes(dtype=np.float32)
    wide = [
        dataclasses.replace(
            ep,
            observations=ep.observations.astype(np.float64),
            actions=ep.actions.astype(np.float64),
            rewards=ep.rewards.astype(np.float64),
        )
        for ep in narrow
    ]
    assert episodes_digest(wide) == episodes_digest(narrow)


@pytest.mark.parametrize("dtype", [np.float32, np.float64])
def test_stored_digest_matches_the_stored_arrays(write_tiny, root, dtype):
    episodes = make_episodes(dtype=dtype)
    dataset_id = write_tiny("test/digest-v0", episodes)
    meta = minari.load_dataset(dataset_id).storage.metadata["torchrl_udac"]
    assert meta["data_sha256"] == dataset_digest(dataset_id, root, recompute=True)
    assert meta["data_sha256"] == episodes_digest(episodes)
    assert dataset_digest(dataset_id, root) == meta["data_sha256"]  # the record


def test_a_dataset_without_a_record_is_digested_from_its_arrays(write_tiny, root):
    episodes = make_episodes()
    dataset_id = write_tiny("test/digest-v0", episodes)
    storage = minari.load_dataset(dataset_id).storage
    meta = dict(storage.metadata["torchrl_udac"])
    del meta["data_sha256"]  # as a dataset written by another tool
    storage.update_metadata({"torchrl_udac": meta})
    assert "data_sha256" not in minari.load_dataset(dataset_id).storage.metadata["torchrl_udac"]
    assert dataset_digest(dataset_id, root) == episodes_digest(episodes)


def test_rewritten_dataset_with_other_data_has_another_digest(write_tiny, root):
    dataset_id = write_tiny("test/digest-v0", make_episodes(seed=0))
    first = dataset_digest(dataset_id, root, recompute=True)
    write_tiny("test/digest-v0", make_episodes(seed=1), force=True)
    assert dataset_digest(dataset_id, root, recompute=True) != first


def test_build_environment_is_stored(write_tiny):
    dataset_id = write_tiny()
    build = minari.load_dataset(dataset_id).storage.metadata["torchrl_udac"]["build"]
    assert build == build_environment()
    assert build["torch"] == torch.__version__
    assert build["cpu_capability"] == torch.backends.cpu.get_cpu_capability()
    assert build["torch_threads"] == 1  # the tests' one-thread set-up (tests/conftest.py)


def test_digest_of_a_missing_dataset_says_how_to_build_it(root):
    with pytest.raises(FileNotFoundError, match="udac collect"):
        dataset_digest("test/absent-v0", root)
