"""TorchRL's IQL, CQL and TD3+BC through the shared offline trainer, evaluation and checkpoints."""

from __future__ import annotations

import pytest
import torch
from tensordict import TensorDict
from torchrl.envs.utils import ExplorationType, set_exploration_type

from tests.trainers.trainer_helpers import ACT_DIM, OBS_DIM, tiny_buffer, tiny_dataset
from torchrl_udac.baselines import (
    BASELINES,
    METHODS,
    LossStepper,
    UpdateGroup,
    box_to_unit,
    canonical_method,
    make_baseline,
    make_cql,
    make_td3bc,
    udac_variant_kwargs,
    unit_batch_fn,
    unit_to_box,
)
from torchrl_udac.envs import RISKY_POINTMASS_ID, make_env
from torchrl_udac.trainers import CheckpointError, OfflineTrainer, seed_everything

NAMES = sorted(BASELINES)


def build(name: str, seed: int = 0, obs_dim: int = OBS_DIM, low=-1.0, high=1.0):
    seed_everything(seed)
    return make_baseline(name, obs_dim, ACT_DIM, low, high, hidden=16)


def trainer_for(algo, total_steps: int, **kwargs) -> OfflineTrainer:
    kwargs.setdefault("replay_buffer", tiny_buffer(batch_size=8))
    return OfflineTrainer(
        **algo.trainer_kwargs(), total_steps=total_steps, seed=0, progress_bar=False, **kwargs
    )


def deterministic_actions(policy, obs: torch.Tensor) -> torch.Tensor:
    with torch.no_grad(), set_exploration_type(ExplorationType.DETERMINISTIC):
        return policy(TensorDict({"observation": obs}, [obs.shape[0]]))["action"]


@pytest.mark.parametrize("name", NAMES)
def test_trains_with_finite_losses_and_moves_the_policy(name):
    algo = build(name)
    obs = tiny_dataset(8)["observation"]
    before = deterministic_actions(algo.policy, obs).clone()
    targets_before = {
        k: v.clone() for k, v in algo.loss.state_dict().items() if k.startswith("target_")
    }
    run = trainer_for(algo, 4).train()
    assert run["step"] == 4
    losses = {k: v for k, v in run["metrics"].items() if k.startswith("loss_")}
    assert losses and all(torch.isfinite(torch.tensor(v)) for v in losses.values()), losses
    # The evaluated policy shares its parameters with the trained loss module.
    assert not torch.allclose(deterministic_actions(algo.policy, obs), before)
    moved = [k for k, v in algo.loss.state_dict().items() if k in targets_before]
    assert any(not torch.equal(algo.loss.state_dict()[k], targets_before[k]) for k in moved)


@pytest.mark.parametrize("name", NAMES)
def test_evaluates_on_risky_pointmass_within_the_action_box(name):
    algo = build(name, obs_dim=4, low=-0.1, high=0.1)
    env = make_env(RISKY_POINTMASS_ID)
    trainer = OfflineTrainer(
        **algo.trainer_kwargs(),
        replay_buffer=None,
        total_steps=0,
        eval_env=env,
        eval_episodes=2,
        progress_bar=False,
    )
    result = trainer.evaluate(max_steps=5, record_observations=True)
    assert result.num_episodes == 2 and result.violations is not None
    steps = [torch.as_tensor(o) for o in result.observations]
    moves = torch.cat([(s[1:, :2] - s[:-1, :2]).abs().flatten() for s in steps])
    assert float(moves.max()) <= 0.1 + 1e-6  # actions were mapped back into [-0.1, 0.1]
    assert float(moves.max()) > 0


@pytest.mark.parametrize("name", NAMES)
def test_checkpoint_and_resume_continue_the_same_run(name, tmp_path):
    straight = build(name)
    trainer_for(straight, 4).train()

    first = build(name)
    path = tmp_path / "ckpt.pt"
    trainer_for(first, 2, checkpoint_path=path).train()
    resumed = build(name, seed=123)  # other initial weights: the checkpoint must overwrite them
    trainer = trainer_for(resumed, 4, checkpoint_path=path)
    assert trainer.resume() == 2
    trainer.train()
    for key, value in straight.loss.state_dict().items():
        torch.testing.assert_close(resumed.loss.state_dict()[key], value, msg=key)

    other = next(n for n in NAMES if n != name)
    with pytest.raises(CheckpointError):
        trainer_for(build(other), 4, checkpoint_path=path).resume()


def test_td3bc_delays_the_actor_and_the_targets():
    algo = make_td3bc(OBS_DIM, ACT_DIM, hidden=8)
    batch = tiny_dataset(8)
    stepper = algo.stepper
    stepper.step(None, batch)  # step 0: critics, actor and targets
    actor = {k: v.clone() for k, v in algo.loss.actor_network_params.flatten_keys().items()}
    target = {
        k: v.clone() for k, v in algo.loss.target_qvalue_network_params.flatten_keys().items()
    }
    out = stepper.step(None, batch)  # step 1: critics only
    assert "grad_norm_actor" not in out.keys() and "grad_norm_qvalue" in out.keys()
    for k, v in algo.loss.actor_network_params.flatten_keys().items():
        assert torch.equal(v, actor[k]), k
    for k, v in algo.loss.target_qvalue_network_params.flatten_keys().items():
        assert torch.equal(v, target[k]), k
    stepper.step(None, batch)  # step 2: the actor and the targets move again
    assert any(
        not torch.equal(v, actor[k])
        for k, v in algo.loss.actor_network_params.flatten_keys().items()
    )


def test_cql_clones_the_behaviour_first():
    algo = make_cql(OBS_DIM, ACT_DIM, hidden=8, bc_steps=1)
    assert algo.stepper.groups["actor"].loss_keys == ("loss_actor",)
    algo.stepper.step(None, tiny_dataset(8))
    assert algo.stepper.groups["actor"].loss_keys == ("loss_actor_bc",)
    algo.stepper.step(None, tiny_dataset(8))
    assert algo.stepper.groups["actor"].loss_keys == ("loss_actor",)


def test_actions_are_learnt_in_the_unit_box():
    low, high = torch.tensor([-0.1, 0.0]), torch.tensor([0.1, 2.0])
    action = torch.tensor([[0.05, 0.5], [-0.1, 2.0]])
    unit = box_to_unit(action, low, high)
    torch.testing.assert_close(unit, torch.tensor([[0.5, -0.5], [-1.0, 1.0]]))
    torch.testing.assert_close(unit_to_box(unit, low, high), action)
    batch = TensorDict({"action": action}, [2])
    mapped = unit_batch_fn(low, high, eps=1e-3)(batch)["action"]
    assert float(mapped.abs().max()) == pytest.approx(1 - 1e-3)
    assert torch.equal(batch["action"], action)  # the sampled batch is not changed
    with pytest.raises(ValueError, match="upper bound must exceed"):
        make_td3bc(OBS_DIM, ACT_DIM, 0.1, -0.1)


def test_stepper_and_trainer_errors_are_clear():
    algo = make_td3bc(OBS_DIM, ACT_DIM, hidden=8)
    opt = algo.stepper.optimizers["qvalue"]
    bad = LossStepper(algo.loss, {"qvalue": UpdateGroup(opt, ("loss_nothing",))})
    with pytest.raises(KeyError, match="loss_nothing"):
        bad.step(None, tiny_dataset(8))
    with pytest.raises(ValueError, match="every"):
        UpdateGroup(opt, ("loss_qvalue",), every=0)
    with pytest.raises(ValueError, match="do not match"):
        algo.stepper.load_state_dict({"steps_done": 0, "optimizers": {"qvalue": opt.state_dict()}})
    with pytest.raises(ValueError, match="leave them at their defaults"):
        OfflineTrainer(
            **algo.trainer_kwargs(), replay_buffer=None, total_steps=2, classifier_pretrain_steps=1
        )
    with pytest.raises(ValueError, match="leave them at their defaults"):
        OfflineTrainer(
            **algo.trainer_kwargs(), replay_buffer=None, total_steps=2, actor_warmup_steps=1
        )
    for name, value in (("critic_lr", 3e-4), ("actor_lr", 3e-4), ("tau", 0.01)):
        with pytest.raises(ValueError, match=f"{name}: arguments of the UDAC step"):
            OfflineTrainer(
                **algo.trainer_kwargs(), replay_buffer=None, total_steps=2, **{name: value}
            )


def test_method_names_and_udac_variants():
    assert canonical_method("TD3+BC") == "td3bc" and canonical_method(" UDAC ") == "udac"
    assert set(METHODS) == {"udac", "udac-neutral", "udac-noguidance", "iql", "cql", "td3bc"}
    with pytest.raises(ValueError, match="choose one of"):
        canonical_method("bcq")
    with pytest.raises(ValueError, match="not a TorchRL baseline"):
        make_baseline("udac", OBS_DIM, ACT_DIM, -1, 1)
    base = {"distortion": "cvar", "distortion_params": {"alpha": 0.1}, "guidance_scale": 1.0}
    assert udac_variant_kwargs("udac", base) == base
    assert udac_variant_kwargs("udac-neutral", base)["distortion"] == "neutral"
    assert udac_variant_kwargs("udac-neutral", base)["distortion_params"] is None
    assert udac_variant_kwargs("udac-noguidance", base)["guidance_scale"] == 0.0
    with pytest.raises(ValueError, match="not a UDAC variant"):
        udac_variant_kwargs("iql", base)
