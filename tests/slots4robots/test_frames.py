"""A dataset's frames on disk as training reads them: the same rows as the dataset holds,
a prefix reads the whole dataset's file when there is one, ids and steps on request."""

import numpy as np
import pytest

from push_env.collect import CollectConfig, collect
from push_env.data import open_demos
from push_env.observations import demo_observations
from slot_repr.encoding import resize_frames
from slots4robots.frames import dataset_frames


@pytest.fixture(scope="module")
def demos(tmp_path_factory):
    out = tmp_path_factory.mktemp("demos") / "bp1"
    collect(CollectConfig(env="BlockPush1-v0", num_episodes=3, image_size=(16, 32), out=out,
                          segmentation=True))
    return open_demos(out)


def test_frames_steps_and_ids_are_the_datasets(demos):
    np.testing.assert_array_equal(dataset_frames(demos)[:], demos.frames())
    steps = demo_observations(demos, ["rgb", "segmentation"])
    np.testing.assert_array_equal(dataset_frames(demos, steps=True)[:], steps["rgb"])
    np.testing.assert_array_equal(dataset_frames(demos, ids=True, steps=True)[:],
                                  steps["segmentation"])
    small = dataset_frames(demos, size=(8, 16))
    np.testing.assert_array_equal(small[:], resize_frames(demos.frames(), (8, 16)))


def test_a_prefix_reads_the_whole_datasets_file_when_there_is_one(demos, tmp_path):
    first = demos.select(first=2)
    own = dataset_frames(first, cache=tmp_path)  # no whole file yet: its own
    assert len(list(tmp_path.glob("*.npy"))) == 1 and len(own) == first.num_frames
    dataset_frames(demos, cache=tmp_path)
    view = dataset_frames(first, cache=tmp_path)
    assert view.path != own.path and len(view) == first.num_frames
    np.testing.assert_array_equal(view[:], first.frames())
    tail = demos.select(first=3).split(test_fraction=0.34).test  # not a prefix
    np.testing.assert_array_equal(dataset_frames(tail, cache=tmp_path)[:], tail.frames())


def test_ids_need_a_segmentation(tmp_path):
    collect(CollectConfig(env="BlockPush1-v0", num_episodes=1, image_size=(16, 32),
                          out=tmp_path / "plain"))
    with pytest.raises(ValueError, match="has no GT segmentation"):
        dataset_frames(open_demos(tmp_path / "plain"), ids=True)
