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
from slot_repr.metrics import fg_ari, region_masks
from slot_repr.modules import to_model_input
from slot_repr.registry import build
from slot_repr.sprites import SpriteConfig, make_sprites

RUN = Path(__file__).resolve().parents[2] / "results" / "slot-sprites-cpu" / \
    "boqsa-learned-2t" / "step_00015000"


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
        model = build(SlotAttentionConfig.of(**{
            **trained.config.flat_dict(), "train_crop": (size, size), "inference": inference,
            "posterior_sigma": 0.2, "tile_segments": k}))
        weights = trained.state_dict()
        weights["background"] = torch.full((3, size, size), -1.0)  # black: model units
        model.load_state_dict(weights)
        with torch.no_grad():
            scores[inference] = fg_ari(ids, model.eval().masks(image).numpy()).mean()
    fixed = fg_ari(ids, np.broadcast_to(region_masks(k, size, size),
                                        (len(ids), k, size, size))).mean()
    assert abs(scores["fast"] - scores["tiled"]) <= 0.03, scores
    assert min(scores.values()) > 0.85 > fixed + 0.3, (scores, fixed)
