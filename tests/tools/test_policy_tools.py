"""train_policy.py and eval_policy.py end to end on a tiny BlockPush1 dataset."""

import json
import subprocess
import sys

import numpy as np
import pytest
import torch
from conftest import TOOLS, run_tool_here

from ibc_policy import PolicyConfig
from ibc_policy.inputs import stack_inputs
from push_env.collect import CollectConfig, collect
from push_env.data import open_demos
from push_env.observations import SEGMENTATION_KEY, demo_observations
from slots4robots.inputs import policy_inputs


@pytest.fixture(scope="module")
def demos(tmp_path_factory):
    out = tmp_path_factory.mktemp("policy") / "bp1"
    collect(CollectConfig(env="BlockPush1-v0", num_episodes=4, image_size=(32, 64), out=out,
                          segmentation=True))
    return out


def _run(tool, *args, check=True, here=False):
    """A tool in a new process, as a user runs it (with its env worker processes), or
    ``here``, in this one (faster; for runs with one env)."""
    if here:
        done = run_tool_here(tool, *args)
    else:
        done = subprocess.run([sys.executable, str(TOOLS / f"{tool}.py"), *map(str, args)],
                              capture_output=True, text=True, timeout=600)
    if check:
        assert done.returncode == 0, done.stderr[-2000:]
    return done


def _eval(policy, out, *extra, episodes=6, workers=2):
    _run("eval_policy", "--policy", policy, "--env", "BlockPush1-v0", "--num-episodes",
         episodes, "--workers", workers, "--videos", 1, "--out", out, *extra,
         here=workers == 1)
    return json.loads((out / "results.json").read_text())


@pytest.fixture(scope="module")
def state_run(tmp_path_factory):
    """A small GT-state policy that learns BlockPush1: 100 demonstrations, 1500 steps
    (measured 8 of 10 held-out configurations, against 1 of 10 for random actions), trained
    in this process (one env for its evaluations); its frames are not read, so they are small."""
    demos = tmp_path_factory.mktemp("policy") / "bp1-100"
    collect(CollectConfig(env="BlockPush1-v0", num_episodes=100, image_size=(16, 32), out=demos))
    out = tmp_path_factory.mktemp("runs") / "state"
    _run("train_policy", "--data", demos, "--representation", "state", "--out", out,
         "--network.head-width", 128, "--train.steps", 1500, "--train.batch-size", 64,
         "--train.counter-examples", 64, "--train.eval-every", 750, "--eval-episodes", 3,
         "--eval-workers", 1, here=True)
    return out


@pytest.mark.slow
def test_the_oracle_scores_through_the_evaluation_path(tmp_path):
    result = _eval("oracle", tmp_path / "oracle")
    assert result["success_rate"] == 1.0 and result["num_episodes"] == 6
    assert [e["index"] for e in result["episodes"]] == list(range(6))
    assert all(e["seed"] >= 2 ** 32 for e in result["episodes"])
    assert (tmp_path / "oracle" / "videos" / "episode_000.mp4").stat().st_size > 0


@pytest.mark.slow
def test_a_tiny_state_policy_beats_a_random_one(state_run, tmp_path):
    trained = _eval(state_run, tmp_path / "trained", episodes=10)
    random = _eval("random", tmp_path / "random", episodes=10)
    # measured 8/10 against 1/10: each episode's draws are seeded by its own seed
    assert trained["success_rate"] >= 0.5 and random["success_rate"] <= 0.2
    metrics = [json.loads(s) for s in (state_run / "metrics.jsonl").read_text().splitlines()]
    assert [m["step"] for m in metrics if "eval/success_rate" in m] == [750, 1500]
    assert (state_run / "best" / "policy.json").is_file()


@pytest.mark.slow
def test_a_killed_evaluation_resumes_and_other_settings_are_refused(demos, tmp_path):
    out = tmp_path / "oracle"
    first = _eval("oracle", out, workers=1)
    lines = (out / "episodes.jsonl").read_text().splitlines()
    # as if killed after two episodes, the third one's line cut short
    (out / "episodes.jsonl").write_text("\n".join(lines[:2]) + "\n" + lines[2][:10])
    again = _eval("oracle", out, workers=1)
    assert again["episodes"] == first["episodes"]
    refused = _run("eval_policy", "--policy", "oracle", "--env", "BlockPush1-v0",
                   "--num-episodes", 6, "--seed", 5, "--out", out, check=False, here=True)
    assert refused.returncode == 2 and "other settings (seed)" in refused.stderr
    errors = [s for s in refused.stderr.splitlines() if "error" in s.lower()]
    assert len(errors) == 1 and errors[0].startswith("error: ")  # no traceback


@pytest.mark.slow
def test_training_refuses_an_existing_run_and_bad_episode_counts(demos, state_run, tmp_path):
    again = _run("train_policy", "--data", demos, "--representation", "state", "--out",
                 state_run, "--train.steps", 10, check=False, here=True)
    assert again.returncode == 2 and "already holds a training run" in again.stderr
    too_many = _run("train_policy", "--data", demos, "--out", tmp_path / "x",
                    "--num-episodes", 5, check=False, here=True)
    assert too_many.returncode == 2 and "--num-episodes must be in 1..4" in too_many.stderr
    assert not (tmp_path / "x").exists()


def test_rgb_gtseg_goal_channel_is_the_goal_blocks_gt_mask(demos):
    ds = open_demos(demos)
    config = PolicyConfig(**policy_inputs("rgb+gtseg", ds))
    keys = [k for k in config.keys if k != "target"]
    arrays = demo_observations(ds, [*keys, "target"])
    history = {k: torch.from_numpy(arrays[k][:3, None].repeat(2, axis=1))
               for k in (*keys, "target")}
    images = stack_inputs(history, config).images.reshape(3, 2, config.image_channels,
                                                          *config.image_size)
    block = ds.segmentation_ids[ds.block_names[0]]  # target 0, BlockPush1's only block
    truth = torch.from_numpy(arrays[SEGMENTATION_KEY][:3] == block).float()
    assert truth.sum() > 0
    torch.testing.assert_close(images[:, 0, -1], truth)


@pytest.mark.slow
def test_an_rgb_gtseg_policy_trains_and_evaluates(demos, tmp_path):
    out = tmp_path / "gtseg"
    _run("train_policy", "--data", demos, "--representation", "rgb+gtseg", "--out", out,
         "--network.head-width", 32, "--network.spatial-channels", 8, 8,
         "--network.spatial-strides", 2, 2, "--train.steps", 5, "--train.batch-size", 8,
         "--train.counter-examples", 8, here=True)
    config = json.loads((out / "final" / "policy.json").read_text())["config"]
    assert [i["key"] for i in config["images"]] == ["rgb", "segmentation"]
    result = _eval(out, tmp_path / "eval", "--sampler", "dfo", episodes=2, workers=1)
    assert result["num_episodes"] == 2


def test_the_shrinkage_gain_tool_measures_a_run_on_its_own_demonstrations(demos, tmp_path):
    """The tool rebuilds the run's data from run.json: its figure is ibc_policy's on them."""
    from ibc_policy import load_run_policy, shrinkage_gain
    from slots4robots.inputs import policy_data

    out = tmp_path / "mse"
    _run("train_policy", "--data", demos, "--representation", "state", "--out", out,
         "--network.kind", "mse", "--network.head-width", 16, "--network.history", 1,
         "--num-episodes", 3, "--train.steps", 20, "--train.batch-size", 16,
         "--train.eval-every", 0, "--eval-episodes", 0, here=True)
    done = _run("shrinkage_gain", "--policy", out, "--out", tmp_path / "gain.json", here=True)
    record = json.loads((tmp_path / "gain.json").read_text())
    policy = load_run_policy(out)
    data, _ = policy_data(open_demos(demos).select(first=3), policy.config)
    assert record["gain"] == pytest.approx(shrinkage_gain(policy, data)) and record["gain"] > 0
    assert record["episodes"] == 3 and f"{record['gain']:.4f}" in done.stdout
    refused = _run("shrinkage_gain", "--policy", tmp_path, check=False, here=True)
    assert refused.returncode == 2 and "is not a training run folder" in refused.stderr


class _Swing:
    """Steps 2 cm along x, then back, then along again: every step reverses the last."""

    def predict(self, obs, state=None, episode_start=None, deterministic=True):
        sign = 1.0 if state is None or bool(episode_start[0]) else -state
        return np.array([0.02 * sign, 0.0], np.float32), sign


def test_oracle_agreement_counts_reversals_and_lengths_against_the_oracle():
    import gymnasium as gym

    from slots4robots.jobs.oracle_agreement import episode_agreement

    env = gym.make("BlockPush1-v0", image_size=(16, 32))
    e = episode_agreement(_Swing(), env, seed=3)
    assert not e["success"] and e["length"] == env.spec.max_episode_steps
    assert e["reversals"] == 1.0  # each step undoes the one before
    assert 0.2 < e["against"] < 0.8  # half the swings point away from where the oracle goes
    assert e["target"] == 0
    env.close()


@pytest.mark.slow
def test_the_oracle_agreement_tool_rolls_out_the_evaluations_episodes(state_run, tmp_path):
    """Its episodes are eval_policy's (the same configurations, the sampler reseeded by each)."""
    _run("oracle_agreement", "--policy", state_run, "--num-episodes", 3, "--out",
         tmp_path / "agreement.json", here=True)
    record = json.loads((tmp_path / "agreement.json").read_text())
    scored = _eval(state_run, tmp_path / "eval", episodes=3, workers=1)
    assert [e["success"] for e in record["episodes"]] == \
        [e["success"] for e in scored["episodes"]]
    assert [e["length"] for e in record["episodes"]] == [e["length"] for e in scored["episodes"]]
    # measured: 3 successes, the median episode's cosine 0.94, against the oracle on 23%
    assert record["successes"]["episodes"] >= 2
    assert record["all"]["cosine_median"] > 0.5 and record["all"]["against"] < 0.4
    refused = _run("oracle_agreement", "--policy", state_run, "--num-episodes", 0,
                   check=False, here=True)
    assert refused.returncode == 2 and "--num-episodes >= 1" in refused.stderr
