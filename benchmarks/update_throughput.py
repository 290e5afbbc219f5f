"""Gradient steps per second of UDAC's default update, beside TorchRL's TD3+BC in the same run.

Both run on random data shaped like HalfCheetah (17-d observations, 6-d actions in [-1, 1]),
batch 256, Adam and ``SoftUpdate``:

- **UDAC**: ``make_udac`` defaults (twin 3 x 64 IQN critics, N = K = 32 quantile levels,
  5 diffusion steps, 3 x 256 Mish behaviour, classifier and perturbation networks) stepped by
  ``UDACStepper`` exactly as the trainer steps it, with guidance off (``w = 0``) and on
  (``w = 1``: the target action's diffusion chain then takes one classifier gradient per
  reverse step).
- **TD3+BC**: TorchRL's ``TD3BCLoss`` with two separately built 3 x 256 Mish critics and a
  3 x 256 Mish tanh actor, both losses and both Adam steps at every update. Its networks use
  ``torch.nn.Mish``, as a TorchRL user's would; the same update with this package's faster
  :class:`~torchrl_udac.modules.Mish` is printed beside it.

The script also prints a per-part breakdown of one UDAC update, the policy latency (one
observation, and a batch of 256) under TorchRL's deterministic exploration, and the roofline:
each update's matrix FLOPs (``torch.utils.flop_counter``, forward and backward), this machine's
fp32 matrix-multiply rate measured in the same run (at the update's two dominant shapes, the
critic's ``[2, 8192, 64] x [2, 64, 64]`` batched product and the 256-wide MLPs'
``[256, 256] x [256, 256]``, and at ``1024^3``), and how far each update is from the time its
FLOPs take at the best of those rates.

``TORCHRL_UDAC_STRAIGHTFORWARD=1`` runs UDAC's straightforward reference step instead of the
fast one (see :mod:`torchrl_udac.fast_path`).

Usage::

    python benchmarks/update_throughput.py [--device cpu|cuda] [--threads N] [--repeats 5]
        [--steps 20] [--warmup 3] [--batch-size 256] [--critic-hidden 64]

Figures are medians over ``--repeats`` timed blocks of ``--steps`` updates after ``--warmup``
updates; machines are noisy, so compare the ratio printed at the end, measured in the same run.
"""

from __future__ import annotations

import argparse
import statistics
import time
from collections.abc import Callable

import torch
from tensordict import TensorDict
from tensordict.nn import TensorDictModule, TensorDictSequential
from torch import nn
from torch.utils._python_dispatch import TorchDispatchMode
from torch.utils.flop_counter import flop_registry
from torchrl.data import Bounded
from torchrl.envs.utils import ExplorationType, set_exploration_type
from torchrl.objectives import SoftUpdate, TD3BCLoss

from torchrl_udac.modules import Mish, make_mlp
from torchrl_udac.trainers import make_udac
from torchrl_udac.trainers.stepper import UDACStepper

OBS_DIM, ACT_DIM = 17, 6


def random_batch(batch_size: int, device: torch.device) -> TensorDict:
    n = batch_size
    return TensorDict(
        {
            "observation": torch.randn(n, OBS_DIM),
            "action": torch.rand(n, ACT_DIM) * 2 - 1,
            ("next", "observation"): torch.randn(n, OBS_DIM),
            ("next", "reward"): torch.randn(n, 1),
            ("next", "done"): torch.zeros(n, 1, dtype=torch.bool),
            ("next", "terminated"): torch.zeros(n, 1, dtype=torch.bool),
            "guidance_label": torch.randint(0, 2, (n,)),
        },
        batch_size=[n],
    ).to(device)


def sync(device: torch.device) -> None:
    if device.type == "cuda":
        torch.cuda.synchronize(device)


def time_block(fn: Callable[[], object], steps: int, device: torch.device) -> float:
    """Seconds per call of ``fn`` over ``steps`` calls."""
    sync(device)
    start = time.perf_counter()
    for _ in range(steps):
        fn()
    sync(device)
    return (time.perf_counter() - start) / steps


def median_time(fn, args, device) -> float:
    for _ in range(args.warmup):
        fn()
    return statistics.median(time_block(fn, args.steps, device) for _ in range(args.repeats))


def make_td3bc(device: torch.device, activation: type[nn.Module] = nn.Mish):
    sizes = (256, 256, 256)
    actor = TensorDictModule(
        nn.Sequential(make_mlp(OBS_DIM, ACT_DIM, sizes, activation), nn.Tanh()),
        in_keys=["observation"],
        out_keys=["action"],
    )

    class Critic(nn.Module):
        def __init__(self):
            super().__init__()
            self.net = make_mlp(OBS_DIM + ACT_DIM, 1, sizes, activation)

        def forward(self, observation, action):
            return self.net(torch.cat([observation, action], -1))

    critics = [
        TensorDictModule(
            Critic(), in_keys=["observation", "action"], out_keys=["state_action_value"]
        )
        for _ in range(2)
    ]
    loss = TD3BCLoss(
        actor,
        critics,
        action_spec=Bounded(-1.0, 1.0, shape=(ACT_DIM,)),
        num_qvalue_nets=2,
    ).to(device)
    opt_actor = torch.optim.Adam(loss.actor_network_params.values(True, True), lr=3e-4)
    opt_critic = torch.optim.Adam(loss.qvalue_network_params.values(True, True), lr=3e-4)
    updater = SoftUpdate(loss, tau=0.005)
    return loss, opt_actor, opt_critic, updater


def td3bc_step(loss, opt_actor, opt_critic, updater, batch) -> None:
    out = loss(batch)
    opt_critic.zero_grad(set_to_none=True)
    opt_actor.zero_grad(set_to_none=True)
    (out["loss_qvalue"] + out["loss_actor"]).backward()
    opt_critic.step()
    opt_actor.step()
    updater.step()


def build_udac(device: torch.device, guidance_scale: float, critic_hidden: int = 64):
    actor, critic, loss = make_udac(
        OBS_DIM, ACT_DIM, guidance_scale=guidance_scale, critic_hidden=critic_hidden
    )
    loss = loss.to(device)
    return actor, loss, UDACStepper(loss)


def breakdown(loss, stepper, batch, args, device) -> dict[str, float]:
    """Median milliseconds of each part of one UDAC update, run separately on one batch."""
    actor = loss.actor_network
    critic_loss, behavior_loss = loss.critic_loss, loss.behavior_loss
    next_obs = batch["next", "observation"]

    def behavior_sampling():
        actor.sample_behavior(next_obs)

    def critic_target():
        critic_loss.target_quantiles(batch)

    def critic_backward():
        critic_loss(batch)["loss_qvalue"].backward()

    def diffusion_backward():
        value, noisy = behavior_loss.diffusion_loss(batch)
        clf, _ = behavior_loss.classifier_loss(batch, noisy["noisy_action"], noisy["step"])
        (value + clf).backward()

    def actor_backward():
        loss.actor_objective(batch)["loss_actor"].backward()

    def optimisers_and_targets():
        for opt in stepper.optimizers.values():
            opt.step()
        stepper.target_updater.step()

    parts = {
        "behavior sampling (one chain)": behavior_sampling,
        "critic target (incl. a chain)": critic_target,
        "critic loss + backward (incl. target)": critic_backward,
        "diffusion + classifier loss + backward": diffusion_backward,
        "actor loss + backward (incl. a chain)": actor_backward,
        "optimiser steps + target update": optimisers_and_targets,
    }
    return {name: 1000 * median_time(fn, args, device) for name, fn in parts.items()}


class _FlopCount(TorchDispatchMode):
    """Sums the FLOPs of every operator that ``torch.utils.flop_counter`` has a formula for
    (matrix products, convolutions), forward and backward. ``FlopCounterMode`` itself cannot be
    used here: its module tracker asks TensorDict modules for a truth value."""

    def __init__(self) -> None:
        super().__init__()
        self.flops = 0

    def __torch_dispatch__(self, func, types, args=(), kwargs=None):
        kwargs = kwargs or {}
        out = func(*args, **kwargs)
        packet = func._overloadpacket
        if packet in flop_registry:
            shapes = torch.utils._pytree.tree_map(
                lambda x: x.shape if isinstance(x, torch.Tensor) else x, (args, kwargs, out)
            )
            self.flops += flop_registry[packet](*shapes[0], **shapes[1], out_val=shapes[2])
        return out


def update_flops(step: Callable[[], object]) -> float:
    """Matrix FLOPs of one call of ``step`` (forward and backward), as PyTorch counts them."""
    with _FlopCount() as counter:
        step()
    return float(counter.flops)


def matmul_rates(args, device) -> dict[str, float]:
    """This machine's fp32 matrix-multiply rate (GFLOP/s) at the update's dominant shapes."""
    shapes = {
        "critic bmm [2,8192,64]x[2,64,64]": ((2, 8192, 64), (2, 64, 64)),
        "MLP mm [256,256]x[256,256]": ((256, 256), (256, 256)),
        "square mm 1024^3": ((1024, 1024), (1024, 1024)),
    }
    rates = {}
    for name, (a_shape, b_shape) in shapes.items():
        a = torch.randn(a_shape, device=device)
        b = torch.randn(b_shape, device=device)
        flops = 2 * a.numel() * b_shape[-1]
        seconds = median_time(lambda a=a, b=b: torch.matmul(a, b), args, device)
        rates[name] = flops / seconds / 1e9
    return rates


def policy_latency(actor, args, device) -> dict[str, float]:
    actor.eval()
    out = {}
    with torch.no_grad(), set_exploration_type(ExplorationType.DETERMINISTIC):
        for n in (1, 256):
            td = TensorDict({"observation": torch.randn(n, OBS_DIM)}, batch_size=[n]).to(device)
            policy = TensorDictSequential(actor)
            out[n] = 1000 * median_time(lambda td=td, policy=policy: policy(td), args, device)
    actor.train()
    return out


def main(argv=None) -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--device", default="cpu")
    parser.add_argument("--threads", type=int, default=None)
    parser.add_argument("--batch-size", type=int, default=256)
    parser.add_argument(
        "--critic-hidden", type=int, default=64, help="UDAC critic width (make_udac's default: 64)"
    )
    parser.add_argument("--repeats", type=int, default=5)
    parser.add_argument("--steps", type=int, default=20)
    parser.add_argument("--warmup", type=int, default=3)
    parser.add_argument("--no-breakdown", action="store_true")
    args = parser.parse_args(argv)
    if args.threads:
        torch.set_num_threads(args.threads)
    device = torch.device(args.device)
    torch.manual_seed(0)
    batch = random_batch(args.batch_size, device)
    print(
        f"config: device={device} threads={torch.get_num_threads()} batch={args.batch_size} "
        f"critic_hidden={args.critic_hidden} "
        f"obs={OBS_DIM} act={ACT_DIM} repeats={args.repeats} steps={args.steps} "
        f"warmup={args.warmup} torch={torch.__version__}"
    )

    td3bc = make_td3bc(device)
    t_td3bc = median_time(lambda: td3bc_step(*td3bc, batch), args, device)
    rates = {"TD3+BC (TorchRL TD3BCLoss)": 1 / t_td3bc}
    udac_parts = None
    for w in (0.0, 1.0):
        actor, loss, stepper = build_udac(device, w, args.critic_hidden)
        t = median_time(lambda stepper=stepper: stepper.step(None, batch), args, device)
        rates[f"UDAC, guidance w={w:g}"] = 1 / t
        if w == 0.0:
            udac_parts = (actor, loss, stepper)
    t_td3bc = median_time(lambda: td3bc_step(*td3bc, batch), args, device)  # re-measure: drift
    rates["TD3+BC (TorchRL TD3BCLoss)"] = 0.5 * (rates["TD3+BC (TorchRL TD3BCLoss)"] + 1 / t_td3bc)
    fast = make_td3bc(device, Mish)
    rates["TD3+BC, this package's Mish"] = 1 / median_time(
        lambda: td3bc_step(*fast, batch), args, device
    )

    print("\nupdate throughput (gradient steps / s, median):")
    for name, rate in rates.items():
        print(f"  {name:<40s} {rate:8.2f}")
    base = rates["TD3+BC (TorchRL TD3BCLoss)"]
    for name, rate in rates.items():
        if name.startswith("UDAC") or "package's Mish" in name:
            print(f"  ratio {name} / TD3+BC: {rate / base:.3f}")

    print("\nroofline (fp32 matrix FLOPs of one update against this machine's matmul rate):")
    rates_gflops = matmul_rates(args, device)
    for name, rate in rates_gflops.items():
        print(f"  matmul rate, {name:<34s} {rate:8.1f} GFLOP/s")
    best = max(rates_gflops.values())
    counted = {"TD3+BC (TorchRL TD3BCLoss)": update_flops(lambda: td3bc_step(*td3bc, batch))}
    for w in (0.0, 1.0):
        _, _, counted_stepper = build_udac(device, w, args.critic_hidden)
        counted[f"UDAC, guidance w={w:g}"] = update_flops(
            lambda s=counted_stepper: s.step(None, batch)
        )
    for name, flops in counted.items():
        floor_ms = 1000 * flops / (best * 1e9)
        actual_ms = 1000 / rates[name]
        print(
            f"  {name:<30s} {flops / 1e9:6.2f} GFLOP  floor {floor_ms:6.1f} ms  "
            f"measured {actual_ms:6.1f} ms  ({actual_ms / floor_ms:4.1f}x the floor)"
        )

    actor, loss, stepper = udac_parts
    if not args.no_breakdown:
        parts = breakdown(loss, stepper, batch, args, device)
        print("\nbreakdown of one UDAC update (ms, median, each part run on its own):")
        for name, ms in parts.items():
            print(f"  {name:<42s} {ms:8.2f}")
        full = 1000 / rates["UDAC, guidance w=0"]
        print(f"  {'full UDACStepper.step':<42s} {full:8.2f}")
    latency = policy_latency(actor, args, device)
    print("\npolicy latency, deterministic (ms, median):")
    print(f"  one observation: {latency[1]:.3f}\n  batch of 256:    {latency[256]:.3f}")


if __name__ == "__main__":
    main()
