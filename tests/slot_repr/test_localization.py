"""Localization: mask geometry, PCK, and the probes (flat, slot-matched, raw pixels)."""

import numpy as np
import pytest
import torch
from synthetic import squares

from slot_repr import SlotAttentionAutoEncoder, SlotAttentionConfig
from slot_repr.autoencoder import AutoencoderConfig, ConvAutoencoder
from slot_repr.localization import (
    ProbeConfig,
    SlotMatchedProbe,
    centres_of_mass,
    fit_probe,
    id_masks,
    mask_moments,
    pck,
)
from slot_repr.moco import MoCo, MoCoConfig
from slot_repr.probe_inputs import probe_inputs


def test_pck_hand_worked():
    target = np.zeros((4, 2, 2))
    pred = np.zeros((4, 2, 2))
    pred[:, 0, 0] = [0.0, 0.03, 0.044, 0.05]  # object 0: 3 of 4 within 0.045
    pred[:, 1] = [[0.03, 0.04], [0.0, 0.0], [0.1, 0.0], [0.02, -0.02]]  # |.| .05 0 .1 .028
    np.testing.assert_allclose(pck(pred, target, 0.045), [75.0, 50.0])


@pytest.mark.parametrize("pred, target, threshold", [
    (np.zeros((3, 2, 2)), np.zeros((3, 3, 2)), 0.1),
    (np.zeros((3, 2)), np.zeros((3, 2)), 0.1),
    (np.zeros((3, 2, 2)), np.zeros((3, 2, 2)), 0.0),
    (np.zeros((0, 2, 2)), np.zeros((0, 2, 2)), 0.1),
])
def test_pck_rejects_bad_input(pred, target, threshold):
    with pytest.raises(ValueError):
        pck(pred, target, threshold)


def test_moments_of_known_masks():
    masks = torch.zeros(1, 3, 8, 16)
    masks[0, 0, 2:4, 4:8] = 1.0  # rows 2-3, cols 4-7
    masks[0, 1, 5, 10] = 0.5  # one half pixel
    m = mask_moments(masks)[0]
    np.testing.assert_allclose(m[0, :3], [8 / 128, 3.0 / 8, 6.0 / 16], atol=1e-6)
    # Uniform over 2 rows / 4 columns: variance (n^2 - 1) / 12 in pixels, scaled by 1/H, 1/W.
    np.testing.assert_allclose(m[0, 3:], [(4 - 1) / 12 / 64, (16 - 1) / 12 / 256, 0.0],
                               atol=1e-6)
    np.testing.assert_allclose(m[1], [0.5 / 128, 5.5 / 8, 10.5 / 16, 0, 0, 0], atol=1e-6)
    np.testing.assert_array_equal(m[2], np.zeros(6))  # empty mask
    np.testing.assert_allclose(centres_of_mass(masks)[0, :2], m[:2, 1:3])


def test_id_masks_one_hot():
    seg = np.array([[[0, 1], [2, 1]]])
    masks = id_masks(seg, [1, 2, 5])
    assert masks.shape == (1, 3, 2, 2) and masks.dtype == np.uint8
    np.testing.assert_array_equal(masks[0, 0], [[0, 1], [0, 1]])
    assert masks[0, 2].sum() == 0


def _positions(n, k, seed):
    """Random object positions and the K-slot sets a perfect encoder would give."""
    rng = np.random.default_rng(seed)
    xy = rng.uniform(-1, 1, (n, k, 2)).astype(np.float32)
    colour = np.eye(k, dtype=np.float32)
    order = np.argsort(rng.random((n, k)), axis=1)  # each frame's slot order is random
    slots = np.concatenate([xy, np.broadcast_to(colour, (n, k, k))], axis=-1)
    return np.take_along_axis(slots, order[..., None], axis=1), xy


def test_slot_matched_probe_is_invariant_to_slot_order():
    torch.manual_seed(0)
    probe = SlotMatchedProbe((5, 7), 3, ProbeConfig(hidden=16))
    x = torch.randn(4, 5, 7)
    perm = torch.randperm(5)
    torch.testing.assert_close(probe(x), probe(x[:, perm]))


def test_slot_matched_probe_finds_shuffled_objects_where_the_flat_one_fails():
    config = ProbeConfig(hidden=64, steps=600, eval_every=100, batch_size=128)
    slots, xy = _positions(1024, 3, seed=0)
    val_slots, val_xy = _positions(256, 3, seed=1)
    matched, history = fit_probe("slots", slots, xy, val_slots, val_xy, config)
    # The paper's probe reads the centres alone, so shuffled slots leave it guessing.
    flat, _ = fit_probe("mlp", slots[..., :2], xy, val_slots[..., :2], val_xy, config)
    assert history[-1]["train_loss"] < history[0]["train_loss"]
    m = pck(matched.predict(val_slots), val_xy, 0.2).mean()
    f = pck(flat.predict(val_slots[..., :2]), val_xy, 0.2).mean()
    assert m > 80 and m > f + 20, (m, f)


def test_flat_probe_learns_and_is_deterministic():
    rng = np.random.default_rng(0)
    centres = rng.uniform(0, 1, (600, 2, 2)).astype(np.float32)
    targets = np.stack([0.15 + 0.45 * centres[..., 0], -0.3 + 0.6 * centres[..., 1]], -1)
    config = ProbeConfig(steps=300, eval_every=50)
    probe, history = fit_probe("mlp", centres[:500], targets[:500], centres[500:],
                               targets[500:], config)
    again, _ = fit_probe("mlp", centres[:500], targets[:500], centres[500:], targets[500:],
                         config)
    assert history[-1]["val_loss"] < 0.1 * history[0]["val_loss"]
    assert pck(probe.predict(centres[500:]), targets[500:], 0.045).mean() > 90
    np.testing.assert_array_equal(probe.predict(centres[500:]), again.predict(centres[500:]))


def test_pixel_probe_error_falls_on_tiny_data():
    frames, ids = squares(160, size=(16, 32), seed=3)
    com = centres_of_mass(torch.from_numpy(id_masks(ids, [1]))).numpy()
    config = ProbeConfig(hidden=64, steps=200, eval_every=50, batch_size=32)
    probe, history = fit_probe("pixels", frames[:128], com[:128], frames[128:], com[128:],
                               config)
    assert history[-1]["train_loss"] < 0.5 * history[0]["train_loss"]
    assert probe.predict(frames[:2]).shape == (2, 1, 2)


def test_fit_probe_rejects_bad_input():
    x, y = np.zeros((8, 4), np.float32), np.zeros((8, 2, 2), np.float32)
    with pytest.raises(ValueError, match="kind"):
        fit_probe("linear", x, y, x, y)
    with pytest.raises(ValueError, match="length"):
        fit_probe("mlp", x[:5], y, x, y)
    with pytest.raises(ValueError, match=r"\[N, J, 2\]"):
        fit_probe("mlp", x, y[..., 0], x, y[..., 0])
    with pytest.raises(ValueError, match="steps"):
        ProbeConfig(steps=0)


def test_probe_inputs_of_each_encoder():
    frames, _ = squares(5, size=(16, 32))
    torch.manual_seed(0)
    slot = SlotAttentionAutoEncoder(SlotAttentionConfig(
        image_size=(16, 32), num_slots=3, channels=8, slot_dim=8, mlp_hidden=8,
        decoder_channels=8, decoder_grid=(4, 8)))
    ae = ConvAutoencoder(AutoencoderConfig(image_size=(16, 32), channels=8, decoder_channels=8,
                                           decoder_grid=(4, 8)))
    moco = MoCo(MoCoConfig(image_size=(16, 32), channels=8, queue_size=16))
    s = probe_inputs(slot, frames, device="cpu", batch_size=2)
    assert s["centres"].shape == (5, 3, 2) and s["slot_set"].shape == (5, 3, 6 + 3 + 8)
    masks = slot(torch.from_numpy(frames).permute(0, 3, 1, 2).float() / 127.5 - 1)["masks"]
    np.testing.assert_allclose(s["centres"], centres_of_mass(masks).detach().numpy(),
                               atol=1e-5)
    assert probe_inputs(ae, frames, device="cpu")["pooled"].shape == (5, 8)
    assert probe_inputs(moco, frames, device="cpu")["embedding"].shape == (5, 128)
