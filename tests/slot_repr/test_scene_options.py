"""Background subtraction and the learned full-resolution decoder head (CPU recipe options)."""

import numpy as np
import pytest
import torch
import torch.nn.functional as F
from synthetic import assert_learns_and_reloads

from slot_repr.modules import BroadcastDecoder, to_model_input
from slot_repr.registry import build
from slot_repr.slot_autoencoder import SlotAttentionConfig
from slot_repr.sprites import SpriteConfig, make_sprites


def _config(**kw) -> SlotAttentionConfig:
    return SlotAttentionConfig(**{"image_size": (16, 32), "num_slots": 3, "channels": 8,
                                  "slot_dim": 16, "mlp_hidden": 16, "decoder_grid": (4, 8),
                                  "decoder_channels": 8, "subtract_background": True, **kw})


def _board(n: int = 4) -> np.ndarray:
    """Frames of a textured board: the same in all of them, so it is their median."""
    board = np.random.default_rng(0).integers(0, 256, (16, 32, 3), dtype=np.uint8)
    return np.repeat(board[None], n, axis=0)


def test_the_encoder_sees_the_difference_from_the_median_and_the_slots_draw_it():
    model = build(_config(train_crop=(8, 8)))
    frames = _board()
    model.fit_background(frames)
    image = to_model_input(torch.from_numpy(frames))
    with torch.no_grad():
        torch.testing.assert_close(model.features(image), model.encoder(torch.zeros_like(image)))
        moved = image.clone()
        moved[:, :, 4:8, 4:8] = 1.0
        offset = torch.tensor([[0, 0], [4, 4], [8, 8], [8, 24]])
        corners = offset.tolist()
        crops = torch.stack([m[:, t:t + 8, s:s + 8]
                             for m, (t, s) in zip(moved, corners, strict=True)])
        expected = torch.stack([c - model.background[:, t:t + 8, s:s + 8]
                                for c, (t, s) in zip(crops, corners, strict=True)])
        torch.testing.assert_close(model.features(crops, offset), model.encoder(expected))
        out_layer = model.decoder.net[-1]
        out_layer.weight.zero_()
        out_layer.bias.zero_()  # every slot draws zero difference
        torch.testing.assert_close(model.eval()(moved)["recon"], image)  # the median itself
        assert model.uses_background and model.background.abs().sum() > 0


def test_subtraction_and_the_background_layer_are_two_ways_to_draw_the_median():
    with pytest.raises(ValueError, match="choose one"):
        _config(background_layer=True)


def test_the_learned_head_draws_edges_finer_than_a_decoded_cell():
    """A stripe one pixel wide at an odd column: the bilinear stride-2 output cannot draw it,
    the learned full-resolution head can."""
    target = -torch.ones(1, 4, 16, 16)
    target[:, :, :, 7] = 1.0
    errors = {}
    for learned in (False, True):
        torch.manual_seed(0)
        decoder = BroadcastDecoder(8, (16, 16), (4, 4), channels=16, output_stride=2,
                                   learned_upsample=learned)
        latent = torch.zeros(1, 8)
        optimizer = torch.optim.Adam(decoder.parameters(), lr=3e-3)
        for _ in range(100):  # measured error ratio 0.07 at 100 steps, 0.009 at 300
            loss = F.mse_loss(decoder(latent), target)
            optimizer.zero_grad()
            loss.backward()
            optimizer.step()
        with torch.no_grad():
            assert decoder(latent).shape == (1, 4, 16, 16)
            errors[learned] = float(F.mse_loss(decoder(latent), target))
    assert errors[True] < 0.3 * errors[False], errors


@pytest.mark.slow
def test_a_subtracting_model_with_the_learned_head_learns_sprites_on_a_textured_board(tmp_path):
    """Sprites pasted on a fixed random texture: the held-out loss falls and the checkpoint
    (with its median frame) reloads to the same reconstruction."""
    sprites = SpriteConfig(image_size=32, min_objects=2, max_objects=3, min_size=5, max_size=7)
    board = np.random.default_rng(1).integers(0, 160, (32, 32, 3), dtype=np.uint8)

    def on_board(frames):
        return np.where(frames.any(axis=-1, keepdims=True), frames, board[None])

    frames, _ = make_sprites(400, sprites, seed=0)
    held_out, ids = make_sprites(32, sprites, seed=1)
    frames, held_out = on_board(frames), on_board(held_out)
    config = SlotAttentionConfig(image_size=(32, 32), num_slots=sprites.num_slots, channels=16,
                                 slot_dim=16, mlp_hidden=32, decoder_grid=(4, 4),
                                 decoder_channels=16, decoder_stride=2,
                                 decoder_learned_upsample=True, subtract_background=True)
    assert_learns_and_reloads(config, frames, held_out, ids, tmp_path, steps=120)
