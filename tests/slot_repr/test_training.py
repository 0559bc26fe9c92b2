import json
import shutil
from dataclasses import replace

import numpy as np
import pytest
import torch
from synthetic import squares

from slot_repr.autoencoder import AutoencoderConfig
from slot_repr.checkpoint import CheckpointError, load_encoder, load_model
from slot_repr.metrics import best_overlap, fg_ari
from slot_repr.moco import MoCoConfig
from slot_repr.modules import to_model_input
from slot_repr.slot_autoencoder import SlotAttentionConfig, SlotTraining
from slot_repr.training import SettingsChangedError, TrainConfig, learning_rate_factor, train

SLOT = SlotAttentionConfig(image_size=(16, 32), num_slots=3, channels=16, slot_dim=16,
                           mlp_hidden=32, decoder_grid=(4, 8), decoder_channels=16)
AE = AutoencoderConfig(image_size=(16, 32), channels=16, latent_dim=32, decoder_grid=(4, 8),
                       decoder_channels=16)
MOCO = MoCoConfig(image_size=(16, 32), channels=16, hidden_dim=32, embed_dim=16, queue_size=64)


def _config(**kwargs):
    defaults = dict(steps=4, batch_size=8, lr=1e-3, warmup_steps=0, checkpoint_every=2,
                    eval_every=2, image_every=0, eval_frames=16, device="cpu")
    return TrainConfig(**{**defaults, **kwargs})


def _metrics(run):
    return [json.loads(line) for line in (run / "metrics.jsonl").read_text().splitlines()]


def _masks(model, frames):
    with torch.no_grad():
        return model.eval()(to_model_input(torch.from_numpy(frames)))["masks"].numpy()


@pytest.mark.parametrize(("name", "model_config"), [("slot", SLOT), ("ae", AE)])
def test_reconstruction_loss_falls(tmp_path, square_frames, name, model_config):
    frames, ids = square_frames
    train(model_config, _config(steps=60, eval_every=5, checkpoint_every=60), tmp_path,
          frames[:80], frames[80:], ids[80:] if name == "slot" else None)
    first, last = _metrics(tmp_path)[0], _metrics(tmp_path)[-1]
    assert last["eval/loss"] < 0.7 * first["eval/loss"], (first, last)
    if name == "slot":  # the last FG-ARI logged is the trained model's on the held-out frames
        model, _ = load_model(tmp_path)
        expected = fg_ari(ids[80:], _masks(model, frames[80:])).mean()
        assert last["eval/fg_ari"] == pytest.approx(expected, abs=1e-9)


def test_moco_loss_falls_below_chance_and_the_queue_fills(tmp_path, square_frames):
    frames, _ = square_frames
    config = MoCoConfig(**{**MOCO.__dict__, "momentum": 0.99})  # keys that move in 60 steps
    model = train(config, _config(steps=60, eval_every=10, checkpoint_every=60),
                  tmp_path, frames[:80], frames[80:])
    # Chance: the positive is one of queue + 1 keys, a loss of log(65) = 4.17.
    held_out = [r["eval/loss"] for r in _metrics(tmp_path)[-3:]]
    assert np.mean(held_out) < np.log(65) - 0.15, held_out
    assert int(model.queue_ptr) == (60 * 8) % 64


def test_crop_training_saves_its_median_frame(tmp_path, square_frames):
    frames, ids = square_frames
    config = replace(SLOT, training=SlotTraining(train_crop=(8, 8)))
    train(config, _config(steps=2), tmp_path, frames[:80], frames[80:], ids[80:],
          np.array([1, 2]))
    model, _ = load_model(tmp_path)  # strict load: the buffer is in the checkpoint
    board = to_model_input(torch.full((1, 16, 32, 3), 60, dtype=torch.uint8))[0]  # squares' grey
    assert torch.allclose(model.background, board)
    record = _metrics(tmp_path)[-1]  # the blocks' best IoU of the model saved at that step
    expected = np.nanmean(best_overlap(ids[80:], _masks(model, frames[80:]), [1, 2]))
    assert record["eval/object_iou"] == pytest.approx(expected, abs=1e-9)


def test_checkpoint_round_trip_and_frozen_encoder(tmp_path, square_frames):
    frames, _ = square_frames
    model = train(SLOT, _config(), tmp_path, frames[:32], frames[32:48])
    x = torch.from_numpy(frames[:2]).permute(0, 3, 1, 2).float() / 127.5 - 1
    encoder = load_encoder(tmp_path)
    assert not encoder.training and not any(p.requires_grad for p in encoder.parameters())
    assert encoder.config == SLOT
    torch.testing.assert_close(encoder(x)["masks"], model(x)["masks"])


@pytest.mark.parametrize(("name", "model_config"), [("slot", SLOT), ("moco", MOCO)])
def test_resume_continues_exactly(tmp_path, square_frames, name, model_config):
    frames, ids = square_frames
    straight = train(model_config, _config(steps=6), tmp_path / "a", frames[:64],
                     frames[64:80])
    train(model_config, _config(steps=4), tmp_path / "b", frames[:64], frames[64:80])
    resumed = train(model_config, _config(steps=6), tmp_path / "b", frames[:64],
                    frames[64:80], resume=True)
    for (k, a), (_, b) in zip(straight.state_dict().items(), resumed.state_dict().items(),
                              strict=True):
        torch.testing.assert_close(a, b, rtol=0, atol=0, msg=k)
    assert [m["step"] for m in _metrics(tmp_path / "b")] == [2, 4, 6]


def test_resume_refuses_another_model_config(tmp_path, square_frames):
    frames, _ = square_frames
    train(SLOT, _config(steps=2), tmp_path, frames[:32], frames[32:48])
    other = SlotAttentionConfig(**{**SLOT.__dict__, "num_slots": 5})
    with pytest.raises(CheckpointError, match="another config"):
        train(other, _config(steps=4), tmp_path, frames[:32], frames[32:48], resume=True)


def test_a_checkpoint_of_an_older_layout_resumes(tmp_path, square_frames):
    """A run saved before the config's split (every option at the top level, the removed ones
    at the only value they keep) or before an option existed (left out: its default)
    resumes; one trained with a removed option at another value names the commit that
    loads it."""
    frames, _ = square_frames
    train(SLOT, _config(steps=2), tmp_path, frames[:32], frames[32:48])
    config_file = tmp_path / "step_00000002" / "config.json"
    saved = json.loads(config_file.read_text())
    flat = json.loads(json.dumps(SLOT.flat_dict()))
    del flat["crop_context"]  # an option newer than the run
    config_file.write_text(json.dumps({**saved, "model_config": flat}))
    assert load_model(tmp_path)[0].config == SLOT
    train(SLOT, _config(steps=4), tmp_path, frames[:32], frames[32:48], resume=True)
    assert [m["step"] for m in _metrics(tmp_path)] == [2, 4]
    config_file = tmp_path / "step_00000004" / "config.json"
    saved = json.loads(config_file.read_text())
    config_file.write_text(json.dumps({**saved, "model_config": {
        **flat, "subtract_background": True}}))
    with pytest.raises(ValueError, match="subtract_background=True is a removed option.*"
                                         "git checkout 7c57b2c"):
        load_model(tmp_path)


def test_bad_checkpoints_give_clear_errors(tmp_path, square_frames):
    frames, _ = square_frames
    train(AE, _config(steps=2), tmp_path / "run", frames[:32], frames[32:48])
    ckpt = tmp_path / "run" / "step_00000002"
    weights = ckpt / "model.safetensors"
    weights.write_bytes(weights.read_bytes()[:100])
    with pytest.raises(CheckpointError, match="model.safetensors"):
        load_model(tmp_path / "run")
    with pytest.raises(CheckpointError, match="not a slot_repr checkpoint"):
        load_encoder(tmp_path)
    (tmp_path / "foreign").mkdir()
    (tmp_path / "foreign" / "config.json").write_text(json.dumps({"hello": 1}))
    with pytest.raises(CheckpointError, match="format"):
        load_encoder(tmp_path / "foreign")


def test_frames_must_match_the_model(tmp_path):
    frames, _ = squares(8, size=(20, 32))
    with pytest.raises(ValueError, match="image_size"):
        train(SLOT, _config(), tmp_path, frames, frames)


def test_schedule_warms_up_then_decays():
    config = TrainConfig(warmup_steps=10, decay_rate=0.5, decay_steps=100)
    assert learning_rate_factor(0, config) == pytest.approx(0.1)
    assert learning_rate_factor(9, config) == pytest.approx(0.5 ** 0.09)
    assert learning_rate_factor(100, config) == pytest.approx(0.5)


@pytest.mark.parametrize(("change", "named"), [
    ({"lr": 2e-3}, "train.lr"), ({"seed": 1}, "train.seed"),
    ({"batch_size": 4}, "train.batch_size"), ({"eval_frames": 8}, "train.eval_frames"),
    ({"data": {"path": "d", "split": "other"}}, "data.split"),
])
def test_resume_refuses_other_settings_or_data(tmp_path, square_frames, change, named):
    frames, _ = square_frames
    data = {"path": "d", "split": "first"}
    train(SLOT, _config(steps=2), tmp_path, frames[:32], frames[32:48], data=data)
    data = change.pop("data", data)
    with pytest.raises(SettingsChangedError, match=rf"other settings or data \({named}\)"):
        train(SLOT, _config(steps=4, **change), tmp_path, frames[:32], frames[32:48],
              resume=True, data=data)
    assert [m["step"] for m in _metrics(tmp_path)] == [2]  # nothing was trained or removed


def test_resume_may_change_the_steps_device_checkpoints_and_the_data_path(tmp_path,
                                                                          square_frames):
    frames, _ = square_frames
    train(SLOT, _config(steps=2), tmp_path, frames[:32], frames[32:48],
          data={"path": "here", "split": "s"})
    train(SLOT, _config(steps=4, device="auto", checkpoint_every=1, image_every=2), tmp_path,
          frames[:32], frames[32:48], resume=True, data={"path": "moved", "split": "s"})
    assert [m["step"] for m in _metrics(tmp_path)] == [2, 4]


def test_resume_skips_a_metrics_line_cut_by_a_kill(tmp_path, square_frames):
    frames, _ = square_frames
    train(SLOT, _config(steps=4), tmp_path, frames[:32], frames[32:48])
    metrics = tmp_path / "metrics.jsonl"
    lines = metrics.read_text().splitlines()
    # killed while writing step 4's line, before its checkpoint
    metrics.write_text(lines[0] + "\n" + lines[1][:15])
    shutil.rmtree(tmp_path / "step_00000004")
    train(SLOT, _config(steps=6), tmp_path, frames[:32], frames[32:48], resume=True)
    assert [m["step"] for m in _metrics(tmp_path)] == [2, 4, 6]
