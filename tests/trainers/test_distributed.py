"""Data-parallel training over two gloo processes on the CPU.

What is compared, and why it is exact: IQL's loss (TorchRL's ``IQLLoss``, through this project's
:class:`~torchrl_udac.baselines.LossStepper`) draws no random number, and each of its terms is a
mean over the batch, so the mean of two ranks' gradients over halves of a batch is the gradient
over the whole batch; one step on 2 ranks of B/2 transitions must then equal one step of a single
process on the same B transitions, up to float rounding. UDAC's step draws quantile levels and
diffusion noise per sample, which two ranks cannot draw as one process does; for it the test
checks that every parameter and target parameter is bitwise the same on both ranks after every
step, although each rank trains on other transitions with other noise.
"""

from __future__ import annotations

import json
import os
import socket
from pathlib import Path

import pytest
import torch
import torch.distributed as dist
import torch.multiprocessing as mp
from tensordict import TensorDict

from tests.test_cli import datasets_root  # noqa: F401  (the tiny dataset fixture)
from torchrl_udac.trainers.distributed import DataParallel, average_gradients, rank_seed

OBS, ACT, BATCH = 3, 2, 16


def _free_port() -> int:
    with socket.socket() as sock:
        sock.bind(("127.0.0.1", 0))
        return sock.getsockname()[1]


def _batch(n: int, seed: int = 0) -> TensorDict:
    gen = torch.Generator().manual_seed(seed)
    return TensorDict(
        {
            "observation": torch.randn(n, OBS, generator=gen),
            "action": torch.rand(n, ACT, generator=gen) * 2 - 1,
            "guidance_label": torch.randint(0, 2, (n,), generator=gen),
            ("next", "observation"): torch.randn(n, OBS, generator=gen),
            ("next", "reward"): torch.randn(n, 1, generator=gen),
            ("next", "done"): torch.zeros(n, 1, dtype=torch.bool),
            ("next", "terminated"): torch.zeros(n, 1, dtype=torch.bool),
        },
        batch_size=[n],
    )


def _iql():
    from torchrl_udac.baselines import make_baseline

    torch.manual_seed(0)
    return make_baseline("iql", OBS, ACT, -1.0, 1.0, hidden=8)


def _udac():
    from torchrl_udac.trainers import UDACStepper, make_udac

    torch.manual_seed(0)
    _, _, loss = make_udac(OBS, ACT, hidden=8, critic_hidden=8, num_steps=2, num_classes=2)
    return loss, UDACStepper(loss, classifier_pretrain_steps=1)


def _flat(module: torch.nn.Module) -> torch.Tensor:
    return torch.cat([t.detach().reshape(-1).float() for t in module.state_dict().values()])


def _init(rank: int, world: int, port: int) -> None:
    os.environ.update(MASTER_ADDR="127.0.0.1", MASTER_PORT=str(port))
    torch.set_num_threads(1)
    dist.init_process_group("gloo", rank=rank, world_size=world)


def _worker(rank: int, world: int, port: int, out: str) -> None:
    _init(rank, world, port)
    parallel = DataParallel(rank, world)
    try:
        # IQL: one step on this rank's half of the batch.
        algorithm = _iql()
        torch.manual_seed(rank)  # other initial weights on rank 1: the broadcast fixes them
        for p in algorithm.loss.parameters():
            p.data.add_(torch.randn_like(p) * rank)
        parallel.broadcast(algorithm.loss)
        parallel.attach(algorithm.stepper)
        share = parallel.share(BATCH)
        algorithm.stepper.step(None, _batch(BATCH)[rank * share : (rank + 1) * share])
        torch.save(algorithm.loss.state_dict(), Path(out) / f"iql{rank}.pt")

        # UDAC: three steps (classifier pre-training, then full steps), each rank with its own
        # transitions and noise; after every step, every rank's parameters and targets.
        loss, stepper = _udac()
        parallel.broadcast(loss)
        parallel.attach(stepper)
        diffs = []
        for step in range(3):
            torch.manual_seed(rank_seed(0, rank, step))
            stepper.step(None, _batch(share, seed=100 * step + rank))
            flat = _flat(loss)
            gathered = [torch.empty_like(flat) for _ in range(world)]
            dist.all_gather(gathered, flat)
            diffs.append(float((gathered[0] - gathered[1]).abs().max()))
        moved = float((_flat(loss) - _flat(_udac()[0])).abs().max())
        (Path(out) / f"udac{rank}.json").write_text(json.dumps({"diffs": diffs, "moved": moved}))
    finally:
        dist.destroy_process_group()


def test_without_a_process_group_nothing_changes():
    p = torch.nn.Parameter(torch.ones(3))
    p.grad = torch.tensor([1.0, 2.0, 3.0])
    average_gradients([p, p])
    assert p.grad.tolist() == [1.0, 2.0, 3.0]
    single = DataParallel()
    assert (single.share(256), single.seed(5), single.device("cuda"), single.is_main) == (
        256,
        5,
        "cuda",
        True,
    )
    with pytest.raises(ValueError, match="multiple of 3"):
        DataParallel(1, 3).share(256)


def test_two_gloo_ranks_take_the_step_of_one_process(tmp_path):
    # The premise: IQL's step is deterministic given the batch (no noise to match).
    states = []
    for seed in (1, 2):
        algorithm = _iql()
        torch.manual_seed(seed)
        algorithm.stepper.step(None, _batch(BATCH))
        states.append(_flat(algorithm.loss))
    assert torch.equal(*states)

    mp.spawn(_worker, args=(2, _free_port(), str(tmp_path)), nprocs=2, join=True)

    single = _iql()
    before = _flat(single.loss)
    single.stepper.step(None, _batch(BATCH))
    ranks = [torch.load(tmp_path / f"iql{rank}.pt") for rank in (0, 1)]
    flat = [torch.cat([t.reshape(-1).float() for t in state.values()]) for state in ranks]
    assert torch.equal(flat[0], flat[1])  # the ranks agree exactly
    assert not torch.allclose(flat[0], before)  # the step moved the networks
    torch.testing.assert_close(flat[0], _flat(single.loss), rtol=1e-5, atol=1e-6)

    for rank in (0, 1):
        record = json.loads((tmp_path / f"udac{rank}.json").read_text())
        assert record["diffs"] == [0.0, 0.0, 0.0] and record["moved"] > 0


def _train_worker(rank: int, world: int, port: int, runs: list[list[str]], out: str) -> None:
    """``udac train`` with each argument list of ``runs`` in turn, in one process group (as
    ``torchrun`` would start each); records the steps at which each rank saved a checkpoint."""
    import torchrl_udac.trainers.resumable as offline
    from torchrl_udac.cli import main

    _init(rank, world, port)
    os.environ.update(WORLD_SIZE=str(world), RANK=str(rank), LOCAL_RANK=str(rank))
    write = offline.save_checkpoint
    try:
        for index, argv in enumerate(runs):
            saved: list[int] = []

            def recording(path, saved=saved, **kw):
                saved.append(kw["step"])
                return write(path, **kw)

            offline.save_checkpoint = recording
            assert main(argv) == 0
            (Path(out) / f"saved{index}-{rank}.json").write_text(json.dumps(saved))
            dist.barrier()
            if rank == 0 and index == 0:  # the first run stands for an interrupted attempt
                Path(argv[argv.index("--output-dir") + 1], "results.json").unlink()
            dist.barrier()
    finally:
        dist.destroy_process_group()


def test_udac_train_on_two_ranks_writes_once_and_resumes(datasets_root, tmp_path, capfd):  # noqa: F811
    from tests.test_cli import TINY
    from torchrl_udac.trainers import load_checkpoint

    run = tmp_path / "run"
    argv = ["train", *TINY, "--datasets-root", datasets_root, "--output-dir", str(run),
            "--no-plots", "--method", "td3bc", "--batch-size", "8"]  # fmt: skip
    cut = [*argv[: argv.index("--steps") + 1], "2", *argv[argv.index("--steps") + 2 :]]
    runs = [cut, [*argv, "--resume"]]
    mp.spawn(_train_worker, args=(2, _free_port(), runs, str(tmp_path)), nprocs=2, join=True)
    saved = {name: json.loads((tmp_path / f"saved{name}.json").read_text())
             for name in ("0-0", "0-1", "1-0", "1-1")}  # fmt: skip
    # Rank 0 wrote the checkpoints (every 2 steps, and at the end); rank 1 none.
    assert saved == {"0-0": [2, 2], "0-1": [], "1-0": [4, 4], "1-1": []}
    assert capfd.readouterr().out.count("resuming") == 2  # both ranks read the checkpoint
    assert load_checkpoint(run / "checkpoint.pt")["step"] == 4
    results = json.loads((run / "results.json").read_text())
    assert results["steps"] == 4 and results["config"]["batch_size"] == 8
