"""Tiny synthetic demonstrations and configs for the policy tests (no simulator needed)."""

import numpy as np

from ibc_policy import ImageInput, PolicyConfig, PolicyData

STATE_DIM = 4


def state_data(episodes: int = 20, steps: int = 10, seed: int = 0) -> PolicyData:
    """The action is a fixed function of the state and the target: move towards the goal."""
    rng = np.random.default_rng(seed)
    n = episodes * steps
    state = rng.uniform(-1, 1, (n, STATE_DIM)).astype(np.float32)
    target = rng.integers(0, 2, n)
    goal = np.where(target[:, None] == 0, state[:, :2], state[:, 2:])
    actions = np.clip(0.05 * goal, -0.1, 0.1).astype(np.float32)
    return PolicyData({"state": state, "target": target}, actions,
                      np.repeat(np.arange(episodes), steps))


def state_config(**kwargs) -> PolicyConfig:
    kwargs = {"images": (), "image_size": None, "state_key": "state", "state_dim": STATE_DIM,
              "num_targets": 2, "history": 2, "head_width": 64, "state_width": 64, **kwargs}
    return PolicyConfig(**kwargs)


def image_config(**kwargs) -> PolicyConfig:
    kwargs = {"images": (ImageInput("rgb", 3, "hwc"),), "image_size": (16, 16),
              "encoder_channels": (4, 8), "num_targets": 2, "head_width": 32, **kwargs}
    return PolicyConfig(**kwargs)


def image_data(episodes: int = 4, steps: int = 5, seed: int = 0) -> PolicyData:
    """The action is written in the frame: red and green levels encode its x and y."""
    rng = np.random.default_rng(seed)
    n = episodes * steps
    actions = rng.uniform(-0.1, 0.1, (n, 2)).astype(np.float32)
    rgb = rng.integers(0, 30, (n, 16, 16, 3), dtype=np.uint8)
    rgb[..., :2] += ((actions + 0.1) / 0.2 * 220).astype(np.uint8)[:, None, None, :]
    return PolicyData({"rgb": rgb, "target": rng.integers(0, 2, n)}, actions,
                      np.repeat(np.arange(episodes), steps))
