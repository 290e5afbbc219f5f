"""Faults and bad input on tiny runs: non-finite training, dishonest resumes, damaged
checkpoints, shared run folders, late validation and scratch leftovers."""

from __future__ import annotations

import os
import signal
import socket
import subprocess
import sys
import time
from pathlib import Path

import h5py
import numpy as np
import pytest
import torch

from tests.cli_helpers import BUDGET, DATASET_ID, pointmass_root, write_pointmass
from tests.trainers.trainer_helpers import tiny_dataset, tiny_trainer, tiny_udac
from torchrl_udac._run_folder import RunFolderBusyError, lock_run_folder
from torchrl_udac.cli import RESUMABLE_SETTINGS, build_parser, main
from torchrl_udac.data import (
    dataset_digest,
    dataset_path,
    load_minari_buffer,
    write_minari_dataset,
)
from torchrl_udac.data.episodes import Episode
from torchrl_udac.data.writer import box_space
from torchrl_udac.envs import RISKY_POINTMASS_ID
from torchrl_udac.trainers import (
    CheckpointError,
    NonFiniteError,
    OfflineTrainer,
    UDACStepper,
    check_finite,
    load_checkpoint,
)
from torchrl_udac.trainers.guards import check_due

TINY = [  # the library's defaults (no preset), with tiny networks and budgets
    "--preset", "none", "--steps", "4", "--batch-size", "16", "--hidden", "8", "--diffusion-steps", "2",
    "--num-quantiles", "4", "--num-tau-samples", "4", "--eval-episodes", "2",
    "--eval-interval", "0", "--checkpoint-interval", "2", "--classifier-pretrain-steps", "1",
    "--log-interval", "1", "--no-progress", "--no-plots", "--dataset-budget", str(BUDGET),
    "--eval-num-envs", "2",
]  # fmt: skip


@pytest.fixture(scope="module")
def datasets_root(tmp_path_factory):
    return pointmass_root(tmp_path_factory)


def _train_argv(root, run, *flags):
    return ["train", *TINY, "--datasets-root", str(root), "--output-dir", str(run), *flags]


def _all_finite(state) -> bool:
    return all(bool(torch.isfinite(v).all()) for v in state.values() if v.is_floating_point())


# ------------------------------------------------------------------------- non-finite guard
def test_check_finite_names_the_entries_and_the_step():
    check_finite({"loss_a": torch.tensor(1.0), "labels": torch.tensor([1, 2])}, step=1)
    with pytest.raises(NonFiniteError, match="at gradient step 7: loss_b = inf") as info:
        check_finite({"loss_a": torch.tensor(1.0), "loss_b": torch.tensor(float("inf"))}, step=7)
    assert info.value.step == 7 and info.value.names == ["loss_b"]
    weights = {"w": torch.tensor([1.0, float("nan"), float("nan")]), "b": torch.zeros(2)}
    with pytest.raises(NonFiniteError, match="w: 2 of 3 values non-finite"):
        check_finite(weights, step=2, what="parameter")
    assert [check_due(3, s) for s in range(4)] == [True, False, False, True]
    assert not check_due(0, 0)


def test_check_finite_finds_each_bad_tensor_among_mixed_dtypes_and_keeps_huge_finite_ones():
    tensors = {
        "huge": torch.full((4,), 3e38),  # finite, but its sum or norm overflows float32
        "nan64": torch.tensor([0.0, float("nan")], dtype=torch.float64),
        "fine": torch.ones(3),
        "inf": torch.tensor([float("-inf")]).expand(5),
        "fine64": torch.zeros(2, dtype=torch.float64),
    }
    with pytest.raises(NonFiniteError) as info:
        check_finite(tensors, step=1, what="parameter")
    assert info.value.names == ["nan64", "inf"]
    check_finite({k: tensors[k] for k in ("huge", "fine", "fine64")}, step=1, what="parameter")


def test_a_nan_reward_stops_the_udac_step_before_any_parameter_changes():
    _, _, loss = tiny_udac()
    stepper = UDACStepper(loss)
    batch = tiny_dataset(8)
    batch["next", "reward"][3] = float("nan")
    before = {k: v.clone() for k, v in loss.state_dict().items()}
    with pytest.raises(NonFiniteError, match="at gradient step 1: loss_qvalue = nan"):
        stepper.step(None, batch)
    after = loss.state_dict()
    assert all(torch.equal(before[k], after[k]) for k in before)
    assert stepper.steps_done == 0
    batch["next", "reward"][3] = 0.0
    stepper.step(None, batch)  # a finite batch steps as before
    assert stepper.steps_done == 1 and _all_finite(loss.state_dict())


def test_a_non_finite_parameter_is_refused_before_the_step_and_the_guard_can_be_spaced():
    _, _, loss = tiny_udac()
    stepper = UDACStepper(loss, check_finite_every=2)
    stepper.step(None, tiny_dataset(8))
    with torch.no_grad():
        next(loss.qvalue_network.parameters()).view(-1)[0] = float("inf")
    stepper.step(None, tiny_dataset(8))  # step 2 is not checked: every 2nd step only
    with pytest.raises(NonFiniteError, match="parameter.* at gradient step 3"):
        stepper.step(None, tiny_dataset(8))
    with pytest.raises(ValueError, match="check_finite_every"):
        UDACStepper(loss, check_finite_every=-1)


def test_the_baseline_stepper_has_the_same_guard():
    from torchrl_udac.baselines import make_td3bc

    algo = make_td3bc(3, 2, hidden=8)
    batch = tiny_dataset(8)
    batch["next", "reward"][0] = float("inf")
    before = {k: v.clone() for k, v in algo.loss.state_dict().items()}
    with pytest.raises(NonFiniteError, match="at gradient step 1: loss_qvalue = inf"):
        algo.stepper.step(None, batch)
    after = algo.loss.state_dict()
    assert all(torch.equal(before[k], after[k]) for k in before)


def test_a_diverging_run_stops_and_keeps_its_last_finite_checkpoint(tmp_path):
    path = tmp_path / "checkpoint.pt"
    # two classifier-only steps (checkpointed at step 2), then the critic's rate blows it up
    trainer = tiny_trainer(
        8,
        critic_lr=1e12,
        classifier_pretrain_steps=2,
        checkpoint_path=path,
        checkpoint_interval=2,
        model={"num_classes": 2},
    )
    with pytest.raises(NonFiniteError, match="gradient step 3"):
        trainer.train()
    payload = load_checkpoint(path)
    assert payload["step"] == 2 and _all_finite(payload["loss"])


def test_a_non_finite_checkpoint_is_never_written(tmp_path):
    path = tmp_path / "checkpoint.pt"
    trainer = tiny_trainer(2, checkpoint_path=path)
    trainer.train()
    saved = path.read_bytes()
    with torch.no_grad():
        next(trainer.loss.parameters()).view(-1)[0] = float("nan")
    with pytest.raises(NonFiniteError, match="Refusing to write it"):
        trainer.save()
    assert path.read_bytes() == saved


def test_train_stops_at_the_first_non_finite_loss(datasets_root, tmp_path):
    run = tmp_path / "run"
    argv = _train_argv(datasets_root, run, "--critic-lr", "1e12", "--checkpoint-interval", "1")
    with pytest.raises(NonFiniteError, match="at gradient step 2: loss_"):
        main(argv)
    payload = load_checkpoint(run / "checkpoint.pt")
    assert payload["step"] == 1 and _all_finite(payload["loss"])
    assert not (run / "results.json").exists()


# ------------------------------------------------------------------------- honest resumes
@pytest.mark.parametrize(
    "flags, named",
    [
        (["--lam", "0.9"], "--lam 0.9"),
        (["--distortion", "wang"], "--distortion 'wang'"),
        (["--seed", "7"], "--seed 7"),
        (["--batch-size", "32"], "--batch-size 32"),
        (["--critic-lr", "1e12"], "--critic-lr 1000000000000.0"),
    ],
)
def test_resume_refuses_changed_settings(datasets_root, tmp_path, flags, named):
    run = tmp_path / "run"
    assert main(_train_argv(datasets_root, run, "--steps", "2")) == 0
    saved = (run / "checkpoint.pt").read_bytes(), (run / "results.json").read_text()
    with pytest.raises(CheckpointError, match=f"refuses settings.*{named} \\(the checkpoint's"):
        main(_train_argv(datasets_root, run, "--resume", *flags))
    assert ((run / "checkpoint.pt").read_bytes(), (run / "results.json").read_text()) == saved


def test_resume_accepts_the_safe_changes_listed_in_help(datasets_root, tmp_path, capsys):
    run = tmp_path / "run"
    assert main(_train_argv(datasets_root, run, "--steps", "2")) == 0
    flags = ["--resume", "--steps", "4", "--checkpoint-interval", "1", "--log-interval", "2"]
    assert main(_train_argv(datasets_root, run, *flags)) == 0
    assert "at step 2" in capsys.readouterr().out
    with pytest.raises(SystemExit):
        build_parser().parse_args(["train", "--help"])
    help_text = " ".join(capsys.readouterr().out.split())
    for name in ("steps", "eval_interval", "checkpoint_interval", "progress"):
        assert name in RESUMABLE_SETTINGS
        assert "--" + name.replace("_", "-") in help_text.split("--resume", 1)[1]


def test_resume_refuses_arrays_changed_in_place(tmp_path):
    root, run = tmp_path / "datasets", tmp_path / "run"
    write_pointmass(root)
    assert main(_train_argv(root, run, "--steps", "2")) == 0
    recorded = dataset_digest(DATASET_ID, root)
    with h5py.File(dataset_path(DATASET_ID, root) / "data" / "main_data.hdf5", "r+") as file:
        for name in file:
            if "rewards" in file[name]:
                file[name]["rewards"][...] = file[name]["rewards"][...] * -50
    assert dataset_digest(DATASET_ID, root) == recorded  # the metadata's record is unchanged
    with pytest.raises(CheckpointError, match=f"trained on data with digest {recorded}"):
        main(_train_argv(root, run, "--resume"))


# ------------------------------------------------------------------------- verified checkpoints
def test_a_flipped_weight_byte_is_refused(tmp_path):
    path = tmp_path / "checkpoint.pt"
    trainer = tiny_trainer(2, checkpoint_path=path)
    trainer.train()
    assert load_checkpoint(path)["step"] == 2
    weight = next(t for t in trainer.loss.state_dict().values() if t.numel() >= 16)
    raw = path.read_bytes()
    where = raw.find(weight.detach().contiguous().numpy().tobytes())
    assert where > 0
    damaged = bytearray(raw)
    damaged[where : where + 16] = bytes(b ^ 0x5A for b in damaged[where : where + 16])
    path.write_bytes(bytes(damaged))
    torch.load(path, weights_only=True)  # torch reads it without complaint
    with pytest.raises(CheckpointError, match="is damaged"):
        load_checkpoint(path)
    fresh = tiny_trainer(4, checkpoint_path=path)
    with pytest.raises(CheckpointError, match="is damaged"):
        fresh.resume()


# ------------------------------------------------------------------------- one run per folder
def test_a_second_run_into_a_locked_folder_is_refused_naming_the_holder(datasets_root, tmp_path):
    run = tmp_path / "run"
    code = (
        "import sys, time; from torchrl_udac._run_folder import lock_run_folder\n"
        f"with lock_run_folder({str(run)!r}):\n"
        "    print('locked', flush=True); time.sleep(60)\n"
    )
    holder = subprocess.Popen([sys.executable, "-c", code], stdout=subprocess.PIPE, text=True)
    try:
        assert holder.stdout.readline().strip() == "locked"
        with pytest.raises(RunFolderBusyError, match=f"process {holder.pid} holds"):
            main(_train_argv(datasets_root, run))
        assert not (run / "checkpoint.pt").exists()
    finally:
        holder.kill()
        holder.wait()
    with lock_run_folder(run):  # a killed holder leaves no stale lock
        pass


def test_overwrite_sets_the_old_run_aside_before_writing(datasets_root, tmp_path, monkeypatch):
    run = tmp_path / "run"
    assert main(_train_argv(datasets_root, run, "--steps", "2")) == 0
    old = (run / "results.json").read_text()

    def crash(self):
        self.save()  # the new run's first checkpoint, then a crash
        raise RuntimeError("crashed")

    monkeypatch.setattr(OfflineTrainer, "train", crash)
    with pytest.raises(RuntimeError, match="crashed"):
        main(_train_argv(datasets_root, run, "--overwrite"))
    assert not (run / "results.json").exists()  # no old numbers beside the new checkpoint
    assert load_checkpoint(run / "checkpoint.pt")["step"] == 0
    assert (run / "replaced-1" / "results.json").read_text() == old  # nothing lost
    with pytest.raises(FileNotFoundError, match="results.json"):
        main(["report", str(run)])


# ------------------------------------------------------------------------- validate first
@pytest.mark.parametrize(
    "flags, message",
    [
        (["--distortion", "cvaar"], "Unknown distortion 'cvaar'"),
        (["--distortion-params", '{"alpha": 2}'], "--distortion 'cvar'"),
        (["--eval-episodes", "-3"], "--eval-episodes must be at least 1, got -3"),
        (["--eval-episodes", "0"], "--eval-episodes must be at least 1, got 0"),
        (["--batch-size", "0"], "--batch-size must be at least 1, got 0"),
        (["--guidance-scale", "inf"], "--guidance-scale must be a finite number"),
        (["--guidance-scale", "nan"], "--guidance-scale must be a finite number"),
        (["--lam", "1.5"], r"--lam must be in \[0, 1\]"),
        (["--tau", "0"], r"--tau must be in \(0, 1\]"),
        (["--critic-lr", "-1"], "--critic-lr must be greater than 0"),
        (["--reward-scale", "0"], "--reward-scale must be greater than 0"),
        (["--eval-interval-episodes", "0"], "--eval-interval-episodes must be at least 1"),
        (["--recipe", "pointmas"], "Unknown --recipe 'pointmas'"),
        (["--reward-preset", "papr"], "--reward-preset must be one of"),
        (["--device", "gpu7"], "--device 'gpu7' is not a torch device"),
    ],
)  # fmt: skip
def test_bad_flags_are_refused_before_any_data_is_built(tmp_path, flags, message):
    root, run = tmp_path / "datasets", tmp_path / "run"
    root.mkdir()  # empty: a dataset build would collect into it
    with pytest.raises(ValueError, match=message):
        main(_train_argv(root, run, *flags))
    assert not any(root.iterdir()) and not run.exists()


def test_a_dataset_that_does_not_fit_the_environment_is_refused_before_training(tmp_path):
    root, run = tmp_path / "datasets", tmp_path / "run"
    episode = Episode(
        np.zeros((4, 3), np.float32),
        np.zeros((3, 2), np.float32),
        np.ones(3, np.float32),
        np.array([0, 0, 1], bool),
        np.zeros(3, bool),
    )
    write_minari_dataset(
        "demo/three-v0",
        [episode] * 8,
        root=root,
        observation_space=box_space(-1, 1, (3,)),
        action_space=box_space(-0.1, 0.1, (2,)),
    )
    flags = ["--dataset-id", "demo/three-v0", "--env-id", RISKY_POINTMASS_ID, "--batch-size", "4"]
    with pytest.raises(ValueError, match="observation size 3 in the dataset vs 4"):
        main(_train_argv(root, run, *flags))
    assert not (run / "checkpoint.pt").exists()


def test_the_cause_is_shown_not_the_closing_of_the_environment(
    datasets_root, tmp_path, monkeypatch
):
    def fail(self):
        self.evaluate(1)
        self.eval_env.close()  # an environment that closed itself on the way down
        raise RuntimeError("the cause")

    monkeypatch.setattr(OfflineTrainer, "train", fail)
    with pytest.raises(RuntimeError, match="^the cause$"):
        main(_train_argv(datasets_root, tmp_path / "run"))


# ------------------------------------------------------------------------- no leftovers
def test_a_full_scratch_disk_is_a_clear_error(datasets_root, tmp_path, monkeypatch):
    import shutil

    from torchrl_udac.data import scratch as minari

    scratch = tmp_path / "scratch"
    usage = shutil.disk_usage(tmp_path)
    monkeypatch.setattr(minari.shutil, "disk_usage", lambda path: usage._replace(free=100))
    with pytest.raises(OSError, match="Not enough space for the dataset's scratch copy"):
        load_minari_buffer(DATASET_ID, root=datasets_root, scratch_dir=scratch)
    assert not any(scratch.iterdir())


def test_scratch_copies_of_dead_processes_are_removed(datasets_root, tmp_path):
    scratch = tmp_path / "scratch"
    dead = subprocess.Popen([sys.executable, "-c", "pass"])
    dead.wait()
    host = socket.gethostname()
    stale = scratch / f"udac-{dead.pid}@{host}@left-by-a-kill"
    live = scratch / f"udac-{os.getppid()}@{host}@another-run"
    elsewhere = scratch / f"udac-{dead.pid}@another-{host}@another-machine"
    other = scratch / "unrelated"
    for folder in (stale, live, elsewhere, other):
        folder.mkdir(parents=True)
    buffer = load_minari_buffer(DATASET_ID, root=datasets_root, scratch_dir=scratch)
    assert not stale.exists() and live.exists() and elsewhere.exists() and other.exists()
    assert len(buffer) > 0
    own = [p for p in scratch.iterdir() if p.name.startswith(f"udac-{os.getpid()}@{host}@")]
    assert len(own) == 1
    del buffer
    import gc

    gc.collect()
    assert not own[0].exists()


def test_actions_far_outside_the_action_space_warn(tmp_path):
    episode = Episode(
        np.zeros((4, 2), np.float32),
        np.array([[0.5], [5.0], [-0.9]], np.float32),
        np.ones(3, np.float32),
        np.array([0, 0, 1], bool),
        np.zeros(3, bool),
    )
    write_minari_dataset(
        "demo/far-v0",
        [episode],
        root=tmp_path,
        observation_space=box_space(-1, 1, (2,)),
        action_space=box_space(-1, 1, (1,)),
    )
    with pytest.warns(UserWarning, match="1 of 3 actions lie more than 10%"):
        load_minari_buffer("demo/far-v0", root=tmp_path, batch_size=2)


def test_sigterm_to_a_recipe_build_removes_its_staging_folder(tmp_path):
    pytest.importorskip("mujoco")
    root = tmp_path / "datasets"
    argv = ["collect", "halfcheetah-medium", "--budget", "100000", "--datasets-root", str(root)]
    env = {**os.environ, "OMP_NUM_THREADS": "1"}
    process = subprocess.Popen(
        [sys.executable, "-m", "torchrl_udac.cli", *argv],
        env=env,
        cwd=Path(__file__).resolve().parents[1],
        stdout=subprocess.DEVNULL,
        stderr=subprocess.PIPE,
    )
    runs = root / ".torchrl_udac-sac"
    try:
        deadline = time.monotonic() + 120
        while not (runs.is_dir() and list(runs.glob(".*.tmp"))):  # the SAC run is staged
            assert process.poll() is None, process.stderr.read().decode()
            assert time.monotonic() < deadline
            time.sleep(0.2)
        time.sleep(1.0)
        process.send_signal(signal.SIGTERM)
        assert process.wait(timeout=60) != 0
    finally:
        process.kill()
        process.wait()
    assert not list(runs.iterdir())  # neither the staging folder nor a half-made run is left


def test_sigterm_removes_the_scratch_copy_and_the_lock(datasets_root, tmp_path):
    scratch, run = tmp_path / "scratch", tmp_path / "run"
    scratch.mkdir()
    argv = _train_argv(datasets_root, run, "--steps", "100000", "--checkpoint-interval", "0")
    env = {**os.environ, "TMPDIR": str(scratch), "OMP_NUM_THREADS": "1"}
    root = Path(__file__).resolve().parents[1]
    process = subprocess.Popen(
        [sys.executable, "-m", "torchrl_udac.cli", *argv],
        env=env,
        cwd=root,
        stdout=subprocess.DEVNULL,
        stderr=subprocess.PIPE,
    )
    try:
        deadline = time.monotonic() + 60
        while not list(run.rglob("loss_qvalue.csv")):  # training has begun
            assert process.poll() is None, process.stderr.read().decode()
            assert time.monotonic() < deadline
            time.sleep(0.2)
        assert [p.name for p in scratch.iterdir() if p.name.startswith("udac-")]
        process.send_signal(signal.SIGTERM)
        assert process.wait(timeout=30) == 128 + signal.SIGTERM
    finally:
        process.kill()
        process.wait()
    assert not [p for p in scratch.iterdir() if p.name.startswith("udac-")]
    with lock_run_folder(run):
        pass
