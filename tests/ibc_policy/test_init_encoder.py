"""A policy whose encoder starts from another's and stays frozen: a new head learns on the
embedding an MSE policy learnt to read."""

import pytest
import torch
from policy_cases import state_config, state_data

from ibc_policy import TrainConfig, make_policy, train

FAST = {"batch_size": 32, "log_every": 10, "checkpoint_every": 1000, "device": "cpu"}


def test_a_frozen_encoder_keeps_the_source_weights_while_the_new_head_learns(tmp_path):
    torch.manual_seed(0)
    data = state_data()
    source = train(state_config(kind="mse"), TrainConfig(steps=30, **FAST), data, tmp_path / "mse")
    run = TrainConfig(steps=30, init_encoder=str(tmp_path / "mse"), freeze_encoder=True, **FAST)
    mixture = train(state_config(kind="mdn", mixture_components=2), run, data, tmp_path / "mdn")
    for name, value in source.network.encoder.state_dict().items():
        torch.testing.assert_close(mixture.network.encoder.state_dict()[name], value)
    for name in ("state_mean", "state_std"):
        torch.testing.assert_close(getattr(mixture.normalizer, name),
                                   getattr(source.normalizer, name))
    # trained, not frozen: the head moved away from its initial weights
    torch.manual_seed(run.seed)  # as train() draws the initial weights
    fresh = make_policy(state_config(kind="mdn", mixture_components=2))
    moved = [not torch.equal(v, fresh.network.head.state_dict()[k])
             for k, v in mixture.network.head.state_dict().items()]
    assert any(moved)
    unfrozen = train(state_config(kind="mdn", mixture_components=2),
                     TrainConfig(steps=30, init_encoder=str(tmp_path / "mse"), **FAST), data,
                     tmp_path / "unfrozen")
    assert not all(torch.equal(v, source.network.encoder.state_dict()[k])
                   for k, v in unfrozen.network.encoder.state_dict().items())


def test_an_encoder_of_another_shape_or_a_frozen_one_from_nowhere_is_refused(tmp_path):
    data = state_data()
    train(state_config(kind="mse"), TrainConfig(steps=1, **FAST), data, tmp_path / "mse")
    run = TrainConfig(steps=1, init_encoder=str(tmp_path / "mse"), **FAST)
    with pytest.raises(ValueError, match="init_encoder .* not of this policy's shape"):
        train(state_config(kind="mse", state_width=32), run, data, tmp_path / "other")
    with pytest.raises(ValueError, match="freeze_encoder"):
        TrainConfig(freeze_encoder=True)


def test_a_frozen_encoder_is_run_once_and_trains_the_head_as_when_run_every_batch(
        tmp_path, monkeypatch):
    from ibc_policy import training

    data = state_data()
    train(state_config(kind="mse"), TrainConfig(steps=20, **FAST), data, tmp_path / "mse")
    run = TrainConfig(steps=20, init_encoder=str(tmp_path / "mse"), freeze_encoder=True,
                      counter_examples=8, **FAST)
    calls = []
    original = training.frozen_embeddings
    monkeypatch.setattr(training, "frozen_embeddings",
                        lambda *a: calls.append(1) or original(*a))
    once = train(state_config(kind="ibc"), run, data, tmp_path / "once")
    assert calls == [1]
    monkeypatch.setattr(training, "_embeddings_once", lambda config: False)
    every = train(state_config(kind="ibc"), run, data, tmp_path / "every")
    assert calls == [1]
    for name, value in every.network.head.state_dict().items():
        torch.testing.assert_close(once.network.head.state_dict()[name], value)
    # a shifted image or a mirrored board is seen anew each time: no single encoding
    assert not training._embeddings_once(TrainConfig(
        init_encoder="x", freeze_encoder=True, augment_shift=2))
    assert not training._embeddings_once(TrainConfig(init_encoder="x"))
