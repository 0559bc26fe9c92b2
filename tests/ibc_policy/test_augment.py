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


# ------------------------------------------------------------------- the board's mirror
def _board_batch(b=4, t=2, s=3):
    """Tokens (4 features, board x, y, area, valid: the last two of 3 padding), effector and
    set-point xy frame by frame, and actions."""
    g = torch.Generator().manual_seed(0)
    tokens = torch.randn(b, t, s, 8, generator=g)
    tokens[:, :, -1] = 0  # padding
    tokens[..., -1] = (torch.arange(s) < s - 1).float()
    from ibc_policy.inputs import Inputs
    return (Inputs(None, None, torch.randn(b, t * 4, generator=g), torch.zeros(b, dtype=torch.long),
                   tokens), torch.randn(b, 2, generator=g))


def test_the_mirror_negates_every_board_y_of_the_flipped_rows_only():
    from ibc_policy.augment import mirror_board

    x, actions = _board_batch()
    flip = torch.tensor([True, False, True, False])
    m, a = mirror_board(x, actions, flip)
    sign = torch.where(flip, -1.0, 1.0)
    torch.testing.assert_close(m.tokens[..., -3], x.tokens[..., -3] * sign[:, None, None])
    keep = [i for i in range(8) if i != 5]
    torch.testing.assert_close(m.tokens[..., keep], x.tokens[..., keep])
    torch.testing.assert_close(m.effector[:, 1::2], x.effector[:, 1::2] * sign[:, None])
    torch.testing.assert_close(m.effector[:, 0::2], x.effector[:, 0::2])
    torch.testing.assert_close(a, actions * torch.stack([torch.ones(4), sign], 1))
    twice = mirror_board(m, a, flip)
    torch.testing.assert_close(twice[0].tokens, x.tokens)  # the inputs were not changed
    torch.testing.assert_close(twice[1], actions)
    with pytest.raises(ValueError, match="mirror_board"):
        mirror_board(type(x)(torch.zeros(4, 3, 2, 2), None, None, x.target), actions, flip)


def test_a_token_policy_shown_one_half_of_the_board_acts_on_the_other_when_mirrored(tmp_path):
    """The action steps toward the side of the board the queried token is on (y: 0.5 times
    the sign of its board y); training layouts have y > 0 only. Mirrored, the policy has seen
    y < 0 too; without the mirror it has only ever stepped to y > 0."""
    import numpy as np

    from ibc_policy import PolicyConfig, PolicyData, TokenInput

    kinds, s, f = 2, 3, 8  # 4 features (the first the kind), image (y, x), area, valid

    def task(n, seed, sign):
        rng = np.random.default_rng(seed)
        tokens = np.zeros((n, s, f), np.float32)
        tokens[:, :, :4] = rng.normal(size=(n, s, 4))
        tokens[:, :, 0] = np.stack([rng.permutation(s) % kinds for _ in range(n)])
        tokens[:, :, 4] = sign * rng.uniform(0.05, 1, size=(n, s))  # image y = board y
        tokens[:, :, 5] = rng.uniform(-1, 1, size=(n, s))
        tokens[:, :, 6:] = 1
        target = rng.integers(0, kinds, n)
        picked = (tokens[:, :, 0] == target[:, None]).argmax(1)
        action = tokens[np.arange(n), picked][:, [5, 4]]  # board (x, y)
        action[:, 1] = 0.5 * np.sign(action[:, 1])
        return {"slot_tokens": tokens, "target": target}, action.astype(np.float32)

    swap = (0.0, 1.0, 0.0, 1.0, 0.0, 0.0, 0.0, 0.0, 1.0)  # image (y, x) -> board (x, y)
    config = PolicyConfig(kind="mse", images=(), image_size=None, num_targets=kinds,
                          tokens=TokenInput("slot_tokens", s, f, swap), history=1,
                          head_width=64, token_width=32, action_low=(-1, -1),
                          action_high=(1, 1))
    obs, actions = task(600, 0, +1)
    data = PolicyData(obs, actions, np.arange(600) // 6)
    test_obs, truth = task(200, 1, -1)
    errors = {}
    for mirror in (False, True):
        run = TrainConfig(steps=300, batch_size=64, log_every=300, device="cpu",
                          augment_mirror=mirror)
        policy = train(config, run, data, tmp_path / str(mirror))
        errors[mirror] = float(np.mean((policy.predict(test_obs)[0] - truth)[:, 1] ** 2))
    assert errors[False] > 0.5 and errors[True] < 0.1, errors  # 1.0: the wrong side
    with pytest.raises(ValueError, match="augment_mirror"):
        train(image_config(), TrainConfig(steps=1, augment_mirror=True, device="cpu"),
              image_data(), tmp_path / "images")
