"""The networks of the online SAC behaviour policies (a tanh-Gaussian actor, Q critics,
quantile critics) and the actor's checkpoints (see :mod:`torchrl_udac.data.sac`)."""

from __future__ import annotations

import os
import pickle
from collections.abc import Sequence
from pathlib import Path
from typing import Any

import torch
from tensordict.nn import TensorDictModule
from torch import nn
from torchrl.envs import ExplorationType
from torchrl.modules import MLP, NormalParamExtractor, ProbabilisticActor, TanhNormal, ValueOperator

from torchrl_udac._atomic import atomic_torch_save
from torchrl_udac.modules.critic import make_quantile_critic

__all__ = [
    "load_sac_actor",
    "make_dsac_critic",
    "make_sac_actor",
    "make_sac_critic",
    "save_sac_checkpoint",
]


def make_sac_actor(
    obs_dim: int,
    action_low: torch.Tensor,
    action_high: torch.Tensor,
    hidden_sizes: Sequence[int] = (256, 256),
    device: str | torch.device = "cpu",
) -> ProbabilisticActor:
    """Tanh-Gaussian actor ``observation -> action`` within ``[action_low, action_high]``.

    Examples:
        >>> from tensordict import TensorDict
        >>> actor = make_sac_actor(4, -0.1 * torch.ones(2), 0.1 * torch.ones(2), (8,))
        >>> out = actor(TensorDict({"observation": torch.zeros(3, 4)}, [3]))
        >>> out["action"].shape, bool(out["action"].abs().max() <= 0.1)
        (torch.Size([3, 2]), True)
    """
    low = torch.as_tensor(action_low, dtype=torch.float32, device=device)
    high = torch.as_tensor(action_high, dtype=torch.float32, device=device)
    act_dim = low.numel()
    net = nn.Sequential(
        MLP(
            in_features=obs_dim,
            out_features=2 * act_dim,
            num_cells=list(hidden_sizes),
            activation_class=nn.ReLU,
            device=device,
        ),
        NormalParamExtractor(),
    )
    module = TensorDictModule(net, in_keys=["observation"], out_keys=["loc", "scale"])
    return ProbabilisticActor(
        module,
        in_keys=["loc", "scale"],
        distribution_class=TanhNormal,
        distribution_kwargs={"low": low, "high": high},
        return_log_prob=True,
        default_interaction_type=ExplorationType.RANDOM,
    )


def make_sac_critic(
    obs_dim: int,
    act_dim: int,
    hidden_sizes: Sequence[int] = (256, 256),
    device: str | torch.device = "cpu",
) -> ValueOperator:
    """Q network ``(observation, action) -> state_action_value``."""
    net = MLP(
        in_features=obs_dim + act_dim,
        out_features=1,
        num_cells=list(hidden_sizes),
        activation_class=nn.ReLU,
        device=device,
    )
    return ValueOperator(net, in_keys=["observation", "action"])


def make_dsac_critic(
    obs_dim: int,
    act_dim: int,
    hidden_sizes: Sequence[int] = (256, 256),
    device: str | torch.device = "cpu",
) -> TensorDictModule:
    """Twin implicit quantile critics ``(observation, action, tau) -> quantiles [..., 2, n]``.

    The layout of DSAC's quantile network: ``hidden_sizes[:-1]`` ReLU layers embed ``(s, a)``,
    IQN's cosine embedding of ``tau`` is merged into it by an elementwise product, and one ReLU
    layer of ``hidden_sizes[-1]`` maps the result to a quantile value, with a LayerNorm before
    every activation (:class:`~torchrl_udac.modules.QuantileCritic`, whose ``tau`` embedding
    uses the same ReLU where DSAC's uses a sigmoid).

    Examples:
        >>> from tensordict import TensorDict
        >>> critic = make_dsac_critic(4, 2, (16, 16))
        >>> td = TensorDict(
        ...     {"observation": torch.zeros(3, 4), "action": torch.zeros(3, 2), "tau": torch.rand(3, 5)},
        ...     batch_size=[3],
        ... )
        >>> critic(td)["quantiles"].shape
        torch.Size([3, 2, 5])
    """
    sizes = [int(h) for h in hidden_sizes]
    if len(sizes) < 2:
        raise ValueError(
            f"The quantile critic needs two or more hidden sizes (embedding, head), got {sizes}."
        )
    return make_quantile_critic(
        obs_dim,
        act_dim,
        num_critics=2,
        feature_sizes=sizes[:-1],
        head_sizes=sizes[-1:],
        activation=nn.ReLU,
        layer_norm=True,
    ).to(device)


def save_sac_checkpoint(
    path: str | os.PathLike,
    actor: ProbabilisticActor,
    *,
    obs_dim: int,
    action_low: torch.Tensor,
    action_high: torch.Tensor,
    hidden_sizes: Sequence[int],
    extra: dict[str, Any] | None = None,
) -> Path:
    """Save the actor (weights and architecture) atomically; reload with :func:`load_sac_actor`."""
    payload = {
        "format": "torchrl_udac.sac_actor/1",
        "actor_state_dict": {k: v.detach().cpu() for k, v in actor.state_dict().items()},
        "obs_dim": int(obs_dim),
        "action_low": torch.as_tensor(action_low).detach().cpu().float(),
        "action_high": torch.as_tensor(action_high).detach().cpu().float(),
        "hidden_sizes": [int(h) for h in hidden_sizes],
        "extra": dict(extra or {}),
    }
    return atomic_torch_save(payload, path)


def load_sac_actor(path: str | os.PathLike, *, device: str | torch.device = "cpu"):
    """Rebuild the actor saved by :func:`save_sac_checkpoint`.

    The returned actor samples actions by default; run it under
    ``set_exploration_type(ExplorationType.DETERMINISTIC)`` for its deterministic action.
    """
    try:  # tensors and plain values only: nothing in the file is run
        payload = torch.load(Path(path), map_location="cpu", weights_only=True)
    except pickle.UnpicklingError as err:
        raise ValueError(
            f"{path} holds more than tensors and plain values ({err}); it was not written by "
            "save_sac_checkpoint."
        ) from err
    if not isinstance(payload, dict) or payload.get("format") != "torchrl_udac.sac_actor/1":
        raise ValueError(f"{path} is not a SAC actor checkpoint written by save_sac_checkpoint.")
    actor = make_sac_actor(
        payload["obs_dim"],
        payload["action_low"],
        payload["action_high"],
        payload["hidden_sizes"],
        device=device,
    )
    actor.load_state_dict(payload["actor_state_dict"])
    return actor
