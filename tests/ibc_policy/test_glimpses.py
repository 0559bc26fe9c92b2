"""Token glimpses: each token carries the frame's patch at its centroid, and a policy whose
tokens say nothing of which object is which finds the queried one by its pixels."""

import numpy as np
import pytest
import torch

from ibc_policy import PolicyConfig, PolicyData, TokenInput, TrainConfig, load_policy, train
from ibc_policy.inputs import Normalizer, with_glimpses

H, W, S, F = 12, 20, 4, 7  # F: 3 features, y, x, area, valid


def _at(pixels: list[tuple[int, int]]) -> torch.Tensor:
    """One frame's tokens ``[1, 1, S, F]`` centred on ``pixels`` (then padding)."""
    tokens = torch.zeros(1, 1, S, F)
    for s, (r, c) in enumerate(pixels):
        tokens[0, 0, s, :3] = torch.tensor([1.0, 2.0, 3.0])
        tokens[0, 0, s, -4:] = torch.tensor([(r + 0.5) / H, (c + 0.5) / W, 0.05, 1.0])
    return tokens


def test_a_glimpse_is_the_frame_patch_centred_on_the_token_with_its_edges_extended():
    rng = np.random.default_rng(0)
    frame = rng.integers(0, 256, size=(H, W, 3), dtype=np.uint8)
    frames = torch.from_numpy(frame)[None, None]
    tokens = _at([(5, 7), (0, 19), (11, 0)])
    out = with_glimpses(tokens, frames, 5)
    assert out.shape == (1, 1, S, F + 75)
    torch.testing.assert_close(out[..., :3], tokens[..., :3])  # features, then the patch
    torch.testing.assert_close(out[..., -4:], tokens[..., -4:])  # the position stays last
    padded = np.pad(frame, ((2, 2), (2, 2), (0, 0)), mode="edge") / 255.0
    for s, (r, c) in enumerate([(5, 7), (0, 19), (11, 0)]):
        expected = padded[r:r + 5, c:c + 5].transpose(2, 0, 1).ravel()  # channel by channel
        np.testing.assert_allclose(out[0, 0, s, 3:-4].numpy(), expected, atol=1e-6)
    assert torch.all(out[0, 0, 3, :-4] == 0)  # padding: no patch
    with pytest.raises(ValueError, match=r"glimpse frames must be \[B, T, H, W, 3\]"):
        with_glimpses(tokens, frames[..., :1], 5)


def _config(glimpse: int, **kw) -> PolicyConfig:
    return PolicyConfig(kind="mse", images=(), image_size=None, num_targets=3,
                        tokens=TokenInput("slot_tokens", S, F), history=1, head_width=64,
                        token_width=32, action_low=(-1, -1), action_high=(1, 1),
                        glimpse=glimpse, **kw)


def test_glimpse_settings_are_checked_and_read_the_frames():
    config = _config(3)
    assert "rgb" in config.keys and config.token_values == F + 27
    assert Normalizer(config).token_mean.shape == (F + 26,)  # all but the valid flag
    assert "rgb" not in _config(0).keys
    for bad in (2, -1, 33):
        with pytest.raises(ValueError, match=f"glimpse must be 0 or odd.*got {bad}"):
            _config(bad)
    with pytest.raises(ValueError, match="glimpse must be 0 without tokens"):
        PolicyConfig(glimpse=3)


def _colour_task(n: int, seed: int) -> tuple[dict[str, np.ndarray], np.ndarray]:
    """Frames of one 3x3 square per kind, in red, green or blue, on a grid of cells; each
    square's token has the same features whatever its kind: only the frame tells which is
    which. The action is the queried kind's position."""
    rng = np.random.default_rng(seed)
    frames = np.zeros((n, H, W, 3), np.uint8)
    tokens = np.zeros((n, S, F), np.float32)
    target = rng.integers(0, 3, size=n)
    actions = np.zeros((n, 2), np.float32)
    cells = [(r, c) for r in (2, 6, 9) for c in (2, 6, 10, 14, 17)]
    for i in range(n):
        places = rng.choice(len(cells), 3, replace=False)
        for kind, p in enumerate(places):
            r, c = cells[p]
            frames[i, r - 1:r + 2, c - 1:c + 2, kind] = 255
            tokens[i, kind, :3] = 1.0
            tokens[i, kind, -4:] = [(r + 0.5) / H, (c + 0.5) / W, 9 / (H * W), 1.0]
            if kind == target[i]:
                actions[i] = tokens[i, kind, -4:-2] - 0.5
        tokens[i, :3] = tokens[i, rng.permutation(3)]  # in no order
    return {"slot_tokens": tokens, "target": target, "rgb": frames}, actions


@pytest.mark.parametrize("glimpse", [0, 3])
def test_a_glimpse_finds_the_queried_object_that_the_token_values_do_not_name(tmp_path,
                                                                                glimpse):
    obs, actions = _colour_task(800, seed=1)
    data = PolicyData(obs, actions, np.arange(800) // 8)
    torch.manual_seed(0)
    policy = train(_config(glimpse), TrainConfig(steps=400, batch_size=64, log_every=400,
                                                 device="cpu", seed=0), data, tmp_path / "run")
    test_obs, truth = _colour_task(200, seed=5)
    predicted, _ = policy.predict(test_obs)
    error = np.mean((predicted - truth) ** 2)
    baseline = np.mean((truth - actions.mean(0)) ** 2)  # the mean action
    if glimpse:
        assert error < 0.1 * baseline, (error, baseline)
        again = load_policy(tmp_path / "run" / "final")  # saved and loaded with its CNN
        np.testing.assert_allclose(again.predict(test_obs)[0], predicted, atol=1e-6)
    else:  # without the frame the three tokens look alike
        assert error > 0.5 * baseline, (error, baseline)
