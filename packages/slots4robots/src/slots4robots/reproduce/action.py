"""The action-prediction item (paper Table V): an MSE policy from one frame and the target.

The policy dataset's last ``heldout`` episodes (DemoDataset.split) are scored; the policy is
trained by tools/train_policy.py (network kind mse, history 1) on the first ``fraction`` of
the episodes before them, so the training sets nest and never reach a scored episode. The
score is the mean squared error of the predicted action over every held-out step, in cm^2
(actions are set-point changes in metres), beside what predicting the held-out mean scores.

With ``validation`` > 0 the episodes just before the scored ones are kept out of training
too, and the weights scored are those of the ``select_every`` steps with the least error on
them (early stopping): 50 episodes are memorised long before the last step.
"""

from __future__ import annotations

import json
from dataclasses import asdict, replace
from pathlib import Path
from typing import Any

import numpy as np

from push_env.io import write_json_atomic
from slots4robots.reproduce.cache import relative
from slots4robots.reproduce.presets import TokenReading
from slots4robots.reproduce.runners import call_tool

SQUARED_CM = 1e4  # m^2 -> cm^2
BATCH = 256
SELECTED_DIR, SELECTION_FILE = "selected", "selection.json"


def action_prediction(folder: Path, root: Path, data: Path, representation: str,
                      encoder: Path | None, fraction: float, heldout: float, network, train,
                      feature_size, seed: int, device: str, ddp: int = 1,
                      token_reading: TokenReading | None = None, validation: float = 0.0,
                      select_every: int = 0) -> dict[str, Any]:
    from ibc_policy import load_run_policy
    from push_env.data import open_demos
    from slots4robots.jobs import train_policy

    split = open_demos(data).split(val_fraction=validation, test_fraction=heldout)
    episodes = max(1, round(fraction * split.train.num_episodes))
    run = folder / "train"
    selecting = validation > 0 and select_every > 0
    stops = [*range(select_every, train.steps, select_every), train.steps] if selecting \
        else [train.steps]
    done = _scored_stops(folder / SELECTION_FILE)
    scores: _Scorer | None = None
    for stop in stops:
        if stop in done:  # a rerun after a kill: this stop was trained and scored
            continue
        call_tool("train_policy", train_policy.Args(
            data=data, out=run, representation=representation, encoder=encoder,
            feature_size=feature_size, num_episodes=episodes, network=network,
            train=replace(train, steps=stop, seed=seed, device=device, eval_every=0),
            resume=True, **asdict(token_reading or TokenReading())), ddp)
        if not selecting:
            break
        policy = load_run_policy(run, device=device)
        scores = scores or _Scorer(run, policy, split.val, split.test, device)
        line = {"step": stop, "val_mse_cm2": scores.mse(policy, "val")}
        if all(line["val_mse_cm2"] < d["val_mse_cm2"] for d in done.values()):
            policy.save(folder / SELECTED_DIR)  # before its line: a kill between keeps both
        done[stop] = line
        write_json_atomic(folder / SELECTION_FILE, list(done.values()), indent=1)

    scored = load_run_policy(folder / SELECTED_DIR if selecting else run, device=device)
    scores = scores or _Scorer(run, scored, split.val, split.test, device)
    result = {"representation": representation, "fraction": fraction, "seed": seed,
              "train_episodes": episodes, "test_episodes": split.test.num_episodes,
              "test_steps": scores.steps["test"], "mse_cm2": scores.mse(scored, "test"),
              "mean_prediction_mse_cm2": scores.mean_baseline, "run": relative(run, root)}
    if selecting:
        best = min(done.values(), key=lambda d: d["val_mse_cm2"])
        result.update(validation_episodes=split.val.num_episodes, select_every=select_every,
                      selected_step=best["step"],
                      validation_mse_cm2=best["val_mse_cm2"],
                      final_mse_cm2=scores.mse(load_run_policy(run, device=device), "test"))
    return result


class _Scorer:
    """The validation and scored steps as the run's policies read them, encoded once."""

    def __init__(self, run: Path, policy, val, test, device: str):
        from slots4robots.inputs import find_encoding, frozen_features, policy_data

        encoding = find_encoding(str(run))
        features = frozen_features(encoding, device) if encoding else None
        self.data = {name: policy_data(ds, policy.config, features, encoding)[0]
                     for name, ds in (("val", val), ("test", test)) if ds.num_episodes}
        self.steps = {name: len(d) for name, d in self.data.items()}
        actions = self.data["test"].actions
        self.mean_baseline = float(((actions - actions.mean(0)) ** 2).mean() * SQUARED_CM)

    def mse(self, policy, name: str) -> float:
        data = self.data[name]
        predicted = np.concatenate([
            policy.predict({k: v[i:i + BATCH] for k, v in data.observations.items()})[0]
            for i in range(0, len(data), BATCH)])
        return float(((predicted - data.actions) ** 2).mean() * SQUARED_CM)


def _scored_stops(path: Path) -> dict[int, dict[str, float]]:
    """The stops a killed item trained and scored (the file is written whole, atomically)."""
    return {line["step"]: line for line in json.loads(path.read_text())} if path.is_file() \
        else {}
