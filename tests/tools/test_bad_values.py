"""A bad value to a tool ends in exit 2 and one `error:` line naming it, before any work or
file is made (issue 28, item 11)."""

import json
import re

import pytest
from conftest import run_tool_here

from push_env.collect import CollectConfig, collect
from slot_repr import SlotAttentionAutoEncoder, SlotAttentionConfig, save_checkpoint


@pytest.fixture(scope="module")
def inputs(tmp_path_factory):
    root = tmp_path_factory.mktemp("values")
    collect(CollectConfig(env="BlockPush1-v0", num_episodes=2, image_size=(16, 32),
                          segmentation=True, out=root / "data"))
    save_checkpoint(root / "slot", SlotAttentionAutoEncoder(SlotAttentionConfig(
        image_size=(8, 8), num_slots=2, channels=4, slot_dim=4, mlp_hidden=4,
        decoder_grid=(2, 2), decoder_channels=4)), step=1)
    for name, latest in (("listed", []), ("numbered", {"checkpoint": 5}),
                         ("outside", {"checkpoint": "../slot/step_00000001"})):
        save_checkpoint(root / name, SlotAttentionAutoEncoder(SlotAttentionConfig(
            image_size=(8, 8), num_slots=2, channels=4, slot_dim=4, mlp_hidden=4,
            decoder_grid=(2, 2), decoder_channels=4)), step=1)
        (root / name / "latest.json").write_text(json.dumps(latest))
    return root


CASES = {
    "export_video --fps -5": ("export_video", ["--data", "{root}/data", "--fps", "-5",
                                               "--out", "v.gif"], "--fps must be >= 1, got -5"),
    "export_video --fps 0": ("export_video", ["--data", "{root}/data", "--fps", "0",
                                              "--out", "v.gif"], "--fps must be >= 1, got 0"),
    "export_video --episode-ids 99": (
        "export_video", ["--data", "{root}/data", "--episode-ids", "1", "99", "--out", "v.gif"],
        r"--episode-ids \[99\] out of range: .* holds 2 episodes"),
    "render_scene --seed -1": ("render_scene", ["--seed", "-1", "--out", "s.png"],
                               "--seed must be >= 0, got -1"),
    "render_scene --out r": ("render_scene", ["--out", "r"],
                             "--out must end in .png or .jpg, got r"),
    "eval_localization --ae <a slot run>": (
        "eval_localization", ["--data", "{root}/data", "--ae", "{root}/slot", "--out", "loc"],
        "--ae .*/slot holds a slot model: --ae takes ae runs"),
    "slot_binding --frames 0": ("slot_binding", ["--data", "{root}/data", "--run",
                                                 "{root}/slot", "--frames", "0"],
                                "--frames must be >= 1, got 0"),
    **{f"latest.json {name}": (
        "eval_localization", ["--data", "{root}/data", "--slot", f"{{root}}/{name}",
                              "--out", "loc"], f"{name}/latest.json is corrupt")
       for name in ("listed", "numbered", "outside")},
    "demo --noise-std nan": ("demo", ["--noise-std", "nan", "--out", "d.gif"],
                             "--noise-std must be finite and >= 0, got nan"),
}


@pytest.mark.parametrize("case", list(CASES))
def test_a_bad_value_is_one_error_line_before_any_file(inputs, tmp_path, monkeypatch, case):
    name, args, expected = CASES[case]
    monkeypatch.chdir(tmp_path)
    before = sorted(inputs.rglob("*"))
    done = run_tool_here(name, *(a.format(root=inputs) for a in args))
    assert done.returncode == 2
    err = done.stderr
    assert err.startswith("error: ") and err.count("\n") == 1, err
    assert re.search(expected, err), err
    assert list(tmp_path.iterdir()) == [] and sorted(inputs.rglob("*")) == before
