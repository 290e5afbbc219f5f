"""Behaviour-cloning loss of the diffusion model and its guidance classifier."""

from __future__ import annotations

from dataclasses import dataclass

import torch
import torch.nn.functional as F
from tensordict import TensorDict, TensorDictBase, TensorDictParams
from tensordict.nn import dispatch
from tensordict.utils import NestedKey
from torchrl.objectives.common import LossModule
from torchrl.objectives.utils import ValueEstimators

from torchrl_udac.modules.classifier import GuidanceClassifier
from torchrl_udac.modules.diffusion import DiffusionBehaviorModel
from torchrl_udac.objectives._common import (
    CarriesItsNetworks,
    TorchRLConventions,
    check_reduction,
    get_key,
)

__all__ = ["GuidedDiffusionBCLoss"]


class GuidedDiffusionBCLoss(CarriesItsNetworks, TorchRLConventions, LossModule):
    """Diffusion behaviour cloning with an optional guidance classifier (UDAC, Chen et al.).

    From "Diffusion Policies for Risk-Averse Behavior Modeling in Offline Reinforcement Learning"
    (https://arxiv.org/abs/2403.17646). ``loss_diffusion`` is the epsilon-prediction error
    ``|| eps - eps(a_t, t, s) ||^2`` (averaged over action dimensions) at a random step ``t`` with
    ``a_t = sqrt(abar_t) a + sqrt(1 - abar_t) eps``. When a classifier is set and the input holds a
    label, ``loss_classifier`` is its cross-entropy on the *same* noisy actions (detached, so each
    loss trains only its own network).

    Args:
        behavior_network (DiffusionBehaviorModel): the diffusion model.

    Keyword Args:
        classifier (GuidanceClassifier, optional): the guidance classifier; defaults to the
            behaviour model's own ``classifier`` (which guides its sampling).
        reduction (str, optional): ``"mean"``, ``"sum"`` or ``"none"``; ``None`` (the default) is
            ``"mean"``, as in TorchRL.

    ``out_keys`` lists ``loss_classifier`` and ``classifier_accuracy`` only when there is a
    classifier. As TorchRL's losses, the loss can be called without a tensordict
    (``loss(observation=..., action=..., guidance_label=...)`` returns the tuple of its
    ``out_keys``), ignores the samples ``("collector", "mask")`` marks invalid, and weights a
    prioritized sample by its ``priority_weight``. Behaviour cloning reads no value estimate,
    so ``make_value_estimator`` is refused.

    Examples:
        >>> import torch
        >>> from tensordict import TensorDict
        >>> from torchrl_udac.modules import DiffusionBehaviorModel, GuidanceClassifier, NoisePredictor
        >>> clf = GuidanceClassifier(3, 2, hidden_sizes=(16,))
        >>> model = DiffusionBehaviorModel(
        ...     3, 2, noise_predictor=NoisePredictor(3, 2, hidden_sizes=(16,)), classifier=clf)
        >>> loss = GuidedDiffusionBCLoss(model)
        >>> data = TensorDict({"observation": torch.randn(8, 3), "action": torch.rand(8, 2) * 2 - 1,
        ...                    "guidance_label": torch.randint(0, 2, (8,))}, batch_size=[8])
        >>> out = loss(data)
        >>> sorted(out.keys())
        ['classifier_accuracy', 'loss_classifier', 'loss_diffusion']
    """

    @dataclass
    class _AcceptedKeys:
        """Maintains default values for all configurable tensordict keys.

        Attributes:
            observation (NestedKey): the observation. Defaults to ``"observation"``.
            action (NestedKey): the dataset action. Defaults to ``"action"``.
            label (NestedKey): the guidance label (integer class). Defaults to ``"guidance_label"``.
            priority_weight (NestedKey): the importance weights of a prioritized sample.
                Defaults to ``"priority_weight"``.
        """

        observation: NestedKey = "observation"
        action: NestedKey = "action"
        label: NestedKey = "guidance_label"
        priority_weight: NestedKey = "priority_weight"

    tensor_keys: _AcceptedKeys
    default_keys = _AcceptedKeys
    _labels_checked = False  # on an accelerator, whether a batch's labels were checked

    _carried_networks = ("behavior_network", "classifier_network")
    behavior_network: DiffusionBehaviorModel
    behavior_network_params: TensorDictParams
    target_behavior_network_params: TensorDictParams
    classifier_network: GuidanceClassifier
    classifier_network_params: TensorDictParams
    target_classifier_network_params: TensorDictParams

    def __init__(
        self,
        behavior_network: DiffusionBehaviorModel,
        *,
        classifier: GuidanceClassifier | None = None,
        reduction: str | None = None,
    ) -> None:
        super().__init__()
        self.convert_to_functional(behavior_network, "behavior_network")
        classifier = behavior_network.classifier if classifier is None else classifier
        self.has_classifier = classifier is not None
        if classifier is not None:
            self.convert_to_functional(classifier, "classifier_network")
        self.reduction = check_reduction(reduction)

    @property
    def in_keys(self):
        keys = [self.tensor_keys.observation, self.tensor_keys.action]
        return keys + [self.tensor_keys.label] if self.has_classifier else keys

    @property
    def _out_keys(self):
        keys = ["loss_diffusion"]
        return keys + ["loss_classifier", "classifier_accuracy"] if self.has_classifier else keys

    def make_value_estimator(self, value_type: ValueEstimators | None = None, **hyperparams):
        """Refused: behaviour cloning reads no value estimate."""
        raise NotImplementedError(
            f"{type(self).__name__} clones the dataset's actions and reads no value estimate; "
            "set the value estimator on the critic loss (QuantileCriticLoss or UDACLoss), "
            "which supports TD0."
        )

    def diffusion_loss(self, tensordict: TensorDictBase) -> tuple[torch.Tensor, dict]:
        """Epsilon-prediction loss; the metadata carries the noisy batch for the classifier."""
        obs = get_key(tensordict, self.tensor_keys.observation)
        action = get_key(tensordict, self.tensor_keys.action)
        t, eps, noisy = self.behavior_network.noisy_actions(action)
        eps_hat = self.behavior_network.predict_noise(noisy, t, obs)
        loss = (eps_hat - eps).pow(2).mean(-1)
        return self._reduce(loss, tensordict), {
            "noisy_action": noisy,
            "step": t,
        }

    def classifier_loss(
        self, tensordict: TensorDictBase, noisy_action: torch.Tensor, step: torch.Tensor
    ) -> tuple[torch.Tensor, dict]:
        """Cross-entropy of the classifier's prediction of the label from the noisy action.

        The labels' range is checked on every CPU batch; on an accelerator, where the check
        would wait for the device, on the first batch only."""
        obs = get_key(tensordict, self.tensor_keys.observation)
        label = get_key(tensordict, self.tensor_keys.label).reshape(obs.shape[:-1]).long()
        num_classes = self.classifier_network.num_classes
        if label.numel() and (label.device.type == "cpu" or not self._labels_checked):
            low, high = (int(v) for v in torch.aminmax(label))
            if low < 0 or high >= num_classes:
                raise ValueError(
                    f"Guidance labels must lie in [0, {num_classes - 1}] for a {num_classes}-"
                    f"class classifier; got values in [{low}, {high}]."
                )
            self._labels_checked = True
        logits = self.classifier_network(noisy_action.detach(), step, obs)
        loss = F.cross_entropy(logits.flatten(0, -2), label.flatten(), reduction="none")
        loss = loss.view(label.shape)
        accuracy = (logits.argmax(-1) == label).float().mean()
        return self._reduce(loss, tensordict), {"classifier_accuracy": accuracy.detach()}

    @dispatch
    def forward(self, tensordict: TensorDictBase) -> TensorDictBase:
        loss, noisy = self.diffusion_loss(tensordict)
        out = {"loss_diffusion": loss}
        if self.has_classifier and tensordict.get(self.tensor_keys.label, None) is not None:
            loss_clf, metadata = self.classifier_loss(
                tensordict, noisy["noisy_action"], noisy["step"]
            )
            out.update(loss_classifier=loss_clf, **metadata)
        return TensorDict(out, batch_size=[])
