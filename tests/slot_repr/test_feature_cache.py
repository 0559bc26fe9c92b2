"""slot_repr.feature_cache: one float16 entry per (encoder bytes, settings, source); hits,
misses, corrupt entries recomputed, and the env-side wrapper giving the cached values."""

import json
import threading
import time

import gymnasium as gym
import numpy as np
import pytest
import torch
from gymnasium import spaces

from slot_repr import SlotAttentionAutoEncoder, SlotAttentionConfig, load_encoder, save_checkpoint
from slot_repr.feature_cache import cached_features, encoder_digest
from slot_repr.wrappers import FrozenFeatures, vector

FRAME = (16, 32)


def _save(path, seed=0):
    torch.manual_seed(seed)
    model = SlotAttentionAutoEncoder(SlotAttentionConfig(
        image_size=(8, 16), num_slots=2, channels=4, slot_dim=4, mlp_hidden=4,
        decoder_grid=(4, 8), decoder_channels=4))
    save_checkpoint(path, model, step=0)
    return path


@pytest.fixture
def encoder_dir(tmp_path):
    return _save(tmp_path / "enc")


@pytest.fixture
def frames():
    return np.random.default_rng(0).integers(0, 256, (50, *FRAME, 3), dtype=np.uint8)


def _features(path, **kwargs):
    return FrozenFeatures("slot_features", load_encoder(path), FRAME, device="cpu",
                          dtype=np.float16, **{"feature_size": (4, 8), **kwargs})


def _cache(features, frames, cache, encoder, source=None):
    calls = []

    def chunks():  # episode-like chunks of uneven lengths
        calls.append(1)
        return (frames[a:b] for a, b in ((0, 7), (7, 30), (30, len(frames))))

    entry = cached_features(features, chunks, len(frames), cache, encoder, source)
    assert entry.computed == bool(calls)
    return entry


def test_a_miss_encodes_and_a_hit_reads_the_same_values(encoder_dir, frames, tmp_path):
    features = _features(encoder_dir)
    first = _cache(features, frames, tmp_path / "cache", encoder_dir)
    assert first.computed and first.features.dtype == np.float16
    assert first.features.shape == (50, 4, 4, 8)
    np.testing.assert_array_equal(first.features, features(frames))
    again = _cache(_features(encoder_dir), frames, tmp_path / "cache", encoder_dir)
    assert not again.computed and again.key == first.key
    np.testing.assert_array_equal(again.features, first.features)
    meta = json.loads((tmp_path / "cache" / f"{first.key}.json").read_text())
    assert meta["shape"] == [50, 4, 4, 8] and meta["dtype"] == "float16"
    assert meta["encoder"]["sha256"] == encoder_digest(encoder_dir)
    assert sorted(p.name for p in (tmp_path / "cache").iterdir()) == [
        f".{first.key}.lock", f"{first.key}.json", f"{first.key}.npy"]  # no temporary left


def test_changed_checkpoint_bytes_settings_or_source_give_new_keys(encoder_dir, frames,
                                                                   tmp_path):
    cache = tmp_path / "cache"
    base = _cache(_features(encoder_dir), frames, cache, encoder_dir)
    keys = {base.key}
    for features, source in ((_features(encoder_dir, feature_size="native"), None),
                             (_features(encoder_dir, concat_rgb=True), None),
                             (_features(encoder_dir), {"episodes": 3})):
        entry = _cache(features, frames, cache, encoder_dir, source)
        assert entry.computed and entry.key not in keys
        keys.add(entry.key)
    _save(encoder_dir, seed=1)  # retrained in place: same path, other bytes
    changed = _cache(_features(encoder_dir), frames, cache, encoder_dir)
    assert changed.computed and changed.key not in keys
    assert not np.array_equal(changed.features, base.features)
    assert (cache / f"{base.key}.npy").is_file()  # the old entry stays, unused


@pytest.mark.parametrize("damage", ["truncate", "flip", "json", "remove_npy"])
def test_a_damaged_entry_is_computed_again(encoder_dir, frames, tmp_path, damage):
    cache = tmp_path / "cache"
    first = _cache(_features(encoder_dir), frames, cache, encoder_dir)
    expected = np.array(first.features)
    npy, meta = cache / f"{first.key}.npy", cache / f"{first.key}.json"
    del first
    data = npy.read_bytes()
    if damage == "truncate":
        npy.write_bytes(data[:len(data) // 2])
    elif damage == "flip":
        npy.write_bytes(data[:-1] + bytes([data[-1] ^ 1]))
    elif damage == "json":
        meta.write_text(meta.read_text()[:20])
    else:
        npy.unlink()
    again = _cache(_features(encoder_dir), frames, cache, encoder_dir)
    assert again.computed
    np.testing.assert_array_equal(again.features, expected)
    assert not _cache(_features(encoder_dir), frames, cache, encoder_dir).computed


def test_the_next_writer_removes_a_killed_writers_temporary(encoder_dir, frames, tmp_path):
    """A writer killed mid-encoding (kill -9) leaves its temporary; the next writer of that
    entry removes it, and leaves another entry's (whose writer may be alive) alone."""
    cache = tmp_path / "cache"
    first = _cache(_features(encoder_dir), frames, cache, encoder_dir)
    key = first.key
    del first
    (cache / f"{key}.npy").unlink()
    stale = cache / f".{key}.npy.999999.1.tmp"
    other = cache / ".0123456789abcdef01234567.npy.999999.1.tmp"
    stale.write_bytes(b"half an encoding")
    other.write_bytes(b"another entry, being written")
    assert _cache(_features(encoder_dir), frames, cache, encoder_dir).computed
    assert not stale.exists() and other.exists()


def test_bad_calls_leave_nothing_behind(encoder_dir, frames, tmp_path):
    cache = tmp_path / "cache"
    with pytest.raises(ValueError, match="yielded 50 frames, num_frames=51"):
        cached_features(_features(encoder_dir), lambda: [frames], 51, cache, encoder_dir)
    assert [p.name for p in cache.iterdir() if p.suffix != ".lock"] == []
    f32 = FrozenFeatures("slot_features", load_encoder(encoder_dir), FRAME, device="cpu")
    with pytest.raises(ValueError, match="dtype=np.float16"):
        cached_features(f32, lambda: [frames], 50, cache, encoder_dir)


def test_two_callers_of_one_missing_entry_encode_it_once(encoder_dir, frames, tmp_path):
    """The second caller arrives while the first encodes: it waits for the entry and reads it
    (without the lock it would find the entry missing and encode the frames again)."""
    cache, calls, encoding = tmp_path / "cache", [], threading.Event()
    second_started = threading.Event()

    def slow_chunks():
        calls.append(1)
        encoding.set()
        second_started.wait(10)
        time.sleep(0.5)  # the second caller reaches the entry meanwhile
        return iter([frames])

    results = {}

    def call(name, chunks):
        results[name] = cached_features(_features(encoder_dir), chunks, len(frames), cache,
                                        encoder_dir)

    first = threading.Thread(target=call, args=("first", slow_chunks))
    first.start()
    assert encoding.wait(10)
    second = threading.Thread(target=call, args=("second", slow_chunks))
    second.start()
    second_started.set()
    first.join(30)
    second.join(30)
    assert len(calls) == 1
    assert results["first"].computed and not results["second"].computed
    np.testing.assert_array_equal(results["second"].features, results["first"].features)


def test_frames_beside_features_are_put_beside_a_cached_entry_of_the_maps(encoder_dir, frames,
                                                                          tmp_path):
    """A concat_rgb entry whose maps the cache holds is those maps beside the frames, with no
    encoder call, and equals the one encoded from scratch; without the maps entry (or with a
    corrupt one) it is encoded."""
    maps = _cache(_features(encoder_dir), frames, tmp_path / "c", encoder_dir)
    derived_features = _features(encoder_dir, concat_rgb=True)
    derived_features._encoding = None  # an encoder call would raise
    derived = _cache(derived_features, frames, tmp_path / "c", encoder_dir)
    encoded = _cache(_features(encoder_dir, concat_rgb=True), frames, tmp_path / "fresh",
                     encoder_dir)
    assert derived.key == encoded.key != maps.key
    np.testing.assert_array_equal(derived.features, encoded.features)
    np.testing.assert_array_equal(derived.features[:, 3:], maps.features)
    meta = lambda e: json.loads(e.path.with_suffix(".json").read_text())  # noqa: E731
    assert meta(derived)["maps_from"] == maps.key and meta(encoded)["maps_from"] is None
    maps.path.write_bytes(maps.path.read_bytes()[:-8])  # truncated: not read from
    derived.path.unlink()
    again = _cache(_features(encoder_dir, concat_rgb=True), frames, tmp_path / "c", encoder_dir)
    assert meta(again)["maps_from"] is None
    np.testing.assert_array_equal(again.features, encoded.features)


def test_an_entry_of_the_first_frames_gives_them_to_a_longer_source(encoder_dir, frames,
                                                                     tmp_path, caplog):
    """A source that begins with an entry's frames (``begins_with``) takes their values from
    it and encodes the rest: the same values as encoding all; an entry whose first chunk
    differs after all, or one begins_with rejects, is not used."""
    cache = tmp_path / "c"
    first = cached_features(_features(encoder_dir), lambda: [frames[:30]], 30, cache,
                            encoder_dir, {"n": 30})
    whole = _cache(_features(encoder_dir), frames, tmp_path / "fresh", encoder_dir, {"n": 50})
    extends = lambda source: source == {"n": 30}  # noqa: E731
    chunks = lambda: (frames[a:b] for a, b in ((0, 7), (7, 30), (30, 50)))  # noqa: E731
    longer = cached_features(_features(encoder_dir), chunks, 50, cache, encoder_dir, {"n": 50},
                             begins_with=extends)
    np.testing.assert_array_equal(longer.features, whole.features)
    meta = json.loads(longer.path.with_suffix(".json").read_text())
    assert meta["prefix_from"] == first.key
    # its chunks beyond the first were not encoded: a model that gives other values there
    # would show them (the first chunk is encoded once, to check the entry)
    longer.path.unlink()
    calls, features = [], _features(encoder_dir)
    encode = features._encoding
    features._encoding = lambda rgb, read: calls.append(len(rgb)) or encode(rgb, read)
    cached_features(features, chunks, 50, cache, encoder_dir, {"n": 50}, begins_with=extends)
    assert calls == [7, 20]  # the check of chunk 1, then the frames after the entry's 30
    # a first chunk that encodes otherwise: the entry is not the same frames
    longer.path.unlink()
    other = frames.copy()
    other[0] = 255 - other[0]
    with caplog.at_level("WARNING"):
        again = cached_features(_features(encoder_dir), lambda: iter([other[:7], other[7:]]),
                                50, cache, encoder_dir, {"n": 50}, begins_with=extends)
    assert "differs on their first chunk" in caplog.text
    assert json.loads(again.path.with_suffix(".json").read_text())["prefix_from"] is None
    np.testing.assert_array_equal(again.features, _features(encoder_dir)(other))
    rejected = cached_features(_features(encoder_dir), chunks, 50, cache, encoder_dir,
                               {"n": 51}, begins_with=lambda source: False)
    assert json.loads(rejected.path.with_suffix(".json").read_text())["prefix_from"] is None


def test_the_env_side_wrapper_adds_the_cached_values(encoder_dir, frames, tmp_path):
    """A frame encoded by a vector env's wrapper (batches of 2) equals its cached float16
    value (encoded in chunks of 7, 23 and 20); tests/tools replays dataset frames in envs."""
    entry = _cache(_features(encoder_dir, concat_rgb=True), frames, tmp_path / "c", encoder_dir)
    space = spaces.Dict({"rgb": spaces.Box(0, 255, frames.shape[1:], np.uint8)})
    envs = gym.vector.SyncVectorEnv([lambda: _StaticEnv(space)] * 2)
    wrapper = vector.FeatureWrapper(envs, _features(encoder_dir, concat_rgb=True))
    assert wrapper.single_observation_space["slot_features"].dtype == np.float16
    got = [wrapper.observations({"rgb": frames[i:i + 2]})["slot_features"]
           for i in range(0, len(frames), 2)]
    np.testing.assert_array_equal(np.concatenate(got), entry.features)


class _StaticEnv(gym.Env):
    def __init__(self, space):
        self.observation_space, self.action_space = space, spaces.Discrete(1)


@pytest.mark.slow
def test_worker_processes_encode_the_same_values_in_order(encoder_dir, frames, tmp_path):
    features = _features(encoder_dir)
    chunks = [frames[a:b] for a, b in ((0, 3), (3, 20), (20, 21), (21, 50))]
    done = []
    here = cached_features(features, lambda: iter(chunks), len(frames), tmp_path / "one",
                           encoder_dir)
    spread = cached_features(features, lambda: iter(chunks), len(frames), tmp_path / "two",
                             encoder_dir, progress=done.append, workers=2)
    assert spread.computed and spread.key == here.key and done == [3, 17, 1, 29]
    np.testing.assert_array_equal(spread.features, here.features)
    with pytest.raises(ValueError, match="workers must be >= 1, got 0"):
        cached_features(features, lambda: iter(chunks), len(frames), tmp_path / "x",
                        encoder_dir, workers=0)


class _Counting:
    """A FrozenFeatures that counts the frames it encodes."""

    def __init__(self, features):
        self.features, self.frames = features, 0

    def __getattr__(self, name):
        return getattr(self.features, name)

    def __call__(self, chunk):
        self.frames += len(chunk)
        return self.features(chunk)


def test_an_interrupted_encoding_resumes_from_its_last_whole_chunk(encoder_dir, frames,
                                                                   tmp_path):
    cache = tmp_path / "cache"
    bounds = ((0, 7), (7, 30), (30, 41), (41, 50))

    def interrupted():  # Ctrl-C while the third chunk is read
        yield frames[0:7]
        yield frames[7:30]
        raise KeyboardInterrupt

    first = _Counting(_features(encoder_dir))
    with pytest.raises(KeyboardInterrupt):
        cached_features(first, interrupted, len(frames), cache, encoder_dir)
    left = sorted(p.name for p in cache.iterdir() if not p.name.endswith(".lock"))
    assert [p.split(".", 2)[-1] for p in left] == ["npy.partial", "npy.progress.json"]
    again = _Counting(_features(encoder_dir))
    done = []
    entry = cached_features(again, lambda: (frames[a:b] for a, b in bounds), len(frames),
                            cache, encoder_dir, progress=done.append)
    assert entry.computed and again.frames == 20 and done == [30, 11, 9]  # 30 were on disk
    whole = _cache(_features(encoder_dir), frames, tmp_path / "whole", encoder_dir)
    np.testing.assert_array_equal(entry.features, whole.features)
    assert sorted(p.name for p in cache.iterdir() if not p.name.endswith(".lock")) == \
        [f"{entry.key}.json", f"{entry.key}.npy"]


def test_a_partial_file_of_another_shape_is_started_over(encoder_dir, frames, tmp_path):
    cache = tmp_path / "cache"
    key = _cache(_features(encoder_dir), frames, tmp_path / "probe", encoder_dir).key
    cache.mkdir()
    np.lib.format.open_memmap(cache / f".{key}.npy.partial", mode="w+", dtype=np.float16,
                              shape=(3, 1))
    (cache / f".{key}.npy.progress.json").write_text('{"shape": [3, 1], "chunks": 1, '
                                                      '"frames": 3}')
    entry = _cache(_features(encoder_dir), frames, cache, encoder_dir)
    np.testing.assert_array_equal(entry.features, _cache(_features(encoder_dir), frames,
                                                         tmp_path / "probe",
                                                         encoder_dir).features)
