"""The Risky PointMass build that ships with the package: its record, its checks, its loader."""

from __future__ import annotations

import hashlib
import io
import json
import shutil

import numpy as np
import pytest

from torchrl_udac.data import (
    dataset_digest,
    dataset_path,
    episode_returns,
    load_minari_buffer,
    shipped,
)
from torchrl_udac.data.shipped import (
    SHIPPED_FOLDER,
    ShippedDataError,
    export_shipped_dataset,
    install_shipped_dataset,
    load_shipped_episodes,
    resolve_dataset,
    shipped_dataset_id,
    shipped_provenance,
)

RECIPE = "riskypointmass"


@pytest.fixture(scope="module")
def installed(tmp_path_factory):
    """The shipped build installed under a temporary datasets root."""
    root = tmp_path_factory.mktemp("datasets")
    return str(root), install_shipped_dataset(RECIPE, root)


@pytest.fixture
def copied(tmp_path, monkeypatch):
    """The package's shipped files copied to a folder the module reads instead."""
    folder = tmp_path / "canonical"
    shutil.copytree(SHIPPED_FOLDER, folder)
    monkeypatch.setattr(shipped, "SHIPPED_FOLDER", folder)
    return folder / f"{RECIPE}-seed0.npz"


def test_the_record_describes_the_shipped_file():
    record = shipped_provenance(RECIPE)
    episodes = load_shipped_episodes(RECIPE)
    assert record["recipe"] == RECIPE and record["seed"] == 0 and record["budget"] == 10_900
    assert sum(len(ep) for ep in episodes) == record["num_transitions"] == 10_900
    assert len(episodes) == record["num_episodes"]
    assert episode_returns(episodes).mean() == pytest.approx(record["behavior_mean_return"])
    assert record["data_sha256"].startswith("fa8bb535")  # the build of this machine kind
    assert {"torch", "cpu_capability", "torch_threads"} <= set(record["build"])
    raw = (SHIPPED_FOLDER / f"{RECIPE}-seed0.npz").read_bytes()
    assert hashlib.sha256(raw).hexdigest() == record["file_sha256"]
    assert len(raw) < 3_000_000  # compressed: a few MB at most


def test_the_installed_copy_goes_through_the_minari_loader(installed):
    root, dataset_id = installed
    assert dataset_id == shipped_dataset_id(RECIPE)
    record = shipped_provenance(RECIPE)
    assert dataset_digest(dataset_id, root, recompute=True) == record["data_sha256"]
    buffer = load_minari_buffer(dataset_id, root=root)
    episodes = load_shipped_episodes(RECIPE)
    assert len(buffer) == record["num_transitions"]
    first, last = episodes[0], episodes[-1]
    np.testing.assert_array_equal(buffer.data["observation"][0].numpy(), first.observations[0])
    np.testing.assert_array_equal(
        buffer.data["next", "observation"][-1].numpy(), last.observations[-1]
    )
    assert int(buffer.data["next", "risky"].sum()) == sum(
        int(e.infos["risky"].sum()) for e in episodes
    )
    meta = buffer.metadata["torchrl_udac"]
    assert meta["build"] == record["build"]  # the original build's provenance, not this machine's
    assert meta["shipped"]["file_sha256"] == record["file_sha256"]


def test_a_corrupt_file_is_refused_with_a_clear_error(copied, tmp_path):
    raw = bytearray(copied.read_bytes())
    raw[len(raw) // 2] ^= 0xFF
    copied.write_bytes(bytes(raw))
    with pytest.raises(ShippedDataError, match="is corrupt: its SHA-256 is"):
        load_shipped_episodes(RECIPE)
    with pytest.raises(ShippedDataError, match="--dataset-source recipe"):
        install_shipped_dataset(RECIPE, tmp_path / "datasets")


def test_altered_arrays_fail_the_digest_even_with_a_matching_file_hash(copied):
    with np.load(copied) as npz:
        arrays = {key: npz[key] for key in npz.files}
    arrays["rewards"] = arrays["rewards"].copy()
    arrays["rewards"][3] += 1.0
    buffer = io.BytesIO()
    np.savez_compressed(buffer, **arrays)
    copied.write_bytes(buffer.getvalue())
    record_file = copied.with_suffix(".json")
    record = json.loads(record_file.read_text())
    record["file_sha256"] = hashlib.sha256(buffer.getvalue()).hexdigest()
    record_file.write_text(json.dumps(record))
    with pytest.raises(ShippedDataError, match="its arrays digest to"):
        load_shipped_episodes(RECIPE)


def test_a_missing_file_is_refused_with_a_clear_error(copied):
    copied.unlink()
    with pytest.raises(ShippedDataError, match="cannot be read"):
        load_shipped_episodes(RECIPE)


def test_a_damaged_installed_copy_is_rewritten_from_the_package(tmp_path, capsys):
    root = tmp_path / "datasets"
    dataset_id = install_shipped_dataset(RECIPE, root)
    data = dataset_path(dataset_id, root) / "data" / "main_data.hdf5"
    data.write_bytes(b"not an HDF5 file")
    capsys.readouterr()
    assert install_shipped_dataset(RECIPE, root) == dataset_id
    assert "installed the shipped" in capsys.readouterr().out
    record = shipped_provenance(RECIPE)
    assert dataset_digest(dataset_id, root, recompute=True) == record["data_sha256"]


def test_resolve_dataset_builds_only_what_does_not_ship(installed, monkeypatch):
    root, dataset_id = installed
    built = []
    monkeypatch.setattr(shipped, "build_dataset", lambda recipe, **kw: built.append((recipe, kw)))
    assert resolve_dataset(RECIPE, root=root) == dataset_id
    assert built == []
    resolve_dataset(RECIPE, root=root, source="recipe")
    resolve_dataset(RECIPE, root=root, seed=1)
    resolve_dataset(RECIPE, root=root, budget=50)
    resolve_dataset("riskypointmass-dsac", root=root)
    assert [(r, kw["seed"], kw["budget"]) for r, kw in built] == [
        (RECIPE, 0, None),
        (RECIPE, 1, None),
        (RECIPE, 0, 50),
        ("riskypointmass-dsac", 0, None),
    ]
    with pytest.raises(ValueError, match="--dataset-source must be one of shipped, recipe"):
        resolve_dataset(RECIPE, root=root, source="local")


def test_export_writes_what_install_reads(installed, tmp_path):
    root, dataset_id = installed
    record = shipped_provenance(RECIPE)
    target = export_shipped_dataset(dataset_id, recipe=RECIPE, root=root, folder=tmp_path)
    exported = json.loads(target.with_suffix(".json").read_text())
    assert exported["data_sha256"] == record["data_sha256"]
    assert exported["build"] == record["build"]
    with pytest.raises(KeyError, match="No dataset of recipe 'riskypointmass-dsac' ships"):
        export_shipped_dataset(dataset_id, recipe="riskypointmass-dsac", root=root, folder=tmp_path)
