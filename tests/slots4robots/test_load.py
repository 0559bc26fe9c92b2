"""slots4robots.load: a saved policy and its env, rebuilt from the policy folder alone, from
any working directory; env workers build envs without torch."""

import json
import shutil
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest
import torch

import slots4robots
from ibc_policy import PolicyConfig, make_policy
from push_env.observations import BLOCK_WIDTH, BLOCKS_OFFSET, STATE_KEY, state_dim
from slot_repr.checkpoint import save_checkpoint
from slot_repr.slot_autoencoder import SlotAttentionAutoEncoder, SlotAttentionConfig
from slots4robots.envs import ENV_FILE, env_record, read_env_record
from slots4robots.inputs import ENCODING_FILE, describe_policy, encoding_record, find_encoding


def _state_run(out):
    """A run folder holding an untrained BlockPush1 state policy in best/, described as
    train_policy describes it."""
    config = PolicyConfig(kind="mse", images=(), image_size=None, state_key=STATE_KEY,
                          state_dim=state_dim(1), goal_slice=(BLOCKS_OFFSET, BLOCK_WIDTH),
                          use_effector=True, use_setpoint=True, history=2, head_width=16,
                          state_width=16)
    make_policy(config).save(out / "best")
    describe_policy(out, env_record("BlockPush1-v0", (16, 32), "state"), None)
    return config


def test_load_rebuilds_the_env_the_policy_learned_from_in_any_directory(tmp_path, monkeypatch):
    config = _state_run(tmp_path / "run")
    assert json.loads((tmp_path / "run" / "best" / ENV_FILE).read_text()) == {
        "env_id": "BlockPush1-v0", "image_size": [16, 32], "representation": "state"}
    elsewhere = tmp_path / "elsewhere"
    elsewhere.mkdir()
    monkeypatch.chdir(elsewhere)
    for path in ("../run", "../run/best"):  # a run folder or its saved policy
        policy, env = slots4robots.load(path)
        obs, _ = env.reset(seed=3)
        assert set(config.keys) <= set(obs) and env.unwrapped.spec.id == "BlockPush1-v0"
        state = None
        for step in range(3):
            action, state = policy.predict(obs, state, episode_start=np.array([step == 0]))
            assert action.shape == (2,) and env.action_space.contains(action)
            obs, *_ = env.step(action)
        env.close()


def test_load_names_what_is_missing(tmp_path):
    config = PolicyConfig(kind="mse", images=(), image_size=None, state_key=STATE_KEY,
                          state_dim=state_dim(1), head_width=16, state_width=16)
    make_policy(config).save(tmp_path / "bare")
    with pytest.raises(ValueError, match="records no env .* pass env_id"):
        slots4robots.load(tmp_path / "bare")
    policy, env = slots4robots.load(tmp_path / "bare", env_id="BlockPush1-v0")
    assert STATE_KEY in env.reset(seed=0)[0]
    env.close()
    assert read_env_record(tmp_path / "nothing") is None


def test_an_old_run_names_its_env_in_run_json(tmp_path):
    (tmp_path / "run").mkdir()
    (tmp_path / "run" / "run.json").write_text(json.dumps(
        {"dataset": {"env_id": "BlockPush4-v0", "representation": "rgb"}}))
    assert read_env_record(tmp_path / "run")["env_id"] == "BlockPush4-v0"
    (tmp_path / "run" / "run.json").write_text("{cut")
    with pytest.raises(ValueError, match="run.json is not readable JSON"):
        read_env_record(tmp_path / "run")


@pytest.fixture
def repository(tmp_path, monkeypatch):
    """A repository with an encoder at enc/ and a policy folder under results/, described from
    the repository root (encoder paths relative to it, as the tools record them)."""
    repo = tmp_path / "repo"
    torch.manual_seed(0)
    model = SlotAttentionAutoEncoder(SlotAttentionConfig(
        image_size=(16, 32), num_slots=2, channels=4, slot_dim=4, mlp_hidden=4,
        decoder_grid=(4, 8), decoder_channels=4))
    save_checkpoint(repo / "enc", model, step=0)
    (repo / "results" / "run" / "best").mkdir(parents=True)

    class Frames:  # what encoding_record reads of a dataset
        image_size = (16, 32)

    monkeypatch.chdir(repo)
    encoding = encoding_record("slot", Path("enc"), Frames(), (8, 16))
    describe_policy(repo / "results" / "run", env_record("BlockPush1-v0", (16, 32), "slot"),
                    encoding)
    return repo


def test_an_encoder_is_found_from_any_directory_and_after_the_repository_moves(
        repository, tmp_path, monkeypatch):
    saved = json.loads((repository / "results/run/best" / ENCODING_FILE).read_text())
    assert saved["encoder"] == "enc" and saved["encoder_from_policy"] == "../../../enc"
    monkeypatch.chdir(tmp_path)
    found = find_encoding(str(repository / "results" / "run"))
    assert Path(found["encoder"]).resolve() == (repository / "enc")
    moved = shutil.move(repository, tmp_path / "moved")
    found = find_encoding(f"{moved}/results/run/best")
    assert Path(found["encoder"]).resolve() == (tmp_path / "moved" / "enc")
    shutil.rmtree(tmp_path / "moved" / "enc")
    assert find_encoding(f"{moved}/results/run")["encoder"] == "enc"  # missing: as recorded


@pytest.mark.slow
def test_an_env_worker_builds_its_env_without_torch():
    code = ("import pickle, sys\n"
            "from slots4robots.envs import env_factory\n"
            "make = pickle.loads(pickle.dumps(env_factory('BlockPush1-v0', (16, 32), "
            "('rgb', 'state', 'target'))))\n"
            "obs, _ = make().reset(seed=0)\n"
            "assert 'state' in obs, sorted(obs)\n"
            "assert 'torch' not in sys.modules, 'torch was imported'\n")
    done = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True,
                          timeout=300)
    assert done.returncode == 0, done.stderr[-2000:]


WORKERS_SCRIPT = """
import sys, time
import torch  # a tool's main imports torch; its env workers need not
from slots4robots.inputs import Evaluator

def loaded(pid):
    with open(f"/proc/{pid}/maps") as maps:
        return "libtorch" in maps.read()

if __name__ == "__main__":
    start = time.perf_counter()
    with Evaluator("BlockPush1-v0", (16, 32), ("rgb", "target"), False, 2) as evaluator:
        evaluator.envs.reset(seed=0)
        print(f"started in {time.perf_counter() - start:.1f} s")
        assert [loaded(p.pid) for p in evaluator.envs.processes] == [False, False]
"""


@pytest.mark.slow
def test_evaluation_workers_do_not_run_the_tools_main_again(tmp_path):
    script = tmp_path / "tool.py"
    script.write_text(WORKERS_SCRIPT)
    done = subprocess.run([sys.executable, str(script)], capture_output=True, text=True,
                          timeout=300)
    assert done.returncode == 0, done.stderr[-2000:]
