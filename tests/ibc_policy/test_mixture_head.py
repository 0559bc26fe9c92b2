"""The mdn kind: a mixture of Gaussians over the action, acting with its most probable
component, so that where demonstrations disagree it picks one instead of their average."""

import math

import numpy as np
import pytest
import torch
from policy_cases import state_config

from ibc_policy import MDNPolicy, PolicyConfig, PolicyData, TrainConfig, train
from ibc_policy.networks import MixtureHead

FAST = {"batch_size": 64, "log_every": 10, "checkpoint_every": 1000, "device": "cpu"}


def test_the_nll_is_the_mixtures_negative_log_likelihood():
    torch.manual_seed(0)
    head = MixtureHead(8, 2, 16, 1, components=3)
    embedding, action = torch.randn(5, 8), torch.randn(5, 2)
    logits, means, log_stds = head(embedding)
    mixture = torch.distributions.MixtureSameFamily(
        torch.distributions.Categorical(logits=logits),
        torch.distributions.Independent(torch.distributions.Normal(means, log_stds.exp()), 1))
    torch.testing.assert_close(head.nll(embedding, action), -mixture.log_prob(action).mean())
    mode = head.mode(embedding)
    torch.testing.assert_close(mode, means[torch.arange(5), logits.argmax(-1)])


def _two_ways(n=320, seed=0) -> PolicyData:
    """Each of 8 observations is demonstrated half the time with +0.08 in x and half with
    -0.08: the average, 0, is an action no demonstration took."""
    rng = np.random.default_rng(seed)
    state = np.repeat(rng.uniform(-1, 1, (8, 4)), n // 8, axis=0).astype(np.float32)
    sign = np.tile([-1.0, 1.0], n // 2)
    actions = np.stack([0.08 * sign, np.zeros(n)], axis=1).astype(np.float32)
    return PolicyData({"state": state, "target": np.zeros(n, int)}, actions,
                      np.arange(n) // 10)


def test_where_demonstrations_disagree_mdn_picks_one_and_mse_averages(tmp_path):
    torch.manual_seed(0)
    data = _two_ways()
    obs = {"state": data.observations["state"][::40], "target": np.zeros(8, int)}
    lengths = {}
    for kind in ("mse", "mdn"):
        config = state_config(kind=kind, history=1, state_dim=4, num_targets=1,
                              mixture_components=2)
        policy = train(config, TrainConfig(steps=150, lr=3e-3, **FAST), data, tmp_path / kind)
        lengths[kind] = np.abs(policy.predict(obs)[0][:, 0])
    assert lengths["mse"].mean() < 0.03  # the average of the two ways
    assert lengths["mdn"].mean() > 0.06  # one of them, at the demonstrated length
    assert isinstance(policy, MDNPolicy)


def test_mixture_components_must_be_positive():
    with pytest.raises(ValueError, match="mixture_components"):
        PolicyConfig(kind="mdn", mixture_components=0, state_key="s", state_dim=2)
    assert math.isfinite(MixtureHead.LOG_STD_RANGE[0])


def test_a_mixture_policy_can_train_beside_an_explicit_head(tmp_path):
    """aux_mse_weight: the regression head's loss joins the NLL; acting reads the mixture."""
    import json

    config = state_config(kind="mdn", history=1, state_dim=4, num_targets=1,
                          mixture_components=2, aux_mse_weight=1.0)
    policy = train(config, TrainConfig(steps=20, **FAST), _two_ways(), tmp_path / "r")
    lines = [json.loads(x) for x in (tmp_path / "r" / "metrics.jsonl").read_text().splitlines()]
    logged = [m for m in lines if "train/aux_mse" in m]
    assert logged and all(m["train/loss"] > m["train/nll"] for m in logged)
    assert policy.network.aux_head is not None and isinstance(policy, MDNPolicy)


def test_a_sticky_mixture_keeps_the_way_of_the_step_before(tmp_path):
    """Where both ways are probable, sticky acts with the component nearest the previous
    action (what predict keeps in its state); at an episode's start, and as mode, with the
    most probable one."""
    from dataclasses import replace

    from ibc_policy.policy import PREVIOUS_ACTION

    torch.manual_seed(0)
    data = _two_ways()
    obs = {"state": data.observations["state"][::40], "target": np.zeros(8, int)}
    config = state_config(kind="mdn", history=1, state_dim=4, num_targets=1,
                          mixture_components=2)
    policy = train(config, TrainConfig(steps=150, lr=3e-3, **FAST), data, tmp_path / "r")
    mode, state = policy.predict(obs)
    assert np.allclose(state[PREVIOUS_ACTION], mode)
    flipped = {**state, PREVIOUS_ACTION: -mode}
    assert np.allclose(policy.predict(obs, flipped)[0], mode)  # mode ignores the past
    policy.sampler = replace(policy.sampler, mixture_choice="sticky", sticky_ratio=0.05)
    sticky, _ = policy.predict(obs, flipped)
    assert np.all(np.sign(sticky[:, 0]) == -np.sign(mode[:, 0]))
    assert np.all(np.abs(sticky[:, 0]) > 0.06)
    start = np.array([True] + [False] * 7)
    restarted, _ = policy.predict(obs, flipped, episode_start=start)
    assert np.allclose(restarted[0], mode[0]) and np.allclose(restarted[1:], sticky[1:])
    with pytest.raises(ValueError, match="sticky_ratio"):
        replace(policy.sampler, sticky_ratio=0.0)
