"""A run folder after crashes, kills and resumes: what a resume and a load find in it."""

import json
import os
from pathlib import Path

import pytest
import torch
from policy_cases import state_config, state_data

from ibc_policy import TrainConfig, load_policy, load_run_policy, run_weights, train
from ibc_policy.files import replace_folder, saved_folder, write_json

FAST = {"batch_size": 16, "counter_examples": 16, "log_every": 10, "checkpoint_every": 10,
        "device": "cpu"}


def _steps(out):
    return [json.loads(s)["step"] for s in (out / "metrics.jsonl").read_text().splitlines()]


def _same_weights(a, b):
    for (name, x), y in zip(a.state_dict().items(), b.state_dict().values(), strict=True):
        assert torch.equal(x, y), name


def _crash_between_the_renames_of(monkeypatch, folder_name: str) -> None:
    """os.rename dies (as a killed process would) right after it moved ``folder_name`` away,
    before the new folder is renamed in."""
    real, moved = os.rename, []

    def rename(src, dst):
        if moved:
            raise SystemExit("killed between the renames")
        real(src, dst)
        if Path(src).name == folder_name:
            moved.append(src)

    monkeypatch.setattr(os, "rename", rename)


def test_a_crash_between_the_renames_of_the_checkpoint_resumes_to_the_same_weights(
        tmp_path, monkeypatch):
    torch.set_num_threads(1)
    data = state_data(8, 5)
    whole = train(state_config(), TrainConfig(steps=30, **FAST), data, tmp_path / "whole")
    out = tmp_path / "split"
    with monkeypatch.context() as m:
        _crash_between_the_renames_of(m, "checkpoint")
        with pytest.raises(SystemExit):  # while replacing the step-10 checkpoint at step 20
            train(state_config(), TrainConfig(steps=30, **FAST), data, out)
    assert not (out / "checkpoint").exists()
    assert saved_folder(out / "checkpoint").name.endswith(".old")  # the step-10 one
    assert load_policy(out / "checkpoint") is not None  # a reader finds it too
    resumed = train(state_config(), TrainConfig(steps=30, **FAST), data, out, resume=True)
    _same_weights(whole, resumed)
    assert (out / "checkpoint" / "trainer.json").is_file()
    assert [p.name for p in out.iterdir() if p.name.startswith(".")] == []
    assert _steps(out) == [10, 20, 30]


def test_a_crash_while_a_policy_folder_is_replaced_keeps_the_old_one_loadable(
        tmp_path, monkeypatch):
    policy = train(state_config(), TrainConfig(steps=2, **FAST), state_data(4, 5),
                   tmp_path / "run")
    policy.save(tmp_path / "p")
    tmp = tmp_path / ".p.new"
    policy.save(tmp)
    with monkeypatch.context() as m:
        _crash_between_the_renames_of(m, "p")
        with pytest.raises(SystemExit):
            replace_folder(tmp, tmp_path / "p")
    _same_weights(policy, load_policy(tmp_path / "p"))
    replace_folder(tmp, tmp_path / "p")  # the next replace tidies the crash's copy away
    assert sorted(p.name for p in tmp_path.iterdir()) == ["p", "run"]


def test_a_resume_without_a_checkpoint_starts_the_metrics_over(tmp_path):
    data, out = state_data(8, 5), tmp_path / "r"
    train(state_config(), TrainConfig(steps=20, **FAST), data, out)
    # as if killed at step 20 before its first checkpoint (every 50)
    for name in ("checkpoint", "final"):
        for f in (out / name).iterdir():
            f.unlink()
        (out / name).rmdir()
    train(state_config(), TrainConfig(steps=20, **FAST), data, out, resume=True)
    assert _steps(out) == [10, 20]


def test_a_run_without_evaluations_has_no_best_and_a_resume_scores_its_last_weights(tmp_path):
    data, out = state_data(8, 5), tmp_path / "r"
    train(state_config(), TrainConfig(steps=10, **FAST), data, out)
    assert not (out / "best").exists()
    longer = train(state_config(), TrainConfig(steps=20, **FAST), data, out, resume=True)
    assert run_weights(out) == out / "final"
    _same_weights(longer, load_run_policy(out))


def test_a_stale_best_of_an_evaluated_first_part_is_dropped_by_a_resume_without(tmp_path):
    data, out = state_data(8, 5), tmp_path / "r"
    train(state_config(), TrainConfig(steps=10, eval_every=10, **FAST), data, out,
          evaluate=lambda policy: {"success_rate": 0.5})
    assert run_weights(out) == out / "best"
    longer = train(state_config(), TrainConfig(steps=20, eval_every=10, **FAST), data, out,
                   resume=True)  # no evaluate: steps 11-20 are never scored
    assert not (out / "best").exists()
    _same_weights(longer, load_run_policy(out))


def test_a_legacy_best_copy_of_an_unevaluated_run_is_not_preferred(tmp_path):
    data, out = state_data(8, 5), tmp_path / "r"
    first = train(state_config(), TrainConfig(steps=10, **FAST), data, out)
    first.save(out / "best")  # what older versions wrote when nothing was evaluated
    longer = train(state_config(), TrainConfig(steps=20, **FAST), data, tmp_path / "other")
    longer.save(out / "final")
    _same_weights(longer, load_run_policy(out))


@pytest.mark.parametrize("name", ["run.json", "checkpoint/trainer.json"])
def test_a_damaged_run_file_is_named(tmp_path, name):
    data, out = state_data(4, 5), tmp_path / "r"
    train(state_config(), TrainConfig(steps=10, **FAST), data, out)
    (out / name).write_text('{"step": 1,')
    with pytest.raises(ValueError, match=f"{out / name} is not valid JSON"):
        train(state_config(), TrainConfig(steps=20, **FAST), data, out, resume=True)


def test_a_json_write_that_fails_keeps_the_old_file_and_leaves_no_temporary(tmp_path,
                                                                           monkeypatch):
    path = tmp_path / "run.json"
    write_json(path, {"step": 1})
    with pytest.raises(TypeError):
        write_json(path, {"step": object()})  # not JSON: nothing touched
    real_replace = os.replace

    def killed(src, dst):  # the process dies after the temporary is written
        raise KeyboardInterrupt

    monkeypatch.setattr(os, "replace", killed)
    with pytest.raises(KeyboardInterrupt):
        write_json(path, {"step": 2})
    monkeypatch.setattr(os, "replace", real_replace)
    assert json.loads(path.read_text()) == {"step": 1}
    assert [p.name for p in tmp_path.iterdir()] == ["run.json"]
