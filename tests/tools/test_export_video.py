import imageio.v2 as imageio
import numpy as np
import pytest

from push_env.collect import CollectConfig, collect


@pytest.fixture(scope="module")
def demos(tmp_path_factory):
    out = tmp_path_factory.mktemp("export") / "bp1"
    collect(CollectConfig(env="BlockPush1-v0", num_episodes=2, image_size=(32, 40), out=out,
                          segmentation=True))
    return out


def test_exports_episodes_with_overlay(load_tool, demos, tmp_path):
    tool = load_tool("export_video")
    out = tool.main(tool.Args(data=demos, episode_ids=[0, 1], out=tmp_path / "both.gif",
                              overlay=True))
    frames = imageio.mimread(out)
    assert np.asarray(frames[0]).shape[:2] == (32, 40)
    assert len(frames) > 10


def test_overlay_needs_segmentation(load_tool, tmp_path):
    out = tmp_path / "plain"
    collect(CollectConfig(env="BlockPush1-v0", num_episodes=1, image_size=(32, 40), out=out))
    tool = load_tool("export_video")
    with pytest.raises(ValueError, match="segmentation"):
        tool.main(tool.Args(data=out, overlay=True, out=tmp_path / "x.mp4"))
    with pytest.raises(ValueError, match=r"\.mp4 or \.gif"):
        tool.main(tool.Args(data=out, out=tmp_path / "x.avi"))
