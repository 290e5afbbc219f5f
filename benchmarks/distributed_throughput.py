"""Updates per second and samples per second of data-parallel UDAC on 1, 2, ... processes.

Each world size runs as its own group of processes (``torch.multiprocessing`` spawn, gloo on the
CPU, NCCL with ``--device cuda``, one GPU per process): every rank builds ``make_udac``'s
default networks (guidance classifier included, guidance off) on HalfCheetah's shapes (17-d
observations, 6-d actions, batches with guidance labels), gets rank 0's
weights (:func:`~torchrl_udac.trainers.distributed.broadcast_parameters`), and steps
``UDACStepper`` with its gradients averaged over the ranks before each optimiser step, exactly
as ``torchrun ... -m torchrl_udac.cli train`` does. With ``--scaling strong`` (the default)
the batch of ``--batch-size`` transitions is split over the ranks, so a step does the same
work as one process's; with ``--scaling weak`` each rank samples a whole ``--batch-size``.
Rank 0 prints the median over ``--repeats`` timed blocks of ``--steps`` updates, after
``--warmup`` updates: updates per second, and samples per second (transitions of all ranks per
second). At the end it checks that the ranks hold the same parameters.

Usage::

    python benchmarks/distributed_throughput.py [--procs 1,2] [--batch-size 256]
        [--scaling strong|weak] [--threads 1] [--steps 10] [--warmup 2] [--repeats 3]
        [--device cpu|cuda]

On a CPU the processes share its cores: give each ``--threads`` threads so that
``procs x threads`` does not exceed the cores, or the figures measure contention.
"""

from __future__ import annotations

import argparse
import os
import socket
import statistics
import sys
import tempfile
import time
from pathlib import Path

import torch
import torch.distributed as dist
import torch.multiprocessing as mp

from torchrl_udac.trainers import make_udac
from torchrl_udac.trainers.distributed import DataParallel
from torchrl_udac.trainers.stepper import UDACStepper

sys.path.insert(0, str(Path(__file__).resolve().parent))
from update_throughput import ACT_DIM, OBS_DIM, random_batch  # noqa: E402  (a sibling script)


def _free_port() -> int:
    with socket.socket() as sock:
        sock.bind(("127.0.0.1", 0))
        return sock.getsockname()[1]


def _rank(rank: int, world: int, port: int, args: argparse.Namespace, out: str) -> None:
    os.environ.update(MASTER_ADDR="127.0.0.1", MASTER_PORT=str(port))
    torch.set_num_threads(args.threads)
    cuda = args.device == "cuda"
    if cuda:
        torch.cuda.set_device(rank)
    device = f"cuda:{rank}" if cuda else "cpu"
    dist.init_process_group("nccl" if cuda else "gloo", rank=rank, world_size=world)
    parallel = DataParallel(rank, world)
    try:
        torch.manual_seed(rank)
        _, _, loss = make_udac(OBS_DIM, ACT_DIM)
        loss = loss.to(device)
        parallel.broadcast(loss)
        stepper = UDACStepper(loss)
        parallel.attach(stepper)
        share = parallel.share(args.batch_size) if args.scaling == "strong" else args.batch_size
        batches = [random_batch(share, device) for _ in range(4)]

        def block(steps: int) -> float:
            if cuda:
                torch.cuda.synchronize()
            dist.barrier()
            start = time.perf_counter()
            for i in range(steps):
                stepper.step(None, batches[i % len(batches)])
            if cuda:
                torch.cuda.synchronize()
            dist.barrier()
            return time.perf_counter() - start

        block(args.warmup)
        rates = [args.steps / block(args.steps) for _ in range(args.repeats)]
        flat = torch.cat([t.detach().reshape(-1).float() for t in loss.state_dict().values()])
        gathered = [torch.empty_like(flat) for _ in range(world)]
        dist.all_gather(gathered, flat)
        same = all(torch.equal(gathered[0], g) for g in gathered)
        if rank == 0:
            rate = statistics.median(rates)
            samples = rate * share * world
            Path(out).write_text(f"{rate} {samples} {int(same)}")
    finally:
        dist.destroy_process_group()


def measure(world: int, args: argparse.Namespace) -> tuple[float, float, bool]:
    """``(updates/s, samples/s, ranks identical)`` of ``world`` processes."""
    with tempfile.TemporaryDirectory() as tmp:
        out = str(Path(tmp) / "rate")
        mp.spawn(_rank, args=(world, _free_port(), args, out), nprocs=world, join=True)
        rate, samples, same = Path(out).read_text().split()
    return float(rate), float(samples), bool(int(same))


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--procs", default="1,2", help="world sizes, comma-separated")
    parser.add_argument("--batch-size", type=int, default=256)
    parser.add_argument("--scaling", choices=("strong", "weak"), default="strong")
    parser.add_argument("--threads", type=int, default=1, help="torch threads per process")
    parser.add_argument("--steps", type=int, default=10)
    parser.add_argument("--warmup", type=int, default=2)
    parser.add_argument("--repeats", type=int, default=3)
    parser.add_argument("--device", choices=("cpu", "cuda"), default="cpu")
    args = parser.parse_args(argv)
    worlds = [int(v) for v in args.procs.split(",") if v.strip()]
    if not worlds or min(worlds) < 1:
        raise SystemExit(f"--procs must list positive world sizes, got {args.procs!r}.")
    if args.device == "cuda" and max(worlds) > torch.cuda.device_count():
        raise SystemExit(
            f"--device cuda runs one process per GPU; {max(worlds)} processes need as many "
            f"GPUs, {torch.cuda.device_count()} are visible."
        )
    for world in worlds:
        if args.scaling == "strong" and args.batch_size % world:
            raise SystemExit(f"--batch-size {args.batch_size} does not split into {world}.")
    print(
        f"UDAC defaults, HalfCheetah shapes, batch {args.batch_size} ({args.scaling} scaling), "
        f"{args.device}, {args.threads} thread(s) per process"
    )
    print("| processes | batch per rank | updates/s | samples/s | ranks identical |")
    print("|---|---|---|---|---|")
    for world in worlds:
        rate, samples, same = measure(world, args)
        share = args.batch_size // world if args.scaling == "strong" else args.batch_size
        print(f"| {world} | {share} | {rate:.2f} | {samples:.0f} | {'yes' if same else 'NO'} |")
        sys.stdout.flush()
    return 0


if __name__ == "__main__":
    sys.exit(main())
