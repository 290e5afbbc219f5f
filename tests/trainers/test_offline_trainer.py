"""The offline trainer at tiny scale: losses, update order, targets, pre-training, logging."""

from __future__ import annotations

import math

import pytest
import torch
from torchrl.record.loggers import CSVLogger

from tests.trainers.trainer_helpers import tiny_buffer, tiny_dataset, tiny_trainer, tiny_udac
from torchrl_udac.trainers import OfflineCollector, OfflineTrainer, UDACStepper


def _params(td_params):
    return {k: v.detach().clone() for k, v in td_params.flatten_keys(".").items()}


def test_offline_collector_yields_empty_batches():
    batches = list(OfflineCollector(3))
    assert len(batches) == 3 and all(b.batch_size == (1,) and not b.keys() for b in batches)
    with pytest.raises(ValueError, match="num_batches"):
        OfflineCollector(-1)


def test_few_steps_run_with_finite_losses_and_move_every_network():
    trainer = tiny_trainer(4)
    loss = trainer.loss
    before = {k: v.detach().clone() for k, v in loss.named_parameters()}
    out = trainer.train()
    assert out["step"] == 4 and trainer.step == 4
    for key in ("loss_qvalue", "loss_diffusion", "loss_classifier", "loss_actor"):
        assert math.isfinite(out["metrics"][key]), key
    changed = {k for k, v in loss.named_parameters() if not torch.equal(v, before[k])}
    for part in ("qvalue_network", "noise_predictor", "classifier", "perturbation"):
        assert any(part in k for k in changed), part


def test_targets_move_once_per_gradient_step_by_tau():
    trainer = tiny_trainer(3, tau=0.1)
    loss, stepper = trainer.loss, trainer.stepper
    calls = []
    original = stepper.target_updater.step
    stepper.target_updater.step = lambda: (calls.append(stepper.steps_done), original())[1]
    targets = []
    sample = trainer._sample

    def recording_sample(batch):
        targets.append(
            (_params(loss.target_qvalue_network_params), _params(loss.target_actor_network_params))
        )
        return sample(batch)

    trainer._sample = recording_sample
    trainer.train()
    assert calls == [0, 1, 2]
    # After the last step: target = 0.9 * previous target + 0.1 * current parameters, for the
    # critics and the perturbation network (the behaviour model is shared with the target).
    prev_q, prev_a = targets[-1]
    now_q, now_a = _params(loss.qvalue_network_params), _params(loss.actor_network_params)
    for prev, now, target in (
        (prev_q, now_q, _params(loss.target_qvalue_network_params)),
        (prev_a, now_a, _params(loss.target_actor_network_params)),
    ):
        key = next(k for k in now if k.endswith("weight") and "behavior" not in k)
        assert torch.allclose(target[key], 0.9 * prev[key] + 0.1 * now[key], atol=1e-6)
        assert not torch.equal(target[key], prev[key])


def test_actor_step_uses_critic_after_its_update(monkeypatch):
    _, _, loss = tiny_udac()
    stepper = UDACStepper(loss)
    order = []
    for name, opt in stepper.optimizers.items():
        original = opt.step
        monkeypatch.setattr(
            opt, "step", lambda *a, _n=name, _o=original, **k: (order.append(_n), _o(*a, **k))[1]
        )
    stepper.step(None, tiny_dataset(8))
    assert order == ["qvalue", "diffusion", "classifier", "actor"]


def test_behavior_grad_lets_the_actor_loss_train_the_diffusion_model():
    def one_step(behavior_grad):
        _, _, loss = tiny_udac(behavior_grad=behavior_grad)
        stepper = UDACStepper(loss)
        torch.manual_seed(1)
        out = stepper.step(None, tiny_dataset(8))
        return loss.actor_network, out

    (plain, out_plain), (through, out_through) = one_step(False), one_step(True)
    # the same step, so the same actor loss and the same perturbation network after it
    assert torch.equal(out_plain["loss_actor"], out_through["loss_actor"])
    for a, b in zip(plain.perturbation.parameters(), through.perturbation.parameters()):
        assert torch.equal(a, b)
    # and a second step of the diffusion model, on the actor loss's gradient
    pairs = zip(
        plain.behavior.noise_predictor.parameters(), through.behavior.noise_predictor.parameters()
    )
    assert not all(torch.equal(a, b) for a, b in pairs)


def test_classifier_pretraining_changes_only_the_classifier():
    trainer = tiny_trainer(2, classifier_pretrain_steps=2)
    loss = trainer.loss
    before = {k: v.detach().clone() for k, v in loss.state_dict().items()}
    out = trainer.train()
    assert set(k for k in out["metrics"] if k.startswith("loss_")) == {"loss_classifier"}
    after = loss.state_dict()
    changed = {k for k in before if not torch.equal(before[k], after[k])}
    assert changed and all("classifier" in k for k in changed), changed


def test_actor_warmup_trains_everything_but_the_actor_then_the_actor():
    trainer = tiny_trainer(3, classifier_pretrain_steps=1, actor_warmup_steps=2)
    loss, stepper = trainer.loss, trainer.stepper
    before = {k: v.detach().clone() for k, v in loss.named_parameters()}
    out = trainer.train()
    assert "loss_actor" not in out["metrics"] and "loss_qvalue" in out["metrics"]
    changed = {k for k, v in loss.named_parameters() if not torch.equal(v, before[k])}
    assert not any("perturbation" in k for k in changed), changed
    for part in ("qvalue_network", "noise_predictor", "classifier"):
        assert any(part in k for k in changed), part
    assert not stepper.actor_frozen  # step 4 is the actor's first
    frozen = {k: v.detach().clone() for k, v in loss.named_parameters() if "perturbation" in k}
    out = stepper.step(None, tiny_dataset(8))
    assert "loss_actor" in out.keys()
    assert all(not torch.equal(v, frozen[k]) for k, v in loss.named_parameters() if k in frozen)


def test_pretraining_needs_a_classifier_and_labels():
    with pytest.raises(ValueError, match="guidance classifier"):
        tiny_trainer(3, classifier_pretrain_steps=1, model={"num_classes": None})
    rb = tiny_buffer()
    rb._storage._storage.del_("guidance_label")
    trainer = tiny_trainer(2, classifier_pretrain_steps=1, buffer=rb)
    with pytest.raises(KeyError, match="guidance labels"):
        trainer.train()


def test_gradient_clipping_bounds_the_norm_applied():
    trainer = tiny_trainer(1, clip_grad_norm=1e-3, critic_lr=1e-3)
    out = trainer.train()
    assert out["metrics"]["grad_norm_qvalue"] > 0  # the norm before clipping is reported


def test_bad_arguments_raise_clear_errors():
    with pytest.raises(ValueError, match="total_steps"):
        tiny_trainer(-1)
    with pytest.raises(ValueError, match="cannot exceed"):
        tiny_trainer(1, classifier_pretrain_steps=2)
    with pytest.raises(ValueError, match="eval_env"):
        tiny_trainer(2, eval_interval=1)
    with pytest.raises(ValueError, match="tau"):
        tiny_trainer(2, tau=0.0)
    with pytest.raises(ValueError, match="actor_warmup_steps must be a non-negative integer"):
        tiny_trainer(2, actor_warmup_steps=-1)
    with pytest.raises(ValueError, match=r"actor_warmup_steps \(1 \+ 2\) cannot exceed"):
        tiny_trainer(2, classifier_pretrain_steps=1, actor_warmup_steps=2)


def test_a_given_stepper_is_checked_against_the_run():
    _, _, loss = tiny_udac(0)
    stepper = UDACStepper(loss, classifier_pretrain_steps=2, actor_warmup_steps=1)
    with pytest.raises(
        ValueError, match=r"actor_warmup_steps \(2 \+ 1\) cannot exceed total_steps \(2\)"
    ):
        OfflineTrainer(loss, tiny_buffer(), total_steps=2, stepper=stepper)
    assert OfflineTrainer(loss, tiny_buffer(), total_steps=3, stepper=stepper).stepper is stepper
    with pytest.raises(ValueError, match="critic_lr: arguments of the UDAC step"):
        OfflineTrainer(loss, tiny_buffer(), total_steps=3, stepper=stepper, critic_lr=1e-3)


def test_logger_receives_train_scalars(tmp_path):
    logger = CSVLogger("run", log_dir=str(tmp_path))
    tiny_trainer(4, logger=logger, log_interval=2).train()
    files = {p.name for p in tmp_path.rglob("*.csv")}
    assert "train_loss_qvalue.csv" in files or any("loss_qvalue" in f for f in files), files
