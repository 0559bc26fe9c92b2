"""Saved policy files that are crafted or do not fit: one clear line, nothing allocated."""

import dataclasses
import json
import time
from dataclasses import replace

import numpy as np
import pytest
import torch
from policy_cases import state_config, state_data

from ibc_policy import (
    NetworkConfig,
    PolicyConfig,
    PolicyFileError,
    SamplerConfig,
    load_policy,
    make_policy,
    shrinkage_gain,
)
from ibc_policy.inputs import stack_inputs


@pytest.fixture
def saved(tmp_path):
    make_policy(state_config(head_width=32)).save(tmp_path / "p")
    return tmp_path / "p"


def _edit(folder, edit):
    meta = json.loads((folder / "policy.json").read_text())
    (folder / "policy.json").write_text(json.dumps(edit(meta)))


@pytest.mark.parametrize("text", ["[]", "3", '"policy"'])
def test_a_policy_json_that_is_no_object_is_refused(saved, text):
    (saved / "policy.json").write_text(text)
    with pytest.raises(PolicyFileError, match=f"{saved / 'policy.json'} holds a JSON"):
        load_policy(saved)


@pytest.mark.parametrize("field, value, match", [
    ("head_width", 10 ** 6, "parameters, more than the limit.*head_width=1000000"),
    ("num_targets", 10 ** 9, "parameters, more than the limit.*num_targets=1000000000"),
    ("head_blocks", 10 ** 6, "head_blocks must be at most 64"),
])
def test_a_policy_json_asking_for_huge_networks_is_refused_before_allocating(saved, field,
                                                                             value, match):
    _edit(saved, lambda m: {**m, "config": {**m["config"], field: value}})
    start = time.perf_counter()
    with pytest.raises(PolicyFileError, match=match):
        load_policy(saved)
    assert time.perf_counter() - start < 2


def test_huge_images_are_refused_by_the_config():
    with pytest.raises(ValueError, match="image_size sides must be at most 2048 pixels"):
        PolicyConfig(image_size=(100_000, 64))


def test_an_architecture_mismatch_is_one_line_naming_the_file_and_the_first_keys(saved):
    _edit(saved, lambda m: {**m, "config": {**m["config"], "head_width": 64,
                                            "head_blocks": 2}})
    with pytest.raises(PolicyFileError) as err:
        load_policy(saved)
    text = str(err.value)
    assert "\n" not in text
    assert text.startswith(f"{saved / 'policy.safetensors'} does not match")
    assert "missing network.head.blocks.1.fc1.weight" in text
    assert "shape of network.head.embed_in.weight [32, 66] (needs [64, 66])" in text
    assert "more" in text and len(text) < 600


def test_a_policy_config_is_built_from_network_settings_and_the_datas_inputs():
    @dataclasses.dataclass(frozen=True)
    class ToolOptions(NetworkConfig):  # a tool's own option beside the network's
        goal_object: bool = True

    network = ToolOptions(kind="mse", head_width=64, history=1, use_effector=True)
    config = PolicyConfig.build(network, images=(), image_size=None, state_key="state",
                                state_dim=4, num_targets=3)
    assert (config.kind, config.head_width, config.history, config.num_targets) == (
        "mse", 64, 1, 3)
    assert not hasattr(config, "goal_object")
    assert PolicyConfig.from_dict(json.loads(json.dumps(config.to_dict()))) == config
    with pytest.raises(ValueError, match="history must be at most 64, got 100"):
        NetworkConfig(history=100)


def test_the_action_gain_scales_actions_within_the_box_and_measures_shrinkage(tmp_path):
    data = state_data()
    policy = make_policy(state_config(kind="mse", history=1, head_width=16, state_width=16))
    every = np.arange(len(data))
    history = data.histories(every, policy.config.keys, 1)
    policy.normalizer.fit(stack_inputs(history, policy.config), torch.from_numpy(data.actions),
                          0.05)
    obs = {k: v.numpy()[:, -1] for k, v in history.items()}
    base, _ = policy.predict(obs)
    gain = shrinkage_gain(policy, data, rows=len(data))
    lengths = np.linalg.norm(data.actions, axis=1).mean()
    assert gain == pytest.approx(lengths / np.linalg.norm(base, axis=1).mean(), rel=1e-5)
    policy.sampler = replace(policy.sampler, action_gain=3.0)
    scaled, _ = policy.predict(obs)
    np.testing.assert_allclose(scaled, np.clip(3.0 * base, -0.1, 0.1), atol=1e-6)
    if not np.any(np.abs(3.0 * base) > 0.1):  # no step clipped: the saved gain is undone
        assert shrinkage_gain(policy, data, rows=len(data)) == pytest.approx(gain, rel=1e-5)
    with pytest.raises(ValueError, match="action_gain must be > 0, got 0"):
        SamplerConfig(action_gain=0)
    policy.save(tmp_path / "p")
    assert load_policy(tmp_path / "p").sampler.action_gain == 3.0  # saved with the policy
