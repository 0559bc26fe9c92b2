"""The action-prediction item (paper Table V): an MSE policy from one frame and the target.

The policy dataset's last ``heldout`` episodes (DemoDataset.split) are scored; the policy is
trained by tools/train_policy.py (network kind mse, history 1) on the first ``fraction`` of
the episodes before them, so the training sets nest and never reach a scored episode. The
score is the mean squared error of the predicted action over every held-out step, in cm^2
(actions are set-point changes in metres), beside what predicting the held-out mean scores.

With ``validation`` > 0 the episodes just before the scored ones are kept out of training
too, and the weights scored are those of the ``select_every`` steps with the least error on
them (early stopping): 50 episodes are memorised long before the last step. With
``calibrate`` the prediction is refitted to the validation episodes' actions, per axis
(action = a + b * prediction, least squares), and the refitted one is scored (and, with
early stopping, compared): a network fitted to 50 episodes overshoots what carries over
(fitted slopes 0.1-0.3), and the refit keeps the part of its prediction that does.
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
                      select_every: int = 0, calibrate: bool = False) -> dict[str, Any]:
    from ibc_policy import load_run_policy
    from push_env.data import open_demos
    from slots4robots.jobs import train_policy

    split = open_demos(data).split(val_fraction=validation, test_fraction=heldout)
    episodes = max(1, round(fraction * split.train.num_episodes))
    run = folder / "train"
    if (select_every > 0 or calibrate) and not validation > 0:
        raise ValueError(f"select_every ({select_every}) and calibrate ({calibrate}) need "
                         f"validation episodes, got validation {validation}")
    selecting = select_every > 0
    stops = [*range(select_every, train.steps, select_every), train.steps] if selecting \
        else [train.steps]
    done = _scored_stops(folder / SELECTION_FILE)
    scores: Scorer | None = None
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
        scores = scores or Scorer(run, policy, split.val, split.test, device)
        line = {"step": stop, **scores.validate(policy, calibrate)}
        if all(_criterion(line) < _criterion(d) for d in done.values()):
            policy.save(folder / SELECTED_DIR)  # before its line: a kill between keeps both
        done[stop] = line
        write_json_atomic(folder / SELECTION_FILE, list(done.values()), indent=1)

    scored = load_run_policy(folder / SELECTED_DIR if selecting else run, device=device)
    scores = scores or Scorer(run, scored, split.val, split.test, device)
    best = min(done.values(), key=_criterion) if selecting else \
        scores.validate(scored, calibrate) if validation > 0 else {}
    result = {"representation": representation, "fraction": fraction, "seed": seed,
              "train_episodes": episodes, "test_episodes": split.test.num_episodes,
              "test_steps": scores.steps["test"],
              "mse_cm2": scores.mse(scored, "test", best.get("calibration")),
              "mean_prediction_mse_cm2": scores.mean_baseline, "run": relative(run, root)}
    if validation > 0:
        result.update(validation_episodes=split.val.num_episodes,
                      validation_mse_cm2=_criterion(best))
    if selecting:
        final = load_run_policy(run, device=device)  # the last stop's, refitted as it was
        result.update(select_every=select_every, selected_step=best["step"],
                      final_mse_cm2=scores.mse(final, "test",
                                               done[train.steps].get("calibration")))
    if calibrate:
        result.update(calibration=best["calibration"],
                      uncalibrated_mse_cm2=scores.mse(scored, "test"))
    return result


def _criterion(line: dict[str, Any]) -> float:
    """A stop's validation error as it is compared: calibrated where it was calibrated."""
    return line.get("val_calibrated_mse_cm2", line["val_mse_cm2"])


class Scorer:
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

    def predict(self, policy, name: str) -> np.ndarray:
        data = self.data[name]
        return np.concatenate([
            policy.predict({k: v[i:i + BATCH] for k, v in data.observations.items()})[0]
            for i in range(0, len(data), BATCH)])

    def mse(self, policy, name: str, calibration: list[list[float]] | None = None) -> float:
        predicted = self.predict(policy, name)
        if calibration is not None:
            predicted = calibrated(predicted, calibration)
        return float(((predicted - self.data[name].actions) ** 2).mean() * SQUARED_CM)

    def validate(self, policy, calibrate: bool) -> dict[str, Any]:
        """The policy's error on the validation steps, and with ``calibrate`` its per-axis
        refit to them (slope, intercept) and the refitted prediction's error."""
        predicted, actions = self.predict(policy, "val"), self.data["val"].actions
        line: dict[str, Any] = {
            "val_mse_cm2": float(((predicted - actions) ** 2).mean() * SQUARED_CM)}
        if calibrate:
            fit = [[float(c) for c in np.polyfit(predicted[:, j], actions[:, j], 1)]
                   for j in range(actions.shape[1])]
            line.update(calibration=fit, val_calibrated_mse_cm2=float(
                ((calibrated(predicted, fit) - actions) ** 2).mean() * SQUARED_CM))
        return line


def calibrated(predicted: np.ndarray, calibration: list[list[float]]) -> np.ndarray:
    """The prediction refitted per axis: ``slope * prediction + intercept``."""
    slope, intercept = np.asarray(calibration, dtype=np.float64).T
    return predicted * slope + intercept


def _scored_stops(path: Path) -> dict[int, dict[str, float]]:
    """The stops a killed item trained and scored (the file is written whole, atomically)."""
    return {line["step"]: line for line in json.loads(path.read_text())} if path.is_file() \
        else {}
