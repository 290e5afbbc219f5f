"""Atomic writes: all or nothing, no temporary left behind, an ordinary file's mode."""

import os
import stat
import sys

import pytest
import torch

from torchrl_udac._atomic import (
    atomic_torch_save,
    atomic_write_text,
    exchange_paths,
    temporary_beside,
)


@pytest.fixture
def umask_022():
    previous = os.umask(0o022)
    yield
    os.umask(previous)


def mode(path):
    return stat.S_IMODE(os.stat(path).st_mode)


def test_text_and_tensors_get_the_mode_open_would_give(tmp_path, umask_022):
    text = atomic_write_text(tmp_path / "a.txt", "héllo\n")
    saved = atomic_torch_save({"w": torch.arange(3)}, tmp_path / "deep" / "w.pt")
    assert text.read_text(encoding="utf-8") == "héllo\n"
    assert torch.equal(torch.load(saved, weights_only=True)["w"], torch.arange(3))
    assert mode(text) == mode(saved) == 0o644
    os.umask(0o077)
    assert mode(atomic_write_text(tmp_path / "private.txt", "x")) == 0o600


def test_a_failed_write_keeps_the_old_file_and_leaves_no_temporary(tmp_path):
    target = tmp_path / "ckpt.pt"
    atomic_torch_save({"step": 1}, target)
    with pytest.raises(RuntimeError, match="disk full"):
        with temporary_beside(target) as temporary:
            with open(temporary, "wb") as handle:
                handle.write(b"half a checkpoint")
            raise RuntimeError("disk full")
    with pytest.raises(AttributeError, match="Can't pickle"):
        atomic_torch_save({"bad": lambda: None}, target)  # torch.save fails while writing
    assert torch.load(target, weights_only=True) == {"step": 1}
    assert os.listdir(tmp_path) == ["ckpt.pt"]


def test_missing_folder_is_an_error_unless_asked_to_create_it(tmp_path):
    with pytest.raises(FileNotFoundError, match="does not exist"):
        atomic_write_text(tmp_path / "missing" / "a.txt", "x")
    assert not (tmp_path / "missing").exists()
    assert atomic_write_text(tmp_path / "made" / "a.txt", "x", parents=True).read_text() == "x"


@pytest.mark.skipif(not sys.platform.startswith("linux"), reason="renameat2 is Linux's")
def test_exchange_swaps_two_folders_and_names_both_when_it_cannot(tmp_path):
    first, second = tmp_path / "first", tmp_path / "second"
    (first / "old").mkdir(parents=True)
    (second / "new").mkdir(parents=True)
    (second / "new" / "data.txt").write_text("new")
    assert exchange_paths(first, second)
    assert [p.name for p in first.iterdir()] == ["new"]
    assert (first / "new" / "data.txt").read_text() == "new"
    assert [p.name for p in second.iterdir()] == ["old"]
    with pytest.raises(FileNotFoundError, match="cannot exchange .*first and .*missing"):
        exchange_paths(first, tmp_path / "missing")
    assert (first / "new").is_dir()  # a failed exchange changes nothing


def test_exchange_is_declined_off_linux(tmp_path, monkeypatch):
    (tmp_path / "a").mkdir()
    (tmp_path / "b").mkdir()
    monkeypatch.setattr(sys, "platform", "darwin")
    assert exchange_paths(tmp_path / "a", tmp_path / "b") is False
