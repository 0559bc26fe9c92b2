"""A damaged collection is found and repaired by the same command, to the same bytes."""

import json
import shutil
from pathlib import Path

import pytest

from push_env.collect import CollectConfig, collect
from push_env.data import open_demos

SIZE = (32, 64)  # Minari JPEG-encodes frames from 32x32 up


def _config(out, **kwargs):
    kwargs.setdefault("num_episodes", 4)
    return CollectConfig(env="BlockPush1-v0", image_size=SIZE, out=out, **kwargs)


def _files(root):
    """Every file under ``root``, by relative path, with its bytes."""
    return {str(p.relative_to(root)): p.read_bytes() for p in sorted(root.rglob("*"))
            if p.is_file()}


def assert_same_files(a, b):
    files_a, files_b = _files(a), _files(b)
    assert sorted(files_a) == sorted(files_b)
    assert [name for name in files_a if files_a[name] != files_b[name]] == []


@pytest.fixture(scope="module")
def clean(tmp_path_factory):
    out = tmp_path_factory.mktemp("repair") / "clean"
    collect(_config(out))
    return out


@pytest.fixture
def copy(tmp_path, clean):
    out = tmp_path / "copy"
    shutil.copytree(clean, out)
    return out


def _truncate(path):
    path.write_bytes(path.read_bytes()[: path.stat().st_size // 2])


DAMAGE = {
    "truncated data file": lambda data: _truncate(data / "1" / "part-0.arrow"),
    "episode folder deleted": lambda data: shutil.rmtree(data / "2"),
    "episode metadata garbled": lambda data: (data / "0" / "metadata.json").write_text("{"),
    "stray file in an episode": lambda data: (data / "3" / "part-1.arrow").write_bytes(b"x"),
}


@pytest.mark.parametrize("damage", DAMAGE.values(), ids=DAMAGE.keys())
def test_same_command_repairs_a_damaged_episode_to_the_same_bytes(copy, clean, damage):
    damage(copy / "data")
    status = collect(_config(copy))
    assert_same_files(copy, clean)
    assert (status.episodes, status.repaired) == (4, 1)
    assert collect(_config(copy)).repaired == 0  # and then it is sound


@pytest.mark.slow
def test_repair_and_extend_in_parallel(tmp_path, clean):
    out = tmp_path / "grow"
    collect(_config(out, num_episodes=3))
    _truncate(out / "data" / "0" / "part-0.arrow")
    shutil.rmtree(out / "data" / "2")
    status = collect(_config(out, workers=2))
    assert_same_files(out, clean)
    assert (status.episodes, status.repaired) == (4, 2)


def test_a_state_without_checksums_resumes_and_repairs(copy, clean):
    """collection.json of version 1 (before checksums): episodes that read with their recorded
    seed and step count are kept and get their checksums; the others are collected again."""
    state_path = copy / "collection.json"
    state = json.loads(state_path.read_text())
    del state["episode_attempts"], state["episode_checksums"]
    state["version"] = 1
    state_path.write_text(json.dumps(state))
    _truncate(copy / "data" / "1" / "part-0.arrow")
    shutil.rmtree(copy / "data" / "3")
    status = collect(_config(copy))
    assert (status.episodes, status.repaired) == (4, 2)
    assert_same_files(copy, clean)  # collection.json included: upgraded to version 2


def test_an_episode_that_comes_out_different_is_not_put_back(copy):
    state_path = copy / "collection.json"
    state = json.loads(state_path.read_text())
    state["episode_checksums"][1] = "0" * 32  # as if another simulator had collected it
    state_path.write_text(json.dumps(state))
    with pytest.raises(RuntimeError, match="episode 1 .* differs from the original"):
        collect(_config(copy))


def test_fewer_episodes_than_collected_are_refused(copy, clean):
    with pytest.raises(ValueError, match="holds 4 episodes, more than the 2 asked for"):
        collect(_config(copy, num_episodes=2))
    assert_same_files(copy, clean)
    assert open_demos(copy).select(first=2).num_episodes == 2  # what the message suggests


def test_a_relative_out_collects_like_an_absolute_one(tmp_path, monkeypatch, clean):
    # Minari counts a storage's size by joining a relative path to itself; the collector
    # must hand it absolute paths.
    monkeypatch.chdir(tmp_path)
    collect(_config(Path("relative")))
    assert_same_files(tmp_path / "relative", clean)
