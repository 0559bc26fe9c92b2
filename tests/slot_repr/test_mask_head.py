"""The fast reading's mask head (slot_repr.mask_head, inference fast-head): what an untrained
head reads, what training teaches it, how a model carries it."""

import numpy as np
import pytest
import torch
from synthetic import squares

from slot_repr.checkpoint import load_model, save_checkpoint
from slot_repr.mask_head import (
    TILES_PER_CHUNK,
    MaskHead,
    MaskHeadTraining,
    Tiles,
    _box_mean,
    agreement,
    pixel_features,
    teacher_tiles,
    train_mask_head,
)
from slot_repr.modules import crop_frames, to_model_input
from slot_repr.registry import build
from slot_repr.slot_autoencoder import SlotAttentionConfig, with_reading
from slot_repr.tiling import TileMemo, segments, tile_layout


def _config(**kw) -> SlotAttentionConfig:
    return SlotAttentionConfig.of(**{"image_size": (16, 32), "num_slots": 3, "channels": 8,
                                  "encoder_layers": 2, "encoder_kernel": 3, "slot_dim": 16,
                                  "mlp_hidden": 16, "decoder_grid": (4, 8),
                                  "decoder_channels": 8, "train_crop": (8, 8),
                                  "inference": "fast", "posterior_sigma": 0.4,
                                  "tile_segments": 24, **kw})


def _tiles(n=4, seed=0):
    rng = np.random.default_rng(seed)
    attn = torch.from_numpy(rng.random((n, 3, 64))).float().softmax(dim=1)
    colours = torch.from_numpy(rng.uniform(-1, 1, (n, 64, 3))).float()
    return attn, colours


def test_an_untrained_head_reads_as_the_colour_posterior_it_corrects():
    attn, colours = _tiles()
    torch.manual_seed(0)
    logits = MaskHead()(attn, colours)
    torch.testing.assert_close(logits, pixel_features(attn, colours)[2])
    with pytest.raises(ValueError, match="hidden widths must be >= 1"):
        MaskHead(())


def test_the_neighbourhood_mean_is_the_2d_mean_over_the_clipped_window():
    maps = torch.randn(2, 3, 36)
    expected = torch.nn.functional.avg_pool2d(maps.view(6, 1, 6, 6), 5, 1, 2,
                                              count_include_pad=False).view(2, 3, 36)
    torch.testing.assert_close(_box_mean(maps, 6), expected)


def test_the_posterior_prefers_the_slot_whose_core_has_the_pixels_colour():
    """Two slots share a pixel's attention; the one whose attention core is that colour
    takes it."""
    attn = torch.full((1, 2, 4), 0.5)
    attn[0, 0, 0], attn[0, 1, 0] = 0.9, 0.1  # slot 0's core: pixel 0 (red)
    attn[0, 0, 1], attn[0, 1, 1] = 0.1, 0.9  # slot 1's core: pixel 1 (blue)
    colours = torch.tensor([[[1.0, -1, -1], [-1, -1, 1.0], [1.0, -1, -1], [-1, -1, 1.0]]])
    posterior = pixel_features(attn, colours)[2]
    assert posterior.argmax(dim=1).tolist() == [[0, 1, 0, 1]]


def test_the_teachers_labels_are_the_decoders_posterior_of_the_fast_readings_slots():
    torch.manual_seed(0)
    model = build(_config()).eval()
    frames, _ = squares(2)
    tiles = teacher_tiles(model, frames, 0.2)
    assert len(tiles) == 2 * 21 and tiles.attn.shape == (42, 3, 64)
    c = model.config
    corners = torch.from_numpy(tile_layout(c.image_size, (8, 8)).corners).long()
    image = to_model_input(torch.from_numpy(frames[1:]))
    crops = crop_frames(image.repeat_interleave(len(corners), 0), corners, (8, 8))
    with torch.no_grad():
        out = model(crops, corners)
    teacher = with_reading(model, {"posterior_sigma": 0.2})
    expected = teacher.posterior(out, crops).argmax(dim=1).flatten(1)
    # the tiles are bound under bf16 where the CPU has it: nearly all labels agree
    assert (tiles.labels[21:].long() == expected).float().mean() > 0.95


def test_training_teaches_the_head_a_teacher_it_can_learn():
    """A teacher whose labels are a sharper colour posterior than the head's own (sigma 0.1
    against 0.4): the loss falls, and on held-out tiles the head gives the teacher's label
    to the pixels the posterior it starts from misses (most of them)."""
    def tiles(seed):
        attn, colours = _tiles(256, seed)
        scalars = pixel_features(attn, colours)[0]
        log_attn, error = scalars[0] * 6, scalars[2]
        labels = (log_attn - error / (2 * 0.1 ** 2)).argmax(dim=1).to(torch.uint8)
        return Tiles(attn.half(), colours.half(), labels)

    train, unseen = tiles(0), tiles(1)
    head, log = train_mask_head(train, MaskHeadTraining(steps=300, batch_tiles=32, lr=1e-2,
                                                        log_every=100))
    assert [m["step"] for m in log] == [100, 200, 300]
    assert log[-1]["train/cross_entropy"] < 0.7 * log[0]["train/cross_entropy"]
    before, after = agreement(None, unseen), agreement(head, unseen)
    assert 1 - after < 0.25 * (1 - before), (before, after)


def test_a_fast_head_model_reads_its_tiles_with_the_head_and_through_a_memo():
    torch.manual_seed(0)
    fast = build(_config()).eval()
    with pytest.raises(ValueError, match="needs the model's trained mask head"):
        with_reading(fast, {"inference": "fast-head"})
    model = build(_config(inference="fast-head")).eval()
    torch.nn.init.normal_(model.mask_head.rest[-1].weight)  # a head that changes labels
    image = to_model_input(torch.from_numpy(squares(2)[0]))
    out = model.read(image)
    c = model.config
    layout = tile_layout(c.image_size, c.training.train_crop)
    corners = torch.from_numpy(layout.corners).long().repeat(len(image), 1)
    crops = crop_frames(image.repeat_interleave(len(layout.corners), 0), corners, (8, 8))
    with torch.no_grad():
        slots, attn = model.bind(crops, corners)
        labels = model.mask_head(attn, crops.flatten(2).transpose(1, 2)).argmax(dim=1)
    expected = segments(labels.view(-1, 8, 8), slots, layout, 3, 24, 0.5)
    torch.testing.assert_close(out["masks"], expected["masks"])
    memo = TileMemo()
    torch.testing.assert_close(model.read(image, memo)["masks"], out["masks"])
    first = memo.hits
    torch.testing.assert_close(model.read(image, memo)["masks"], out["masks"])
    assert memo.hits - first == len(corners)  # the second read all from the memo
    # the reading without the head drops its weights; the head changed what was read
    plain = with_reading(model, {"inference": "fast"})
    assert not hasattr(plain, "mask_head")
    assert not torch.equal(plain.read(image)["masks"], out["masks"])


def test_a_fast_head_checkpoint_reloads_with_its_head(tmp_path):
    torch.manual_seed(0)
    model = build(_config(inference="fast-head")).eval()
    torch.nn.init.normal_(model.mask_head.rest[-1].weight)
    save_checkpoint(tmp_path / "run", model, 3)
    loaded, _ = load_model(tmp_path / "run")
    image = to_model_input(torch.from_numpy(squares(1)[0]))
    torch.testing.assert_close(loaded.eval().read(image)["masks"], model.read(image)["masks"])


def test_training_settings_are_checked():
    with pytest.raises(ValueError, match="lr > 0"):
        MaskHeadTraining(lr=0)
    with pytest.raises(ValueError, match="frames must be >= 2"):
        MaskHeadTraining(frames=1)


def test_a_checkpoint_made_from_another_holds_only_what_it_adds(tmp_path):
    """weights_from: the head's checkpoint stores the head, reads the rest from its source
    (found from its own folder), and its digest follows the source's weights."""
    from safetensors.torch import load_file, save_file

    from slot_repr.checkpoint import CheckpointError, weight_files
    from slot_repr.feature_cache import encoder_digest

    torch.manual_seed(0)
    source = build(_config()).eval()
    base = save_checkpoint(tmp_path / "source", source, 3)
    model = with_reading(build(_config(inference="fast-head")).eval(), {})
    model.load_state_dict({**source.state_dict(), **{f"mask_head.{k}": v for k, v in
                                                      model.mask_head.state_dict().items()}})
    path = save_checkpoint(tmp_path / "head", model, 3, weights_from=base)
    assert set(load_file(path / "model.safetensors")) == {
        f"mask_head.{k}" for k in model.mask_head.state_dict()}
    assert weight_files(path) == [base / "model.safetensors", path / "model.safetensors"]
    loaded, _ = load_model(tmp_path / "head")
    for name, value in model.state_dict().items():
        torch.testing.assert_close(loaded.state_dict()[name], value, msg=name)
    digest = encoder_digest(path)
    state = load_file(base / "model.safetensors")
    first = sorted(state)[0]
    save_file({**state, first: state[first] + 1}, str(base / "model.safetensors"))
    assert encoder_digest(path) != digest  # another source: another cache key
    (tmp_path / "source").rename(tmp_path / "moved")
    with pytest.raises(CheckpointError, match="which is missing"):
        load_model(path)
    other = build(_config()).eval()  # weights that are not the source's are refused
    with pytest.raises(ValueError, match="weights are not"):
        save_checkpoint(tmp_path / "bad", other, 3,
                        weights_from=tmp_path / "moved" / "step_00000003")


def test_the_heads_split_channels_first_layers_are_one_mlp_on_each_pixels_features():
    """The head as written (first layer split by what varies, channels first, a few tiles at
    a time) equals the plain MLP on each pixel-slot row of all 11 inputs."""
    attn, colours = _tiles(2 * TILES_PER_CHUNK + 3)
    torch.manual_seed(0)
    head = MaskHead()
    torch.nn.init.normal_(head.rest[-1].weight, std=0.3)
    scalars, mean, posterior = pixel_features(attn, colours)
    n, k, p = attn.shape
    rows = torch.cat([scalars.permute(1, 2, 3, 0), colours[:, None].expand(n, k, p, 3),
                      mean[:, :, None].expand(n, k, p, 3)], dim=-1)
    first = torch.nn.Linear(11, 16)
    with torch.no_grad():
        first.weight.copy_(torch.cat([head.scalars.weight, head.pixel.weight,
                                      head.slot.weight], dim=1))
        first.bias.copy_(head.scalars.bias)
        expected = posterior + head.rest(first(rows)).squeeze(-1)
        torch.testing.assert_close(head(attn, colours), expected, rtol=1e-5, atol=1e-5)
