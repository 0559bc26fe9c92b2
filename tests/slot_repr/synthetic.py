"""Synthetic frames for the slot_repr tests (a module of its own: every test folder has a
conftest, so `from conftest import` depends on which one pytest loaded first)."""

import numpy as np


def squares(n: int, size=(16, 32), seed: int = 0) -> tuple[np.ndarray, np.ndarray]:
    """Frames of one or two coloured squares on grey, and their id maps."""
    rng = np.random.default_rng(seed)
    h, w = size
    frames = np.full((n, h, w, 3), 60, np.uint8)
    ids = np.zeros((n, h, w), np.int64)
    colours = np.array([[230, 60, 60], [60, 60, 230], [60, 230, 60]], np.uint8)
    for i in range(n):
        for k in range(1 + i % 2):
            y, x = rng.integers(0, h - 5), rng.integers(0, w - 5)
            frames[i, y:y + 5, x:x + 5] = colours[(i + k) % 3]
            ids[i, y:y + 5, x:x + 5] = k + 1
    return frames, ids


def assert_learns_and_reloads(config, frames, held_out, ids, run_dir, steps: int,
                              bound: float = 0.6) -> None:
    """Train ``config`` for ``steps`` on ``frames``: the held-out loss falls below ``bound`` x the
    untrained model's, and the checkpoint (with its median frame, if any) reloads to the same
    reconstruction."""
    import torch

    from slot_repr.checkpoint import load_model
    from slot_repr.modules import to_model_input
    from slot_repr.registry import build
    from slot_repr.training import TrainConfig, evaluate, train

    torch.manual_seed(0)  # the untrained loss must not hang on the tests run before
    untrained = build(config)
    untrained.fit_background(frames)  # a no-op for models without one
    before = evaluate(untrained, held_out, ids, None, torch.device("cpu"))["eval/loss"]
    train_config = TrainConfig(steps=steps, batch_size=16, lr=1e-3, warmup_steps=20,
                               eval_every=steps, checkpoint_every=steps, image_every=0,
                               eval_frames=len(held_out), device="cpu")
    model = train(config, train_config, run_dir, frames, held_out, ids)
    after = evaluate(model, held_out, ids, None, torch.device("cpu"))["eval/loss"]
    assert after < bound * before, (before, after)
    reloaded, _ = load_model(run_dir / f"step_{steps:08d}")
    if model.uses_background:
        torch.testing.assert_close(reloaded.background, model.background)
    image = to_model_input(torch.from_numpy(held_out[:4]))
    with torch.no_grad():
        torch.testing.assert_close(reloaded.eval()(image)["recon"], model.eval()(image)["recon"])
