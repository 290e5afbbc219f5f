"""The actor-saturation diagnostic: its numbers on a forced perturbation, and a tiny run end to end."""

from __future__ import annotations

import pytest
import torch

from tests.benchmark_scripts import imported_benchmark, tiny_checkpoint
from tests.test_cli import datasets_root  # noqa: F401  (the tiny dataset fixture)
from torchrl_udac.cli import load_trained
from torchrl_udac.trainers import make_udac


@pytest.fixture(scope="module")
def script():
    with imported_benchmark("actor_saturation") as module:
        yield module


def test_forced_perturbations_are_measured_exactly(script):
    torch.manual_seed(0)
    actor, _, _ = make_udac(3, 2, -torch.ones(2), torch.ones(2), lam=0.5, hidden=8, num_steps=2)
    last = [m for m in actor.perturbation.modules() if isinstance(m, torch.nn.Linear)][-1]
    observation = torch.randn(64, 3)
    with torch.no_grad():
        last.weight.zero_()
        last.bias.copy_(torch.tensor([20.0, -20.0]))  # tanh = +1 and -1 at every state
    use = script.perturbation_use(actor, observation)
    assert use["abs"].tolist() == [1.0, 1.0] and use["saturated"].tolist() == [1.0, 1.0]
    assert use["mean"].tolist() == [1.0, -1.0]
    beta = actor.sample_behavior(observation, deterministic=True)
    expected = (beta + torch.tensor([0.5, -0.5])).clamp(-1, 1).mean(0)  # lambda a_max = 0.5
    torch.testing.assert_close(use["action"], expected)
    torch.testing.assert_close(use["behavior"], beta.mean(0))
    with torch.no_grad():
        last.bias.copy_(torch.tensor([0.5493, 0.0]))  # tanh = 0.5 and 0
    use = script.perturbation_use(actor, observation, threshold=0.4)
    torch.testing.assert_close(use["mean"], torch.tensor([0.5, 0.0]), atol=1e-4, rtol=0)
    assert use["saturated"].tolist() == [1.0, 0.0] and "wants_lower" not in use

    class Objective:  # D(Z(s, a)) = -a_0 where s_0 > 0, +a_0 elsewhere; +a_1 everywhere
        def distorted_objective(self, observation, action):
            sign = torch.where(observation[:, 0] > 0, -1.0, 1.0)
            return sign * action[:, 0] + action[:, 1]

    use = script.perturbation_use(actor, observation, objective=Objective())
    share = (observation[:, 0] > 0).float().mean()
    torch.testing.assert_close(use["wants_lower"], torch.stack([share, torch.tensor(0.0)]))
    with pytest.raises(ValueError, match="threshold"):
        script.perturbation_use(actor, observation, threshold=1.0)


def test_first_step_above_reads_the_log(script, tmp_path):
    log = tmp_path / "perturbation_size.csv"
    log.write_text("10,0.001\n20,0.019\n30,0.0201\n40,0.03\n")
    assert script.first_step_above(log, 0.02) == 30
    assert script.first_step_above(log, 0.05) is None


def test_reads_a_trained_checkpoint(script, datasets_root, tmp_path, capsys):  # noqa: F811
    run = tmp_path / "run"
    checkpoint = tiny_checkpoint(datasets_root, run, "--lam", "0.5")
    capsys.readouterr()
    assert script.main([checkpoint, "--states", "5", "--datasets-root", datasets_root]) == 0
    rows = [r for r in capsys.readouterr().out.splitlines() if r.startswith(f"| {run} |")]
    assert len(rows) == 1 and rows[0].split(" | ")[1] == "0.5"
    assert len(rows[0].split(" | ")) == 9  # every column, "wants lower" included
    last = rows[0].split(" | ")[-1].rstrip(" |")
    assert last == "never" or last.isdigit()  # the run's perturbation log was read
    actor, loss, payload = load_trained(checkpoint)
    assert payload["step"] == 4 and actor.lam == 0.5
    for name, value in loss.state_dict().items():
        assert torch.equal(value, payload["loss"][name]), name
    baseline = tiny_checkpoint(datasets_root, tmp_path / "td3bc", "--method", "td3bc")
    with pytest.raises(SystemExit, match="td3bc checkpoint"):
        script.main([baseline, "--datasets-root", datasets_root])
    with pytest.raises(ValueError, match="applies to UDAC"):
        load_trained(baseline, guidance_scale=2.0)
