"""Tiles of a fast reading remembered between frames (slot_repr.tiling.TileMemo) and the
median frame's tiles read once (slot_repr.tiling.BackgroundTiles): the same readings, fewer
tiles read, bounded memory."""

import numpy as np
import pytest
import torch

from slot_repr import tiling
from slot_repr.modules import to_model_input
from slot_repr.objects import FrozenObjects, memo_for
from slot_repr.registry import build
from slot_repr.slot_autoencoder import SlotAttentionConfig
from slot_repr.tiling import TileMemo, tile_layout
from slot_repr.wrappers import FrozenFeatures


def _model(**kw):
    torch.manual_seed(0)
    config = SlotAttentionConfig.of(**{
        "image_size": (16, 32), "num_slots": 3, "channels": 8, "encoder_layers": 2,
        "encoder_kernel": 3, "slot_dim": 16, "mlp_hidden": 16, "decoder_grid": (4, 8),
        "decoder_channels": 8, "train_crop": (8, 8), "inference": "fast",
        "posterior_sigma": 0.3, "tile_segments": 24, **kw})
    return build(config).eval()


def _episode(steps=4) -> np.ndarray:
    """uint8 frames ``[steps, 16, 32, 3]``: a fixed scene and a 3x3 patch moving right."""
    scene = np.random.default_rng(0).integers(0, 255, (16, 32, 3), np.uint8)
    frames = np.repeat(scene[None], steps, axis=0)
    for t in range(steps):
        frames[t, 2:5, 2 + 3 * t:5 + 3 * t] = 255
    return frames


def test_a_memo_reads_each_tile_once_and_changes_no_value():
    model = _model()
    x = to_model_input(torch.from_numpy(_episode()))
    plain = [model.read(frame[None]) for frame in x]
    memo = TileMemo()
    remembered = [model.read(frame[None], memo) for frame in x]
    for a, b in zip(plain, remembered, strict=True):
        assert torch.equal(a["masks"], b["masks"]) and torch.equal(a["slots"], b["slots"])
        assert a["count"].tolist() == b["count"].tolist()
    tiles = len(tile_layout((16, 32), (8, 8)).corners)
    # every tile of the first frame is read; later, only those the moving patch touched
    assert memo.misses < 2 * tiles and memo.hits + memo.misses == 4 * tiles
    assert memo.misses > tiles and len(memo) == memo.misses
    again = model.read(x, memo)  # the whole episode in one batch: all from the memo
    assert memo.misses < 2 * tiles and torch.equal(
        again["masks"], torch.cat([p["masks"] for p in plain]))


def test_a_batch_reads_a_tile_it_holds_twice_once():
    model = _model()
    x = to_model_input(torch.from_numpy(_episode(1))).repeat(3, 1, 1, 1)
    memo = TileMemo()
    out = model.read(x, memo)
    tiles = len(tile_layout((16, 32), (8, 8)).corners)
    assert memo.misses == tiles and memo.hits == 2 * tiles
    assert torch.equal(out["masks"][0], out["masks"][2])


def test_the_memo_holds_at_most_its_capacity_and_keeps_the_newest():
    model = _model()
    frames = np.random.default_rng(1).integers(0, 255, (6, 16, 32, 3), np.uint8)
    x = to_model_input(torch.from_numpy(frames))
    tiles = len(tile_layout((16, 32), (8, 8)).corners)
    memo = TileMemo(capacity=tiles + 5)
    for frame in x:
        model.read(frame[None], memo)
    assert len(memo) == tiles + 5
    misses = memo.misses
    model.read(x[-1:], memo)  # the last frame's tiles are the newest: still there
    assert memo.misses == misses
    model.read(x[:1], memo)  # the first frame's were dropped
    assert memo.misses > misses
    with pytest.raises(ValueError, match="capacity must be >= 1, got 0"):
        TileMemo(0)


def test_a_memo_applies_only_to_a_fast_reading_of_tiles_own_crops():
    assert isinstance(memo_for(_model(), 64), TileMemo)
    assert memo_for(_model(), 0) is None
    assert memo_for(_model(inference="tiled"), 64) is None
    context = _model(crop_context=True)
    assert memo_for(context, 64) is None
    with pytest.raises(ValueError, match="crop_context"):
        context.read(torch.zeros(1, 3, 16, 32), TileMemo())
    with pytest.raises(ValueError, match="tile_memo must be >= 0 tiles, got -1"):
        memo_for(_model(), -1)


def test_token_and_object_readers_give_the_same_values_with_and_without_a_memo():
    model, frames = _model(), _episode()
    with_memo = FrozenFeatures("slot_tokens", model, (16, 32), device="cpu", batch_size=2)
    without = FrozenFeatures("slot_tokens", model, (16, 32), device="cpu", batch_size=2,
                             tile_memo=0)
    np.testing.assert_array_equal(with_memo(frames), without(frames))
    assert with_memo._memo.hits > 0 and without._memo is None
    assert with_memo.settings() == without.settings()  # the memo is not what the values are
    objects = FrozenObjects(model, (16, 32), device="cpu")(frames)
    plain = FrozenObjects(model, (16, 32), device="cpu", tile_memo=0)(frames)
    for key, value in objects.items():
        np.testing.assert_array_equal(value, plain[key])


def _count_tiles_read(monkeypatch) -> list[int]:
    read, counts = tiling._read_crops, []

    def counted(model, crops, *args, **kwargs):
        counts.append(len(crops))
        return read(model, crops, *args, **kwargs)
    monkeypatch.setattr(tiling, "_read_crops", counted)
    return counts


def test_tiles_that_show_the_median_frame_are_read_once_and_change_no_value(monkeypatch):
    model, frames = _model(), _episode()
    model.fit_background(frames)  # the scene: the patch covers each pixel in one frame of 4
    x = to_model_input(torch.from_numpy(frames))
    counts = _count_tiles_read(monkeypatch)
    fast = [model.read(frame[None]) for frame in x]
    tiles = len(tile_layout((16, 32), (8, 8)).corners)
    assert counts[0] == tiles  # the median frame's tiles, once
    assert all(0 < n < tiles for n in counts[1:])  # then only those the patch touches
    assert model.background_tiles(x.device) is model.background_tiles(x.device)
    model.read_background_tiles = False
    for a, b in zip(fast, [model.read(frame[None]) for frame in x], strict=True):
        for key in ("masks", "slots", "count"):
            assert torch.equal(a[key], b[key])
    assert counts[-1] == tiles


def test_the_median_frames_reading_is_made_again_when_the_model_changes():
    model, frames = _model(), _episode()
    model.fit_background(frames)
    first = model.background_tiles(torch.device("cpu"))
    x = to_model_input(torch.from_numpy(frames[:1]))
    before = model.read(x)
    with torch.no_grad():
        model.slots_init.slots.add_(0.5)  # a weight changed in place: its version counter moves
    changed = model.background_tiles(torch.device("cpu"))
    assert changed is not first
    after = model.read(x)
    model.read_background_tiles = False  # every tile read with the changed weights
    plain = model.read(x)
    model.read_background_tiles = True
    assert torch.equal(after["slots"], plain["slots"])
    assert not torch.equal(after["slots"], before["slots"])
    model.fit_background(frames[::-1].copy())
    assert model.background_tiles(torch.device("cpu")) is not changed
    assert model.train().background_tiles(torch.device("cpu")) is None  # slot noise
    assert _model(crop_context=True).background_tiles(torch.device("cpu")) is None
