"""An auxiliary loss on the goal heads' attention (TrainConfig.goal_pick_weight): the heads
learn to attend to the labelled tokens, which behaviour cloning alone need not teach them."""

from dataclasses import replace

import numpy as np
import pytest
import torch

from ibc_policy import PolicyConfig, PolicyData, SamplerConfig, TokenInput, TrainConfig, train
from ibc_policy.policy import GOAL_WHERE

S, F = 3, 7  # F: a one-hot kind, y, x, area, valid


def _kinds(n: int, seed: int) -> tuple[dict[str, np.ndarray], np.ndarray, np.ndarray]:
    """Three tokens a step, one of each kind, in no order; the goal is the target's kind.
    The actions are noise: nothing but the label says which token is the goal."""
    rng = np.random.default_rng(seed)
    tokens = np.zeros((n, S, F), np.float32)
    kind = np.stack([rng.permutation(S) for _ in range(n)])
    tokens[np.arange(n)[:, None], np.arange(S), kind] = 1.0
    tokens[..., 3:5] = rng.random((n, S, 2))
    tokens[..., 5:] = [0.05, 1.0]
    target = rng.integers(0, S, size=n)
    goal = kind == target[:, None]
    return ({"slot_tokens": tokens, "target": target}, rng.normal(0, 0.3, (n, 2)).astype(
        np.float32), goal)


def _config(**kw) -> PolicyConfig:
    return PolicyConfig(kind="mse", images=(), image_size=None, num_targets=S, history=1,
                        head_width=32, token_width=32, action_low=(-1, -1), action_high=(1, 1),
                        **{"goal_heads": 2, "tokens": TokenInput("slot_tokens", S, F), **kw})


@pytest.mark.parametrize("weight", [0.0, 1.0])
def test_the_pick_loss_puts_the_goal_heads_on_the_labelled_token(tmp_path, weight):
    obs, actions, goal = _kinds(600, seed=0)
    data = PolicyData(obs, actions, np.arange(600) // 6, goal_tokens=goal)
    torch.manual_seed(0)
    policy = train(_config(), TrainConfig(steps=300, batch_size=64, log_every=300, device="cpu",
                                          seed=0, goal_pick_weight=weight), data,
                   tmp_path / "run")
    test_obs, _, test_goal = _kinds(200, seed=1)
    policy.predict(test_obs)
    weights = policy.network.encoder.tokens.goal_weights.float().numpy()  # [200, heads, S]
    mass = (weights * test_goal[:, None]).sum(-1).mean()
    if weight:
        assert mass > 0.9, mass
    else:
        assert mass < 0.6, mass


def test_goal_labels_are_checked(tmp_path):
    obs, actions, goal = _kinds(60, seed=0)
    episode = np.arange(60) // 6
    with pytest.raises(ValueError, match=r"goal_tokens must be a bool \[60, S\] array, got "
                                         r"float64 \[60, 3\]"):
        PolicyData(obs, actions, episode, goal_tokens=goal.astype(float))
    assert PolicyData(obs, actions, episode, goal).first_episodes(2).goal_tokens.shape == (12, 3)
    with pytest.raises(ValueError, match="goal_pick_weight must be >= 0, got -1"):
        TrainConfig(goal_pick_weight=-1)
    pick = TrainConfig(steps=2, device="cpu", goal_pick_weight=1.0)
    with pytest.raises(ValueError, match="needs the data's goal_tokens"):
        train(_config(), pick, PolicyData(obs, actions, episode), tmp_path / "a")
    with pytest.raises(ValueError, match="goal_tokens label 2 tokens a step, the policy reads 3"):
        train(_config(), pick, PolicyData(obs, actions, episode, goal[:, :2]), tmp_path / "b")
    with pytest.raises(ValueError, match="supervises the goal heads of a token input"):
        state = PolicyConfig(kind="mse", images=(), image_size=None, state_key="state",
                             state_dim=2, num_targets=S)
        train(state, pick, PolicyData({**obs, "state": actions}, actions, episode, goal),
              tmp_path / "c")
    assert not any((tmp_path / name).exists() for name in "abc")


def test_a_goal_track_keeps_each_goal_head_near_what_it_attended_the_step_before(tmp_path):
    obs, actions, goal = _kinds(120, seed=0)
    policy = train(_config(), TrainConfig(steps=5, batch_size=16, device="cpu", seed=0),
                   PolicyData(obs, actions, np.arange(120) // 6), tmp_path / "run")
    one = {k: v[:4] for k, v in obs.items()}
    encoder = policy.network.encoder.tokens
    _, state = policy.predict(one)
    assert GOAL_WHERE not in state  # no track: each frame on its own
    untracked = encoder.goal_weights.float().numpy()
    policy.sampler = replace(policy.sampler, goal_track=1e-3)
    _, state = policy.predict(one)
    where = state[GOAL_WHERE]  # [4, heads, 2]: the weighted centroids (y, x) of this frame
    np.testing.assert_allclose(encoder.goal_weights.float().numpy(), untracked, atol=1e-6)
    np.testing.assert_allclose(where, np.einsum("bhs,bsc->bhc", untracked,
                                                one["slot_tokens"][..., 3:5]), atol=1e-5)
    _, again = policy.predict(one, state)  # now each head all but only on the nearest token
    weights = encoder.goal_weights.float().numpy()
    gap = ((one["slot_tokens"][:, None, :, 3:5] - where[:, :, None]) ** 2).sum(-1)
    np.testing.assert_array_equal(weights.argmax(-1), gap.argmin(-1))
    assert weights.max(-1).min() > 0.99
    policy.predict(one, again, episode_start=np.ones(4, bool))  # a new episode: no prior
    np.testing.assert_allclose(encoder.goal_weights.float().numpy(), untracked, atol=1e-6)
    with pytest.raises(ValueError, match="goal_track must be > 0"):
        SamplerConfig(goal_track=0.0)


def test_the_goal_track_of_egocentric_tokens_compares_places_on_the_board(tmp_path):
    obs, actions, _ = _kinds(120, seed=0)
    obs["effector_translation"] = np.zeros((120, 2), np.float32)
    identity = (1.0, 0.0, 0.0, 0.0, 1.0, 0.0, 0.0, 0.0, 1.0)  # board (x, y) = frame (y, x)
    config = _config(tokens=TokenInput("slot_tokens", S, F, identity, egocentric=True),
                     use_effector=True)
    policy = train(config, TrainConfig(steps=5, batch_size=16, device="cpu", seed=0),
                   PolicyData(obs, actions, np.arange(120) // 6), tmp_path / "run")
    policy.sampler = replace(policy.sampler, goal_track=1e-3)
    one = {k: v[:4] for k, v in obs.items()}
    _, state = policy.predict(one)
    board = one["slot_tokens"][..., 3:5]  # the tokens' board places (static scene)
    np.testing.assert_allclose(state[GOAL_WHERE], np.einsum(
        "bhs,bsc->bhc", policy.network.encoder.tokens.goal_weights.float().numpy(), board),
        atol=1e-5)
    moved = {**one, "effector_translation": one["effector_translation"] + 0.3}
    _, after = policy.predict(moved, state)  # the effector moved; the blocks did not
    gap = ((board[:, None] - state[GOAL_WHERE][:, :, None]) ** 2).sum(-1)
    weights = policy.network.encoder.tokens.goal_weights.float().numpy()
    np.testing.assert_array_equal(weights.argmax(-1), gap.argmin(-1))
    np.testing.assert_allclose(after[GOAL_WHERE], np.einsum("bhs,bsc->bhc", weights, board),
                               atol=1e-4)
