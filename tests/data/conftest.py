"""Fixtures for the data tests: a temporary datasets root and a tiny-dataset writer."""

from __future__ import annotations

import numpy as np
import pytest
from tiny_episodes import ACT_DIM, OBS_DIM, make_episodes

from torchrl_udac.data.writer import box_space, write_minari_dataset


@pytest.fixture
def root(tmp_path, monkeypatch):
    """A fresh datasets root; MINARI_DATASETS_PATH points there too."""
    path = tmp_path / "datasets"
    path.mkdir()
    monkeypatch.setenv("MINARI_DATASETS_PATH", str(path))
    return path


@pytest.fixture
def write_tiny(root):
    """Write episodes as a dataset in the test root; returns the dataset id."""

    def _write(dataset_id="test/tiny-v0", episodes=None, **kwargs):
        episodes = make_episodes() if episodes is None else episodes
        write_minari_dataset(
            dataset_id,
            episodes,
            observation_space=box_space(-np.inf, np.inf, (OBS_DIM,)),
            action_space=box_space(-1.0, 1.0, (ACT_DIM,)),
            root=root,
            **kwargs,
        )
        return dataset_id

    return _write
