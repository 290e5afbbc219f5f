import pytest
import torch

from torchrl_udac.modules import GuidanceClassifier, NoisePredictor


def test_log_prob_grad_matches_finite_differences():
    torch.manual_seed(0)
    clf = GuidanceClassifier(3, 2, num_classes=3, hidden_sizes=(16, 16)).double()
    a = torch.randn(4, 2, dtype=torch.float64)
    step = torch.tensor([0, 1, 2, 4])
    obs = torch.randn(4, 3, dtype=torch.float64)
    grad = clf.log_prob_grad(a, step, obs, target_class=2)

    def log_p(actions):
        with torch.no_grad():
            return clf(actions, step, obs).log_softmax(-1)[..., 2]

    eps = 1e-6
    numeric = torch.zeros_like(a)
    for j in range(a.shape[-1]):
        shift = torch.zeros_like(a)
        shift[:, j] = eps
        numeric[:, j] = (log_p(a + shift) - log_p(a - shift)) / (2 * eps)
    torch.testing.assert_close(grad, numeric, rtol=1e-6, atol=1e-8)
    assert all(p.grad is None for p in clf.parameters())


def test_classifier_and_noise_predictor_take_the_same_arguments():
    # (noisy action, diffusion step, observation), so one call site feeds either network
    a, step, obs = torch.zeros(5, 2), torch.zeros(5, dtype=torch.long), torch.zeros(5, 3)
    assert GuidanceClassifier(3, 2, num_classes=4, hidden_sizes=(8,))(a, step, obs).shape == (5, 4)
    assert NoisePredictor(3, 2, hidden_sizes=(8,))(a, step, obs).shape == (5, 2)
    with pytest.raises(RuntimeError):
        GuidanceClassifier(3, 2, hidden_sizes=(8,))(a, obs, step)
