"""Table V's action item with early stopping: weights chosen on validation episodes that
neither training nor scoring sees, and a killed item that resumes where it stopped; the
prediction refitted to them."""

import json

import numpy as np
import pytest

from ibc_policy import TrainConfig
from push_env.collect import CollectConfig, collect
from slots4robots.jobs.train_policy import NetworkOptions
from slots4robots.reproduce.action import (
    SELECTED_DIR,
    SELECTION_FILE,
    action_prediction,
    calibrated,
)


@pytest.fixture(scope="module")
def demos(tmp_path_factory):
    out = tmp_path_factory.mktemp("action") / "bp1"
    collect(CollectConfig(env="BlockPush1-v0", num_episodes=10, image_size=(16, 32), out=out))
    return out


def _item(folder, demos, **kw):
    network = NetworkOptions(kind="mse", history=1, head_width=32, goal_object=True)
    train = TrainConfig(steps=90, batch_size=16, log_every=10, checkpoint_every=30)
    return action_prediction(folder, folder, demos, "state", None, fraction=1.0, heldout=0.2,
                             network=network, train=train, feature_size="frame", seed=0,
                             device="cpu", **kw)


def test_the_weights_scored_are_those_with_the_least_validation_error(demos, tmp_path):
    result = _item(tmp_path / "a", demos, validation=0.2, select_every=30)
    # 10 episodes: 2 scored, the 2 before them validate, 6 train
    assert (result["train_episodes"], result["validation_episodes"],
            result["test_episodes"]) == (6, 2, 2)
    run = json.loads((tmp_path / "a" / "train" / "run.json").read_text())
    assert run["data"]["episodes"] == 6
    lines = json.loads((tmp_path / "a" / SELECTION_FILE).read_text())
    assert [d["step"] for d in lines] == [30, 60, 90]
    best = min(lines, key=lambda d: d["val_mse_cm2"])
    assert result["selected_step"] == best["step"]
    assert result["validation_mse_cm2"] == best["val_mse_cm2"]
    assert len({d["val_mse_cm2"] for d in lines}) == 3  # each stop scored its own weights
    if result["selected_step"] != 90:  # the weights scored are not the last ones
        assert result["mse_cm2"] != result["final_mse_cm2"]

    # the same training without selection ends at the same weights (resumed chunks are exact)
    plain = _item(tmp_path / "b", demos, validation=0.2)
    assert plain["mse_cm2"] == pytest.approx(result["final_mse_cm2"])
    assert "selected_step" not in plain


def test_a_killed_item_trains_and_scores_only_the_stops_it_had_not(demos, tmp_path):
    folder = tmp_path / "a"
    first = _item(folder, demos, validation=0.2, select_every=30)
    lines = json.loads((folder / SELECTION_FILE).read_text())
    # as if killed after the second stop: its checkpoint and lines are there, not the third's
    (folder / SELECTION_FILE).write_text(json.dumps(lines[:2]))
    stamp = (folder / SELECTED_DIR).stat().st_mtime_ns
    again = _item(folder, demos, validation=0.2, select_every=30)
    assert again == first
    assert json.loads((folder / SELECTION_FILE).read_text()) == lines
    if first["selected_step"] != 90:  # a third stop that is no better leaves the choice
        assert (folder / SELECTED_DIR).stat().st_mtime_ns == stamp


def test_calibration_refits_the_prediction_to_the_validation_episodes(demos, tmp_path):
    result = _item(tmp_path / "a", demos, validation=0.2, calibrate=True)
    plain = _item(tmp_path / "b", demos, validation=0.2)
    assert result["uncalibrated_mse_cm2"] == pytest.approx(plain["mse_cm2"])
    assert len(result["calibration"]) == 2  # a slope and an intercept per action axis
    assert all(len(axis) == 2 for axis in result["calibration"])
    # least squares over (slope, intercept) includes (1, 0) and (0, the mean): on the
    # validation steps the refit errs no more than the raw prediction or a constant
    assert result["validation_mse_cm2"] <= plain["validation_mse_cm2"] + 1e-9
    assert result["mse_cm2"] != pytest.approx(plain["mse_cm2"])  # the refit is what is scored


def test_with_early_stopping_stops_are_compared_refitted(demos, tmp_path):
    result = _item(tmp_path / "a", demos, validation=0.2, select_every=30, calibrate=True)
    lines = json.loads((tmp_path / "a" / SELECTION_FILE).read_text())
    assert all(d["val_calibrated_mse_cm2"] <= d["val_mse_cm2"] + 1e-9 for d in lines)
    best = min(lines, key=lambda d: d["val_calibrated_mse_cm2"])
    assert result["selected_step"] == best["step"]
    assert result["calibration"] == best["calibration"]


def test_the_refit_is_slope_times_prediction_plus_intercept():
    predicted = np.array([[1.0, 2.0], [3.0, -1.0]])
    assert calibrated(predicted, [[0.5, 1.0], [2.0, 0.0]]) == pytest.approx(
        np.array([[1.5, 4.0], [2.5, -2.0]]))


@pytest.mark.parametrize("kw", [{"calibrate": True}, {"select_every": 30}])
def test_choosing_or_refitting_without_validation_episodes_is_refused(demos, tmp_path, kw):
    with pytest.raises(ValueError, match="validation 0.0"):
        _item(tmp_path / "a", demos, **kw)
