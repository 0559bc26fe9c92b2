"""DemoDataset.split, the one held-out rule; the segmentation id layout; the atomic writer."""

import json
import os

import numpy as np
import pytest

from push_env.data import DemoDataset
from push_env.io import write_json_atomic
from push_env.segmentation import segmentation_ids, segmentation_names


def _fake_dataset(root, episodes: int, info: dict | None = None) -> DemoDataset:
    """A dataset folder with metadata only: enough for splits and facts (no frames)."""
    data = root / "data"
    data.mkdir(parents=True)
    meta = {"env_id": "BlockPush4-v0", "block_names": ["red_moon", "blue_cube"],
            "env_kwargs": {"image_size": [8, 8], "segmentation": True}, **(info or {})}
    (data / "metadata.json").write_text(json.dumps(
        {"data_format": "arrow", "total_episodes": episodes, "push_env": meta}))
    for i in range(episodes):
        (data / str(i)).mkdir()
        (data / str(i) / "metadata.json").write_text(json.dumps(
            {"seed": 100 + i, "success": True, "total_steps": 3}))
    return DemoDataset(root)


@pytest.mark.parametrize("n, val, test, sizes", [
    (10, 0.2, 0.2, (6, 2, 2)),
    (600, 0.1, 0.1, (480, 60, 60)),  # results/localization-cpu: 1-480 / 481-540 / 541-600
    (600, 0.0, 0.1, (540, 0, 60)),  # training: --heldout 0.1, no validation part
    (7, 0.01, 0.01, (5, 1, 1)),  # each held-out part has at least one episode
])
def test_split_is_by_position_disjoint_and_covers_all(tmp_path, n, val, test, sizes):
    ds = _fake_dataset(tmp_path, n)
    split = ds.split(val_fraction=val, test_fraction=test)
    parts = [p.episode_indices for p in split.parts().values()]
    assert tuple(len(p) for p in parts) == sizes
    np.testing.assert_array_equal(np.concatenate(parts), np.arange(n))  # disjoint, in order
    again = ds.split(val_fraction=val, test_fraction=test)
    for a, b in zip(split.parts().values(), again.parts().values(), strict=True):
        np.testing.assert_array_equal(a.episode_seeds, b.episode_seeds)  # deterministic
    record = split.record()
    assert (record["val_fraction"], record["test_fraction"]) == (val, test)
    assert record["episodes"]["test"] == {"count": sizes[2], "ranges": [[n - sizes[2], n]]}
    assert json.loads(json.dumps(record)) == record


def test_training_holdout_is_the_probes_test_part(tmp_path):
    ds = _fake_dataset(tmp_path, 50)
    np.testing.assert_array_equal(ds.split(test_fraction=0.1).test.episode_indices,
                                  ds.split(val_fraction=0.1, test_fraction=0.1)
                                  .test.episode_indices)


def test_split_of_a_subset_records_dataset_indices(tmp_path):
    ds = _fake_dataset(tmp_path, 10).subset([0, 1, 2, 5, 6, 7, 8, 9])
    record = ds.split(test_fraction=0.25).record()
    assert record["episodes"]["train"]["ranges"] == [[0, 3], [5, 8]]
    assert record["episodes"]["test"]["ranges"] == [[8, 10]]


@pytest.mark.parametrize("kwargs, message", [
    ({"test_fraction": 0.0}, "test_fraction must be > 0"),
    ({"test_fraction": 1.0}, "test_fraction must be in"),
    ({"val_fraction": -0.1}, "val_fraction must be in"),
    ({"val_fraction": 0.5, "test_fraction": 0.5}, "too few"),
])
def test_bad_split_fractions_are_refused(tmp_path, kwargs, message):
    with pytest.raises(ValueError, match=message):
        _fake_dataset(tmp_path, 10).split(**kwargs)


def test_segmentation_ids_come_from_the_metadata_or_the_envs_layout(tmp_path):
    stored = ["background", "blue_cube", "red_moon", "rod", "effector", "arm"]
    ds = _fake_dataset(tmp_path / "new", 3, {"segmentation_names": stored})
    assert ds.segmentation_ids == {n: i for i, n in enumerate(stored)}  # as stored
    old = _fake_dataset(tmp_path / "old", 3)  # collected before the names were stored
    assert old.segmentation_ids == {"background": 0, "red_moon": 1, "blue_cube": 2, "rod": 3,
                                    "effector": 4, "arm": 5}
    assert segmentation_names(["a"]) == ("background", "a", "rod", "effector", "arm")
    with pytest.raises(ValueError, match="unique"):
        segmentation_ids(["a", "a"])


def test_env_ids_follow_the_layout(make_env):
    env = make_env("BlockPush4-v0", image_size=(8, 8))
    unwrapped = env.unwrapped
    assert unwrapped.segmentation_ids == segmentation_ids(
        segmentation_names(unwrapped.block_names))


def test_atomic_writer_leaves_the_old_file_or_the_new(tmp_path, monkeypatch):
    path = tmp_path / "state.json"
    write_json_atomic(path, {"a": 1})
    with pytest.raises(TypeError):  # not JSON: nothing written
        write_json_atomic(path, {"a": object()})

    def crash(src, dst):
        raise OSError("disk gone")

    monkeypatch.setattr(os, "replace", crash)
    with pytest.raises(OSError, match="disk gone"):
        write_json_atomic(path, {"a": 2})
    monkeypatch.undo()
    assert json.loads(path.read_text()) == {"a": 1}
    assert sorted(p.name for p in tmp_path.iterdir()) == ["state.json"]  # no temporary left
