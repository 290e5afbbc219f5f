"""Checkpoints: exact resume after a kill, atomic writes, clear errors on bad files."""

from __future__ import annotations

import pytest
import torch

from tests.trainers.trainer_helpers import tiny_buffer, tiny_trainer
from torchrl_udac.trainers import CheckpointError, load_checkpoint


class _Killed(Exception):
    pass


class KillingBuffer:
    """Delegates to a replay buffer and raises on the ``kill_at``-th sample (1-based)."""

    def __init__(self, buffer, kill_at: int):
        self._buffer, self._kill_at, self._count = buffer, kill_at, 0
        self.sampler = buffer.sampler

    def sample(self):
        self._count += 1
        if self._count == self._kill_at:
            raise _Killed
        return self._buffer.sample()


def _state(trainer):
    return {k: v.detach().clone() for k, v in trainer.loss.state_dict().items()}


def test_killed_and_resumed_run_equals_uninterrupted_run(tmp_path):
    straight = tiny_trainer(6, seed=3)
    straight.train()

    path = tmp_path / "ckpt.pt"
    killed = tiny_trainer(
        6,
        seed=3,
        buffer=KillingBuffer(tiny_buffer(), kill_at=5),
        checkpoint_path=path,
        checkpoint_interval=3,
    )
    with pytest.raises(_Killed):
        killed.train()
    assert load_checkpoint(path)["step"] == 3

    # A fresh process: other initial weights and RNG states, restored from the checkpoint.
    torch.manual_seed(12345)
    resumed = tiny_trainer(6, seed=99, model_seed=7, checkpoint_path=path)
    assert resumed.resume() == 3
    resumed.train()
    assert resumed.step == 6
    expected, got = _state(straight), _state(resumed)
    assert expected.keys() == got.keys()
    for key in expected:
        assert torch.equal(expected[key], got[key]), key
    for name, opt in straight.stepper.optimizers.items():
        other = resumed.stepper.optimizers[name].state_dict()["state"]
        for idx, entry in opt.state_dict()["state"].items():
            assert torch.equal(entry["exp_avg"], other[idx]["exp_avg"]), name


def test_checkpoint_is_written_atomically_and_loads_weights_only(tmp_path):
    path = tmp_path / "run" / "ckpt.pt"
    trainer = tiny_trainer(2, checkpoint_path=path, config={"lam": 0.25, "tag": "x"})
    trainer.train()
    assert [p.name for p in path.parent.iterdir()] == ["ckpt.pt"]
    payload = torch.load(path, weights_only=True)
    assert payload["step"] == 2 and payload["config"] == {"lam": 0.25, "tag": "x"}
    assert set(payload["rng"]) >= {"torch", "numpy", "python"}


def test_corrupt_checkpoint_gives_a_clear_error(tmp_path):
    path = tmp_path / "ckpt.pt"
    tiny_trainer(1, checkpoint_path=path).train()
    data = path.read_bytes()
    path.write_bytes(data[: len(data) // 2])
    with pytest.raises(CheckpointError, match="corrupt or truncated"):
        tiny_trainer(2).resume(path)
    path.write_bytes(b"not a checkpoint at all")
    with pytest.raises(CheckpointError, match="corrupt or truncated"):
        load_checkpoint(path)
    torch.save({"weights": torch.zeros(2)}, path)
    with pytest.raises(CheckpointError, match="not a torchrl_udac checkpoint"):
        load_checkpoint(path)
    with pytest.raises(FileNotFoundError):
        load_checkpoint(tmp_path / "missing.pt")


def test_mismatched_checkpoint_gives_a_clear_error(tmp_path):
    path = tmp_path / "ckpt.pt"
    tiny_trainer(1, checkpoint_path=path).train()
    wider = tiny_trainer(2, model={"hidden": 16})
    with pytest.raises(CheckpointError, match="does not match the model: shape of"):
        wider.resume(path)
    no_classifier = tiny_trainer(2, model={"num_classes": None})
    with pytest.raises(CheckpointError, match="unexpected entries"):
        no_classifier.resume(path)
    shorter = tiny_trainer(0)
    with pytest.raises(CheckpointError, match="beyond this run"):
        shorter.resume(path)


def test_resume_reads_the_checkpoint_on_the_cpu_whatever_the_training_device(tmp_path):
    """RNG and sampler states load only from CPU tensors (NumPy's from nothing else), so a
    trainer on a GPU reads its checkpoint on the CPU; the loss and optimisers copy it over."""
    path = tmp_path / "ckpt.pt"
    tiny_trainer(2, seed=3, checkpoint_path=path).train()
    resumed = tiny_trainer(4, seed=3, checkpoint_path=path)
    resumed.device = torch.device("cuda")  # the loss stays here; only the reading is at stake
    assert resumed.resume() == 2
    state = load_checkpoint(path)["loss"]
    for key, value in resumed.loss.state_dict().items():
        assert torch.equal(value, state[key]), key
