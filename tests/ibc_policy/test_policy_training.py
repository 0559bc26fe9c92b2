"""Training: the loss falls, resume is exact, the run folder rules hold."""

import json
from dataclasses import replace

import pytest
import torch
from policy_cases import image_config, image_data, state_config, state_data

from ibc_policy import RunExistsError, TrainConfig, load_policy, load_run_policy, train

FAST = {"batch_size": 32, "counter_examples": 32, "log_every": 10, "checkpoint_every": 10,
        "device": "cpu"}


def _metrics(out):
    return [json.loads(line) for line in (out / "metrics.jsonl").read_text().splitlines()]


def _losses(out):
    return [m["train/loss"] for m in _metrics(out) if "train/loss" in m]


@pytest.mark.parametrize("kind", ["ibc", "mse"])
def test_the_loss_falls_on_tiny_data(tmp_path, kind):
    train(state_config(kind=kind), TrainConfig(steps=200, **FAST), state_data(), tmp_path / "r")
    losses = _losses(tmp_path / "r")
    assert sum(losses[-3:]) / 3 < 0.5 * sum(losses[:2]) / 2


def test_an_image_policy_trains_and_its_loss_falls(tmp_path):
    train(image_config(), TrainConfig(steps=100, **FAST), image_data(), tmp_path / "r")
    losses = _losses(tmp_path / "r")
    assert sum(losses[-3:]) / 3 < 0.7 * losses[0]


def test_langevin_negatives_train_with_the_gradient_penalty(tmp_path):
    from ibc_policy import SamplerConfig
    config = TrainConfig(steps=20, langevin_negatives=True, **FAST)
    train(state_config(), config, state_data(), tmp_path / "r",
          sampler=SamplerConfig(method="langevin", langevin_steps=5))
    lines = [m for m in _metrics(tmp_path / "r") if "train/gradient_penalty" in m]
    assert len(lines) == 2 and all(m["train/gradient_penalty"] >= 0 for m in lines)


def test_resume_equals_an_uninterrupted_run(tmp_path):
    data = state_data()
    whole = train(state_config(), TrainConfig(steps=40, **FAST), data, tmp_path / "whole")
    train(state_config(), TrainConfig(steps=20, **FAST), data, tmp_path / "split")
    resumed = train(state_config(), TrainConfig(steps=40, **FAST), data, tmp_path / "split",
                    resume=True)
    for (name, a), b in zip(whole.state_dict().items(), resumed.state_dict().values(),
                            strict=True):
        assert torch.equal(a, b), name
    assert [m["step"] for m in _metrics(tmp_path / "split")] == [10, 20, 30, 40]
    assert _losses(tmp_path / "split") == _losses(tmp_path / "whole")


def _same_weights(a, b):
    return all(torch.equal(x, y) for x, y in zip(a.state_dict().values(),
                                                 b.state_dict().values(), strict=True))


def test_a_moving_average_run_saves_and_resumes_the_average(tmp_path):
    data, config = state_data(), TrainConfig(steps=40, ema=0.9, **FAST)
    whole = train(state_config(), config, data, tmp_path / "whole")
    train(state_config(), replace(config, steps=20), data, tmp_path / "split")
    resumed = train(state_config(), config, data, tmp_path / "split", resume=True)
    assert _same_weights(whole, resumed)
    assert _same_weights(whole, load_run_policy(tmp_path / "whole"))  # final/ is the average
    # the average is not the trained weights (kept in checkpoint/ for the resume), and the
    # trajectory is the one of a run without it: the same trained weights and losses
    trained = load_policy(tmp_path / "whole" / "checkpoint")
    plain = train(state_config(), replace(config, ema=0.0), data, tmp_path / "plain")
    assert not _same_weights(whole, trained) and _same_weights(plain, trained)
    assert _losses(tmp_path / "plain") == _losses(tmp_path / "whole")


@pytest.mark.parametrize("ema", [-0.1, 1.0])
def test_a_moving_average_decay_outside_0_1_is_refused(ema):
    with pytest.raises(ValueError, match=f"ema must be in \\[0, 1\\), got {ema}"):
        TrainConfig(ema=ema)


def test_a_folder_with_a_run_is_refused_unless_resume_or_overwrite(tmp_path):
    data = state_data()
    train(state_config(), TrainConfig(steps=10, **FAST), data, tmp_path / "r")
    (tmp_path / "r" / "notes.txt").write_text("mine")
    with pytest.raises(RunExistsError, match="already holds a training run"):
        train(state_config(), TrainConfig(steps=10, **FAST), data, tmp_path / "r")
    with pytest.raises(ValueError, match="other settings \\(policy.head_width\\)"):
        train(state_config(head_width=32), TrainConfig(steps=20, **FAST), data,
              tmp_path / "r", resume=True)
    train(state_config(), TrainConfig(steps=10, seed=1, **FAST), data, tmp_path / "r",
          overwrite=True)
    assert (tmp_path / "r" / "notes.txt").read_text() == "mine"
    assert json.loads((tmp_path / "r" / "run.json").read_text())["train"]["seed"] == 1


def test_a_run_saved_before_a_setting_existed_resumes_at_its_default(tmp_path):
    data = state_data()
    train(state_config(), TrainConfig(steps=10, **FAST), data, tmp_path / "r")
    run_file = tmp_path / "r" / "run.json"
    saved = json.loads(run_file.read_text())
    del saved["policy"]["state_layers"], saved["sampler"]["bf16"]  # as an older version wrote
    run_file.write_text(json.dumps(saved))
    train(state_config(), TrainConfig(steps=20, **FAST), data, tmp_path / "r", resume=True)
    run_file.write_text(json.dumps(saved))
    with pytest.raises(ValueError, match="other settings \\(policy.state_layers\\)"):
        train(state_config(state_layers=3), TrainConfig(steps=30, **FAST), data,
              tmp_path / "r", resume=True)


def test_the_best_checkpoint_is_the_best_evaluated_one(tmp_path):
    scores = iter([0.2, 0.9, 0.5, 0.1])
    seen = []

    def evaluate(policy):
        seen.append(policy.state_dict()["network.head.out.bias"].clone())
        return {"success_rate": next(scores)}

    train(state_config(), TrainConfig(steps=40, eval_every=10, **FAST), state_data(),
          tmp_path / "r", evaluate=evaluate)
    best = load_run_policy(tmp_path / "r")
    assert torch.equal(best.state_dict()["network.head.out.bias"], seen[1])
    evals = [m["eval/success_rate"] for m in _metrics(tmp_path / "r") if "eval/success_rate" in m]
    assert evals == [0.2, 0.9, 0.5, 0.1]
    # on a tie the later (longer-trained) policy is kept: all 0% early on means the last
    scores, seen = iter([0.0, 0.3, 0.3, 0.0]), []
    train(state_config(), TrainConfig(steps=40, eval_every=10, **FAST), state_data(),
          tmp_path / "t", evaluate=evaluate)
    best = load_run_policy(tmp_path / "t")
    assert torch.equal(best.state_dict()["network.head.out.bias"], seen[2])
