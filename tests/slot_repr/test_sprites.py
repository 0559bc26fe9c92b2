import numpy as np
import pytest
import torch

from slot_repr.metrics import fg_ari, region_masks
from slot_repr.modules import to_model_input
from slot_repr.slot_autoencoder import SlotAttentionConfig
from slot_repr.sprites import SHAPES, SpriteConfig, make_sprites, sprite_mask
from slot_repr.training import TrainConfig, train


def test_frames_ids_and_counts_follow_the_config():
    config = SpriteConfig()
    frames, ids = make_sprites(300, config, seed=3)
    assert frames.shape == (300, 32, 32, 3) and frames.dtype == np.uint8
    assert ids.shape == (300, 32, 32) and ids.dtype == np.int64
    counts = ids.max(axis=(1, 2))
    assert set(counts) == set(range(config.min_objects, config.max_objects + 1))
    assert config.num_slots == config.max_objects + 1
    for frame, frame_ids in zip(frames[:50], ids[:50], strict=True):
        assert np.all(frame[frame_ids == 0] == 0)  # a black background
        assert np.all(frame[frame_ids > 0].max(axis=-1) > 0)
        present = np.unique(frame_ids)
        assert list(present) == list(range(len(present)))  # every sprite is in view


def test_every_sprite_stays_visible_enough_and_sizes_are_in_range():
    config = SpriteConfig(min_visible=0.5)
    smallest = min(sprite_mask(s, config.min_size).sum() for s in SHAPES)
    _, ids = make_sprites(200, config, seed=1)
    for frame_ids in ids:
        for k in range(1, frame_ids.max() + 1):
            ys, xs = np.nonzero(frame_ids == k)
            assert len(ys) >= config.min_visible * smallest
            assert np.ptp(ys) < config.max_size and np.ptp(xs) < config.max_size


def test_generation_is_deterministic_under_a_seed():
    a, b, c = (make_sprites(20, seed=s)[0] for s in (7, 7, 8))
    assert np.array_equal(a, b) and not np.array_equal(a, c)


@pytest.mark.parametrize("shape", SHAPES)
def test_shapes_fill_their_box_and_differ(shape):
    mask = sprite_mask(shape, 10)
    assert mask.shape == (10, 10) and 0.3 < mask.mean() <= 1.0
    assert mask.any(axis=0).all() or shape == "triangle"  # the triangle's apex is narrow
    others = [sprite_mask(s, 10) for s in SHAPES if s != shape]
    assert all(not np.array_equal(mask, o) for o in others)


def test_bad_configs_are_refused():
    with pytest.raises(ValueError, match="min_objects"):
        SpriteConfig(min_objects=4, max_objects=3)
    with pytest.raises(ValueError, match="max_size"):
        SpriteConfig(max_size=40)
    with pytest.raises(ValueError, match="min_visible"):
        SpriteConfig(min_visible=0)
    with pytest.raises(ValueError, match="unknown sprite shape 'star'"):
        sprite_mask("star", 8)


@pytest.mark.slow
def test_slot_attention_separates_two_sprites_far_better_than_fixed_regions(tmp_path):
    """The known-answer check in small: the paper's model (learned fixed slots), shrunk to
    16x16 frames of two sprites, K=3, after 400 steps of 32 frames."""
    sprites = SpriteConfig(image_size=16, min_objects=2, max_objects=2, min_size=5, max_size=7)
    frames, _ = make_sprites(2000, sprites, seed=0)
    held_out, ids = make_sprites(128, sprites, seed=1)
    model = SlotAttentionConfig(image_size=(16, 16), num_slots=sprites.num_slots, channels=16,
                                slot_dim=32, mlp_hidden=32, decoder_grid=(4, 4),
                                decoder_channels=16)
    config = TrainConfig(steps=400, batch_size=32, lr=1e-3, warmup_steps=50, eval_every=400,
                         checkpoint_every=400, image_every=0, eval_frames=128, device="cpu")
    trained = train(model, config, tmp_path, frames, held_out, ids)
    with torch.no_grad():
        masks = trained(to_model_input(torch.from_numpy(held_out)))["masks"].numpy()
    learned = fg_ari(ids, masks).mean()
    fixed = fg_ari(ids, np.broadcast_to(region_masks(3, 16, 16), masks.shape)).mean()
    assert fixed < 0.45 and learned > fixed + 0.2, (learned, fixed)
