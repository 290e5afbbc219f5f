"""The Minari writer: contents, metadata, refusal to overwrite, atomic replacement."""

from __future__ import annotations

import os
from pathlib import Path

import minari
import numpy as np
import pytest
from minari.dataset._storages import hdf5_storage
from tiny_episodes import make_episodes

from torchrl_udac.data import writer
from torchrl_udac.data.minari import minari_to_tensordict
from torchrl_udac.data.store import dataset_exists


def test_written_dataset_is_a_regular_minari_dataset(write_tiny, root):
    episodes = make_episodes()
    dataset_id = write_tiny("test/ns/written-v0", episodes, metadata={"recipe": "tiny", "seed": 3})
    assert "test/ns/written-v0" in minari.list_local_datasets()
    dataset = minari.load_dataset(dataset_id)
    assert dataset.total_episodes == 3 and dataset.total_steps == 12
    for ep, stored in zip(episodes, dataset.iterate_episodes()):
        np.testing.assert_array_equal(stored.observations, ep.observations)
        np.testing.assert_array_equal(stored.actions, ep.actions)
        np.testing.assert_array_equal(stored.rewards, ep.rewards)
        np.testing.assert_array_equal(stored.terminations, ep.terminations)
        np.testing.assert_array_equal(stored.truncations, ep.truncations)
        assert not stored.infos["risky"][0]  # reset entry
        np.testing.assert_array_equal(stored.infos["risky"][1:], ep.infos["risky"])
    meta = dataset.storage.metadata["torchrl_udac"]
    returns = [float(np.sum(ep.rewards, dtype=np.float64)) for ep in episodes]
    assert meta["behavior_mean_return"] == pytest.approx(np.mean(returns))
    assert (meta["num_transitions"], meta["num_terminations"], meta["num_truncations"]) == (
        12,
        2,
        1,
    )
    assert meta["recipe"] == "tiny" and meta["seed"] == 3
    assert not [p for p in root.iterdir() if p.name.startswith(".")]  # no staging left


def test_existing_dataset_is_not_overwritten_without_force(write_tiny):
    write_tiny()
    with pytest.raises(FileExistsError, match="force=True"):
        write_tiny()


def test_non_finite_episodes_are_refused(write_tiny, root):
    episodes = make_episodes()
    episodes[1].actions[0, 0] = np.nan
    with pytest.raises(ValueError, match="Episode 1 has 1 non-finite values in actions"):
        write_tiny("test/bad-v0", episodes)
    assert not dataset_exists("test/bad-v0", root)


def test_failed_write_midway_keeps_the_old_dataset(write_tiny, root, monkeypatch):
    dataset_id = write_tiny(episodes=make_episodes(seed=1))
    before = minari_to_tensordict(dataset_id, root=root).clone()

    calls = {"n": 0}
    original = hdf5_storage._add_episode_to_group

    def fail_midway(*args, **kwargs):
        calls["n"] += 1
        if calls["n"] == 2:
            raise OSError("disk full (simulated)")
        return original(*args, **kwargs)

    with monkeypatch.context() as patch:
        patch.setattr(hdf5_storage, "_add_episode_to_group", fail_midway)
        with pytest.raises(OSError, match="simulated"):
            write_tiny(episodes=make_episodes(lengths=(6, 6), ends=("truncated",) * 2), force=True)
    assert calls["n"] == 2  # the new dataset really was half written

    after = minari_to_tensordict(dataset_id, root=root)
    assert (after == before).all()
    assert minari.load_dataset(dataset_id).total_steps == 12
    assert not [p for p in root.iterdir() if p.name.startswith(".")]


def test_force_replaces_a_complete_dataset(write_tiny, root):
    dataset_id = write_tiny()
    write_tiny(episodes=make_episodes(lengths=(2,), ends=("truncated",)), force=True)
    assert minari.load_dataset(dataset_id).total_steps == 2
    assert not [p for p in root.iterdir() if p.name.startswith(".")]


def test_force_swaps_the_datasets_in_one_step_where_it_can(write_tiny, root, monkeypatch):
    """No rename moves the old dataset aside: it is never missing from its id."""
    dataset_id = write_tiny()
    exchanged, exchange_paths = [], writer.exchange_paths

    def exchange(first, second):
        exchanged.append((first, second))
        return exchange_paths(first, second)

    def no_rename(source, target):
        raise AssertionError(f"renamed {source} to {target}")

    monkeypatch.setattr(writer, "exchange_paths", exchange)
    monkeypatch.setattr(writer.os, "rename", no_rename)
    write_tiny(episodes=make_episodes(lengths=(2,), ends=("truncated",)), force=True)
    assert len(exchanged) == 1 and exchanged[0][1] == root / dataset_id
    assert minari.load_dataset(dataset_id).total_steps == 2
    assert not [p for p in root.iterdir() if p.name.startswith(".")]


def test_force_without_an_exchange_renames_the_old_dataset_aside(write_tiny, root, monkeypatch):
    dataset_id = write_tiny()
    renames = []
    rename = os.rename

    def logged_rename(source, target):
        renames.append(Path(target).name)
        rename(source, target)

    monkeypatch.setattr(writer, "exchange_paths", lambda first, second: False)
    monkeypatch.setattr(writer.os, "rename", logged_rename)
    write_tiny(episodes=make_episodes(lengths=(2,), ends=("truncated",)), force=True)
    assert renames[0].startswith(".replaced-") and renames[1] == Path(dataset_id).name
    assert minari.load_dataset(dataset_id).total_steps == 2
    assert not [p for p in root.iterdir() if p.name.startswith(".")]
