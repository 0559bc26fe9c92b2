"""train_policy.py and eval_policy.py in-process: bad input, held folders, crafted policy files
and moved folders give one `error:` line and exit 2 before any work, or resume as they
should."""

import json
import runpy
import shutil
import sys

import numpy as np
import pytest
import torch
from conftest import TOOLS

from ibc_policy import PolicyConfig, PolicyData, SamplerConfig, TrainConfig, make_policy, train
from ibc_policy.policy import policy_digest
from push_env.collect import CollectConfig, collect
from push_env.observations import STATE_KEY, state_dim
from slots4robots.run_lock import run_lock


@pytest.fixture(scope="module")
def demos(tmp_path_factory):
    out = tmp_path_factory.mktemp("tool-errors") / "bp1"
    collect(CollectConfig(env="BlockPush1-v0", num_episodes=2, image_size=(32, 64), out=out))
    return out


def _tool(name, *args, monkeypatch, capsys):
    """``tools/NAME.py ARGS`` as from the command line, in this process: (status, stderr)."""
    monkeypatch.setattr(sys, "argv", [name, *map(str, args)])
    with pytest.raises(SystemExit) as done:
        runpy.run_path(str(TOOLS / f"{name}.py"), run_name="__main__")
    return done.value.code, capsys.readouterr().err


def _error(stderr):
    """The one `error:` line (and nothing that looks like a traceback)."""
    assert "Traceback" not in stderr
    errors = [s for s in stderr.splitlines() if "error" in s.lower()]
    assert len(errors) == 1 and errors[0].startswith("error: "), stderr
    return errors[0]


@pytest.mark.parametrize("flags, match", [
    (["--eval-episodes", -1], "need --eval-episodes >= 0 and --eval-workers >= 1, got -1"),
    (["--eval-workers", 0], "--eval-workers >= 1, got 0 and 0"),
    (["--eval-episodes", 2], "--eval-episodes 2 and --train.eval-every 0 go together"),
    (["--train.eval-every", 5], "--eval-episodes 0 and --train.eval-every 5 go together"),
    (["--representation", "slot", "--feature-size", 100000, 100000],
     "--feature-size sides must be in 1..2048, got 100000 100000"),
    (["--network.head-width", 1000000], "more than the limit.*head_width=1000000"),
    (["--network.history", 1000], "history must be at most 64, got 1000"),
    (["--resume", "--overwrite"], "choose --resume or --overwrite"),
])
def test_train_policy_refuses_bad_values_before_any_work(demos, tmp_path, monkeypatch, capsys,
                                                        flags, match):
    out = tmp_path / "run"
    status, err = _tool("train_policy", "--data", demos, "--representation", "state",
                        "--out", out, *flags, monkeypatch=monkeypatch, capsys=capsys)
    assert status == 2
    assert __import__("re").search(match, _error(err)), err
    assert not out.exists()


def test_train_policy_names_its_flags_for_an_existing_run(demos, tmp_path, monkeypatch, capsys):
    out = tmp_path / "run"
    out.mkdir()
    (out / "run.json").write_text("{}")
    status, err = _tool("train_policy", "--data", demos, "--out", out,
                        monkeypatch=monkeypatch, capsys=capsys)
    assert status == 2
    assert _error(err) == (f"error: {out} already holds a training run; pass --resume "
                           f"(continue it) or --overwrite (start over)")


def test_train_policy_and_eval_policy_refuse_a_folder_in_use(demos, tmp_path, monkeypatch,
                                                            capsys):
    out = tmp_path / "run"
    with run_lock(out, "another_tool"):
        status, err = _tool("train_policy", "--data", demos, "--representation", "state",
                            "--out", out, "--train.steps", 1, monkeypatch=monkeypatch,
                            capsys=capsys)
        assert status == 2 and "in use by another_tool (pid" in _error(err)
        status, err = _tool("eval_policy", "--policy", "oracle", "--env", "BlockPush1-v0",
                            "--num-episodes", 1, "--workers", 1, "--out", out,
                            monkeypatch=monkeypatch, capsys=capsys)
        assert status == 2 and "in use by another_tool (pid" in _error(err)
    assert sorted(p.name for p in out.iterdir()) == [".lock"]  # nothing written


def test_an_interrupted_training_says_to_resume_with_the_flag(demos, tmp_path, monkeypatch,
                                                            capsys):
    from slots4robots.jobs import train_policy

    def interrupted(path):
        raise KeyboardInterrupt

    monkeypatch.setattr(train_policy, "open_demos", interrupted)  # where the job reads it
    status, err = _tool("train_policy", "--data", demos, "--out", tmp_path / "run",
                        monkeypatch=monkeypatch, capsys=capsys)
    assert status == 130
    assert _error(err) == "error: interrupted (rerun with --resume to continue)"


def _bp1_state_config(**kwargs):
    return PolicyConfig(images=(), image_size=None, state_key=STATE_KEY,
                        state_dim=state_dim(1), num_targets=1, head_width=16, state_width=16,
                        **kwargs)


def _saved_policy(folder):
    make_policy(_bp1_state_config(), SamplerConfig(samples=8, iterations=1)).save(folder)
    return folder


def _edit_config(folder, edit):
    meta = json.loads((folder / "policy.json").read_text())
    (folder / "policy.json").write_text(json.dumps(edit(meta)))


@pytest.mark.parametrize("damage, match", [
    (lambda p: (p / "policy.json").write_text("[]"), "policy.json holds a JSON list"),
    (lambda p: _edit_config(p, lambda m: {**m, "config": {**m["config"],
                                                          "head_width": 10 ** 6}}),
     "more than the limit of 1.07e\\+09: head_width=1000000"),
    (lambda p: _edit_config(p, lambda m: {**m, "config": {**m["config"], "head_width": 32}}),
     "policy.safetensors does not match the networks .*policy.json describes: shape of "
     "network.head.embed_in.weight \\[16, 17\\] \\(needs \\[32, 17\\]\\)"),
    (lambda p: (p / "run.json").write_text('{"dataset": '), "run.json is not valid JSON"),
])
def test_eval_policy_refuses_a_crafted_policy_in_one_line(tmp_path, monkeypatch, capsys,
                                                         damage, match):
    policy = _saved_policy(tmp_path / "p")
    damage(policy)
    status, err = _tool("eval_policy", "--policy", policy, "--env", "BlockPush1-v0",
                        "--num-episodes", 1, "--workers", 1, "--out", tmp_path / "eval",
                        monkeypatch=monkeypatch, capsys=capsys)
    assert status == 2
    assert __import__("re").search(match, _error(err)), err
    assert not (tmp_path / "eval").exists()


def test_eval_policy_acts_in_the_policys_own_env_or_asks_for_one(tmp_path, monkeypatch, capsys):
    policy = _saved_policy(tmp_path / "p")
    status, err = _tool("eval_policy", "--policy", policy, "--num-episodes", 1, "--workers", 1,
                        "--out", tmp_path / "eval", monkeypatch=monkeypatch, capsys=capsys)
    assert status == 2 and "records no env (no env.json, no run.json beside it): pass --env" \
        in _error(err)
    (policy / "env.json").write_text(json.dumps(
        {"env_id": "BlockPush1-v0", "image_size": [16, 32], "representation": "state"}))
    monkeypatch.setattr(sys, "argv", ["eval_policy", "--policy", str(policy), "--num-episodes",
                                      "1", "--workers", "1", "--videos", "0", "--out",
                                      str(tmp_path / "eval")])
    runpy.run_path(str(TOOLS / "eval_policy.py"), run_name="__main__")  # no --env: its own
    assert json.loads((tmp_path / "eval" / "results.json").read_text())["settings"]["env"] \
        == "BlockPush1-v0"


def _eval(tool, policy, out, **kwargs):
    return tool.main(tool.Args(policy=str(policy), env="BlockPush1-v0", num_episodes=1,
                               workers=1, out=out, videos=0, device="cpu", **kwargs))


def test_a_moved_evaluation_resumes_and_names_the_weights_it_scored(tmp_path, load_tool):
    """A run trained without evaluations, then resumed for as many steps again: its
    evaluation scores the last weights, says so, and resumes wherever the folders go."""
    torch.set_num_threads(1)
    eval_policy = load_tool("eval_policy")
    n, rng = 40, np.random.default_rng(0)
    data = PolicyData({STATE_KEY: rng.normal(size=(n, state_dim(1))).astype(np.float32),
                       "target": np.zeros(n, int)},
                      rng.uniform(-0.1, 0.1, (n, 2)).astype(np.float32), np.arange(n) // 10)
    fast = {"batch_size": 8, "counter_examples": 8, "log_every": 5, "checkpoint_every": 5,
            "device": "cpu"}
    run = tmp_path / "runs" / "r"
    sampler = SamplerConfig(samples=8, iterations=1)
    train(_bp1_state_config(), TrainConfig(steps=5, **fast), data, run, sampler=sampler)
    train(_bp1_state_config(), TrainConfig(steps=10, **fast), data, run, sampler=sampler,
          resume=True)
    first = _eval(eval_policy, run, tmp_path / "eval")
    assert first["settings"]["weights"] == str(run / "final")
    assert first["settings"]["policy_sha256"] == policy_digest(run / "final")
    shutil.move(tmp_path / "runs", tmp_path / "moved")
    shutil.move(tmp_path / "eval", tmp_path / "eval2")
    episodes = (tmp_path / "eval2" / "episodes.jsonl").read_text()
    again = _eval(eval_policy, f"{tmp_path / 'moved' / 'r'}/", tmp_path / "eval2")
    assert again["episodes"] == first["episodes"]
    assert (tmp_path / "eval2" / "episodes.jsonl").read_text() == episodes  # nothing rerun
    with pytest.raises(ValueError, match="other settings \\(seed\\)"):
        _eval(eval_policy, tmp_path / "moved" / "r", tmp_path / "eval2", seed=3)
    # more episodes extend the evaluation (its first episode kept); fewer are refused
    more = eval_policy.main(eval_policy.Args(
        policy=str(tmp_path / "moved" / "r"), env="BlockPush1-v0", num_episodes=2, workers=1,
        out=tmp_path / "eval2", videos=0, device="cpu"))
    assert more["num_episodes"] == 2 and more["episodes"][0] == first["episodes"][0]
    lines = (tmp_path / "eval2" / "episodes.jsonl").read_text().splitlines()
    assert len(lines) == 2 and lines[0] == episodes.strip()
    with pytest.raises(ValueError, match="other settings \\(num_episodes\\)"):
        _eval(eval_policy, tmp_path / "moved" / "r", tmp_path / "eval2")


def test_overwrite_keeps_the_old_evaluation_until_a_new_episode_is_in(tmp_path, load_tool,
                                                                     monkeypatch):
    """The rule of every results folder here (eval_localization's too): other settings are
    refused without --overwrite; with it, the old results stay until the first new one is
    saved, so a run that dies before that leaves them as they were."""
    eval_policy = load_tool("eval_policy")
    out = tmp_path / "eval"
    _eval(eval_policy, "oracle", out, seed=0)
    before = {name: (out / name).read_text()
              for name in ("settings.json", "episodes.jsonl", "results.json")}

    class Dies:
        def __init__(self, *args, **kwargs):
            pass

        def __enter__(self):
            raise RuntimeError("killed before its first episode")

        def __exit__(self, *exc):
            return False

    with monkeypatch.context() as m:
        m.setattr(eval_policy, "Evaluator", Dies)
        with pytest.raises(RuntimeError, match="killed"):
            _eval(eval_policy, "oracle", out, seed=3, overwrite=True)
    assert {name: (out / name).read_text() for name in before} == before
    assert _eval(eval_policy, "oracle", out, seed=0)["num_episodes"] == 1  # still resumable
    replaced = _eval(eval_policy, "oracle", out, seed=3, overwrite=True)
    assert replaced["settings"]["seed"] == 3
    records = (out / "episodes.jsonl").read_text().splitlines()
    assert len(records) == 1 and json.loads(records[0])["seed"] != json.loads(
        before["episodes.jsonl"].splitlines()[0])["seed"]


@pytest.mark.slow
def test_ctrl_c_of_an_evaluation_with_workers_is_one_line_without_worker_tracebacks(tmp_path):
    import os
    import signal
    import subprocess
    import time

    out = tmp_path / "eval"
    # a new session: the SIGINT goes to the tool and its workers, as a terminal's Ctrl-C does
    # (with SIGINT's default action: a suite started in the background ignores it, and
    # children inherit that)
    proc = subprocess.Popen([sys.executable, str(TOOLS / "eval_policy.py"), "--policy",
                             "oracle",
                             "--env", "BlockPush1-v0", "--num-episodes", "40", "--workers",
                             "2", "--videos", "0", "--out", str(out)], stdout=subprocess.PIPE,
                            stderr=subprocess.PIPE, text=True, start_new_session=True,
                            preexec_fn=lambda: signal.signal(signal.SIGINT, signal.SIG_DFL))
    deadline = time.monotonic() + 300
    while not (out / "episodes.jsonl").is_file() or not (out / "episodes.jsonl").read_text():
        assert proc.poll() is None and time.monotonic() < deadline, proc.communicate()
        time.sleep(0.2)
    os.killpg(proc.pid, signal.SIGINT)
    _, err = proc.communicate(timeout=120)
    assert proc.returncode == 130, err
    assert _error(err) == "error: interrupted (rerun the same command to resume where it can)"


@pytest.mark.slow
def test_an_evaluator_closed_by_an_error_mid_reply_stops_its_workers_at_once():
    """Ctrl-C during a reset can land after one worker's reply was read and before the
    other's: waiting for the whole reply again then never ends (the hang CI saw)."""
    import signal

    from slots4robots.inputs import Evaluator

    def hung(*_):
        raise TimeoutError("closing the evaluator hung")

    previous = signal.signal(signal.SIGALRM, hung)
    try:
        with pytest.raises(KeyboardInterrupt), Evaluator("BlockPush1-v0", (32, 64), (),
                                                        True, 2) as evaluator:
            envs = evaluator.envs
            envs.reset_async(seed=[0, 1])
            envs.parent_pipes[0].recv()  # one reply read, as an interrupted reset_wait leaves it
            signal.alarm(30)
            raise KeyboardInterrupt
        assert not any(p.is_alive() for p in envs.processes)
    finally:
        signal.alarm(0)
        signal.signal(signal.SIGALRM, previous)


@pytest.mark.parametrize("name", ["results.json", "run.json"])
def test_policy_table_names_a_damaged_file(tmp_path, monkeypatch, capsys, name):
    run, evaluation = tmp_path / "run", tmp_path / "eval"
    run.mkdir()
    evaluation.mkdir()
    (run / "run.json").write_text(json.dumps({"dataset": {"representation": "rgb",
                                                          "episodes": 10},
                                              "train": {"seed": 0}}))
    (evaluation / "results.json").write_text(json.dumps({
        "num_episodes": 1, "successes": 0, "success_rate": 0.0,
        "settings": {"policy": str(run), "env": "BlockPush8-v0"}}))
    damaged = (evaluation if name == "results.json" else run) / name
    damaged.write_text(damaged.read_text()[:-5])
    status, err = _tool("policy_table", evaluation, monkeypatch=monkeypatch, capsys=capsys)
    assert status == 2 and _error(err).startswith(f"error: {damaged} is not valid JSON")


def test_an_ensemble_evaluation_names_its_members_and_refuses_others(tmp_path, load_tool):
    eval_policy = load_tool("eval_policy")
    first, second = (_saved_policy(tmp_path / name) for name in ("a", "b"))
    torch.manual_seed(1)
    make_policy(_bp1_state_config(), SamplerConfig(samples=8, iterations=1)).save(second)
    result = _eval(eval_policy, first, tmp_path / "eval", ensemble=(str(second),))
    assert result["settings"]["ensemble_sha256"] == [policy_digest(second)]
    assert result["num_episodes"] == 1
    with pytest.raises(ValueError, match="other settings \\(ensemble_sha256\\)"):
        _eval(eval_policy, first, tmp_path / "eval")
    with pytest.raises(ValueError, match="averages learned policies, not oracle"):
        _eval(eval_policy, first, tmp_path / "eval-oracle", ensemble=("oracle",))


def test_chunk_settings_act_on_a_chunk_policy_only(tmp_path, load_tool):
    eval_policy = load_tool("eval_policy")
    plain = _saved_policy(tmp_path / "plain")
    with pytest.raises(ValueError, match="--replan-every and --ensemble-decay set how a chunk"):
        _eval(eval_policy, plain, tmp_path / "e1", replan_every=2)
    chunks = tmp_path / "chunks"
    make_policy(_bp1_state_config(kind="mse", action_horizon=4)).save(chunks)
    with pytest.raises(ValueError, match="--replan-every 5 is longer than .* chunk of 4"):
        _eval(eval_policy, chunks, tmp_path / "e2", replan_every=5)
    result = _eval(eval_policy, chunks, tmp_path / "e3", replan_every=4, ensemble_decay=0.1)
    assert result["settings"]["replan_every"] == 4 and result["num_episodes"] == 1
    with pytest.raises(ValueError, match="other settings \\(replan_every\\)"):
        _eval(eval_policy, chunks, tmp_path / "e3", replan_every=2, ensemble_decay=0.1)
    assert not (tmp_path / "e1").exists() and not (tmp_path / "e2").exists()
