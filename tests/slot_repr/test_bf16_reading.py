"""read_bf16 engages bfloat16 only where the device has bf16 kernels (elsewhere PyTorch's
fallback kernels make a reading 45x slower), and the features' settings say which it was."""

import numpy as np
import torch

from slot_repr import (
    SlotAttentionAutoEncoder,
    SlotAttentionConfig,
    slot_autoencoder,
    with_reading,
    wrappers,
)
from slot_repr.device import bf16_kernels
from slot_repr.wrappers import FrozenFeatures


def _model():
    torch.manual_seed(0)
    config = SlotAttentionConfig.of(image_size=(16, 32), channels=8, num_slots=3, slot_dim=8,
                                    mlp_hidden=16, decoder_grid=(4, 8), decoder_channels=8,
                                    train_crop=(8, 8), inference="fast", tile_segments=8)
    return SlotAttentionAutoEncoder(config).eval()


def test_without_bf16_kernels_a_bf16_reading_is_the_float32_one(monkeypatch):
    model = _model()
    image = torch.rand(2, 3, 16, 32) * 2 - 1
    fp32 = model.read(image)
    bf16 = with_reading(model, {"read_bf16": True})
    monkeypatch.setattr(slot_autoencoder, "bf16_kernels", lambda device: False)
    for key in ("masks", "slots"):
        assert torch.equal(bf16.read(image)[key], fp32[key])
    monkeypatch.setattr(slot_autoencoder, "bf16_kernels", lambda device: True)
    assert not torch.equal(bf16.read(image)["slots"], fp32["slots"])  # autocast engaged


def test_the_features_settings_name_the_precision_the_values_have(monkeypatch):
    model = with_reading(_model(), {"read_bf16": True})
    for kernels in (False, True):
        monkeypatch.setattr(wrappers, "bf16_kernels", lambda device, k=kernels: k)
        features = FrozenFeatures("slot_tokens", model, (16, 32), device="cpu",
                                  dtype=np.float16)
        assert features.settings()["reading"]["read_bf16"] is kernels


def test_cpus_report_bf16_kernels_as_pytorch_sees_them():
    assert bf16_kernels("cpu") == bool(torch.ops.mkldnn._is_mkldnn_bf16_supported())
    assert bf16_kernels(torch.device("meta")) is False
