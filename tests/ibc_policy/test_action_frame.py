"""action_frame='effector': the head predicts the effector's step, acting adds the set-point's
lag back after the gain, so a gain lengthens the step and leaves the lag's correction alone."""

import numpy as np
import pytest
import torch
from policy_cases import state_config

from ibc_policy import PolicyConfig, PolicyData, TrainConfig, train
from ibc_policy.inputs import action_offset, stack_inputs
from ibc_policy.training import head_actions, shrinkage_gain

STEP = np.array([0.02, -0.01], np.float32)


def _lagging(n=400, seed=0) -> PolicyData:
    """The demonstrator steps STEP from the effector; its action, a move of the set-point,
    also undoes a random lag of the set-point behind the effector."""
    rng = np.random.default_rng(seed)
    effector = rng.uniform(-0.3, 0.3, (n, 2)).astype(np.float32)
    setpoint = effector + rng.uniform(-0.03, 0.03, (n, 2)).astype(np.float32)
    actions = STEP + effector - setpoint
    obs = {"state": rng.uniform(-1, 1, (n, 4)).astype(np.float32), "target": np.zeros(n, int),
           "effector_translation": effector, "effector_target_translation": setpoint}
    return PolicyData(obs, actions, np.arange(n) // 10)


def _config(**kwargs) -> PolicyConfig:
    return state_config(kind="mse", history=1, num_targets=1, use_effector=True,
                        use_setpoint=True, **kwargs)


def test_the_head_learns_the_step_and_the_gain_leaves_the_lag_alone(tmp_path):
    torch.manual_seed(0)
    data = _lagging()
    np.testing.assert_allclose(head_actions(data, _config(action_frame="effector")),
                               np.broadcast_to(STEP, (len(data), 2)), atol=1e-6)
    fast = TrainConfig(steps=300, lr=3e-3, batch_size=64, log_every=100, checkpoint_every=1000,
                       device="cpu")
    policy = train(_config(action_frame="effector"), fast, data, tmp_path / "effector")
    rows = np.arange(0, len(data), 7)
    x = stack_inputs(data.histories(rows, policy.config.keys, 1), policy.config)
    lag = data.observations["effector_translation"][rows] - \
        data.observations["effector_target_translation"][rows]
    np.testing.assert_allclose(action_offset(x, policy.config).numpy(), lag, atol=1e-6)
    with torch.no_grad():
        np.testing.assert_allclose(policy.act(x).numpy(), STEP + lag, atol=3e-3)
        policy.sampler = type(policy.sampler)(action_gain=2.0)
        np.testing.assert_allclose(policy.act(x).numpy(), 2 * STEP + lag, atol=6e-3)
    policy.sampler = type(policy.sampler)()
    assert shrinkage_gain(policy, data) == pytest.approx(1.0, abs=0.1)  # the steps' lengths


def test_the_effector_frame_needs_the_setpoint():
    with pytest.raises(ValueError, match="action_frame"):
        state_config(use_effector=True, action_frame="effector")
    with pytest.raises(ValueError, match="action_frame"):
        _config(action_frame="world")
