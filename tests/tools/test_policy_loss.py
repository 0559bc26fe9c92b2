"""tools/policy_loss.py: a policy's training loss on demonstrations, and its bad input."""

import json
import math

import pytest
import torch
from conftest import run_tool_here

from ibc_policy import PolicyConfig, TrainConfig, make_policy, train
from ibc_policy.training import fit_statistics
from push_env.collect import CollectConfig, collect
from push_env.data import open_demos
from push_env.observations import STATE_KEY, state_dim
from slots4robots.inputs import policy_data


@pytest.fixture(scope="module")
def demos(tmp_path_factory):
    out = tmp_path_factory.mktemp("loss") / "bp1"
    collect(CollectConfig(env="BlockPush1-v0", num_episodes=3, image_size=(16, 32), out=out))
    return out


def _lines(done):
    assert done.returncode == 0, done.stderr
    return [json.loads(line) for line in done.stdout.splitlines()]


def test_a_trained_policy_scores_below_chance_and_an_untrained_one_near_it(demos, tmp_path):
    config = PolicyConfig(images=(), image_size=None, state_key=STATE_KEY,
                          state_dim=state_dim(1), num_targets=1, head_width=32, state_width=32)
    data, _ = policy_data(open_demos(demos), config)
    training = TrainConfig(steps=150, batch_size=32, counter_examples=16, device="cpu")
    train(config, training, data, tmp_path / "run")
    untrained = make_policy(config)  # the action bounds a training fits, no training
    fit_statistics(untrained, data, training.margin, torch.Generator().manual_seed(0))
    untrained.save(tmp_path / "untrained")
    scores = {}
    for name, folder in [("trained", tmp_path / "run" / "final"),
                         ("untrained", tmp_path / "untrained")]:
        [line] = _lines(run_tool_here("policy_loss", "--policy", str(folder), "--data",
                                      str(demos), "--counter-examples", "16"))
        assert line["steps"] == len(data) and line["episodes"] == 3
        scores[name] = line["info_nce"]
    chance = math.log(17)
    assert abs(scores["untrained"] - chance) < 0.3 and scores["trained"] < chance - 0.5, scores
    again = _lines(run_tool_here("policy_loss", "--policy", str(tmp_path / "untrained"),
                                 "--data", str(demos), "--counter-examples", "16"))
    assert again[0]["info_nce"] == scores["untrained"]  # the same counter-examples


def test_bad_input_is_one_error_line(demos, tmp_path):
    for args, message in [
        (["--num-episodes", "0"], "error: --num-episodes must be >= 1, got 0"),
        (["--counter-examples", "0"], "error: need --counter-examples and --batch-size >= 1"),
    ]:
        done = run_tool_here("policy_loss", "--policy", "x", "--data", str(demos), *args)
        assert done.returncode == 2 and done.stderr.startswith(message), done.stderr
    done = run_tool_here("policy_loss", "--policy", str(tmp_path / "none"), "--data",
                         str(demos))
    assert done.returncode == 2 and done.stderr.startswith("error: ") and \
        str(tmp_path / "none") in done.stderr and "Traceback" not in done.stderr
