"""The fast reading against the tiled one on the known-answer sprites: the committed sprite
model (results/slot-sprites-cpu, FG-ARI against GT) read with each 32x32 frame as its one
tile, so the two readings differ only in what they take as masks: the tile's last attention
map (fast, no decoder) or the decoder's masks (tiled), both sharpened by the colours'
posterior."""

from pathlib import Path

import numpy as np
import pytest
import torch

from slot_repr import SlotAttentionConfig
from slot_repr.checkpoint import load_model
from slot_repr.mask_head import MaskHeadTraining, teacher_tiles, train_mask_head
from slot_repr.metrics import fg_ari, region_masks
from slot_repr.modules import to_model_input
from slot_repr.registry import build
from slot_repr.sprites import SpriteConfig, make_sprites

RUN = Path(__file__).resolve().parents[2] / "results" / "slot-sprites-cpu" / \
    "boqsa-learned-2t" / "step_00015000"


def _read_as(trained, inference: str, size: int, head=None):
    """The sprite model with each frame one tile, read ``inference`` (with ``head``'s
    weights for fast-head)."""
    k = trained.config.num_slots
    model = build(SlotAttentionConfig.of(**{
        **trained.config.flat_dict(), "train_crop": (size, size), "inference": inference,
        "posterior_sigma": 0.2, "tile_segments": k}))
    weights = trained.state_dict()
    weights["background"] = torch.full((3, size, size), -1.0)  # black: model units
    weights.update({f"mask_head.{k}": v for k, v in (head or {}).items()})
    model.load_state_dict(weights)
    return model.eval()


@pytest.mark.skipif(not RUN.is_dir(), reason="results/ is not checked out")
def test_the_fast_reading_binds_sprites_within_003_fg_ari_of_the_tiled_one():
    torch.set_num_threads(1)
    trained, record = load_model(RUN)
    sprites = SpriteConfig(**record["data"]["sprites"])
    frames, ids = make_sprites(64, sprites, seed=record["data"]["seed"] + 1)  # held out
    image = to_model_input(torch.from_numpy(frames))
    k, size = trained.config.num_slots, sprites.image_size
    scores = {}
    for inference in ("tiled", "fast"):
        with torch.no_grad():
            scores[inference] = fg_ari(ids, _read_as(trained, inference, size).masks(image)
                                       .numpy()).mean()
    fixed = fg_ari(ids, np.broadcast_to(region_masks(k, size, size),
                                        (len(ids), k, size, size))).mean()
    assert abs(scores["fast"] - scores["tiled"]) <= 0.03, scores
    assert min(scores.values()) > 0.85 > fixed + 0.3, (scores, fixed)


@pytest.mark.skipif(not RUN.is_dir(), reason="results/ is not checked out")
def test_a_mask_head_trained_on_the_tiled_reading_binds_sprites_as_it_does():
    """fast-head: a head trained on the model's own tiled labels of training sprites (no GT)
    reads held-out sprites within 0.03 FG-ARI of the tiled reading."""
    torch.set_num_threads(1)
    trained, record = load_model(RUN)
    sprites = SpriteConfig(**record["data"]["sprites"])
    size = sprites.image_size
    train_frames, _ = make_sprites(256, sprites, seed=record["data"]["seed"])
    frames, ids = make_sprites(64, sprites, seed=record["data"]["seed"] + 1)  # held out
    fast = _read_as(trained, "fast", size)
    head, _ = train_mask_head(teacher_tiles(fast, train_frames, 0.2),
                              MaskHeadTraining(steps=300, batch_tiles=32, lr=1e-2))
    image = to_model_input(torch.from_numpy(frames))
    with torch.no_grad():
        tiled = fg_ari(ids, _read_as(trained, "tiled", size).masks(image).numpy()).mean()
        headed = fg_ari(ids, _read_as(trained, "fast-head", size, head.state_dict())
                        .masks(image).numpy()).mean()
    assert abs(headed - tiled) <= 0.03, (headed, tiled)
