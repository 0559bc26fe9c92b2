"""Training paths the main tests do not reach: the mask picture, gradient clipping, bfloat16
autocast on CPU, checkpoint pruning and the held-out metrics on hand-made masks."""

import json

import numpy as np
import pytest
import torch
import torch.nn.functional as F
from PIL import Image
from torch import nn

from slot_repr.autoencoder import AutoencoderConfig
from slot_repr.checkpoint import save_checkpoint, scan_checkpoints
from slot_repr.moco import MoCoConfig
from slot_repr.modules import to_model_input
from slot_repr.slot_autoencoder import SlotAttentionAutoEncoder, SlotAttentionConfig
from slot_repr.training import TrainConfig, evaluate, train, write_mask_grid

SLOT = SlotAttentionConfig(image_size=(16, 32), num_slots=3, channels=8, slot_dim=8,
                           mlp_hidden=16, decoder_grid=(4, 8), decoder_channels=8)
AE = AutoencoderConfig(image_size=(16, 32), channels=8, latent_dim=16, decoder_grid=(4, 8),
                       decoder_channels=8)
MOCO = MoCoConfig(image_size=(16, 32), channels=8, hidden_dim=16, embed_dim=8, queue_size=32)
CPU = torch.device("cpu")


def _config(**kwargs):
    defaults = dict(steps=3, batch_size=8, lr=1e-3, warmup_steps=0, checkpoint_every=3,
                    eval_every=1, image_every=0, eval_frames=8, device="cpu")
    return TrainConfig(**{**defaults, **kwargs})


def _train_losses(out, model_config, frames, **kwargs):
    train(model_config, _config(**kwargs), out, frames[:32], frames[32:48])
    lines = (out / "metrics.jsonl").read_text().splitlines()
    return np.array([json.loads(line)["train/loss"] for line in lines])


def test_mask_grid_shows_each_frame_its_reconstruction_and_masks(tmp_path, square_frames):
    frames = square_frames[0][:2]
    torch.manual_seed(0)
    model = SlotAttentionAutoEncoder(SLOT)
    path = tmp_path / "new" / "masks.png"
    write_mask_grid(model, frames, path, CPU)
    picture = np.asarray(Image.open(path))
    (h, w), k = SLOT.image_size, SLOT.num_slots
    assert picture.shape == (2 * h, (2 + k) * w, 3)  # a row per frame: input, recon, K masks
    with torch.no_grad():
        out = model(to_model_input(torch.from_numpy(frames)))
    masks = (out["masks"] * 255).byte().numpy()
    recon = ((out["recon"].clamp(-1, 1) + 1) * 127.5).byte().permute(0, 2, 3, 1).numpy()
    for i in range(2):
        row = picture[i * h:(i + 1) * h]
        np.testing.assert_array_equal(row[:, :w], frames[i])
        np.testing.assert_array_equal(row[:, w:2 * w], recon[i])
        tiles = np.stack([row[:, (2 + s) * w:(3 + s) * w] for s in range(k)])  # [K, h, w, 3]
        np.testing.assert_array_equal(tiles, np.repeat(masks[i][..., None], 3, axis=3))
        # Grey levels of one pixel over the K tiles add up to white, less rounding.
        total = tiles[..., 0].astype(int).sum(0)
        assert total.min() >= 255 - k and total.max() <= 255


def _grad_norms(monkeypatch, run):
    """The gradient norm Adam sees at each step of ``run()``."""
    norms = []
    step = torch.optim.Adam.step

    def recording_step(self, *args, **kwargs):
        grads = [p.grad for group in self.param_groups for p in group["params"]
                 if p.grad is not None]
        norms.append(float(torch.linalg.vector_norm(torch.stack(
            [torch.linalg.vector_norm(g) for g in grads]))))
        return step(self, *args, **kwargs)

    with monkeypatch.context() as patch:
        patch.setattr(torch.optim.Adam, "step", recording_step)
        run()
    return np.array(norms)


def test_grad_clip_bounds_the_gradient_norm_at_every_step(tmp_path, square_frames,
                                                          monkeypatch):
    frames = square_frames[0]
    free = _grad_norms(monkeypatch, lambda: _train_losses(tmp_path / "free", SLOT, frames))
    clip = float(free.min()) / 4
    clipped = _grad_norms(monkeypatch, lambda: _train_losses(tmp_path / "clip", SLOT, frames,
                                                             grad_clip=clip))
    assert len(free) == len(clipped) == 3
    np.testing.assert_allclose(clipped, clip, rtol=1e-4)  # every step's norm, now the clip
    assert free.min() > 3.9 * clip


# MoCo divides its logits by a temperature of 0.1, which magnifies bfloat16's rounding.
@pytest.mark.parametrize(("model_config", "rtol"), [(SLOT, 0.01), (AE, 0.01), (MOCO, 0.06)],
                         ids=["slot", "ae", "moco"])
def test_bfloat16_autocast_trains_on_cpu_close_to_float32(tmp_path, square_frames,
                                                          model_config, rtol):
    frames = square_frames[0]
    fp32 = _train_losses(tmp_path / "fp32", model_config, frames, amp=False)
    bf16 = _train_losses(tmp_path / "bf16", model_config, frames, amp=True)
    assert np.isfinite(bf16).all() and len(bf16) == 3
    assert not np.array_equal(bf16, fp32)  # autocast really ran in bfloat16
    np.testing.assert_allclose(bf16, fp32, rtol=rtol)  # the same batches, the same descent


def _names(run):
    return [p.name for p in scan_checkpoints(run)[0]] + sorted(scan_checkpoints(run)[1])


def _break(run, step):
    weights = run / f"step_{step:08d}" / "model.safetensors"
    weights.write_bytes(weights.read_bytes()[:80])


@pytest.fixture
def tiny_model():
    torch.manual_seed(0)
    return SlotAttentionAutoEncoder(SLOT)


def test_only_the_newest_keep_checkpoints_remain(tmp_path, tiny_model):
    for step in range(1, 6):
        save_checkpoint(tmp_path, tiny_model, step, keep=3)
    assert _names(tmp_path) == ["step_00000005", "step_00000004", "step_00000003"]
    save_checkpoint(tmp_path, tiny_model, 6, keep=1)
    assert _names(tmp_path) == ["step_00000006"]


def test_pruning_never_removes_an_intact_checkpoint_for_a_broken_one(tmp_path, tiny_model):
    save_checkpoint(tmp_path, tiny_model, 1, keep=2)
    save_checkpoint(tmp_path, tiny_model, 2, keep=2)
    _break(tmp_path, 2)
    save_checkpoint(tmp_path, tiny_model, 3, keep=2)  # intact: 3 and 1 only, so both stay
    assert [p.name for p in scan_checkpoints(tmp_path)[0]] == ["step_00000003", "step_00000001"]
    assert (tmp_path / "step_00000002").exists()
    save_checkpoint(tmp_path, tiny_model, 4, keep=2)  # two newer intact ones: 1 and 2 go
    assert _names(tmp_path) == ["step_00000004", "step_00000003"]


def test_pruning_leaves_the_checkpoints_after_the_step_saved(tmp_path, tiny_model):
    for step in range(1, 5):
        save_checkpoint(tmp_path, tiny_model, step, keep=4)
    save_checkpoint(tmp_path, tiny_model, 2, keep=1)  # a run resumed from step 1
    assert _names(tmp_path) == ["step_00000004", "step_00000003", "step_00000002"]


def test_training_keeps_the_two_newest_checkpoints(tmp_path, square_frames):
    _train_losses(tmp_path, SLOT, square_frames[0], steps=4, checkpoint_every=1)
    assert _names(tmp_path) == ["step_00000004", "step_00000003"]


class _HandMasks(nn.Module):
    """Masks made by hand from frames whose every channel holds the pixel's GT id: one-hot
    (perfect) or uniform (every pixel in slot 0 after the argmax)."""

    def __init__(self, uniform: bool, num_slots: int = 3):
        super().__init__()
        self.uniform, self.num_slots = uniform, num_slots

    def loss(self, image, generator=None):
        ids = torch.round((image[:, 0] + 1) * 127.5).long()
        masks = F.one_hot(ids, self.num_slots).permute(0, 3, 1, 2).float()
        if self.uniform:
            masks = torch.full_like(masks, 1 / self.num_slots)
        return image.mean(), {"masks": masks}


def test_held_out_metrics_of_hand_made_masks(square_frames):
    _, ids = square_frames
    frames = np.repeat(ids[..., None].astype(np.uint8), 3, axis=3)
    objects = np.array([1, 2])
    perfect = evaluate(_HandMasks(uniform=False), frames, ids, objects, CPU)
    assert perfect["eval/fg_ari"] == 1.0 and perfect["eval/object_iou"] == 1.0
    uniform = evaluate(_HandMasks(uniform=True), frames, ids, objects, CPU)
    assert uniform["eval/fg_ari"] == 0.0  # one cluster for every foreground pixel
    # Slot 0 covers the frame, so an object's best IoU is its share of the frame.
    shares = [(frame == k).mean() for frame in ids for k in objects if (frame == k).any()]
    assert uniform["eval/object_iou"] == pytest.approx(np.mean(shares))
    expected_loss = to_model_input(torch.from_numpy(frames)).mean(dim=(1, 2, 3)).mean()
    assert uniform["eval/loss"] == pytest.approx(float(expected_loss), rel=1e-5)
    # Counting one object, no frame has two: FG-ARI is undefined, so it is left out.
    single = evaluate(_HandMasks(uniform=False), frames, ids, objects[:1], CPU)
    assert "eval/fg_ari" not in single and single["eval/object_iou"] == 1.0
