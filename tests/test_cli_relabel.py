"""``udac train --reward-preset``: the training data is relabelled once, seeded by the dataset
seed, with the rule the evaluation environment applies; and :func:`relabel_buffer` itself."""

from __future__ import annotations

import json

import pytest
import torch

import torchrl_udac.trainers as trainers
from tests.test_cli import TINY
from tests.tiny_mujoco import CHEETAH_DATASET, CHEETAH_ID, write_cheetah_dataset
from torchrl_udac.cli import main
from torchrl_udac.data import STEPS_KEY, load_minari_buffer, n_step_transitions_, top_return_label
from torchrl_udac.data.relabel_buffer import relabel_buffer
from torchrl_udac.envs import relabel_rewards, reward_level


@pytest.fixture(scope="module")
def cheetah_root(tmp_path_factory):
    root = tmp_path_factory.mktemp("cheetah")
    write_cheetah_dataset(root)
    return str(root)


def _raw(root):
    return load_minari_buffer(CHEETAH_DATASET, root=root, batch_size=8)


def test_relabel_buffer_relabels_then_labels_scales_and_normalises(cheetah_root):
    expected = relabel_rewards(_raw(cheetah_root).data, CHEETAH_ID, "paper", seed=3)
    assert 0 < int(expected["next", "penalty"].sum()) < len(expected)  # the data is risky
    rb = relabel_buffer(
        _raw(cheetah_root),
        CHEETAH_ID,
        "paper",
        seed=3,
        label_fn=top_return_label,
        reward_scale=0.5,
        normalize_observations=True,
    )
    data = rb.data
    torch.testing.assert_close(data["next", "reward"], 0.5 * expected["next", "reward"])
    assert torch.equal(data["next", "penalty"], expected["next", "penalty"])
    # labels come from the relabelled (penalised) returns, not the original ones
    assert torch.equal(data["guidance_label"], top_return_label(expected))
    assert rb.observation_stats is not None and abs(float(data["observation"].mean())) < 0.1
    assert rb.metadata["relabel_seed"] == 3 and rb.metadata["reward_preset"] == "paper"
    assert rb.sample()["next", "penalty"].shape == (8, 1)


def test_relabel_buffer_reads_the_level_from_the_dataset_id_unless_given(cheetah_root):
    default = relabel_buffer(_raw(cheetah_root), CHEETAH_ID, "paper", seed=3)
    assert default.metadata["reward_level"] == reward_level(CHEETAH_DATASET) == "medium"
    expert = relabel_buffer(_raw(cheetah_root), CHEETAH_ID, "paper", seed=3, level="expert")
    assert expert.metadata["reward_level"] == "expert"
    fast = relabel_rewards(_raw(cheetah_root).data, CHEETAH_ID, "paper", seed=3, level="expert")
    assert torch.equal(expert.data["next", "risky"], fast["next", "risky"])
    assert int(fast["next", "risky"].sum()) < int(default.data["next", "risky"].sum())


def test_relabel_buffer_refuses_prepared_data(cheetah_root):
    scaled = load_minari_buffer(CHEETAH_DATASET, root=cheetah_root, reward_scale=2.0)
    with pytest.raises(ValueError, match="raw dataset"):
        relabel_buffer(scaled, CHEETAH_ID, "paper", seed=0)
    with pytest.raises(TypeError, match="DatasetReplayBuffer"):
        relabel_buffer(scaled.data, CHEETAH_ID, "paper", seed=0)
    multi_step = load_minari_buffer(CHEETAH_DATASET, root=cheetah_root, n_steps=2)
    with pytest.raises(ValueError, match="raw dataset"):
        relabel_buffer(multi_step, CHEETAH_ID, "paper", seed=0)


def test_relabel_buffer_sums_the_relabelled_rewards_over_n_steps(cheetah_root):
    relabelled = relabel_rewards(_raw(cheetah_root).data, CHEETAH_ID, "paper", seed=3)
    expected = n_step_transitions_(relabelled, 3, 0.9)
    rb = relabel_buffer(_raw(cheetah_root), CHEETAH_ID, "paper", seed=3, n_steps=3, gamma=0.9)
    torch.testing.assert_close(rb.data["next", "reward"], expected["next", "reward"])
    assert torch.equal(rb.data[STEPS_KEY], expected[STEPS_KEY])


def test_train_relabels_the_training_data_with_the_dataset_seed(
    cheetah_root, tmp_path, monkeypatch, capsys
):
    seen = []

    class Recording(trainers.OfflineTrainer):
        def __init__(self, loss, replay_buffer, **kwargs):
            seen.append(replay_buffer)
            super().__init__(loss, replay_buffer, **kwargs)

    monkeypatch.setattr(trainers, "OfflineTrainer", Recording)
    tiny = [a for a in TINY if a not in ("--dataset-budget", "50")]
    argv = [
        "train", *tiny, "--dataset-id", CHEETAH_DATASET, "--env-id", CHEETAH_ID,
        "--datasets-root", cheetah_root, "--reward-preset", "paper", "--dataset-seed", "7",
        "--eval-episodes", "1", "--eval-num-envs", "1", "--eval-interval", "0", "--no-plots",
    ]  # fmt: skip
    assert main([*argv, "--output-dir", str(tmp_path / "a")]) == 0
    assert "penalties drawn" in capsys.readouterr().out
    expected = relabel_rewards(_raw(cheetah_root).data, CHEETAH_ID, "paper", seed=7)
    trained = seen[-1].data
    assert torch.equal(trained["next", "reward"], expected["next", "reward"])
    assert torch.equal(trained["next", "penalty"], expected["next", "penalty"])
    assert not torch.equal(trained["next", "reward"], trained["next", "reward_original"])
    results = json.loads((tmp_path / "a" / "results.json").read_text())
    assert results["config"]["reward_preset"] == "paper"
    assert "penalties" in results["metrics"]  # the evaluation environment applies the rule too

    # another dataset seed draws other penalties; no preset leaves the rewards alone
    main([*argv, "--dataset-seed", "8", "--output-dir", str(tmp_path / "b")])
    assert not torch.equal(seen[-1].data["next", "penalty"], trained["next", "penalty"])
    plain = [a for a in argv if a not in ("--reward-preset", "paper")]
    main([*plain, "--output-dir", str(tmp_path / "c")])
    keys = seen[-1].data.keys(True)
    assert ("next", "penalty") not in keys and ("next", "reward_original") not in keys


@pytest.mark.skipif(not torch.cuda.is_available(), reason="needs a CUDA device")
def test_relabel_buffer_on_a_gpu_buffer_gives_the_cpu_result(cheetah_root):
    # label functions, statistics and multi-step sums run on the CPU, as load_minari_buffer does
    options = dict(
        seed=3, label_fn=top_return_label, normalize_observations=True, n_steps=3, gamma=0.9
    )
    on_cpu = relabel_buffer(_raw(cheetah_root), CHEETAH_ID, "paper", **options)
    gpu_raw = load_minari_buffer(CHEETAH_DATASET, root=cheetah_root, batch_size=8, device="cuda")
    on_gpu = relabel_buffer(gpu_raw, CHEETAH_ID, "paper", **options)
    assert on_gpu.data.device.type == "cuda" and on_gpu.sample().device.type == "cuda"
    assert (on_gpu.data.cpu() == on_cpu.data).all()
    torch.testing.assert_close(on_gpu.observation_stats["loc"], on_cpu.observation_stats["loc"])
