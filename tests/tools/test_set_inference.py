"""tools/set_inference.py: the same weights read another way, and what it refuses."""

import json

import pytest
import torch

from slot_repr import load_encoder, save_checkpoint
from slot_repr.autoencoder import AutoencoderConfig
from slot_repr.registry import build
from slot_repr.slot_autoencoder import SlotAttentionConfig, SlotReading

CROP_MODEL = {"image_size": (16, 32), "num_slots": 3, "channels": 8, "slot_dim": 16,
              "mlp_hidden": 16, "decoder_grid": (4, 8), "decoder_channels": 8}


def _run(tmp_path, config, name="run"):
    torch.manual_seed(0)
    model = build(config)
    save_checkpoint(tmp_path / name, model, 7, extra={"train": {"steps": 7}})
    return model


def test_writes_a_tiled_checkpoint_with_the_same_weights_and_its_source(load_tool, tmp_path):
    tool = load_tool("set_inference")
    model = _run(tmp_path, SlotAttentionConfig.of(**CROP_MODEL, train_crop=(8, 8)))
    path = tool.main(tool.Args(run=tmp_path / "run", out=tmp_path / "tiled", reading=SlotReading(
        inference="tiled", tile_segments=12, posterior_sigma=0.2)))
    assert path == tmp_path / "tiled" / "step_00000007"
    loaded = load_encoder(tmp_path / "tiled")
    assert loaded.config.reading == SlotReading(inference="tiled", tile_segments=12,
                                                posterior_sigma=0.2)
    for (name, a), b in zip(model.state_dict().items(), loaded.state_dict().values(),
                            strict=True):
        torch.testing.assert_close(a, b, msg=name)
    record = json.loads((path / "config.json").read_text())
    assert record["train"] == {"steps": 7}
    assert record["inference_from"] == str(tmp_path / "run" / "step_00000007")
    assert loaded.masks(torch.zeros(1, 3, 16, 32)).shape == (1, 12, 16, 32)
    # A rerun replaces its own checkpoint; back to whole-frame reading works too.
    tool.main(tool.Args(run=tmp_path / "run", out=tmp_path / "tiled", reading=SlotReading()))
    assert load_encoder(tmp_path / "tiled").config.reading.inference == "whole"


def test_refuses_models_without_crops_other_kinds_and_the_source_folder(load_tool, tmp_path):
    tool = load_tool("set_inference")
    _run(tmp_path, SlotAttentionConfig(**CROP_MODEL), "whole")
    with pytest.raises(ValueError, match="inference tiled reads tiles.*needs train_crop"):
        tool.main(tool.Args(run=tmp_path / "whole", out=tmp_path / "out"))
    _run(tmp_path, AutoencoderConfig(image_size=(16, 32), channels=8, decoder_grid=(4, 8),
                                     decoder_channels=8), "ae")
    with pytest.raises(ValueError, match="holds a ae model"):
        tool.main(tool.Args(run=tmp_path / "ae", out=tmp_path / "out"))
    _run(tmp_path, SlotAttentionConfig.of(**CROP_MODEL, train_crop=(8, 8)), "crop")
    with pytest.raises(ValueError, match="give a new folder"):
        tool.main(tool.Args(run=tmp_path / "crop", out=tmp_path / "crop"))
    with pytest.raises(ValueError, match="give a new folder"):  # another run's checkpoints
        tool.main(tool.Args(run=tmp_path / "crop", out=tmp_path / "whole"))
    assert not (tmp_path / "out").exists()
