"""How a Slot Attention model reads whole frames: in tiles (slot_repr.tiling) and through the
mixture posterior (posterior_sigma)."""


import numpy as np
import pytest
import torch

from slot_repr.metrics import adjusted_rand_index, binding
from slot_repr.modules import to_model_input
from slot_repr.registry import build
from slot_repr.slot_autoencoder import SlotAttentionConfig
from slot_repr.tiling import merge_tiles, tile_corners, tile_layout


def _config(**kw) -> SlotAttentionConfig:
    return SlotAttentionConfig.of(**{"image_size": (16, 32), "num_slots": 3, "channels": 8,
                                  "slot_dim": 16, "mlp_hidden": 16, "decoder_grid": (4, 8),
                                  "decoder_channels": 8, "train_crop": (8, 8),
                                  "inference": "tiled", "tile_segments": 24, **kw})


def test_tiles_cover_the_frame_at_half_strides_and_each_pixel_has_the_nearest_centre():
    assert tile_corners((16, 36), (8, 8)).tolist()[:6] == [[0, 0], [0, 4], [0, 8], [0, 12],
                                                          [0, 16], [0, 20]]
    assert sorted({x for _, x in tile_corners((16, 36), (8, 8))})[-2:] == [24, 28]  # flush
    layout = tile_layout((16, 36), (8, 8))
    corners = layout.corners[layout.owner]  # [H, W, 2]
    ys, xs = np.mgrid[0:16, 0:36]
    assert ((layout.local[0] == ys - corners[..., 0]) & (layout.local[1] == xs - corners[..., 1])
            ).all()
    inner = (ys >= 4) & (ys < 12) & (xs >= 4) & (xs < 32)
    assert ((layout.local[0][inner] >= 2) & (layout.local[0][inner] < 6)).all()
    assert all(i < j for i, j, _, _ in layout.overlaps)
    # neighbours at half strides overlap: 8 around an inner tile
    inner_tile = int(np.flatnonzero((layout.corners == [4, 8]).all(axis=1))[0])
    assert sum(inner_tile in (i, j) for i, j, _, _ in layout.overlaps) == 8


def test_a_tile_stride_spaces_the_tiles_and_keeps_the_last_flush():
    assert sorted({y for y, _ in tile_corners((16, 32), (8, 8), 6)}) == [0, 6, 8]
    assert sorted({x for _, x in tile_corners((16, 32), (8, 8), 6)}) == [0, 6, 12, 18, 24]
    assert len(tile_layout((16, 32), (8, 8), 6).corners) < len(tile_layout((16, 32),
                                                                           (8, 8)).corners)
    with pytest.raises(ValueError, match="tile_stride must be in 1..7"):
        _config(tile_stride=8)


@pytest.mark.parametrize("stride", [None, 6])
def test_merging_tiles_recovers_a_partition_whatever_the_slot_order_of_each_tile(stride):
    truth = np.zeros((16, 32), dtype=np.int64)
    truth[2:7, 3:20] = 1  # spans several tiles
    truth[9:14, 22:30] = 2
    truth[10:16, 0:6] = 3
    layout = tile_layout(truth.shape, (8, 8), stride)
    rng = np.random.default_rng(0)
    labels = np.stack([rng.permutation(4)[truth[y:y + 8, x:x + 8]]  # each tile its own order
                       for y, x in layout.corners])
    segments = merge_tiles(labels, layout, 4, 0.5)
    assert adjusted_rand_index(truth.ravel(), segments.ravel()) == 1.0
    assert segments.max() == 3
    assert (segments == 0).sum() == (truth == 0).sum()  # segment 0 is the largest
    # Tiles that disagree a little on their overlaps merge at 0.5, not at a near-1 threshold.
    noisy = labels.copy()
    flip = rng.random(noisy.shape) < 0.05
    noisy[flip] = rng.integers(0, 4, flip.sum())
    assert adjusted_rand_index(truth.ravel(), merge_tiles(noisy, layout, 4, 0.5).ravel()) > 0.8
    assert merge_tiles(noisy, layout, 4, 0.99).max() > 10


def _block_on_table(layout, rng):
    """A red block on a grey table, each tile's slots in its own order, and the top-left
    tile binding the block and the table into one slot (the failure that chains)."""
    truth = np.zeros((16, 32), dtype=np.int64)
    truth[2:7, 3:20] = 1
    labels = np.stack([rng.permutation(4)[truth[y:y + 8, x:x + 8]] for y, x in layout.corners])
    labels[0] = 2  # corner (0, 0): one slot over block and table
    colour = np.array([[0.2, 0.2, 0.2], [1.0, 0.0, 0.0]])[truth]
    colours = np.stack([colour[y:y + 8, x:x + 8] for y, x in layout.corners])
    return truth, labels, colours


def test_a_colour_gate_stops_a_mixed_slot_from_chaining_a_block_into_the_table():
    layout = tile_layout((16, 32), (8, 8))
    truth, labels, colours = _block_on_table(layout, np.random.default_rng(0))
    plain = merge_tiles(labels, layout, 4, 0.5)
    # at IoU alone the mixed slot joins the block's neighbours and the table's: one segment
    assert plain[4, 15] == plain[12, 28]
    gated = merge_tiles(labels, layout, 4, 0.5, colours, 0.15)
    assert gated[4, 15] != gated[12, 28]
    block = gated[truth == 1]
    mine = np.bincount(block).argmax()
    assert (gated == mine)[truth == 0].sum() == 0  # the block's segment holds no table
    assert (block == mine).mean() > 0.8  # all of it but the pixels the mixed tile owns
    with pytest.raises(ValueError, match="merge_colour needs the tiles' colours"):
        merge_tiles(labels, layout, 4, 0.5, None, 0.15)


def test_a_colour_gate_only_splits_segments():
    """Gating removes merges, never adds one: each gated segment lies inside one plain one."""
    layout = tile_layout((16, 32), (8, 8))
    rng = np.random.default_rng(1)
    labels = rng.integers(0, 4, (len(layout.corners), 8, 8))
    labels[:, :, 4:] = labels[:, :, :1]  # some agreement on the overlaps, so that merges happen
    colours = rng.random((len(layout.corners), 8, 8, 3))
    plain = merge_tiles(labels, layout, 4, 0.3)
    for gate in (0.05, 0.3, 10.0):
        gated = merge_tiles(labels, layout, 4, 0.3, colours, gate)
        m = plain.max() + 1
        inside = np.bincount(gated.ravel() * m + plain.ravel(), minlength=(gated.max() + 1) * m)
        assert (np.count_nonzero(inside.reshape(-1, m), axis=1) == 1).all()
    np.testing.assert_array_equal(merge_tiles(labels, layout, 4, 0.3, colours, 10.0), plain)
    assert merge_tiles(labels, layout, 4, 0.3, colours, 0.05).max() > plain.max()


def test_a_tiled_model_reads_whole_frames_into_padded_segments_and_probe_inputs():
    torch.manual_seed(0)
    model = build(_config()).eval()
    frames = np.random.default_rng(0).integers(0, 255, (3, 16, 32, 3), dtype=np.uint8)
    image = to_model_input(torch.from_numpy(frames))
    out = model.read(image)
    masks, slots = out["masks"], out["slots"]
    assert masks.shape == (3, 24, 16, 32) and slots.shape == (3, 24, 16)
    torch.testing.assert_close(masks.sum(dim=1), torch.ones(3, 16, 32))
    assert set(masks.unique().tolist()) <= {0.0, 1.0}
    assert out["recon"].shape == image.shape and (out["count"] >= 1).all()
    for frame, count in zip(masks, out["count"].tolist(), strict=True):
        used = min(count, 24)
        area = frame.sum(dim=(1, 2))
        assert (area[:used] > 0).all() and (area[used:] == 0).all()  # padding is empty
        assert (area[:used - 1].diff() <= 0).all()  # by area
    assert (slots[masks.sum(dim=(2, 3)) == 0] == 0).all()
    inputs = model.probe_inputs(image)
    assert inputs["centres"].shape == (3, 24, 2) and inputs["slot_set"].shape == (3, 24, 25)
    torch.testing.assert_close(model.masks(image), masks)  # deterministic
    # The tiled reconstruction is each pixel's owner tile's: in the top-left 4x4 block that is
    # the first tile.
    first = model(image[:, :, :8, :8], torch.zeros(3, 2, dtype=torch.long))
    torch.testing.assert_close(out["recon"][:, :, :4, :4], first["recon"][:, :, :4, :4])


def test_binding_reads_a_tiled_model_beside_as_many_fixed_regions_as_its_segments():
    torch.manual_seed(0)
    model = build(_config()).eval()
    frames = np.random.default_rng(1).integers(0, 255, (2, 16, 32, 3), dtype=np.uint8)
    segmentation = np.zeros((2, 16, 32), dtype=np.int64)
    segmentation[:, 4:10, 4:12] = 1
    scores = binding(model, frames, segmentation, [0, 1])
    assert "attention" not in scores  # no whole-frame attention map when tiled
    assert np.isfinite(scores["masks"]).all() and np.isfinite(scores["fixed_regions"]).all()
    whole = binding(build(_config().with_reading(inference="whole")).eval(), frames,
                    segmentation, [0, 1])
    assert "attention" in whole


def test_tiled_inference_needs_crops_and_sane_settings():
    with pytest.raises(ValueError, match="needs train_crop"):
        _config(train_crop=None)
    with pytest.raises(ValueError, match="inference must be"):
        _config(inference="strips")
    with pytest.raises(ValueError, match="tile_merge_iou"):
        _config(tile_merge_iou=1.0)
    with pytest.raises(ValueError, match="tile_merge_colour must be > 0 .* got 0.0"):
        _config(tile_merge_colour=0.0)


def test_the_posterior_gives_each_pixel_to_the_slot_that_draws_its_colour():
    model = build(_config(inference="whole", posterior_sigma=0.2))
    image = torch.zeros(1, 3, 2, 2)
    image[0, :, 0, 0] = 1.0  # one white pixel on black
    slot_rgb = torch.stack([torch.ones(3, 2, 2), torch.zeros(3, 2, 2),
                            torch.full((3, 2, 2), -1.0)])[None]  # white, black, far off
    masks = torch.tensor([0.45, 0.45, 0.1])[None, :, None, None].expand(1, 3, 2, 2)
    out = {"masks": masks, "slot_rgb": slot_rgb}
    posterior = model.posterior(out, image)
    torch.testing.assert_close(posterior.sum(dim=1), torch.ones(1, 2, 2))
    assert posterior[0, 0, 0, 0] > 0.99 and (posterior[0, 1].flatten()[1:] > 0.99).all()
    off = build(_config(inference="whole"))
    assert off.posterior(out, image) is masks  # 0: the decoder's masks, untouched
    # read() applies it: the masks it returns are the posterior of the model's own output
    frames = torch.rand(2, 3, 16, 32) * 2 - 1
    raw = model(frames)
    torch.testing.assert_close(model.read(frames)["masks"], model.posterior(raw, frames))
    with pytest.raises(ValueError, match="posterior_sigma"):
        _config(posterior_sigma=-1.0)
