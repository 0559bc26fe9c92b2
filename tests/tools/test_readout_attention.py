"""tools/readout_attention.py: where a frames-only policy's spatial readout looks, and the
policies it refuses."""

import json

import pytest
import torch

from ibc_policy import PolicyConfig, TrainConfig, make_policy
from ibc_policy.config import ImageInput
from ibc_policy.training import fit_statistics
from push_env.collect import CollectConfig, collect
from push_env.data import open_demos
from slots4robots.inputs import policy_data


@pytest.fixture(scope="module")
def untrained(tmp_path_factory):
    """An untrained frames-only spatial policy for BlockPush1 at 16x32 (statistics fitted)."""
    out = tmp_path_factory.mktemp("readout")
    collect(CollectConfig(env="BlockPush1-v0", num_episodes=2, image_size=(16, 32),
                          out=out / "bp1"))
    config = PolicyConfig(kind="mse", images=(ImageInput("rgb", 3),), image_size=(16, 32),
                          num_targets=1, head_width=16, image_encoder="spatial",
                          spatial_channels=(4, 4),
                          spatial_strides=(2, 1), spatial_keypoints=3, goal_heads=2)
    data, _ = policy_data(open_demos(out / "bp1"), config)
    policy = make_policy(config)
    fit_statistics(policy, data, TrainConfig().margin, torch.Generator().manual_seed(0))
    return policy.save(out / "policy")


def test_it_scores_each_head_and_keypoint_on_the_episodes(load_tool, untrained, capsys):
    tool = load_tool("readout_attention")
    tool.main(tool.Args(policy=str(untrained), env="BlockPush1-v0", episodes=2, steps=2))
    out = json.loads(capsys.readouterr().out)
    assert out["frames"] == 4 and len(out["goal_heads_on_goal_block"]) == 2
    assert len(out["keypoint_peak_over_uniform"]) == 3
    assert 0 < out["goal_block_area"] < 0.2 and out["other_blocks_area"] == 0  # one block
    # an untrained readout is near uniform: its share of the goal block is about the area's
    for share in out["goal_heads_on_goal_block"]:
        assert share == pytest.approx(out["goal_block_area"], abs=0.1)
    assert all(p >= 1 for p in out["keypoint_peak_over_uniform"])


def test_a_policy_of_another_block_count_or_bad_counts_are_refused(load_tool, untrained):
    tool = load_tool("readout_attention")
    with pytest.raises(ValueError, match="trained for 1 blocks, BlockPush8-v0 has 8"):
        tool.main(tool.Args(policy=str(untrained), env="BlockPush8-v0"))
    with pytest.raises(ValueError, match="--episodes and --steps must be >= 1, got 0"):
        tool.main(tool.Args(policy=str(untrained), episodes=0))
