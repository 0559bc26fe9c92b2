"""Training Slot Attention on crops in frame coordinates (SlotTraining.train_crop)."""

import numpy as np
import pytest
import torch
from synthetic import assert_learns_and_reloads

from slot_repr.modules import BroadcastDecoder, crop_window, position_grid, to_model_input
from slot_repr.registry import build
from slot_repr.slot_autoencoder import SlotAttentionConfig, SlotTraining
from slot_repr.sprites import SpriteConfig, make_sprites


def _config(**kw) -> SlotAttentionConfig:
    return SlotAttentionConfig.of(**{"image_size": (16, 32), "num_slots": 3, "channels": 8,
                                  "slot_dim": 16, "mlp_hidden": 16, "decoder_grid": (4, 8),
                                  "decoder_channels": 8, "train_crop": (8, 8), **kw})


def test_a_crops_position_grid_is_that_part_of_the_frames_grid():
    frame = position_grid(16, 32)
    offset = torch.tensor([[0, 0], [4, 12], [8, 24]])
    crops = position_grid(8, 8, window=crop_window(offset, (8, 8), (16, 32)))
    for grid, (top, left) in zip(crops, offset.tolist(), strict=True):
        torch.testing.assert_close(grid, frame[top:top + 8, left:left + 8])
    whole = crop_window(torch.zeros(1, 2), (16, 32), (16, 32))
    torch.testing.assert_close(position_grid(16, 32, window=whole)[0], frame)


def test_the_decoder_gives_each_cell_of_a_crop_its_place_in_the_frames_grid():
    decoder = BroadcastDecoder(4, (16, 32), (4, 8), channels=4)  # 4 px per cell
    seen = []
    decoder.pos.register_forward_hook(lambda module, args, out: seen.append(args[1]))
    latents = torch.randn(2, 4)
    assert decoder(latents, torch.tensor([[4, 8], [8, 16]]), (8, 12)).shape == (2, 4, 8, 12)
    cells = position_grid(2, 3, window=seen[0])
    full = position_grid(4, 8)
    torch.testing.assert_close(cells[0], full[1:3, 2:5])
    torch.testing.assert_close(cells[1], full[2:4, 4:7])
    with pytest.raises(ValueError, match="multiples of 4"):
        decoder(latents, torch.tensor([[2, 0], [0, 0]]), (8, 12))
    with pytest.raises(ValueError, match="multiple of 4"):
        decoder(latents, torch.zeros(2, 2, dtype=torch.long), (6, 12))


def test_training_mode_reconstructs_crops_around_the_foreground_and_eval_whole_frames():
    model = build(_config())
    frames = np.zeros((4, 16, 32, 3), dtype=np.uint8)
    spots = [(2, 3), (12, 28), (7, 15), (13, 2)]
    for frame, (y, x) in zip(frames, spots, strict=True):
        frame[y:y + 2, x:x + 2] = 255  # one bright object on a plain board
    model.fit_background(frames)
    image = to_model_input(torch.from_numpy(frames))
    model.train()
    offset = model.crop_offsets(image, torch.Generator().manual_seed(0))
    for (top, left), (y, x) in zip(offset.tolist(), spots, strict=True):
        assert top % 4 == 0 and left % 4 == 0 and 0 <= top <= 8 and 0 <= left <= 24
        assert top <= y and y + 2 <= top + 8 and left <= x and x + 2 <= left + 8
    loss, out = model.loss(image, torch.Generator().manual_seed(0))
    assert out["recon"].shape == (4, 3, 8, 8) and out["masks"].shape == (4, 3, 8, 8)
    loss.backward()
    assert all(p.grad is not None for p in model.parameters() if p.requires_grad)
    model.eval()
    _, out = model.loss(image)
    assert out["recon"].shape == (4, 3, 16, 32)
    with pytest.raises(ValueError, match=r"expected images of \(8, 8\)"):
        model(image, offset)


def test_bad_crops_are_refused():
    for crop in [(6, 8), (8, 40), (0, 8), (8,)]:
        with pytest.raises(ValueError, match="train_crop"):
            _config(train_crop=crop)
    assert _config(train_crop=[8, 16]).training.train_crop == (8, 16)


def test_a_crop_trained_model_learns_and_runs_on_whole_frames(tmp_path):
    """Sprites of 32x32 frames, crops of 16x16: the held-out loss on whole frames falls and
    the checkpoint (with its median frame) reloads to the same outputs."""
    sprites = SpriteConfig(image_size=32, min_objects=2, max_objects=3, min_size=5, max_size=7)
    frames, _ = make_sprites(600, sprites, seed=0)
    held_out, ids = make_sprites(32, sprites, seed=1)
    config = SlotAttentionConfig(image_size=(32, 32), num_slots=sprites.num_slots, channels=16,
                                 slot_dim=16, mlp_hidden=32, decoder_grid=(4, 4),
                                 decoder_channels=16, decoder_stride=2,
                                 training=SlotTraining(train_crop=(16, 16)))
    # measured from a seeded init: 0.722 -> 0.479 at 150 steps, 0.499 at 300 (the whole-frame
    # loss of a crop-trained model levels off there; the 0.6x bound of the others passed only
    # from an unseeded init that the tests run before happened to leave at a loss of 1.79)
    assert_learns_and_reloads(config, frames, held_out, ids, tmp_path, steps=150, bound=0.75)
