"""The diffusion behaviour model reproduces a state-conditioned bimodal distribution, and guidance
moves its samples to the mode the classifier prefers."""

from __future__ import annotations

import pytest
import torch
from tensordict import TensorDict
from torchrl.envs.utils import ExplorationType, set_exploration_type

from torchrl_udac.modules import (
    DiffusionBehaviorModel,
    GuidanceClassifier,
    NoisePredictor,
    PerturbationActor,
)
from torchrl_udac.objectives import GuidedDiffusionBCLoss

MODE = 0.6
# P(action = +MODE | state): 0.7 for state +1, 0.2 for state -1
P_POSITIVE = {1.0: 0.7, -1.0: 0.2}


def bimodal_batch(n: int) -> TensorDict:
    state = torch.where(torch.rand(n, 1) < 0.5, 1.0, -1.0)
    p = torch.where(state > 0, P_POSITIVE[1.0], P_POSITIVE[-1.0])
    positive = torch.rand(n, 1) < p
    action = torch.where(positive, MODE, -MODE) + 0.05 * torch.randn(n, 1)
    return TensorDict(
        {"observation": state, "action": action, "guidance_label": positive.squeeze(-1).long()},
        batch_size=[n],
    )


@pytest.fixture(scope="module")
def trained_model():
    torch.manual_seed(0)
    classifier = GuidanceClassifier(1, 1, hidden_sizes=(64, 64), activation=torch.nn.ReLU)
    model = DiffusionBehaviorModel(
        1,
        1,
        # A few-step DDPM approximates each reverse kernel by a Gaussian, which at N = 5 biases
        # the mode proportions towards the majority mode; 20 steps test the model itself.
        num_steps=20,
        noise_predictor=NoisePredictor(1, 1, hidden_sizes=(64, 64, 64), activation=torch.nn.ReLU),
        classifier=classifier,
    )
    loss_fn = GuidedDiffusionBCLoss(model)
    opt = torch.optim.Adam(loss_fn.parameters(), lr=2e-3)
    for _ in range(1500):
        out = loss_fn(bimodal_batch(256))
        opt.zero_grad()
        (out["loss_diffusion"] + out["loss_classifier"]).backward()
        opt.step()
    return model


@pytest.mark.parametrize("state", [1.0, -1.0])
def test_bimodal_modes_and_proportions(trained_model, state):
    torch.manual_seed(1)
    samples = trained_model.sample(torch.full((4000, 1), state)).squeeze(-1)
    near_pos = ((samples - MODE).abs() < 0.2).float().mean().item()
    near_neg = ((samples + MODE).abs() < 0.2).float().mean().item()
    assert near_pos + near_neg > 0.85  # almost all mass on the two modes
    assert near_pos / (near_pos + near_neg) == pytest.approx(P_POSITIVE[state], abs=0.08)
    assert samples.abs().max() <= 1.0  # clipped to the action bounds


def test_guidance_moves_samples_to_the_preferred_mode(trained_model):
    torch.manual_seed(2)
    obs = torch.full((4000, 1), -1.0)  # state where the wanted mode is the rare one (20 %)
    unguided = trained_model.sample(obs, guidance_scale=0.0).squeeze(-1)
    guided = trained_model.sample(obs, guidance_scale=5.0).squeeze(-1)
    share_unguided = (unguided > 0).float().mean().item()
    share_guided = (guided > 0).float().mean().item()
    assert share_unguided < 0.35
    assert share_guided > 0.8
    # the guided samples still lie on the data's mode, not between the modes
    assert ((guided[guided > 0] - MODE).abs() < 0.25).float().mean() > 0.9


def test_deterministic_and_stochastic_sampling(trained_model):
    obs = torch.full((16, 1), 1.0)
    a = trained_model.sample(obs, deterministic=True)
    b = trained_model.sample(obs, deterministic=True)
    assert torch.equal(a, b)
    c = trained_model.sample(obs)
    d = trained_model.sample(obs)
    assert not torch.equal(c, d)


def test_sampling_modes_follow_exploration_type(trained_model):
    """'auto' follows TorchRL's exploration type; explicit modes ignore it (losses run under
    DETERMINISTIC but must still sample)."""
    td = TensorDict({"observation": torch.full((32, 1), 1.0)}, batch_size=[32])
    with set_exploration_type(ExplorationType.DETERMINISTIC):
        first = trained_model(td.clone())["action"]
        second = trained_model(td.clone())["action"]
        assert torch.equal(first, second)
        stochastic = PerturbationActor(trained_model, lam=0.0, sampling="stochastic")
        x = stochastic(td.clone())["action"]
        y = stochastic(td.clone())["action"]
        assert not torch.equal(x, y)
    with set_exploration_type(ExplorationType.RANDOM):
        x = trained_model(td.clone())["action"]
        y = trained_model(td.clone())["action"]
        assert not torch.equal(x, y)


def test_bad_arguments():
    with pytest.raises(ValueError, match="action_low"):
        DiffusionBehaviorModel(1, 1, action_low=1.0, action_high=-1.0)
    with pytest.raises(ValueError, match="guidance_scale"):
        DiffusionBehaviorModel(1, 1, guidance_scale=-1.0)
    with pytest.raises(ValueError, match="sampling"):
        DiffusionBehaviorModel(1, 1, sampling="greedy")
    with pytest.raises(ValueError, match="guidance_class"):
        DiffusionBehaviorModel(1, 1, classifier=GuidanceClassifier(1, 1), guidance_class=2)
    with pytest.raises(ValueError, match="lam"):
        PerturbationActor(DiffusionBehaviorModel(1, 1), lam=1.5)


def reference_guided_sample(model, observation, w, generator):
    """The reverse chain written out plainly, with a guidance gradient at every step."""
    sched = model.schedule
    shape = (*observation.shape[:-1], model.action_dim)
    a = torch.randn(shape, generator=generator)
    for step in reversed(range(model.num_steps)):
        t = torch.full(shape[:-1], step, dtype=torch.long)
        with torch.no_grad():
            eps = model.predict_noise(a, t, observation)
            a0 = sched.predict_start_from_noise(a, t, eps).clamp(-1.0, 1.0)
            mean, var = sched.q_posterior(a0, a, t)
        grad = model.classifier.log_prob_grad(a, t, observation, model.guidance_class)
        mean = mean + w * var * grad
        if step > 0:
            a = mean + var.sqrt() * torch.randn(shape, generator=generator)
        else:
            a = mean
    return model.from_unit(a.clamp(-1.0, 1.0))


def test_guided_sampler_equals_the_plain_chain():
    torch.manual_seed(3)
    model = DiffusionBehaviorModel(
        3,
        2,
        num_steps=4,
        noise_predictor=NoisePredictor(3, 2, hidden_sizes=(16,)),
        classifier=GuidanceClassifier(3, 2, hidden_sizes=(16,)),
        guidance_scale=2.0,
    )
    obs = torch.randn(64, 3)
    fast = model.sample(obs, generator=torch.Generator().manual_seed(7))
    plain = reference_guided_sample(model, obs, 2.0, torch.Generator().manual_seed(7))
    assert torch.equal(fast, plain)


def test_chain_runs_in_normalised_actions():
    """A model with bounds [lo, hi] samples exactly the affine image of the same model on [-1, 1],
    and its training noise is added to the normalised action."""
    torch.manual_seed(4)
    low, high = torch.tensor([-0.1, 2.0]), torch.tensor([0.1, 6.0])
    unit = DiffusionBehaviorModel(
        3, 2, num_steps=3, noise_predictor=NoisePredictor(3, 2, hidden_sizes=(16,))
    )
    scaled = DiffusionBehaviorModel(
        3, 2, action_low=low, action_high=high, num_steps=3, noise_predictor=unit.noise_predictor
    )
    obs = torch.randn(32, 3)
    a = unit.sample(obs, generator=torch.Generator().manual_seed(0))
    b = scaled.sample(obs, generator=torch.Generator().manual_seed(0))
    torch.testing.assert_close(b, low + (a + 1) * (high - low) / 2)
    assert (b >= low).all() and (b <= high).all()
    torch.testing.assert_close(
        scaled.to_unit(torch.stack([low, high])), torch.tensor([[-1.0, -1.0], [1.0, 1.0]])
    )
    torch.testing.assert_close(scaled.from_unit(scaled.to_unit(b)), b)
    t, eps, noisy = scaled.noisy_actions(high.expand(5, 2))
    abar = scaled.schedule.alphas_cumprod[t].unsqueeze(-1)
    torch.testing.assert_close(noisy, abar.sqrt() * 1.0 + (1 - abar).sqrt() * eps)
