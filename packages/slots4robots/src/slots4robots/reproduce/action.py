"""The action-prediction item (paper Table V): an MSE policy from one frame and the target.

The policy dataset's last ``heldout`` episodes (DemoDataset.split) are scored; the policy is
trained by tools/train_policy.py (network kind mse, history 1) on the first ``fraction`` of
the episodes before them, so the training sets nest and never reach a scored episode. The
score is the mean squared error of the predicted action over every held-out step, in cm^2
(actions are set-point changes in metres), beside what predicting the held-out mean scores.
"""

from __future__ import annotations

from dataclasses import asdict, replace
from pathlib import Path
from typing import Any

import numpy as np

from slots4robots.reproduce.cache import relative
from slots4robots.reproduce.presets import TokenReading
from slots4robots.reproduce.runners import call_tool

SQUARED_CM = 1e4  # m^2 -> cm^2
BATCH = 256


def action_prediction(folder: Path, root: Path, data: Path, representation: str,
                      encoder: Path | None, fraction: float, heldout: float, network, train,
                      feature_size, seed: int, device: str, ddp: int = 1,
                      token_reading: TokenReading | None = None) -> dict[str, Any]:
    from ibc_policy import load_run_policy
    from push_env.data import open_demos
    from slots4robots.inputs import find_encoding, frozen_features, policy_data
    from slots4robots.jobs import train_policy

    split = open_demos(data).split(test_fraction=heldout)
    episodes = max(1, round(fraction * split.train.num_episodes))
    run = folder / "train"
    call_tool("train_policy", train_policy.Args(
        data=data, out=run, representation=representation, encoder=encoder,
        feature_size=feature_size, num_episodes=episodes, network=network,
        train=replace(train, seed=seed, device=device, eval_every=0), resume=True,
        **asdict(token_reading or TokenReading())), ddp)
    policy = load_run_policy(run, device=device)
    encoding = find_encoding(str(run))
    features = frozen_features(encoding, device) if encoding else None
    test, _ = policy_data(split.test, policy.config, features, encoding)
    predicted = np.concatenate([
        policy.predict({k: v[i:i + BATCH] for k, v in test.observations.items()})[0]
        for i in range(0, len(test), BATCH)])
    errors = (predicted - test.actions) ** 2
    mean_baseline = ((test.actions - test.actions.mean(0)) ** 2).mean()
    return {"representation": representation, "fraction": fraction, "seed": seed,
            "train_episodes": episodes, "test_episodes": split.test.num_episodes,
            "test_steps": len(test), "mse_cm2": float(errors.mean() * SQUARED_CM),
            "mean_prediction_mse_cm2": float(mean_baseline * SQUARED_CM),
            "run": relative(run, root)}
