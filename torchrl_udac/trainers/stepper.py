"""One UDAC gradient step as a TorchRL :class:`~torchrl.trainers.OptimizationStepper`."""

from __future__ import annotations

from collections.abc import Callable
from typing import Any

import torch
from tensordict import TensorDict, TensorDictBase
from torch import nn
from torchrl.objectives import SoftUpdate
from torchrl.trainers.trainers import OptimizationStepper

from torchrl_udac import fast_path
from torchrl_udac.objectives import UDACLoss
from torchrl_udac.trainers.guards import check_due, check_finite
from torchrl_udac.trainers.guards import check_finite_every as _check_every

__all__ = ["OptimizerStateMixin", "UDACStepper", "clip_gradients", "make_adam"]


def make_adam(params: list[nn.Parameter], lr: float) -> torch.optim.Adam:
    """Adam over ``params``: on the fast path (:mod:`torchrl_udac.fast_path`) PyTorch's fused
    kernel (one pass per tensor, the same update to float rounding) where every parameter is a
    floating-point tensor on a device that has it, else the default implementation.

    Examples:
        >>> opt = make_adam([nn.Parameter(torch.zeros(2))], lr=1e-3)
        >>> opt.defaults["fused"], opt.defaults["lr"]
        (True, 0.001)
    """
    fused = fast_path.enabled() and all(
        p.is_floating_point() and p.device.type in ("cpu", "cuda") for p in params
    )
    return torch.optim.Adam(params, lr=lr, fused=fused or None)


def clip_gradients(parameters: list[nn.Parameter], max_norm: float | None) -> torch.Tensor:
    """Total gradient norm of ``parameters``, clipped in place to ``max_norm`` when given.

    Examples:
        >>> p = nn.Parameter(torch.zeros(2)); p.grad = torch.tensor([3.0, 4.0])
        >>> float(clip_gradients([p], 1.0)), [round(g, 2) for g in p.grad.tolist()]
        (5.0, [0.6, 0.8])
    """
    params = [p for p in parameters if p.grad is not None]
    if not params:
        return torch.zeros(())
    if max_norm is None:  # one foreach pass over the gradients, as clip_grad_norm_ does
        return torch.linalg.vector_norm(torch.stack(torch._foreach_norm([p.grad for p in params])))
    return nn.utils.clip_grad_norm_(params, max_norm)


_NON_FINITE_HINT = (
    "Its optimiser did not step on it. Look for extreme values in the batch (rewards, "
    "observations), or lower the learning rates or clip the gradients (clip_grad_norm)."
)


class OptimizerStateMixin:
    """``state_dict`` / ``load_state_dict`` of a stepper holding named ``optimizers`` and a
    ``steps_done`` counter: what a checkpoint needs to resume its optimisation exactly."""

    optimizers: dict[str, torch.optim.Optimizer]
    steps_done: int

    def state_dict(self) -> dict[str, Any]:
        return {
            "steps_done": self.steps_done,
            "optimizers": {name: opt.state_dict() for name, opt in self.optimizers.items()},
        }

    def load_state_dict(self, state_dict: dict[str, Any]) -> None:
        if set(self.optimizers) != set(state_dict["optimizers"]):
            raise ValueError(
                f"The saved optimisers {sorted(state_dict['optimizers'])} do not match this "
                f"stepper's {sorted(self.optimizers)}; was the checkpoint made by another method "
                "or configuration (e.g. with or without a guidance classifier)?"
            )
        for name, opt in self.optimizers.items():
            opt.load_state_dict(state_dict["optimizers"][name])
        self.steps_done = int(state_dict["steps_done"])


class UDACStepper(OptimizerStateMixin, OptimizationStepper):
    """UDAC's gradient step: critics, then diffusion model and classifier, then the actor.

    One call of :meth:`step` on a sampled batch does, in order: an Adam step of the twin
    quantile critics on ``loss_qvalue`` (plus ``loss_conservative`` when the critic loss has a
    conservative weight); an Adam step of the diffusion model on
    ``loss_diffusion`` and of the guidance classifier on ``loss_classifier`` (when the loss has a
    classifier and the batch has labels); an Adam step of the perturbation network on
    ``loss_actor``, computed with the critics just updated (with the loss's
    ``behavior_grad=True``, of the diffusion model as well, on the same gradient: a second step
    of its optimiser); then ``SoftUpdate(loss, tau)`` of the target critics and target
    perturbation network. So targets move exactly once per gradient step. The first
    ``classifier_pretrain_steps`` calls are classifier-only steps (the paper's pre-training of
    the guidance classifier): nothing else, targets included, changes.
    The next ``actor_warmup_steps`` calls (0 by default, as published) are full steps without
    the actor's: the critics learn the value of the initial perturbation of behaviour samples
    before the actor follows them.

    The non-finite guard (:mod:`torchrl_udac.trainers.guards`): on a checked step, the step
    first raises :class:`~torchrl_udac.trainers.NonFiniteError` if a parameter of the loss
    module is NaN or infinite, and each optimiser steps only once its loss and gradient norm
    are found finite; otherwise the step raises, naming the loss and the step, and that
    optimiser (and every later one of the step) does not step, so a NaN reward or a diverging
    loss never reaches the parameters. Each check reads one boolean back from the device: free
    on the CPU, a host synchronisation per optimiser on a GPU; ``check_finite_every`` spaces
    the checks out.

    Args:
        loss (UDACLoss): the loss module (its networks are the ones optimised).

    Keyword Args:
        critic_lr (float): Defaults to 1e-3.
        behavior_lr (float): learning rate of the diffusion model and the classifier.
            Defaults to 1e-3.
        actor_lr (float): Defaults to 1e-4.
        tau (float): soft target update rate. Defaults to 0.005.
        clip_grad_norm (float, optional): clip each network's gradient norm to this value.
        classifier_pretrain_steps (int): classifier-only steps before joint training.
            Defaults to 0.
        actor_warmup_steps (int): steps after the pre-training that leave the perturbation
            network as it is (no ``loss_actor``, no actor gradient). Defaults to 0.
        check_finite_every (int): steps between two non-finite checks (1: every step, 0:
            never). Defaults to 1.

    Examples:
        >>> from torchrl_udac.trainers.builder import make_udac
        >>> actor, critic, loss = make_udac(3, 2, hidden=8, num_steps=2)
        >>> stepper = UDACStepper(loss)
        >>> data = TensorDict({
        ...     "observation": torch.randn(4, 3), "action": torch.rand(4, 2) * 2 - 1,
        ...     ("next", "observation"): torch.randn(4, 3), ("next", "reward"): torch.randn(4, 1),
        ...     ("next", "done"): torch.zeros(4, 1, dtype=torch.bool),
        ...     ("next", "terminated"): torch.zeros(4, 1, dtype=torch.bool)}, batch_size=[4])
        >>> out = stepper.step(None, data)
        >>> stepper.steps_done, sorted(k for k in out.keys() if k.startswith("loss_"))
        (1, ['loss_actor', 'loss_diffusion', 'loss_qvalue'])
    """

    #: Called with the parameters of the groups about to step, after each backward pass and
    #: before clipping (``None``: nothing); data-parallel runs average the gradients over their
    #: ranks here (:func:`~torchrl_udac.trainers.distributed.average_gradients`).
    gradient_hook: Callable[[list[nn.Parameter]], None] | None = None

    def __init__(
        self,
        loss: UDACLoss,
        *,
        critic_lr: float = 1e-3,
        behavior_lr: float = 1e-3,
        actor_lr: float = 1e-4,
        tau: float = 0.005,
        clip_grad_norm: float | None = None,
        classifier_pretrain_steps: int = 0,
        actor_warmup_steps: int = 0,
        check_finite_every: int = 1,
    ) -> None:
        self.check_finite_every = _check_every(check_finite_every)
        for name, value in (("critic_lr", critic_lr), ("behavior_lr", behavior_lr)):
            if not value > 0:
                raise ValueError(f"{name} must be positive, got {value}.")
        if not actor_lr > 0:
            raise ValueError(f"actor_lr must be positive, got {actor_lr}.")
        if not 0 < tau <= 1:
            raise ValueError(f"tau must lie in (0, 1], got {tau}.")
        if clip_grad_norm is not None and not clip_grad_norm > 0:
            raise ValueError(f"clip_grad_norm must be positive or None, got {clip_grad_norm}.")
        for name, value in (
            ("classifier_pretrain_steps", classifier_pretrain_steps),
            ("actor_warmup_steps", actor_warmup_steps),
        ):
            if int(value) != value or value < 0:
                raise ValueError(f"{name} must be a non-negative integer, got {value}.")
        behavior_loss = loss.behavior_loss
        if classifier_pretrain_steps and not behavior_loss.has_classifier:
            raise ValueError(
                "classifier_pretrain_steps > 0 needs a guidance classifier; build the loss with "
                "one (make_udac(num_classes=...)) or set classifier_pretrain_steps=0."
            )
        self.loss = loss
        self.tau = float(tau)
        self.clip_grad_norm = clip_grad_norm
        self.classifier_pretrain_steps = int(classifier_pretrain_steps)
        self.actor_warmup_steps = int(actor_warmup_steps)
        self.steps_done = 0
        #: The metrics of the latest step.
        self.last_output: TensorDictBase = TensorDict({}, batch_size=[])
        actor = loss.actor_network
        classifier = behavior_loss.classifier_network if behavior_loss.has_classifier else None
        self.param_groups: dict[str, list[nn.Parameter]] = {
            "qvalue": list(loss.qvalue_network.parameters()),
            "diffusion": list(actor.behavior.noise_predictor.parameters()),
            "actor": list(actor.perturbation.parameters()),
        }
        lrs = {"qvalue": critic_lr, "diffusion": behavior_lr, "actor": actor_lr}
        if classifier is not None:
            self.param_groups["classifier"] = list(classifier.parameters())
            lrs["classifier"] = behavior_lr
        self.optimizers: dict[str, torch.optim.Optimizer] = {
            name: make_adam(params, lrs[name]) for name, params in self.param_groups.items()
        }
        self.target_updater = SoftUpdate(loss, tau=self.tau)

    @property
    def pretraining(self) -> bool:
        """Whether the next step is a classifier-only pre-training step."""
        return self.steps_done < self.classifier_pretrain_steps

    @property
    def actor_frozen(self) -> bool:
        """Whether the next step leaves the actor as it is (pre-training or actor warm-up)."""
        return self.steps_done < self.classifier_pretrain_steps + self.actor_warmup_steps

    def _apply(self, name: str, value: torch.Tensor, *also: str) -> torch.Tensor:
        """Backpropagates ``value`` and steps the optimiser of ``name`` (and of the groups in
        ``also``, on the same gradient), each group clipped apart; returns ``name``'s
        gradient norm."""
        groups = (name, *also)
        for group in groups:
            self.optimizers[group].zero_grad(set_to_none=True)
        value.backward()
        if self.gradient_hook is not None:
            self.gradient_hook([p for group in groups for p in self.param_groups[group]])
        norms = [clip_gradients(self.param_groups[group], self.clip_grad_norm) for group in groups]
        # ---- non-finite guard: no optimiser steps on a non-finite loss or gradient ----
        if check_due(self.check_finite_every, self.steps_done):
            gradients = {f"gradient norm of {g}": n for g, n in zip(groups, norms, strict=True)}
            check_finite(
                {f"loss_{name}": value.detach(), **gradients},
                step=self.steps_done + 1,
                hint=_NON_FINITE_HINT,
            )
        for group in groups:
            self.optimizers[group].step()
        return norms[0].detach()

    def _classifier_step(self, batch: TensorDictBase, out: dict[str, torch.Tensor]) -> None:
        behavior_loss = self.loss.behavior_loss
        if batch.get(behavior_loss.tensor_keys.label, None) is None:
            return
        with torch.no_grad():
            _, noisy = behavior_loss.diffusion_loss(batch)
        value, meta = behavior_loss.classifier_loss(batch, noisy["noisy_action"], noisy["step"])
        out["grad_norm_classifier"] = self._apply("classifier", value)
        out["loss_classifier"] = value.detach()
        out.update({k: v.detach() for k, v in meta.items()})

    def step(self, trainer: Any, sub_batch: TensorDictBase) -> TensorDictBase:
        """One gradient step on ``sub_batch``; returns the detached losses and gradient norms."""
        if check_due(self.check_finite_every, self.steps_done):  # the non-finite guard
            check_finite(
                dict(self.loss.named_parameters()), step=self.steps_done + 1, what="parameter"
            )
        out: dict[str, torch.Tensor] = {}
        if self.pretraining:
            if self.loss.behavior_loss.tensor_keys.label not in sub_batch.keys(True):
                raise KeyError(
                    "Classifier pre-training needs guidance labels in the batch (key "
                    f"{self.loss.behavior_loss.tensor_keys.label!r}); load the dataset with a "
                    "label_fn or set classifier_pretrain_steps=0."
                )
            self._classifier_step(sub_batch, out)
            self.steps_done += 1
            self.last_output = TensorDict(out, batch_size=[])
            return self.last_output
        critic = self.loss.critic_loss(sub_batch)
        critic_value = critic["loss_qvalue"]
        if "loss_conservative" in critic.keys():
            critic_value = critic_value + critic["loss_conservative"]
        out["grad_norm_qvalue"] = self._apply("qvalue", critic_value)
        out.update({k: v.detach() for k, v in critic.items()})
        behavior_loss = self.loss.behavior_loss
        diffusion, noisy = behavior_loss.diffusion_loss(sub_batch)
        out["grad_norm_diffusion"] = self._apply("diffusion", diffusion)
        out["loss_diffusion"] = diffusion.detach()
        if (
            behavior_loss.has_classifier
            and sub_batch.get(behavior_loss.tensor_keys.label, None) is not None
        ):
            value, meta = behavior_loss.classifier_loss(
                sub_batch, noisy["noisy_action"], noisy["step"]
            )
            out["grad_norm_classifier"] = self._apply("classifier", value)
            out["loss_classifier"] = value.detach()
            out.update({k: v.detach() for k, v in meta.items()})
        if not self.actor_frozen:
            actor = self.loss.actor_objective(sub_batch)
            # behavior_grad: the actor loss trains the diffusion model too (its second step)
            also = ("diffusion",) if self.loss.actor_objective.behavior_grad else ()
            out["grad_norm_actor"] = self._apply("actor", actor["loss_actor"], *also)
            out.update({f"actor_{k}" if k in out else k: v.detach() for k, v in actor.items()})
        self.target_updater.step()
        self.steps_done += 1
        self.last_output = TensorDict(out, batch_size=[])
        return self.last_output
