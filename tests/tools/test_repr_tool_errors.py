"""Bad input to the representation tools ends in exit 2 and one `error:` line, no traceback
(issue 10, item 5), and nothing is written where it was refused."""

import json
import re

import pytest
from conftest import run_tool_here

from slot_repr import SlotAttentionAutoEncoder, SlotAttentionConfig, save_checkpoint


@pytest.fixture(scope="module")
def folders(tmp_path_factory):
    root = tmp_path_factory.mktemp("errors")
    save_checkpoint(root / "run", SlotAttentionAutoEncoder(SlotAttentionConfig(
        image_size=(8, 8), num_slots=2, channels=4, slot_dim=4, mlp_hidden=4,
        decoder_grid=(2, 2), decoder_channels=4)), step=3)
    (root / "study" / "bp1").mkdir(parents=True)
    (root / "study" / "bp1" / "gt-seg.json").write_text(json.dumps(
        {"blocks": 1, "representation": "gt-seg", "settings": {"frame_stride": 99},
         "source": {}, "encoder": None, "pck": {}}))
    return root


CASES = {
    "train_repr: missing data": (
        "train_repr", ["slot", "--data", "{root}/nowhere", "--out", "{root}/new"], "not a dataset"),
    "train_repr: existing run": (
        "train_repr", ["slot", "--data", "{root}/nowhere", "--out", "{root}/run"],
        "already holds a run .*--resume.*--overwrite"),
    "eval_localization: no data": ("eval_localization", ["--data"], "at least one dataset"),
    "eval_localization: other settings": (
        "eval_localization", ["--data", "{root}/nowhere", "--out", "{root}/study"],
        "other settings .*frame_stride"),
    "slot_binding: missing data": (
        "slot_binding", ["--data", "{root}/nowhere", "--run", "{root}/run"], "not a dataset"),
    "plot_metrics: not a run": ("plot_metrics", ["--run", "{root}/nowhere"], "metrics.jsonl"),
}


@pytest.mark.parametrize("case", list(CASES))
def test_bad_input_gives_one_error_line(folders, case, monkeypatch):
    tool, args, expected = CASES[case]
    before = sorted(folders.rglob("*"))
    monkeypatch.chdir(folders)
    done = run_tool_here(tool, *(a.format(root=folders) for a in args))
    assert done.returncode == 2, done.stderr
    lines = done.stderr.strip().splitlines()
    assert len(lines) == 1 and lines[0].startswith("error: "), done.stderr
    assert re.search(expected, lines[0]), lines[0]
    assert sorted(folders.rglob("*")) == before  # refused: nothing written or removed
