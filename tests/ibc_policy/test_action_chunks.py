"""Action chunks (PolicyConfig.action_horizon): the head predicts the next H demonstrated
actions, steps past an episode's end are out of the loss, and acting averages the chunks
that cover a step (SamplerConfig.replan_every, ensemble_decay)."""

import numpy as np
import pytest
import torch
from policy_cases import state_config

from ibc_policy import MSEPolicy, PolicyData, SamplerConfig, TrainConfig, train
from ibc_policy.augment import mirror_board
from ibc_policy.inputs import Inputs, stack_inputs

STEPS = 5  # per episode
PLAN = np.array([[0.02, 0.0], [0.0, 0.02], [-0.02, 0.0], [0.0, -0.02], [0.01, 0.01]],
                np.float32)
"""The demonstrator's action at each step of an episode, whatever the state."""


def _episodes(episodes=40, seed=0) -> PolicyData:
    """The state says which step of its episode a row is (one-hot) plus noise: a chunk
    policy can read the rest of the plan from it, a one-step one only its step."""
    rng = np.random.default_rng(seed)
    n = episodes * STEPS
    phase = np.tile(np.arange(STEPS), episodes)
    state = np.concatenate([np.eye(STEPS)[phase], rng.normal(0, 0.1, (n, 1))], 1)
    return PolicyData({"state": state.astype(np.float32), "target": np.zeros(n, int)},
                      PLAN[phase], np.repeat(np.arange(episodes), STEPS))


def _config(**kwargs):
    kwargs = {"kind": "mse", "action_horizon": 3, **kwargs}
    return state_config(history=1, num_targets=1, state_dim=STEPS + 1, **kwargs)


def test_future_rows_stop_at_the_episode_end():
    data = PolicyData({"target": np.zeros(7, int)}, np.zeros((7, 2)),
                      np.array([0, 0, 0, 1, 1, 1, 1]))
    index, valid = data.future_index(np.array([0, 1, 2, 3, 5]), 3)
    np.testing.assert_array_equal(index, [[0, 1, 2], [1, 2, 2], [2, 2, 2], [3, 4, 5],
                                          [5, 6, 6]])
    np.testing.assert_array_equal(valid, [[1, 1, 1], [1, 1, 0], [1, 0, 0], [1, 1, 1],
                                          [1, 1, 0]])


def test_the_head_learns_the_plan_ahead(tmp_path):
    torch.manual_seed(0)
    data = _episodes()
    fast = TrainConfig(steps=400, lr=3e-3, batch_size=64, log_every=50, checkpoint_every=1000,
                       device="cpu")
    policy = train(_config(), fast, data, tmp_path / "run")
    assert policy.network.head.out.out_features == 3 * 2
    x = stack_inputs(data.histories(np.arange(STEPS), policy.config.keys, 1), policy.config)
    with torch.no_grad():
        chunk = policy.act_chunk(x).numpy()  # [5, 3, 2]
        first = policy.act(x).numpy()
    assert chunk.shape == (STEPS, 3, 2)
    for t in range(STEPS):
        ahead = min(3, STEPS - t)  # past the episode's end nothing was learnt
        np.testing.assert_allclose(chunk[t, :ahead], PLAN[t:t + ahead], atol=4e-3)
    np.testing.assert_array_equal(first, chunk[:, 0])


class _Counting(MSEPolicy):
    """Call i plans the chunk [100 i + k for k < H] on every env (both action dims)."""

    calls = 0

    def act_chunk(self, x: Inputs, previous=None) -> torch.Tensor:
        h = self.config.action_horizon
        plan = 100.0 * self.calls + torch.arange(h, dtype=torch.float32)
        self.calls += 1
        return plan[None, :, None].expand(len(x.target), h, 2)


def _actions(replan, decay=0.0, restart_at=None, calls=5):
    policy = _Counting(_config(), SamplerConfig(replan_every=replan, ensemble_decay=decay))
    obs = {"state": np.zeros((1, STEPS + 1), np.float32), "target": np.zeros(1, int)}
    state, out = None, []
    for i in range(calls):
        action, state = policy.predict(obs, state, episode_start=np.array([i == restart_at]))
        out.append(float(action[0, 0]))
    return out


def test_every_step_averages_the_chunks_that_cover_it():
    # step 2 is covered by call 0's slot 2, call 1's slot 1 and call 2's slot 0
    assert _actions(replan=1) == pytest.approx([0, 50.5, (2 + 101 + 200) / 3,
                                                (102 + 201 + 300) / 3, (202 + 301 + 400) / 3])


def test_older_plans_weigh_more_with_a_decay():
    w = np.exp(np.arange(3))  # slot k of a plan weighs exp(k)
    step2 = (2 * w[2] + 101 * w[1] + 200 * w[0]) / w.sum()
    assert _actions(replan=1, decay=1.0)[2] == pytest.approx(step2, rel=1e-5)


def test_a_chunk_runs_open_loop_until_the_next_plan():
    # every call runs the network; only a due env's plan is kept
    assert _actions(replan=3) == pytest.approx([0, 1, 2, 300, 301])
    assert _actions(replan=2) == pytest.approx([0, 1, (2 + 200) / 2, 201, (202 + 400) / 2])


def test_an_episode_start_drops_the_plans():
    assert _actions(replan=3, restart_at=1) == pytest.approx([0, 100, 101, 102, 400])
    assert _actions(replan=1, restart_at=2)[2:] == pytest.approx([200, 250.5, (202 + 301 + 400)
                                                                  / 3])


def test_a_replan_longer_than_the_chunk_is_refused():
    with pytest.raises(ValueError, match="replan_every=4"):
        _actions(replan=4)
    with pytest.raises(ValueError, match="replan_every"):
        SamplerConfig(replan_every=0)
    with pytest.raises(ValueError, match="ensemble_decay"):
        SamplerConfig(ensemble_decay=-1.0)


@pytest.mark.parametrize("kwargs", [{"kind": "ibc"}, {"kind": "mdn"}, {"action_horizon": 0},
                                    {"action_horizon": 65},
                                    {"use_effector": True, "use_setpoint": True,
                                     "action_frame": "effector"}])
def test_chunks_need_the_mse_head_in_the_setpoint_frame(kwargs):
    with pytest.raises(ValueError, match="action_horizon"):
        _config(**kwargs)


def test_mirroring_flips_every_action_of_a_chunk():
    tokens = torch.zeros(2, 1, 1, 4)
    x = Inputs(None, None, torch.zeros(2, 4), torch.zeros(2, dtype=torch.long), tokens)
    chunk = torch.arange(12, dtype=torch.float32).view(2, 3, 2)
    _, flipped = mirror_board(x, chunk, torch.tensor([True, False]))
    np.testing.assert_array_equal(flipped[0, :, 1], -chunk[0, :, 1])
    np.testing.assert_array_equal(flipped[0, :, 0], chunk[0, :, 0])
    np.testing.assert_array_equal(flipped[1], chunk[1])
