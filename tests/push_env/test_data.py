"""Demonstration datasets: collection, resumption, the loader, Minari compatibility."""

import json
import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import gymnasium as gym
import minari
import numpy as np
import pytest

from push_env.collect import CollectConfig, collect, episode_seed
from push_env.data import DatasetError, open_demos

ROOT = Path(__file__).resolve().parents[2]
SIZE = (32, 48)  # Minari JPEG-encodes frames from 32x32 up


def _config(out, **kwargs):
    kwargs.setdefault("env", "BlockPush4-v0")
    kwargs.setdefault("num_episodes", 3)
    kwargs.setdefault("image_size", SIZE)
    return CollectConfig(out=out, **kwargs)


@pytest.fixture(scope="module")
def dataset_dir(tmp_path_factory):
    out = tmp_path_factory.mktemp("demos") / "bp4"
    collect(_config(out, num_episodes=4, segmentation=True))
    return out


@pytest.fixture(scope="module")
def lossless_dir(tmp_path_factory):
    out = tmp_path_factory.mktemp("demos") / "bp4-lossless"
    collect(_config(out, num_episodes=2, lossless=True, seed=7))
    return out


def _actions(path):
    return [ep.actions for ep in open_demos(path).episodes()]


def test_round_trip_and_metadata(dataset_dir):
    ds = open_demos(dataset_dir)
    assert ds.num_episodes == 4 == len(ds)
    assert ds.env_id == "BlockPush4-v0" and ds.image_size == SIZE
    assert ds.block_names == ("red_moon", "blue_cube", "green_star", "yellow_pentagon")
    assert ds.success.all()
    assert len(set(ds.episode_seeds.tolist())) == 4
    assert ds.episode_seeds[0] == episode_seed(0, 0)
    ep = ds.episode(0)
    assert ep.rgb.shape == (ep.num_steps + 1, *SIZE, 3) and ep.rgb.dtype == np.uint8
    assert ep.actions.shape == (ep.num_steps, 2)
    assert ep.ground_truth["block_translations"].shape == (ep.num_steps + 1, 4, 2)
    assert ep.rewards[-1] == 1.0 and ep.rewards[:-1].sum() == 0
    assert ds.num_steps == sum(e.num_steps for e in ds.episodes())
    final = ep.ground_truth["block_translations"][-1, ep.target]
    assert np.linalg.norm(final - ep.ground_truth["rod_translation"][-1]) < 0.05
    info = json.loads((dataset_dir / "data" / "metadata.json").read_text())["push_env"]
    assert info["episode_seeds"] == ds.episode_seeds.tolist()
    assert info["episode_success"] == [True] * 4
    assert info["push_env_version"]


def test_minari_reads_it_directly(dataset_dir):
    data = minari.MinariDataset(dataset_dir / "data")
    assert data.total_episodes == 4
    assert data.total_steps == open_demos(dataset_dir).num_steps
    ours = open_demos(dataset_dir).episode(2)
    theirs = data[2]
    np.testing.assert_array_equal(theirs.actions, ours.actions)
    np.testing.assert_array_equal(theirs.rewards, ours.rewards)
    np.testing.assert_array_equal(theirs.observations["rgb"], ours.rgb)
    for key in ("effector_translation", "effector_target_translation"):
        np.testing.assert_array_equal(theirs.observations[key], getattr(ours, key))
    for key, value in ours.ground_truth.items():
        np.testing.assert_array_equal(theirs.infos[key], value)
    assert data.spec.env_spec.id == "BlockPush4-v0"


def test_frames_ground_truth_and_segmentation(dataset_dir):
    ds = open_demos(dataset_dir)
    frames, gt, seg = ds.frames(), ds.ground_truth(), ds.segmentations()
    assert frames.shape == (ds.num_frames, *SIZE, 3)
    assert seg.shape == (ds.num_frames, *SIZE) and seg.dtype == np.uint8
    assert gt["block_translations"].shape == (ds.num_frames, 4, 2)
    assert gt["episode"].tolist() == sorted(gt["episode"].tolist())
    assert seg.max() <= 7 and (seg == 0).mean() > 0.5
    # Blocks are where the segmentation says: the block ids appear in almost every frame.
    assert np.mean([len(np.intersect1d(s, [1, 2, 3, 4])) >= 3 for s in seg]) > 0.9


def test_each_reader_decodes_only_what_it_returns(dataset_dir, monkeypatch):
    import push_env.data as data
    decoded = []
    real = data._decode_images
    monkeypatch.setattr(data, "_decode_images",
                        lambda blobs, out=None: decoded.append(len(blobs)) or real(blobs, out))
    ds = open_demos(dataset_dir).select(first=3)
    gt = ds.ground_truth()
    assert decoded == []  # no RGB frame, no segmentation map
    seg = ds.segmentations()
    assert sum(decoded) == ds.num_frames == len(seg)  # the PNG maps only, once each
    decoded.clear()
    ds.frames()
    assert sum(decoded) == ds.num_frames  # the JPEG frames only, once each
    assert gt["block_translations"].shape[0] == ds.num_frames


def test_frame_index_names_each_frames_episode_and_step(dataset_dir):
    ds = open_demos(dataset_dir).subset([1, 3])
    episode, step = ds.frame_index()
    lengths = [ds.episode(k).num_steps + 1 for k in range(2)]
    assert episode.tolist() == [1] * lengths[0] + [3] * lengths[1]
    assert step.tolist() == list(range(lengths[0])) + list(range(lengths[1]))
    gt = ds.ground_truth()
    np.testing.assert_array_equal(gt["episode"], episode)
    np.testing.assert_array_equal(gt["step"], step)
    # The GT of frame (episode 3, step 2) is that episode's own row 2.
    row = lengths[0] + 2
    np.testing.assert_array_equal(gt["block_translations"][row],
                                  ds.episode(1).ground_truth["block_translations"][2])


def test_subsets_are_deterministic_prefixes(dataset_dir):
    ds = open_demos(dataset_dir)
    first2 = ds.select(first=2)
    assert first2.episode_seeds.tolist() == ds.episode_seeds[:2].tolist()
    assert ds.select(fraction=0.25).num_episodes == 1
    assert ds.select(fraction=1.0).num_episodes == 4
    np.testing.assert_array_equal(first2.episode(1).actions, ds.episode(1).actions)
    for bad in ({"first": 0}, {"first": 5}, {"fraction": 0.0}, {"fraction": 1.5}, {}):
        with pytest.raises(ValueError):
            ds.select(**bad)
    split = ds.split(test_fraction=0.25)  # 4 episodes: 3 + the last one
    assert split.train.episode_seeds.tolist() == ds.episode_seeds[:3].tolist()
    assert split.test.episode_seeds.tolist() == ds.episode_seeds[3:].tolist()
    assert split.val.num_episodes == 0
    assert ds.split(test_fraction=0.01).test.num_episodes == 1  # at least one held out
    with pytest.raises(ValueError, match="too few"):
        ds.split(test_fraction=0.9)
    with pytest.raises(ValueError, match="fraction must be in"):
        ds.split(test_fraction=1.0)


def test_frame_history_repeats_the_first_frame(dataset_dir):
    ds = open_demos(dataset_dir).select(first=1)
    ep = ds.episode(0)
    items = list(ds.transitions(history=3))
    assert len(items) == ep.num_steps
    np.testing.assert_array_equal(items[0]["rgb"], ep.rgb[[0, 0, 0]])
    np.testing.assert_array_equal(items[1]["rgb"], ep.rgb[[0, 0, 1]])
    np.testing.assert_array_equal(items[5]["rgb"], ep.rgb[[3, 4, 5]])
    np.testing.assert_array_equal(items[5]["action"], ep.actions[5])
    with pytest.raises(ValueError, match="history"):
        next(ds.transitions(history=0))


def test_replay_reproduces_frames_exactly(lossless_dir):
    ds = open_demos(lossless_dir)
    ep = ds.episode(1)
    env = gym.make(ds.env_id, **ds.env_kwargs)
    obs, info = env.reset(seed=ep.seed)
    frames, positions = [obs["rgb"]], [info["block_translations"]]
    for action in ep.actions:
        obs, *_, info = env.step(action)
        frames.append(obs["rgb"])
        positions.append(info["block_translations"])
    env.close()
    np.testing.assert_array_equal(np.stack(frames), ep.rgb)
    np.testing.assert_allclose(np.stack(positions), ep.ground_truth["block_translations"],
                               atol=1e-6)  # stored as float32


def test_jpeg_is_small_and_close_lossless_is_exact(dataset_dir, lossless_dir):
    jpeg = open_demos(dataset_dir).episode(0).rgb.astype(int)
    env = gym.make("BlockPush4-v0", image_size=SIZE)
    raw = env.reset(seed=episode_seed(0, 0))[0]["rgb"].astype(int)
    env.close()
    assert np.abs(jpeg[0] - raw).mean() < 8  # lossy, but close
    metadata = json.loads((lossless_dir / "data" / "metadata.json").read_text())
    assert metadata["jpeg_encoding"] is False


def test_frames_smaller_than_32_pixels_are_read(tmp_path):
    """Minari stores frames under 32x32 raw although the metadata says JPEG."""
    out = tmp_path / "small"
    collect(_config(out, env="BlockPush1-v0", num_episodes=1, image_size=(16, 48)))
    env = gym.make("BlockPush1-v0", image_size=(16, 48))
    first = env.reset(seed=episode_seed(0, 0))[0]["rgb"]
    env.close()
    frames = open_demos(out).frames()
    assert frames.shape[1:] == (16, 48, 3)
    np.testing.assert_array_equal(frames[0], first)  # raw: exact


@pytest.mark.slow
def test_parallel_collection_equals_serial(tmp_path, dataset_dir):
    out = tmp_path / "parallel"
    status = collect(_config(out, num_episodes=4, segmentation=True, workers=2))
    assert status.episodes == 4
    assert open_demos(out).episode_seeds.tolist() == open_demos(dataset_dir).episode_seeds.tolist()
    for a, b in zip(_actions(out), _actions(dataset_dir), strict=True):
        np.testing.assert_array_equal(a, b)


def test_rerun_extends_and_a_finished_collection_is_left_alone(tmp_path):
    out = tmp_path / "grow"
    collect(_config(out, num_episodes=2))
    before = _actions(out)
    assert collect(_config(out, num_episodes=2)).episodes == 2
    collect(_config(out, num_episodes=3))
    after = _actions(out)
    assert len(after) == 3
    for a, b in zip(before, after[:2], strict=True):
        np.testing.assert_array_equal(a, b)


def test_refuses_other_settings(tmp_path):
    out = tmp_path / "mine"
    collect(_config(out, num_episodes=1))
    with pytest.raises(ValueError, match=r"image_size.*\[32, 48\]"):
        collect(_config(out, num_episodes=1, image_size=(40, 48)))
    with pytest.raises(ValueError, match="seed=0"):
        collect(_config(out, num_episodes=1, seed=3))
    assert open_demos(out).num_episodes == 1  # untouched


def test_refuses_a_foreign_folder(tmp_path):
    (tmp_path / "other").mkdir()
    (tmp_path / "other" / "notes.txt").write_text("mine")
    with pytest.raises(ValueError, match="not a collection"):
        collect(_config(tmp_path / "other", num_episodes=1))


def test_failed_episodes_are_dropped_and_counted_or_kept(tmp_path):
    noisy = {"env": "BlockPush1-v0", "noise_std": 0.1, "image_size": (8, 8)}
    kept = collect(_config(tmp_path / "kept", num_episodes=2, keep_failed=True, **noisy))
    assert kept.attempts == 2 and kept.episodes == 2
    success = open_demos(tmp_path / "kept").success
    assert kept.failures == int((~success).sum()) >= 1
    dropped = collect(_config(tmp_path / "dropped", num_episodes=1, **{**noisy, "noise_std": 0.05}))
    assert dropped.episodes == 1 and dropped.attempts == dropped.failures + 1
    assert open_demos(tmp_path / "dropped").success.all()


@pytest.mark.slow
@pytest.mark.parametrize("sig", [signal.SIGKILL, signal.SIGINT])
def test_killed_collection_resumes_to_exactly_n_episodes(tmp_path, sig, dataset_dir):
    out = tmp_path / "killed"
    cmd = [sys.executable, str(ROOT / "tools" / "collect_demos.py"), "--env", "BlockPush4-v0",
           "--num-episodes", "4", "--image-size", *map(str, SIZE), "--segmentation",
           "--out", str(out)]
    # a suite started in the background (`cmd &`) ignores SIGINT, and children inherit that
    proc = subprocess.Popen(cmd, stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL,
                            preexec_fn=lambda: signal.signal(signal.SIGINT, signal.SIG_DFL))
    state = out / "collection.json"
    deadline = time.monotonic() + 60
    while time.monotonic() < deadline and proc.poll() is None:
        if state.exists() and json.loads(state.read_text())["episodes"] >= 1:
            break
        time.sleep(0.02)
    os.kill(proc.pid, sig)
    proc.wait(timeout=30)
    written = json.loads(state.read_text())["episodes"]
    assert 1 <= written < 4, "the kill should land mid-collection"
    subprocess.run(cmd, check=True, stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
    ds = open_demos(out)
    assert ds.num_episodes == 4
    assert sorted(p.name for p in (out / "data").iterdir() if p.is_dir()) == ["0", "1", "2", "3"]
    assert not (out / ".staging").exists()
    reference = open_demos(dataset_dir)
    assert ds.episode_seeds.tolist() == reference.episode_seeds.tolist()
    for a, b in zip(_actions(out), _actions(dataset_dir), strict=True):
        np.testing.assert_array_equal(a, b)


def test_corrupt_episode_file_is_named(tmp_path, dataset_dir):
    import shutil

    copy = tmp_path / "corrupt"
    shutil.copytree(dataset_dir, copy)
    part = copy / "data" / "2" / "part-0.arrow"
    part.write_bytes(part.read_bytes()[: part.stat().st_size // 2])
    ds = open_demos(copy)
    ds.episode(1)  # the others still read
    with pytest.raises(DatasetError, match=r"data/2.*rerun the command that collected"):
        ds.episode(2)


def test_corrupt_or_missing_metadata_is_named(tmp_path, dataset_dir):
    import shutil

    copy = tmp_path / "broken"
    shutil.copytree(dataset_dir, copy)
    meta = copy / "data" / "metadata.json"
    meta.write_text(meta.read_text()[:100])
    with pytest.raises(DatasetError, match="metadata.json"):
        open_demos(copy)
    with pytest.raises(DatasetError, match="not a dataset"):
        open_demos(tmp_path / "nowhere")


def test_loader_works_without_pybullet_torch_or_minari(dataset_dir):
    code = f"""
import sys, importlib.abc
class NoBullet(importlib.abc.MetaPathFinder):
    def find_spec(self, name, path, target=None):
        if name.split(".")[0] in ("pybullet", "pybullet_data", "pybullet_utils", "torch",
                                   "minari"):
            raise ImportError("no " + name + " here")
sys.meta_path.insert(0, NoBullet())
from push_env.data import open_demos
ds = open_demos({str(dataset_dir)!r})
print(ds.frames().shape[0] == ds.num_frames, next(ds.transitions(2))["rgb"].shape,
      ds.segmentations().shape[0] == ds.num_frames,
      any(m in sys.modules for m in ("pybullet", "torch", "minari")))
"""
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True,
                         check=True).stdout.strip()
    assert out == f"True (2, {SIZE[0]}, {SIZE[1]}, 3) True False"
