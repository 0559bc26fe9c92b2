"""tools/train_mask_head.py: a crop-trained model's fast reading with a trained mask head, and
what it refuses."""

import json

import pytest
import torch
from safetensors.torch import load_file

from push_env.collect import CollectConfig, collect
from slot_repr import load_encoder, save_checkpoint
from slot_repr.mask_head import MaskHeadTraining
from slot_repr.registry import build
from slot_repr.slot_autoencoder import SlotAttentionConfig, SlotReading

MODEL = {"image_size": (16, 32), "num_slots": 3, "channels": 8, "encoder_layers": 2,
         "encoder_kernel": 3, "slot_dim": 16, "mlp_hidden": 16, "decoder_grid": (4, 8),
         "decoder_channels": 8}


@pytest.fixture(scope="module")
def data(tmp_path_factory):
    out = tmp_path_factory.mktemp("data") / "demos"
    collect(CollectConfig(env="BlockPush1-v0", num_episodes=2, image_size=(16, 32), out=out))
    return out


def _run(tmp_path, name, **kw):
    torch.manual_seed(0)
    save_checkpoint(tmp_path / name, build(SlotAttentionConfig.of(**{**MODEL, **kw})), 5,
                    extra={"train": {"steps": 5}})
    return tmp_path / name


def test_writes_the_models_weights_with_a_head_read_fast_head(load_tool, tmp_path, data):
    tool = load_tool("train_mask_head")
    run = _run(tmp_path, "run", train_crop=(8, 8), tile_segments=12, read_bf16=True)
    args = tool.Args(run=run, data=data, out=tmp_path / "head", episodes=2,
                     training=MaskHeadTraining(frames=10, steps=20, log_every=10))
    path = tool.main(args)
    loaded = load_encoder(tmp_path / "head")
    r = loaded.config.reading
    assert (r.inference, r.tile_segments, r.read_bf16) == ("fast-head", 12, True)
    source = load_encoder(run)
    for name, value in source.state_dict().items():
        torch.testing.assert_close(loaded.state_dict()[name], value, msg=name)
    assert any(k.startswith("mask_head.") for k in loaded.state_dict())
    record = json.loads((path / "config.json").read_text())
    assert record["inference_from"] == str(run / "step_00000005")
    assert record["train"] == {"steps": 5}
    figures = record["mask_head"]["agreement_held_out"]
    assert 0 <= figures["colour_posterior"] <= 1 and 0 <= figures["mask_head"] <= 1
    log = [json.loads(line) for line in (tmp_path / "head" / "metrics.jsonl").open()]
    assert [m["step"] for m in log] == [10, 20]
    assert loaded.masks(torch.zeros(1, 3, 16, 32)).shape == (1, 12, 16, 32)
    tool.main(args)  # a rerun replaces its own checkpoint
    set_inference = load_tool("set_inference")  # and back to the plain fast reading
    plain = set_inference.main(set_inference.Args(run=tmp_path / "head", out=tmp_path / "plain",
                                                  reading=r.__class__(inference="fast")))
    assert not hasattr(load_encoder(tmp_path / "plain"), "mask_head")
    assert "weights_from" not in json.loads((plain / "config.json").read_text())  # a copy


def test_a_reading_of_a_head_checkpoint_shares_the_weights_it_keeps(load_tool, tmp_path, data):
    """set_inference --share-weights: no copy; a reading that keeps the head reads the head's
    checkpoint, one that drops it the model the head was added to."""
    run = _run(tmp_path, "run", train_crop=(8, 8), tile_segments=12)
    load_tool("train_mask_head").main(load_tool("train_mask_head").Args(
        run=run, data=data, out=tmp_path / "head", episodes=2,
        training=MaskHeadTraining(frames=10, steps=5, log_every=5)))
    tool = load_tool("set_inference")
    head = load_encoder(tmp_path / "head")
    for reading, out, source in (("fast-head", "strided", tmp_path / "head"),
                                 ("fast", "plain", run)):
        path = tool.main(tool.Args(run=tmp_path / "head", out=tmp_path / out, share_weights=True,
                                   reading=SlotReading(inference=reading, tile_stride=6)))
        record = json.loads((path / "config.json").read_text())
        assert (path / record["weights_from"]).resolve() == (source / "step_00000005").resolve()
        assert not load_file(path / "model.safetensors")  # nothing of its own
        loaded = load_encoder(tmp_path / out)
        assert loaded.config.reading.tile_stride == 6
        for name, value in loaded.state_dict().items():
            torch.testing.assert_close(value, head.state_dict()[name], msg=name)


def test_refuses_models_without_crops_and_other_folders(load_tool, tmp_path, data):
    tool = load_tool("train_mask_head")
    training = MaskHeadTraining(frames=10, steps=2)
    whole = _run(tmp_path, "whole")
    with pytest.raises(ValueError, match="not a crop-trained Slot Attention model"):
        tool.main(tool.Args(run=whole, data=data, out=tmp_path / "out", training=training))
    crop = _run(tmp_path, "crop", train_crop=(8, 8))
    with pytest.raises(ValueError, match="give a new folder"):
        tool.main(tool.Args(run=crop, data=data, out=whole, training=training))
    with pytest.raises(ValueError, match=r"--frames 10000: the first 1 episodes of .* hold"):
        tool.main(tool.Args(run=crop, data=data, out=tmp_path / "out", episodes=1,
                            training=MaskHeadTraining(frames=10_000, steps=2)))
    assert not (tmp_path / "out").exists()
    # frames of another size are read as the encodings read them, area-resized
    assert tool._frames(data, 2, 10, (32, 64)).shape == (10, 32, 64, 3)


def test_bad_values_end_in_one_line(run_cli, tmp_path):
    result = run_cli("train_mask_head", "--run", str(tmp_path / "missing"), "--data",
                     str(tmp_path), "--out", str(tmp_path / "out"), "--lr", "0")
    assert result.returncode == 2
    assert result.stderr.strip().startswith("error:") and "lr > 0" in result.stderr
