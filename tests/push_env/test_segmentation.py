import numpy as np
import pytest

from push_env.scene import Camera


def test_segmentation_in_info_and_names(make_env):
    env = make_env("BlockPush8-v0", image_size=(64, 128), segmentation=True)
    obs, info = env.reset(seed=0)
    names = env.unwrapped.segmentation_names
    assert names[0] == "background"
    assert names[1:9] == env.unwrapped.block_names
    assert names[9:] == ("rod", "effector", "arm")
    seg = info["segmentation"]
    assert seg.shape == (64, 128) and seg.dtype == np.int32
    assert seg.min() >= 0 and seg.max() < len(names)
    ids = set(np.unique(seg).tolist())
    assert {0, 9, 10} <= ids  # background, rod, effector always in view
    assert len(ids & set(range(1, 9))) >= 7  # blocks (one may hide behind the arm)
    assert (seg == 0).mean() > 0.5
    np.testing.assert_array_equal(env.unwrapped.segmentation(), seg)


def test_segmentation_marks_where_each_block_is(make_env):
    """A block's mask is where its colour is: its pixels are mostly that block's colour."""
    env = make_env("BlockPush4-v0", image_size=(96, 160), segmentation=True)
    obs, info = env.reset(seed=5)
    rgb, seg = obs["rgb"].astype(int), info["segmentation"]
    dominant = {"red": 0, "blue": 2, "green": 1}
    for i, name in enumerate(env.unwrapped.block_names, start=1):
        colour = name.split("_")[0]
        pixels = rgb[seg == i]
        if len(pixels) < 5 or colour not in dominant:
            continue
        assert (pixels.argmax(axis=1) == dominant[colour]).mean() > 0.8, name


def test_segmentation_on_request_without_keyword(make_env):
    env = make_env("BlockPush4-v0", image_size=(32, 64))
    obs, info = env.reset(seed=1)
    assert "segmentation" not in info
    seg = env.unwrapped.segmentation()
    assert seg.shape == (32, 64)
    with_kw = make_env("BlockPush4-v0", image_size=(32, 64), segmentation=True)
    _, info2 = with_kw.reset(seed=1)
    np.testing.assert_array_equal(seg, info2["segmentation"])


@pytest.mark.parametrize("size", [(32, 64), (60, 80)])
def test_cached_backdrop_frame_equals_full_scene_frame(size, make_env):
    env = make_env("BlockPush8-v0", image_size=size)
    obs, _ = env.reset(seed=2)
    for _ in range(3):
        obs, *_ = env.step(np.array([0.05, -0.05], np.float32))
    scene = env.unwrapped.scene
    np.testing.assert_array_equal(obs["rgb"], scene.render_reference(Camera.for_size(size)))
