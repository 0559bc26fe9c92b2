"""Random-shift augmentation: each image moves as a whole by at most the pad, seeded."""

import json

import pytest
import torch
import torch.nn.functional as F
from policy_cases import image_config, image_data

from ibc_policy import TrainConfig, train
from ibc_policy.augment import random_shift


def _images(b=6, c=3, h=8, w=12):
    return torch.arange(b * c * h * w, dtype=torch.float32).reshape(b, c, h, w)


def test_each_image_is_a_crop_of_its_padded_self_within_the_pad():
    images, pad = _images(), 2
    out = random_shift(images, pad, torch.Generator().manual_seed(0))
    assert out.shape == images.shape
    padded = F.pad(images, (pad,) * 4, mode="replicate")
    offsets = []
    for image, shifted in zip(padded, out, strict=True):
        found = [(dy, dx) for dy in range(2 * pad + 1) for dx in range(2 * pad + 1)
                 if torch.equal(image[:, dy:dy + 8, dx:dx + 12], shifted)]
        assert len(found) == 1  # every channel moved by the same offset
        offsets.append(found[0])
    assert len(set(offsets)) > 1  # images of a batch move independently


def test_pad_zero_is_the_identity_and_the_generator_decides_the_shift():
    images = _images()
    assert random_shift(images, 0, torch.Generator()) is images
    a = random_shift(images, 3, torch.Generator().manual_seed(1))
    b = random_shift(images, 3, torch.Generator().manual_seed(1))
    c = random_shift(images, 3, torch.Generator().manual_seed(2))
    assert torch.equal(a, b) and not torch.equal(a, c)


def test_bad_pads_are_refused():
    with pytest.raises(ValueError, match="pad must be >= 0 pixels, got -1"):
        random_shift(_images(), -1, torch.Generator())
    with pytest.raises(ValueError, match="augment_shift must be >= 0 pixels, got -2"):
        TrainConfig(augment_shift=-2)


def _losses(out):
    lines = (out / "metrics.jsonl").read_text().splitlines()
    return [json.loads(line)["train/loss"] for line in lines]


@pytest.mark.slow
def test_an_image_policy_trains_under_augmentation_and_its_loss_falls(tmp_path):
    """The frame's colour levels give the action wherever the image moves: the loss falls as
    without the shift, but along another path (the shift is applied)."""
    runs = {}
    for shift in (0, 2):
        config = TrainConfig(steps=100, batch_size=32, log_every=10, checkpoint_every=50,
                             augment_shift=shift, device="cpu")
        train(image_config(kind="mse"), config, image_data(), tmp_path / str(shift))
        runs[shift] = _losses(tmp_path / str(shift))
    assert sum(runs[2][-3:]) / 3 < 0.5 * runs[2][0]
    assert runs[2] != runs[0]
