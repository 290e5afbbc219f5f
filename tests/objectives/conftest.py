"""Tiny UDAC networks and transition batches shared by the loss tests."""

from __future__ import annotations

from dataclasses import dataclass

import pytest
import torch
from tensordict import TensorDict
from tensordict.nn import TensorDictModule

from torchrl_udac.modules import (
    DiffusionBehaviorModel,
    GuidanceClassifier,
    NoisePredictor,
    PerturbationActor,
    make_quantile_critic,
)
from torchrl_udac.modules.mlp import make_mlp

OBS_DIM = 3
ACT_DIM = 2
NUM_CLASSES = 2

# The keys of a transition, by the names of the losses' ``_AcceptedKeys`` fields.
DEFAULT_KEYS = {
    "observation": "observation",
    "action": "action",
    "reward": "reward",
    "done": "done",
    "terminated": "terminated",
    "tau": "tau",
    "quantiles": "quantiles",
    "label": "guidance_label",
}


def next_key(key):
    """``("next", key)`` for a flat or nested key."""
    return ("next", *key) if isinstance(key, tuple) else ("next", key)


@dataclass
class Networks:
    """The four learned parts of UDAC, built small."""

    critic: TensorDictModule
    behavior: DiffusionBehaviorModel
    actor: PerturbationActor
    classifier: GuidanceClassifier | None

    def groups(self) -> dict[str, list[torch.nn.Parameter]]:
        """Parameters by network: the unit in which gradient routing is checked."""
        groups = {
            "critic": list(self.critic.parameters()),
            "noise_predictor": list(self.behavior.noise_predictor.parameters()),
            "perturbation": list(self.actor.perturbation.parameters()),
        }
        if self.classifier is not None:
            groups["classifier"] = list(self.classifier.parameters())
        return groups


def build_networks(
    *,
    seed: int = 0,
    hidden: int = 16,
    classifier: bool = True,
    guidance_scale: float = 0.0,
    num_steps: int = 3,
    keys: dict | None = None,
) -> Networks:
    """Critic, behaviour model (with a guidance classifier), perturbation actor; ``keys`` renames."""
    keys = {**DEFAULT_KEYS, **(keys or {})}
    torch.manual_seed(seed)
    critic = make_quantile_critic(
        OBS_DIM,
        ACT_DIM,
        feature_sizes=(hidden,),
        head_sizes=(hidden,),
        num_cosines=8,
        in_keys=(keys["observation"], keys["action"], keys["tau"]),
        out_keys=(keys["quantiles"],),
    )
    clf = (
        GuidanceClassifier(OBS_DIM, ACT_DIM, num_classes=NUM_CLASSES, hidden_sizes=(hidden,))
        if classifier
        else None
    )
    behavior = DiffusionBehaviorModel(
        OBS_DIM,
        ACT_DIM,
        num_steps=num_steps,
        noise_predictor=NoisePredictor(OBS_DIM, ACT_DIM, hidden_sizes=(hidden,)),
        classifier=clf,
        guidance_scale=guidance_scale,
        in_keys=(keys["observation"],),
        out_keys=(keys["action"],),
    )
    actor = PerturbationActor(
        behavior,
        lam=0.5,
        perturbation=make_mlp(OBS_DIM + ACT_DIM, ACT_DIM, (hidden,)),
        in_keys=(keys["observation"],),
        out_keys=(keys["action"], "behavior_action"),
    )
    return Networks(critic=critic, behavior=behavior, actor=actor, classifier=clf)


def build_batch(
    batch: int = 8,
    *,
    seed: int = 1,
    keys: dict | None = None,
    terminated: torch.Tensor | None = None,
) -> TensorDict:
    """Random transitions in the shared key layout (with the risk flags and an episode index)."""
    keys = {**DEFAULT_KEYS, **(keys or {})}
    gen = torch.Generator().manual_seed(seed)
    if terminated is None:
        terminated = torch.rand(batch, 1, generator=gen) < 0.25
    truncated = (torch.rand(batch, 1, generator=gen) < 0.25) & ~terminated
    data = TensorDict(
        {
            keys["observation"]: torch.randn(batch, OBS_DIM, generator=gen),
            keys["action"]: torch.rand(batch, ACT_DIM, generator=gen) * 2 - 1,
            next_key(keys["observation"]): torch.randn(batch, OBS_DIM, generator=gen),
            next_key(keys["reward"]): torch.randn(batch, 1, generator=gen),
            next_key(keys["done"]): terminated | truncated,
            next_key(keys["terminated"]): terminated.clone(),
            ("next", "truncated"): truncated,
            ("next", "risky"): torch.rand(batch, 1, generator=gen) < 0.5,
            ("next", "penalty"): torch.rand(batch, 1, generator=gen) < 0.1,
            "episode": torch.arange(batch, dtype=torch.int64) // 4,
            keys["label"]: torch.randint(0, NUM_CLASSES, (batch,), generator=gen),
        },
        batch_size=[batch],
    )
    return data


@pytest.fixture(scope="session")
def make_networks():
    """Factory of tiny UDAC networks (see :func:`build_networks`)."""
    return build_networks


@pytest.fixture(scope="session")
def make_batch():
    """Factory of random transition batches (see :func:`build_batch`)."""
    return build_batch
