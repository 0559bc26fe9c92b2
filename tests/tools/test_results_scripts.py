"""The analysis scripts kept under results/ run, at a tiny size, on a dataset and models made
here: an API they use that changes shows in the suite, not to a reader who reruns one."""

import json
from pathlib import Path

import pytest
import torch
from conftest import run_script_here, tool_body

from push_env.collect import CollectConfig, collect
from slot_repr import SlotAttentionConfig, save_checkpoint
from slot_repr.registry import build

RESULTS = Path(__file__).resolve().parents[2] / "results"
pytestmark = pytest.mark.slow


@pytest.fixture(scope="module")
def made(tmp_path_factory):
    """A 10-episode BlockPush4 dataset with segmentation (one test episode) and a
    crop-trained Slot Attention checkpoint (random weights) that reads in tiles."""
    root = tmp_path_factory.mktemp("results-scripts")
    collect(CollectConfig(env="BlockPush4-v0", num_episodes=10, image_size=(32, 64),
                          segmentation=True, out=root / "bp4"))
    torch.manual_seed(0)
    config = SlotAttentionConfig.of(image_size=(32, 64), num_slots=3, channels=4, slot_dim=8,
                                    mlp_hidden=8, decoder_grid=(4, 8), decoder_channels=4,
                                    train_crop=(16, 16), inference="tiled", tile_segments=16,
                                    posterior_sigma=0.2)
    checkpoint = save_checkpoint(root / "slot", build(config), step=1)
    return root, root / "bp4", checkpoint


def _run(name, *args):
    result = run_script_here(RESULTS / name, *args)
    assert result.returncode == 0, result.stderr[-2000:]
    return result.stdout


def test_the_slot_cpu_scripts_score_crops_transfer_and_draw_segments(made):
    root, data, checkpoint = made
    out = _run("slot-cpu/crop_binding.py", "--run", checkpoint, "--data", data, "--frames", 4)
    assert "FG-ARI over blocks, rod and effector (slots)" in out and "in view" in out
    out = _run("slot-cpu/crop_transfer.py", "--run", checkpoint, "--data", data)
    assert "whole-frame slots -> crops" in out and "mean frame -> whole frames" in out
    _run("slot-cpu/segments_grid.py", "--run", checkpoint, "--data", data, "--out",
         root / "grid.png", "--frames", 2)
    assert (root / "grid.png").stat().st_size > 0


def test_the_posterior_script_reads_a_sprite_runs_masks_both_ways(tmp_path):
    tool = tool_body("train_sprites")
    tool.main(tool.Args(
        out=tmp_path / "run", num_frames=16,
        sprites=tool.SpriteConfig(image_size=16, max_objects=3, min_size=4, max_size=6),
        model=tool.SlotAttentionConfig(channels=4, slot_dim=4, mlp_hidden=4, decoder_grid=(4, 4),
                                       decoder_channels=4),
        train=tool.TrainConfig(steps=2, batch_size=4, eval_every=2, eval_frames=8,
                               image_every=0, device="cpu")))
    out = _run("slot-sprites-cpu/posterior.py", "--run", tmp_path / "run", "--frames", 8,
               "--sigmas", 0, 0.2)
    assert "fixed regions" in out and "0.20" in out


def test_the_probe_noise_script_fits_the_probe_at_a_seed(made):
    _, data, checkpoint = made
    out = _run("reproduce-cpu/probe_noise.py", data, checkpoint, "--seeds", 0, "--threads", 1)
    assert json.loads(out.splitlines()[0])["seed"] == 0 and "threads 1: mean" in out


def test_save_partial_keeps_results_and_resume_states_small(tmp_path):
    run, dest = tmp_path / "run", tmp_path / "partial"
    encoder = run / "items" / "slot-bp4-x" / "run"
    (encoder / "step_00000002").mkdir(parents=True)
    for name in ("model.safetensors", "optimizer.safetensors", "config.json"):
        (encoder / "step_00000002" / name).write_text(name)
    (encoder / "latest.json").write_text(json.dumps({"checkpoint": "step_00000002"}))
    (encoder / "metrics.jsonl").write_text("{}\n")
    (encoder.parent / "item.json").write_text("{}")
    policy = run / "items" / "ibc-rgb-y"
    (policy / "checkpoint").mkdir(parents=True)
    (policy / "checkpoint" / "state.pt").write_text("resume")
    (run / "items" / "data-bp4").mkdir()
    _run("reproduce-cpu/save_partial.py", run, dest)
    kept = {str(p.relative_to(dest / "items")) for p in dest.rglob("*") if p.is_file()}
    assert kept == {"slot-bp4-x/item.json", "slot-bp4-x/run/metrics.jsonl",
                    "slot-bp4-x/run/latest.json", "slot-bp4-x/run/step_00000002/config.json",
                    "slot-bp4-x/run/step_00000002/model.safetensors",
                    "ibc-rgb-y/checkpoint/state.pt"}  # unfinished: its resume state stays


def test_save_partial_leaves_unfinished_runs_and_reports_out_when_told(tmp_path):
    run, dest = tmp_path / "run", tmp_path / "results" / "partial"
    for name, done in (("ibc-rgb-done", True), ("ibc-rgb-going", False)):
        (run / "items" / name / "checkpoint").mkdir(parents=True)
        (run / "items" / name / "checkpoint" / "state.pt").write_text("resume")
        (run / "items" / name / "metrics.jsonl").write_text("{}\n")
        if done:
            (run / "items" / name / "item.json").write_text("{}")
    for folder, weights in (("train", ("w1", "w1")), ("fine-tune", ("w2", "w3"))):
        for kept, text in zip(("best", "final"), weights, strict=True):  # final = best: once
            (run / "items" / "ibc-rgb-done" / folder / kept).mkdir(parents=True)
            (run / "items" / "ibc-rgb-done" / folder / kept / "policy.safetensors").write_text(
                text)
    (run / "preset.json").write_text("{}")  # a job under way: preset written, no report
    dest.parent.mkdir(parents=True)
    (dest.parent / "preset.json").write_text("the finished report's")
    out = _run("reproduce-cpu/save_partial.py", "--finished", run, dest)
    kept = {str(p.relative_to(dest / "items")) for p in dest.rglob("*") if p.is_file()}
    assert kept == {"ibc-rgb-done/item.json", "ibc-rgb-done/metrics.jsonl",
                    "ibc-rgb-done/train/best/policy.safetensors",
                    "ibc-rgb-done/fine-tune/best/policy.safetensors",
                    "ibc-rgb-done/fine-tune/final/policy.safetensors"}
    assert "ibc-rgb-going: in progress, left out" in out
    assert (dest.parent / "preset.json").read_text() == "the finished report's"
    # a report whose stages are all done goes beside DEST; one with a failed stage does not
    (run / "report.html").write_text("report")
    (run / "results.json").write_text(json.dumps({"stages": {"policy": {"status": "failed"}}}))
    _run("reproduce-cpu/save_partial.py", "--finished", run, dest)
    assert not (dest.parent / "report.html").exists()
    (run / "results.json").write_text(json.dumps({"stages": {"policy": {"status": "cached"}}}))
    _run("reproduce-cpu/save_partial.py", "--finished", run, dest)
    assert (dest.parent / "report.html").read_text() == "report"
    assert (dest.parent / "preset.json").read_text() == "{}"


def test_save_partial_keeps_no_second_copy_of_an_adopted_items_weights(tmp_path):
    run, dest = tmp_path / "run", tmp_path / "partial"
    item = run / "items" / "ibc-rgb-adopted"
    for folder in ("train", "fine-tune"):
        (item / folder / "best").mkdir(parents=True)
        (item / folder / "best" / "policy.safetensors").write_text("weights")
        (item / folder / "metrics.jsonl").write_text("{}\n")
    (item / "eval").mkdir()
    (item / "eval" / "results.json").write_text("{}")
    (item / "item.json").write_text(json.dumps({"adopted_from": {"runs": ["results/x"]}}))
    _run("reproduce-cpu/save_partial.py", "--finished", run, dest)
    kept = {str(p.relative_to(dest / "items")) for p in dest.rglob("*") if p.is_file()}
    assert kept == {"ibc-rgb-adopted/item.json", "ibc-rgb-adopted/eval/results.json",
                    "ibc-rgb-adopted/train/metrics.jsonl",
                    "ibc-rgb-adopted/fine-tune/metrics.jsonl"}
