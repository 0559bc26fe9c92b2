"""What training does with a run folder that already holds something: refuse, resume from the
newest intact checkpoint, or start over (issue 10, item 2)."""

import json
import logging

import pytest
import torch

from slot_repr.checkpoint import CheckpointError, RunExistsError, load_model, scan_checkpoints
from slot_repr.slot_autoencoder import SlotAttentionConfig
from slot_repr.training import TrainConfig, train

SLOT = SlotAttentionConfig(image_size=(16, 32), num_slots=2, channels=8, slot_dim=8,
                           mlp_hidden=8, decoder_grid=(4, 8), decoder_channels=8)


def _train(out, frames, steps=4, **kwargs):
    config = TrainConfig(steps=steps, batch_size=4, warmup_steps=0, checkpoint_every=2,
                         eval_every=2, image_every=kwargs.pop("image_every", 0), eval_frames=8,
                         device="cpu")
    return train(SLOT, config, out, frames[:32], frames[32:40], **kwargs)


def _steps(run):
    return [json.loads(line)["step"] for line in (run / "metrics.jsonl").read_text().splitlines()]


def _snapshot(run):
    """Every file of a folder with its bytes."""
    return {p.relative_to(run): p.read_bytes() for p in sorted(run.rglob("*")) if p.is_file()}


def _corrupt(run, how):
    """Break the latest checkpoint (step 4) of a run in one of the ways a disk or a kill can."""
    ckpt = run / "step_00000004"
    if how == "weights":
        (ckpt / "model.safetensors").write_bytes((ckpt / "model.safetensors").read_bytes()[:80])
    elif how == "config":
        (ckpt / "config.json").write_text('{"format_ver')
    elif how == "optimizer":
        (ckpt / "optimizer.safetensors").unlink()
    elif how == "latest":
        (run / "latest.json").write_text("")


def test_training_into_an_existing_run_refuses_and_changes_nothing(tmp_path, square_frames):
    frames, _ = square_frames
    _train(tmp_path, frames)
    before = _snapshot(tmp_path)
    with pytest.raises(RunExistsError, match=r"step 4.*--resume.*--overwrite"):
        _train(tmp_path, frames, steps=6)
    assert _snapshot(tmp_path) == before


def test_overwrite_removes_the_old_runs_files_and_nothing_else(tmp_path, square_frames):
    frames, _ = square_frames
    _train(tmp_path, frames, steps=6, image_every=3)
    assert (tmp_path / "masks_00000006.png").exists()
    (tmp_path / "notes.txt").write_text("mine")
    (tmp_path / "plots").mkdir()
    (tmp_path / "plots" / "curve.png").write_bytes(b"png")
    _train(tmp_path, frames, steps=2, overwrite=True)
    assert _steps(tmp_path) == [2]  # not appended to the old run's metrics
    names = {p.name for p in tmp_path.iterdir()} - {"tensorboard"}  # when it is installed
    assert names == {"latest.json", "metrics.jsonl", "notes.txt", "plots", "step_00000002"}
    assert (tmp_path / "plots" / "curve.png").read_bytes() == b"png"


def test_resume_and_overwrite_exclude_each_other(tmp_path, square_frames):
    frames, _ = square_frames
    with pytest.raises(ValueError, match="either"):
        _train(tmp_path, frames, resume=True, overwrite=True)


@pytest.mark.parametrize("how", ["weights", "config", "optimizer", "latest"])
def test_resume_falls_back_to_the_newest_intact_checkpoint(tmp_path, square_frames, caplog,
                                                           how):
    frames, _ = square_frames
    straight = _train(tmp_path / "straight", frames, steps=6)
    run = tmp_path / "run"
    _train(run, frames)
    if how != "latest":
        _corrupt(run, how)
        with caplog.at_level(logging.WARNING):
            resumed = _train(run, frames, steps=6, resume=True)
        assert "step_00000002" in caplog.text and "step_00000004" in caplog.text
    else:  # latest.json lost: the newest intact checkpoint is step 4 itself
        _corrupt(run, how)
        resumed = _train(run, frames, steps=6, resume=True)
    for (k, a), (_, b) in zip(straight.state_dict().items(), resumed.state_dict().items(),
                              strict=True):
        torch.testing.assert_close(a, b, rtol=0, atol=0, msg=k)
    assert _steps(run) == [2, 4, 6]
    assert load_model(run)[1]["step"] == 6


def test_a_metrics_line_cut_short_by_a_kill_does_not_stop_a_resume(tmp_path, square_frames):
    """A kill while a metrics line is written leaves half a line; the resume drops it."""
    frames, _ = square_frames
    straight = _train(tmp_path / "straight", frames, steps=6)
    run = tmp_path / "run"
    _train(run, frames)
    with open(run / "metrics.jsonl", "a") as f:
        f.write('{"step": 5, "train/lo')
    resumed = _train(run, frames, steps=6, resume=True)
    assert _steps(run) == [2, 4, 6]  # every line whole again
    for a, b in zip(straight.state_dict().values(), resumed.state_dict().values(), strict=True):
        torch.testing.assert_close(a, b, rtol=0, atol=0)


def test_a_corrupt_checkpoint_never_costs_an_intact_one(tmp_path, square_frames):
    frames, _ = square_frames
    _train(tmp_path, frames)
    _corrupt(tmp_path, "weights")
    _train(tmp_path, frames, steps=3, resume=True)  # resumes step 2, checkpoints step 3
    assert [p.name for p in scan_checkpoints(tmp_path)[0]] == ["step_00000003", "step_00000002"]
    assert (tmp_path / "step_00000004").exists()  # left until the run reaches step 4 again
    _train(tmp_path, frames, steps=4, resume=True)  # latest.json: step 3, not the broken 4
    assert [p.name for p in scan_checkpoints(tmp_path)[0]] == ["step_00000004", "step_00000003"]
    assert _steps(tmp_path) == [2, 3, 4]


def test_resume_without_an_intact_checkpoint_refuses(tmp_path, square_frames):
    frames, _ = square_frames
    _train(tmp_path, frames)
    for ckpt in tmp_path.glob("step_*"):
        (ckpt / "config.json").write_text("")
    before = _snapshot(tmp_path)
    with pytest.raises(CheckpointError, match=r"no intact checkpoint.*--overwrite"):
        _train(tmp_path, frames, resume=True)
    assert _snapshot(tmp_path) == before


@pytest.mark.parametrize("exists", [False, True])
def test_resume_with_nothing_to_resume_starts_fresh_and_says_so(tmp_path, square_frames,
                                                                caplog, exists):
    frames, _ = square_frames
    run = tmp_path / "run"
    if exists:
        run.mkdir()
        (run / "notes.txt").write_text("not a run file")
    with caplog.at_level(logging.WARNING):
        _train(run, frames, steps=2, resume=True)
    assert "nothing to resume" in caplog.text
    assert load_model(run)[1]["step"] == 2


def test_a_file_is_not_a_run_folder(tmp_path, square_frames):
    frames, _ = square_frames
    (tmp_path / "run").write_text("")
    with pytest.raises(ValueError, match="not a folder"):
        _train(tmp_path / "run", frames)
