import json

import pytest


def test_a_tiny_sprite_run_logs_fg_ari_and_speed_and_refuses_a_rerun(load_tool, tmp_path):
    tool = load_tool("train_sprites")
    args = tool.Args(
        out=tmp_path / "run", num_frames=16,
        sprites=tool.SpriteConfig(image_size=16, max_objects=3, min_size=4, max_size=6),
        model=tool.SlotAttentionConfig(channels=4, slot_dim=4, mlp_hidden=4, decoder_grid=(4, 4),
                                       decoder_channels=4),
        train=tool.TrainConfig(steps=2, batch_size=4, eval_every=2, eval_frames=8,
                               image_every=0, device="cpu"))
    model = tool.main(args)
    assert model.config.image_size == (16, 16) and model.config.num_slots == 4  # 3 + 1
    record = json.loads((tmp_path / "run" / "metrics.jsonl").read_text().splitlines()[-1])
    assert 0 <= record["eval/fg_ari"] <= 1 and record["perf/steps_per_s"] > 0
    baseline = json.loads((tmp_path / "run" / "baseline.json").read_text())
    assert baseline["num_slots"] == 4 and 0 < baseline["fixed_regions_fg_ari"] < 1
    with pytest.raises(ValueError, match="already holds"):
        tool.main(args)
    with pytest.raises(ValueError, match="--num-frames must be >= 1, got 0"):
        tool.main(tool.Args(out=tmp_path / "other", num_frames=0))
