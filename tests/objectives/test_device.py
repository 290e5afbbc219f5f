"""UDAC's losses compute where they were moved: every tensor they use, and the actor they hold
(the policy), follow ``loss.to(...)``.

The losses hold their networks outside their sub-modules (TorchRL's ``convert_to_functional``),
so a plain cast of a loss moves the parameters it registered and not the networks' own buffers
(action bounds, noise schedule, step embedding). A cast to float64 takes the same path as a move
to a GPU and shows on a CPU whether any float32 tensor was left behind; the GPU test runs where
one is present.
"""

from __future__ import annotations

import pytest
import torch
from torchrl.envs.utils import ExplorationType, set_exploration_type

from tests.objectives.test_dropin import offline_dataset
from torchrl_udac.trainers import UDACStepper, make_udac

OBS, ACT, BATCH = 3, 2, 16


def _batch(dtype=torch.float64, device="cpu"):
    data = offline_dataset(BATCH, OBS, ACT)
    data = data.apply(lambda x: x.to(dtype) if x.is_floating_point() else x)
    return data.to(device)


def _tiny(**kwargs):
    return make_udac(OBS, ACT, hidden=8, num_steps=3, guidance_scale=1.0, **kwargs)


@pytest.mark.parametrize(
    "kwargs",
    [{}, {"conservative_weight": 0.05, "num_conservative_actions": 2}, {"estimator": "weights"}],
    ids=["published", "conservative", "weights-estimator"],
)
def test_a_loss_cast_to_float64_computes_in_float64(kwargs):
    torch.manual_seed(0)
    actor, _, loss = _tiny(**kwargs)
    loss.double()
    out = loss(_batch())
    keys = [key for key in out.keys() if key.startswith("loss_")]
    assert {"loss_qvalue", "loss_diffusion", "loss_classifier", "loss_actor"} <= set(keys)
    for key in keys:
        assert out[key].dtype == torch.float64, key
    sum(out[key] for key in keys).backward()
    grads = [p.grad for p in loss.parameters() if p.grad is not None]
    assert grads and all(g.dtype == torch.float64 and g.isfinite().all() for g in grads)


def test_the_step_and_the_policy_follow_a_cast():
    torch.manual_seed(0)
    actor, _, loss = _tiny()
    loss.double()  # the actor, held outside the loss's sub-modules, follows
    assert actor.behavior.action_low.dtype == torch.float64
    stepper = UDACStepper(loss)
    stepper.step(None, _batch())
    stepper.step(None, _batch())
    assert stepper.steps_done == 2
    td = _batch()[:4].select("observation")
    for mode in (ExplorationType.DETERMINISTIC, ExplorationType.RANDOM):
        with set_exploration_type(mode), torch.no_grad():
            action = actor(td.clone())["action"]
        assert action.dtype == torch.float64 and action.shape == (4, ACT)


@pytest.mark.skipif(not torch.cuda.is_available(), reason="needs a CUDA device")
def test_a_run_on_the_gpu():
    torch.manual_seed(0)
    actor, _, loss = _tiny()
    loss.to("cuda")
    stepper = UDACStepper(loss)
    out = stepper.step(None, _batch(torch.float32, "cuda"))
    assert all(value.device.type == "cuda" for value in out.values())
    with set_exploration_type(ExplorationType.DETERMINISTIC), torch.no_grad():
        action = actor(_batch(torch.float32, "cuda")[:4].select("observation"))["action"]
    assert action.device.type == "cuda"
