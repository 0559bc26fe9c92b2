"""GT goal-token labels (slots4robots.goal_labels) and the privileged train_policy row that
supervises the goal heads with them (--goal-pick-labels gt --train.goal-pick-weight W)."""

import json
import re

import numpy as np
import pytest
import torch
from test_policy_tools import _run

from push_env.collect import CollectConfig, collect
from push_env.data import open_demos
from slot_repr import SlotAttentionAutoEncoder, SlotAttentionConfig, save_checkpoint
from slots4robots.goal_labels import read_goal_labels, token_ids
from slots4robots.inputs import encoding_record, frozen_features


def _token(y: int, x: int, h: int = 8, w: int = 8, valid: float = 1.0) -> list[float]:
    return [0.5, (y + 0.5) / h, (x + 0.5) / w, 0.1, valid]  # a feature, y, x, area, valid


def test_a_token_takes_the_id_under_its_centroid_or_the_vote_around_it():
    seg = np.zeros((1, 8, 8), np.uint8)
    seg[0, 1:4, 1:4] = 3
    seg[0, 5, 5:8] = 7  # a thin segment; the token between its pixels lands on background
    seg[0, 6, 5:7] = 7
    seg[0, 4, 4] = 2
    tokens = np.array([[_token(2, 2), _token(4, 5), _token(0, 7), _token(2, 2, valid=0.0)]],
                      np.float32)
    # centre on 3; background centre, 7 outvotes 2 around it; background all round; padding
    assert token_ids(tokens, seg).tolist() == [[3, 7, 0, -1]]


@pytest.fixture(scope="module")
def labelled(tmp_path_factory):
    folder = tmp_path_factory.mktemp("labels")
    collect(CollectConfig(env="BlockPush1-v0", num_episodes=3, image_size=(32, 64),
                          segmentation=True, out=folder / "seg"))
    collect(CollectConfig(env="BlockPush1-v0", num_episodes=2, image_size=(32, 64),
                          out=folder / "plain"))
    torch.manual_seed(0)
    model = SlotAttentionAutoEncoder(SlotAttentionConfig.of(
        image_size=(16, 32), num_slots=3, channels=4, slot_dim=4, mlp_hidden=4,
        decoder_grid=(4, 8), decoder_channels=4, train_crop=(8, 8), inference="tiled"))
    save_checkpoint(folder / "crop", model, step=0)
    return folder


TINY = ("--representation", "slot-tokens", "--network.head-width", 8,
        "--network.token-width", 8, "--network.kind", "mse", "--train.steps", 3,
        "--train.batch-size", 4, "--train.device", "cpu")


def test_a_gt_labelled_pick_row_trains_and_says_it_read_gt(labelled, tmp_path):
    out = tmp_path / "pick"
    _run("train_policy", "--data", labelled / "seg", "--encoder", labelled / "crop", "--out",
         out, "--goal-pick-labels", "gt", "--train.goal-pick-weight", 1.0, "--train.log-every",
         1, *TINY, here=True)
    assert json.loads((out / "run.json").read_text())["dataset"]["goal_pick_labels"] == "gt"
    lines = [json.loads(line) for line in (out / "metrics.jsonl").read_text().splitlines()]
    assert all(np.isfinite(line["train/goal_pick"]) for line in lines if "train/mse" in line)


@pytest.mark.parametrize(("flags", "message"), [
    (("--train.goal-pick-weight", 1.0), "--train.goal-pick-weight > 0 and --goal-pick-labels "
                                        "go together, got 1.0 and none"),
    (("--goal-pick-labels", "gt"), "go together, got 0.0 and gt"),
    (("--goal-pick-labels", "gt", "--train.goal-pick-weight", 1.0, "--representation", "rgb"),
     "--goal-pick-labels labels slot tokens, got --representation rgb"),
])
def test_pick_labels_are_refused_where_they_cannot_apply(labelled, tmp_path, flags, message):
    done = _run("train_policy", "--data", labelled / "seg", "--encoder", labelled / "crop",
                "--out", tmp_path / "x", *TINY, *flags, check=False, here=True)
    assert done.returncode == 2 and message in done.stderr, done.stderr
    assert not (tmp_path / "x").exists()


def test_gt_labels_need_the_segmentation(labelled, tmp_path):
    done = _run("train_policy", "--data", labelled / "plain", "--encoder", labelled / "crop",
                "--out", tmp_path / "x", *TINY, "--goal-pick-labels", "gt",
                "--train.goal-pick-weight", 1.0, check=False, here=True)
    assert done.returncode == 2 and "has no GT segmentation" in done.stderr, done.stderr
    assert not (tmp_path / "x").exists()


def _label_shape(folder) -> tuple[int, int]:
    ds = open_demos(folder / "plain")
    features = frozen_features(encoding_record("slot-tokens", folder / "crop", ds, None), "cpu")
    return ds.num_steps, features.space.shape[0]


def test_a_file_labelled_pick_row_trains_and_records_the_file(labelled, tmp_path):
    steps, tokens = _label_shape(labelled)
    labels = np.zeros((steps, tokens), bool)
    labels[::2, 0] = True
    np.save(tmp_path / "labels.npy", labels)
    out = tmp_path / "pick"
    _run("train_policy", "--data", labelled / "plain", "--encoder", labelled / "crop", "--out",
         out, "--goal-pick-labels", "file", "--goal-pick-file", tmp_path / "labels.npy",
         "--train.goal-pick-weight", 1.0, *TINY, here=True)
    dataset = json.loads((out / "run.json").read_text())["dataset"]
    assert dataset["goal_pick_labels"] == "file" and len(dataset["goal_pick_sha256"]) == 64


@pytest.mark.parametrize(("labels", "message"), [
    (np.zeros((3, 2), bool), "must hold bool [4, 2] (steps, tokens of the training data), got "
                             "bool [3, 2]"),
    (np.zeros((4, 2), np.float32), "got float32 [4, 2]"),
])
def test_a_labels_file_of_another_shape_or_type_is_refused(tmp_path, labels, message):
    np.save(tmp_path / "x.npy", labels)
    with pytest.raises(ValueError, match=re.escape(message)):
        read_goal_labels(tmp_path / "x.npy", (4, 2))
    (tmp_path / "y.npy").write_text("not an array")
    with pytest.raises(ValueError, match="is not a .npy array"):
        read_goal_labels(tmp_path / "y.npy", (4, 2))


def test_a_labels_file_goes_with_the_file_source(labelled, tmp_path):
    for flags, message in ((("--goal-pick-labels", "file"), "go together, got None and file"),
                           (("--goal-pick-labels", "file", "--goal-pick-file", tmp_path / "no"),
                            "is not a file")):
        done = _run("train_policy", "--data", labelled / "plain", "--encoder",
                    labelled / "crop", "--out", tmp_path / "x", *TINY, *flags,
                    "--train.goal-pick-weight", 1.0, check=False, here=True)
        assert done.returncode == 2 and message in done.stderr, done.stderr
        assert not (tmp_path / "x").exists()
