"""Conditional diffusion (DDPM) behaviour model over actions given states."""

from __future__ import annotations

from collections.abc import Sequence

import torch
from tensordict import TensorDictBase
from tensordict.nn import TensorDictModuleBase
from tensordict.utils import NestedKey
from torch import nn
from torchrl.envs.utils import ExplorationType, exploration_type

from torchrl_udac.modules.activations import Mish
from torchrl_udac.modules.classifier import GuidanceClassifier
from torchrl_udac.modules.embeddings import SinusoidalStepEmbedding
from torchrl_udac.modules.mlp import make_mlp
from torchrl_udac.modules.schedules import DiffusionSchedule, make_beta_schedule

__all__ = ["DiffusionBehaviorModel", "NoisePredictor", "sampling_is_deterministic"]

_SAMPLING_MODES = ("auto", "stochastic", "deterministic")


def sampling_is_deterministic(mode: str) -> bool:
    """Resolves a sampling mode: ``"auto"`` follows TorchRL's exploration type
    (``DETERMINISTIC``, ``MODE`` and ``MEAN`` are deterministic; ``RANDOM`` or unset is stochastic).
    """
    if mode not in _SAMPLING_MODES:
        raise ValueError(f"sampling must be one of {_SAMPLING_MODES}, got {mode!r}.")
    if mode == "auto":
        return exploration_type() in (
            ExplorationType.DETERMINISTIC,
            ExplorationType.MODE,
            ExplorationType.MEAN,
        )
    return mode == "deterministic"


class NoisePredictor(nn.Module):
    """``eps(a_t, t, s)``: MLP over ``[noisy action, step embedding, state]`` (Diffusion-QL's).

    Examples:
        >>> net = NoisePredictor(3, 2, hidden_sizes=(16,))
        >>> net(torch.zeros(4, 2), torch.zeros(4, dtype=torch.long), torch.zeros(4, 3)).shape
        torch.Size([4, 2])
    """

    def __init__(
        self,
        observation_dim: int,
        action_dim: int,
        *,
        hidden_sizes: Sequence[int] = (256, 256, 256),
        step_embedding_dim: int = 16,
        activation: type[nn.Module] = Mish,
    ) -> None:
        super().__init__()
        self.step_embedding = SinusoidalStepEmbedding(step_embedding_dim)
        self.net = make_mlp(
            action_dim + step_embedding_dim + observation_dim, action_dim, hidden_sizes, activation
        )

    def forward(
        self, noisy_action: torch.Tensor, step: torch.Tensor, observation: torch.Tensor
    ) -> torch.Tensor:
        return self.net(torch.cat([noisy_action, self.step_embedding(step), observation], dim=-1))


class DiffusionBehaviorModel(TensorDictModuleBase):
    """A conditional DDPM ``d(a | s)`` of the behaviour policy, with optional classifier guidance.

    Training (see :class:`~torchrl_udac.objectives.GuidedDiffusionBCLoss`): draw a step
    ``t ~ U{0..N-1}`` and noise ``eps``, form ``a_t = sqrt(abar_t) a + sqrt(1 - abar_t) eps``
    (:meth:`noisy_actions`) and regress :meth:`predict_noise` on ``eps``.

    The chain runs on actions mapped affinely from ``[action_low, action_high]`` to ``[-1, 1]``
    (:meth:`to_unit`), so that the unit-variance noise has the actions' scale whatever the bounds;
    samples are mapped back. Sampling (:meth:`sample`) runs the reverse chain from
    ``a_N ~ N(0, I)``: predict the clean action, clip it to the bounds, take the posterior mean, shift it by
    ``w sigma_t^2 grad_a log c(y* | a_t, s, t)`` when a classifier and a guidance scale ``w > 0`` are
    set, add posterior noise except at the last step, and clip the result. Deterministic sampling
    starts from the prior's mode ``a_N = 0`` and adds no noise, so it is a fixed function of the
    state. As a ``TensorDictModule`` it reads ``observation`` and writes ``action``; ``sampling``
    chooses stochastic, deterministic, or ``"auto"`` (TorchRL's exploration type decides).

    Args:
        observation_dim (int): size of the observation.
        action_dim (int): size of the action.

    Keyword Args:
        action_low, action_high (float or Tensor): action bounds. Default to -1 and 1.
        num_steps (int): diffusion steps ``N``. Defaults to 5.
        schedule (str): ``"vp"`` (default), ``"linear"`` or ``"cosine"``.
        noise_predictor (nn.Module, optional): ``eps(a_t, t, s)``; defaults to a
            :class:`NoisePredictor` with three hidden layers of 256 and Mish.
        classifier (GuidanceClassifier, optional): the guidance classifier.
        guidance_scale (float): ``w``; 0 disables guidance. Defaults to 0.
        guidance_class (int): the wanted class ``y*``. Defaults to 1.
        sampling (str): ``"auto"`` (default), ``"stochastic"`` or ``"deterministic"``: the mode of
            :meth:`forward`. :meth:`sample` takes the mode as an argument.
        in_keys, out_keys: Default to ``["observation"]`` and ``["action"]``.

    Examples:
        >>> from tensordict import TensorDict
        >>> model = DiffusionBehaviorModel(3, 2, noise_predictor=NoisePredictor(3, 2, hidden_sizes=(16,)))
        >>> td = TensorDict({"observation": torch.randn(4, 3)}, batch_size=[4])
        >>> action = model(td)["action"]
        >>> action.shape, bool(action.abs().max() <= 1)
        (torch.Size([4, 2]), True)
    """

    def __init__(
        self,
        observation_dim: int,
        action_dim: int,
        *,
        action_low: float | torch.Tensor = -1.0,
        action_high: float | torch.Tensor = 1.0,
        num_steps: int = 5,
        schedule: str = "vp",
        noise_predictor: nn.Module | None = None,
        classifier: GuidanceClassifier | None = None,
        guidance_scale: float = 0.0,
        guidance_class: int = 1,
        sampling: str = "auto",
        in_keys: Sequence[NestedKey] = ("observation",),
        out_keys: Sequence[NestedKey] = ("action",),
    ) -> None:
        super().__init__()
        sampling_is_deterministic(sampling)  # validates
        self.in_keys = list(in_keys)
        self.out_keys = list(out_keys)
        self.observation_dim = observation_dim
        self.action_dim = action_dim
        low = torch.as_tensor(action_low, dtype=torch.float32).expand(action_dim).clone()
        high = torch.as_tensor(action_high, dtype=torch.float32).expand(action_dim).clone()
        if not (low < high).all():
            raise ValueError(f"action_low must be below action_high, got {low} and {high}.")
        self.register_buffer("action_low", low)
        self.register_buffer("action_high", high)
        self.register_buffer("action_center", (high + low) / 2)
        self.register_buffer("action_scale", (high - low) / 2)
        self.schedule = DiffusionSchedule(make_beta_schedule(schedule, num_steps))
        self.noise_predictor = noise_predictor or NoisePredictor(observation_dim, action_dim)
        self.classifier = classifier
        if guidance_scale < 0:
            raise ValueError(f"guidance_scale must be >= 0, got {guidance_scale}.")
        if classifier is not None and not 0 <= guidance_class < classifier.num_classes:
            raise ValueError(
                f"guidance_class {guidance_class} is not a class of a {classifier.num_classes}-class "
                "classifier."
            )
        self.guidance_scale = float(guidance_scale)
        self.guidance_class = int(guidance_class)
        self.sampling = sampling

    @property
    def num_steps(self) -> int:
        return self.schedule.num_steps

    def noisy_actions(
        self, action: torch.Tensor, generator: torch.Generator | None = None
    ) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor]:
        """Training noise: returns ``(t, eps, a_t)`` with ``t ~ U{0..N-1}`` per sample.

        ``a_t`` lives in the normalised action space (:meth:`to_unit`), like the whole chain.
        """
        batch = action.shape[:-1]
        t = torch.randint(
            0, self.num_steps, batch, device=action.device, generator=generator, dtype=torch.long
        )
        eps = torch.randn(
            action.shape, device=action.device, dtype=action.dtype, generator=generator
        )
        return t, eps, self.schedule.q_sample(self.to_unit(action), t, eps)

    def predict_noise(
        self, noisy_action: torch.Tensor, step: torch.Tensor, observation: torch.Tensor
    ) -> torch.Tensor:
        return self.noise_predictor(noisy_action, step, observation)

    def to_unit(self, action: torch.Tensor) -> torch.Tensor:
        """Maps actions from ``[action_low, action_high]`` to ``[-1, 1]`` (exactly the identity for
        bounds of -1 and 1). The diffusion runs there, so that its unit-variance noise has the
        action's scale whatever the bounds (e.g. ``[-0.1, 0.1]``)."""
        return (action - self.action_center) / self.action_scale

    def from_unit(self, action: torch.Tensor) -> torch.Tensor:
        """Inverse of :meth:`to_unit`."""
        return action * self.action_scale + self.action_center

    @staticmethod
    def _clip(action: torch.Tensor) -> torch.Tensor:
        return action.clamp(-1.0, 1.0)

    def sample(
        self,
        observation: torch.Tensor,
        *,
        deterministic: bool = False,
        guidance_scale: float | None = None,
        generator: torch.Generator | None = None,
        grad: bool = False,
    ) -> torch.Tensor:
        """Draws actions ``[..., action_dim]`` for observations ``[..., observation_dim]``.

        Args:
            observation (Tensor): the states.

        Keyword Args:
            deterministic (bool): start from ``a_N = 0`` and add no noise. Defaults to ``False``.
            guidance_scale (float, optional): overrides the model's ``w`` for this call.
            generator (torch.Generator, optional): source of the noise.
            grad (bool): keep the autograd graph through the chain (for losses that train the
                model through its samples). Defaults to ``False``: sampling runs without gradient.
        """
        w = self.guidance_scale if guidance_scale is None else float(guidance_scale)
        guided = w > 0 and self.classifier is not None
        shape = (*observation.shape[:-1], self.action_dim)
        with torch.set_grad_enabled(grad and torch.is_grad_enabled()):
            if deterministic:
                a = observation.new_zeros(shape)
            else:
                a = torch.randn(
                    shape, device=observation.device, dtype=observation.dtype, generator=generator
                )
            for step in reversed(range(self.num_steps)):
                t = torch.full(shape[:-1], step, device=observation.device, dtype=torch.long)
                eps = self.predict_noise(a, t, observation)
                # the schedule's constants of this step, shared by the batch (no gather)
                a0 = self._clip(self.schedule.predict_start_from_noise(a, step, eps))
                mean, var = self.schedule.q_posterior(a0, a, step)
                # the posterior variance of the last step is exactly 0, so is its guidance shift
                if guided and step > 0:
                    grad_log_p = self.classifier.log_prob_grad(
                        a, t, observation, self.guidance_class
                    )
                    mean = mean + w * var * grad_log_p
                if step > 0 and not deterministic:
                    noise = torch.randn(shape, device=a.device, dtype=a.dtype, generator=generator)
                    a = mean + var.sqrt() * noise
                else:
                    a = mean
            return self.from_unit(self._clip(a))

    def forward(self, tensordict: TensorDictBase) -> TensorDictBase:
        action = self.sample(
            tensordict.get(self.in_keys[0]), deterministic=sampling_is_deterministic(self.sampling)
        )
        tensordict.set(self.out_keys[0], action)
        return tensordict
