"""The whole-frame reading of a crop-trained Slot Attention model in one pass
(inference fast, slot_repr.tiling.read_fast), the crop_context training it matches, and
fine-tunes from a checkpoint (TrainConfig.init_from)."""


import numpy as np
import pytest
import torch
from synthetic import squares

from slot_repr.checkpoint import load_model
from slot_repr.metrics import binding
from slot_repr.modules import crop_frames, to_model_input
from slot_repr.registry import build
from slot_repr.slot_autoencoder import SlotAttentionConfig
from slot_repr.tiling import colour_posterior, segments, tile_layout
from slot_repr.training import TrainConfig, train


def _config(**kw) -> SlotAttentionConfig:
    return SlotAttentionConfig.of(**{"image_size": (16, 32), "num_slots": 3, "channels": 8,
                                  "encoder_layers": 2, "encoder_kernel": 3, "slot_dim": 16,
                                  "mlp_hidden": 16, "decoder_grid": (4, 8),
                                  "decoder_channels": 8, "train_crop": (8, 8),
                                  "crop_context": True, "inference": "fast",
                                  "tile_segments": 24, **kw})


def _frames(n=3, seed=0) -> torch.Tensor:
    rng = np.random.default_rng(seed)
    return to_model_input(torch.from_numpy(rng.integers(0, 255, (n, 16, 32, 3), np.uint8)))


def test_context_features_are_the_whole_frames_features_at_the_crop():
    torch.manual_seed(0)
    model = build(_config()).eval()
    image = _frames(4)
    # the frame's corners and edges (where the widened crop is shifted inside) and inside
    offset = torch.tensor([[0, 0], [8, 24], [4, 12], [0, 20]])
    with torch.no_grad():
        whole = model.features(image)
        context = model.context_features(image, offset)
        plain = model.features(crop_frames(image, offset, (8, 8)))
    torch.testing.assert_close(context, crop_frames(whole, offset, (8, 8)))
    # the zero padding of a lone crop is what differs (the reason for crop_context)
    assert not torch.allclose(plain, context, atol=1e-3)
    assert model.receptive_radius == 2


@pytest.mark.parametrize(("crop_context", "merge_colour"),
                         [(True, None), (False, None), (True, 0.3), (False, 0.3)])
def test_the_fast_reading_is_the_per_tile_reading_of_the_features_trained_on(crop_context,
                                                                              merge_colour):
    """Batching the tiles (and, with crop_context, gathering the whole frame's projections
    per tile) changes no number: each tile's slots and attention are those of bind on its
    own crop, with the features the model was trained on (and the colour gate sees each
    tile's own pixels)."""
    torch.manual_seed(0)
    model = build(_config(posterior_sigma=0.3, crop_context=crop_context,
                          tile_merge_colour=merge_colour)).eval()
    image = _frames(2)
    out = model.read(image)
    c = model.config
    layout = tile_layout(c.image_size, c.training.train_crop)
    corners = torch.from_numpy(layout.corners).long().repeat(len(image), 1)
    frames = image.repeat_interleave(len(layout.corners), dim=0)
    crops = crop_frames(frames, corners, c.training.train_crop)
    with torch.no_grad():
        features = model.context_features(frames, corners) if crop_context else None
        slots, attn = model.bind(crops, corners, features)
    attn = colour_posterior(attn, crops.flatten(2).transpose(1, 2), 0.3)
    expected = segments(attn.argmax(dim=1).view(-1, *c.training.train_crop), slots, layout,
                        c.num_slots, c.reading.tile_segments, c.reading.tile_merge_iou,
                        crops.permute(0, 2, 3, 1), merge_colour)
    torch.testing.assert_close(out["masks"], expected["masks"])
    torch.testing.assert_close(out["slots"], expected["slots"])
    assert out["count"].tolist() == expected["count"].tolist()


def test_a_fast_read_gives_padded_one_hot_segments_and_no_reconstruction():
    torch.manual_seed(0)
    model = build(_config()).eval()
    out = model.read(_frames(3))
    masks, slots = out["masks"], out["slots"]
    assert masks.shape == (3, 24, 16, 32) and slots.shape == (3, 24, 16)
    torch.testing.assert_close(masks.sum(dim=1), torch.ones(3, 16, 32))
    assert "recon" not in out
    area = masks.sum(dim=(2, 3))
    assert (slots[area == 0] == 0).all()
    for frame_area, count in zip(area, out["count"].tolist(), strict=True):
        assert (frame_area[:min(count, 24)] > 0).all() and (frame_area[count:] == 0).all()
    segmentation = np.zeros((3, 16, 32), dtype=np.int64)
    segmentation[:, 4:10, 4:12] = 1
    frames = np.random.default_rng(0).integers(0, 255, (3, 16, 32, 3), np.uint8)
    scores = binding(model, frames, segmentation, [0, 1])
    assert np.isfinite(scores["masks"]).all() and np.isnan(scores["recon_mse"]).all()
    bf16 = build(model.config.with_reading(read_bf16=True))
    bf16.load_state_dict(model.state_dict())
    assert bf16.eval().read(_frames(3))["masks"].shape == masks.shape
    tiled = build(model.config.with_reading(inference="tiled", read_bf16=True)).eval()
    tiled.load_state_dict(model.state_dict())
    read = tiled.read(_frames(3))
    assert read["masks"].shape == masks.shape and read["recon"].dtype == torch.float32


def test_fast_reading_and_crop_context_need_crops():
    with pytest.raises(ValueError, match="needs train_crop"):
        _config(train_crop=None, crop_context=False)
    with pytest.raises(ValueError, match="crop_context needs train_crop"):
        _config(train_crop=None, inference="whole")


def test_a_fine_tune_starts_from_the_checkpoints_weights_and_refuses_other_sizes(tmp_path):
    frames = np.random.default_rng(0).integers(0, 255, (32, 16, 32, 3), np.uint8)
    settings = dict(batch_size=4, warmup_steps=1, eval_every=2, checkpoint_every=2,
                    image_every=0, eval_frames=4, device="cpu")
    first = train(_config(crop_context=False, inference="tiled"), TrainConfig(steps=2, **settings),
                  tmp_path / "first", frames, frames[:4])
    tuned = train(_config(), TrainConfig(steps=1, lr=1e-12, init_from=str(tmp_path / "first"),
                                         **settings), tmp_path / "tuned", frames, frames[:4])
    for name, value in first.state_dict().items():  # a step at lr 1e-12 moves nothing
        torch.testing.assert_close(tuned.state_dict()[name], value, msg=name)
    assert load_model(tmp_path / "tuned")[0].config.training.crop_context
    with pytest.raises(ValueError, match="other sizes"):
        train(_config(slot_dim=8), TrainConfig(steps=1, init_from=str(tmp_path / "first"),
                                               **settings), tmp_path / "bad", frames, frames[:4])


def test_distilling_a_teachers_masks_makes_the_attention_give_them(tmp_path):
    """A crop_context student of a tiled teacher's weights: the KL divergence of its attention
    from the teacher's masks on the training crops falls with the distillation term."""
    frames = squares(32)[0]
    settings = dict(batch_size=8, warmup_steps=1, eval_every=120, checkpoint_every=120,
                    image_every=0, eval_frames=4, device="cpu")
    # the colour posterior makes even a barely trained teacher's masks confident
    train(_config(crop_context=False, inference="tiled", posterior_sigma=0.05),
          TrainConfig(steps=2, **settings), tmp_path / "teacher", frames, frames[:4])
    student = train(_config(), TrainConfig(steps=120, lr=5e-3, init_from=str(tmp_path / "teacher"),
                                           distill_from=str(tmp_path / "teacher"), **settings),
                    tmp_path / "student", frames, frames[:4])
    import json
    records = [json.loads(line) for line in (tmp_path / "student" / "metrics.jsonl").open()]
    assert "train/distill" in records[-1]
    teacher = load_model(tmp_path / "teacher")[0].eval()

    def divergence(model):
        model.train()
        torch.manual_seed(1)
        with torch.no_grad():
            loss, out = model.loss(to_model_input(torch.from_numpy(frames)),
                                   torch.Generator().manual_seed(0))
            masks = teacher.posterior(teacher(out["input"], out["offset"]), out["input"])
        masks = masks.flatten(2)
        return float((masks * (masks.clamp_min(1e-8).log()
                               - out["attn"].clamp_min(1e-8).log())).sum(1).mean())

    untrained = build(_config())
    untrained.load_state_dict(teacher.state_dict())
    assert divergence(student) < 0.9 * divergence(untrained)  # measured: 0.89 -> 0.75
    with pytest.raises(ValueError, match="same number of slots"):
        train(_config(num_slots=4), TrainConfig(steps=1, distill_from=str(tmp_path / "teacher"),
                                                **settings), tmp_path / "bad", frames, frames[:4])
