"""PolicyEnsemble: the mean action of its members, each with its own history."""

import numpy as np
import pytest
import torch
from policy_cases import STATE_DIM, state_config

from ibc_policy import PolicyEnsemble, make_policy


def _mse_policy(seed, **kwargs):
    torch.manual_seed(seed)
    return make_policy(state_config(kind="mse", **kwargs))


def _observations(steps, batch=3, seed=0):
    rng = np.random.default_rng(seed)
    return [{"state": rng.uniform(-1, 1, (batch, STATE_DIM)).astype(np.float32),
             "target": rng.integers(0, 2, batch)} for _ in range(steps)]


def test_the_ensemble_acts_with_the_mean_of_its_members_over_their_own_histories():
    members = [_mse_policy(0), _mse_policy(1, history=1)]
    ensemble = PolicyEnsemble(members)
    states, ensemble_state = [None, None], None
    start = np.array([False, True, False])
    for step, obs in enumerate(_observations(4)):
        restart = start if step == 2 else None
        actions = []
        for i, member in enumerate(members):
            action, states[i] = member.predict(obs, states[i], restart)
            actions.append(action)
        action, ensemble_state = ensemble.predict(obs, ensemble_state, restart)
        assert action.shape == (3, 2) and action.dtype == np.float32
        np.testing.assert_allclose(action, np.mean(actions, axis=0), atol=1e-6)
        assert not np.allclose(actions[0], actions[1])  # two seeds: a mean that means something


def test_a_gain_scales_every_members_action_before_its_own_clip():
    members = [_mse_policy(0), _mse_policy(1)]
    obs = _observations(1)[0]
    plain = [m.predict(obs)[0] for m in members]
    ensemble = PolicyEnsemble(members)
    ensemble.set_action_gain(1.5)
    scaled, _ = ensemble.predict(obs)
    high = members[0].config.action_high[0]
    expected = np.mean([np.clip(1.5 * a, -high, high) for a in plain], axis=0)
    np.testing.assert_allclose(scaled, expected, atol=1e-6)
    assert not np.allclose(scaled, np.mean(plain, axis=0))


def test_members_must_read_the_same_observations_and_give_one_action_size():
    with pytest.raises(ValueError, match="at least one policy"):
        PolicyEnsemble([])
    with pytest.raises(ValueError, match="same observation keys"):
        PolicyEnsemble([_mse_policy(0), _mse_policy(1, state_key="other")])
    with pytest.raises(ValueError, match="same observation keys"):
        PolicyEnsemble([_mse_policy(0), _mse_policy(1, action_dim=3, action_low=(-1,) * 3,
                                                    action_high=(1,) * 3)])
