"""One encoder interface: every model answers the same calls; nothing branches on names."""

import subprocess
import sys
from dataclasses import dataclass

import numpy as np
import pytest
import torch

from slot_repr.autoencoder import AutoencoderConfig
from slot_repr.encoding import FrozenEncoding
from slot_repr.interface import Encoder, ObjectCentricEncoder
from slot_repr.moco import MoCoConfig
from slot_repr.registry import build, config_name, model_name
from slot_repr.slot_autoencoder import SlotAttentionConfig

TINY = dict(image_size=(16, 32), channels=8)
CONFIGS = {
    "slot": SlotAttentionConfig(**TINY, num_slots=3, slot_dim=8, mlp_hidden=8,
                                decoder_grid=(4, 8), decoder_channels=8),
    "ae": AutoencoderConfig(**TINY, latent_dim=8, decoder_grid=(4, 8), decoder_channels=8),
    "moco": MoCoConfig(**TINY, hidden_dim=8, embed_dim=4, queue_size=8),
}
PROBE_KEYS = {"slot": {"centres", "slot_set"}, "ae": {"pooled"}, "moco": {"embedding"}}


@pytest.mark.parametrize("name", CONFIGS)
def test_every_encoder_answers_the_same_calls(name):
    torch.manual_seed(0)
    model = build(CONFIGS[name])
    assert isinstance(model, Encoder) and model_name(model) == name
    x = torch.rand(2, 3, 16, 32) * 2 - 1
    loss, outputs = model.loss(x, torch.Generator().manual_seed(0))
    assert loss.ndim == 0 and torch.isfinite(loss) and isinstance(outputs, dict)
    assert model.features(x).shape == (2, 8, 16, 32)
    inputs = model.probe_inputs(x)
    assert set(inputs) == PROBE_KEYS[name]
    assert all(v.shape[0] == 2 for v in inputs.values())
    assert isinstance(model, ObjectCentricEncoder) == (name == "slot")


def test_a_config_subclass_builds_its_parents_model():
    @dataclass(frozen=True)
    class WiderSlots(SlotAttentionConfig):
        note: str = "a variant"

    config = WiderSlots(**{k: getattr(CONFIGS["slot"], k) for k in ("image_size", "channels",
                         "num_slots", "slot_dim", "mlp_hidden", "decoder_grid",
                         "decoder_channels")})
    model = build(config)
    assert config_name(config) == "slot" and model_name(model) == "slot"
    with pytest.raises(TypeError, match="not a slot_repr model config"):
        build(object())


def test_moco_changes_its_queue_only_in_training_mode():
    model = build(CONFIGS["moco"])
    x = torch.rand(4, 3, 16, 32) * 2 - 1
    queue, key = model.queue.clone(), [p.clone() for p in model.key.parameters()]
    model.eval()
    model.loss(x, torch.Generator().manual_seed(0))
    torch.testing.assert_close(model.queue, queue)
    model.train()
    model.query.head[0].weight.data += 1.0  # so the momentum step moves the key encoder
    model.loss(x, torch.Generator().manual_seed(0))
    assert not torch.equal(model.queue, queue)
    assert not torch.equal(next(model.key.parameters()), key[0])


def test_frozen_encoding_leaves_the_callers_model_alone():
    model = build(CONFIGS["ae"]).train()
    encoding = FrozenEncoding(model, device="cpu")
    out = encoding(np.zeros((3, 16, 32, 3), np.uint8), lambda m, x, size: m.features(x))
    assert out.shape == (3, 8, 16, 32)
    assert model.training and all(p.requires_grad for p in model.parameters())
    assert encoding.encoder is not model and not encoding.encoder.training


@pytest.mark.slow
def test_inference_does_not_import_training():
    code = ("import sys, slot_repr.encoding, slot_repr.wrappers, slot_repr.probe_inputs; "
            "print('slot_repr.training' in sys.modules)")
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True,
                         check=True).stdout.strip()
    assert out == "False"
