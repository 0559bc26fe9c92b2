"""Object tokens with the goal as the query: the attention picks the queried token, padding
counts for nothing, the set's order does not matter, and a tiny policy learns to go where
the queried object is."""

import json

import numpy as np
import pytest
import torch

from ibc_policy import PolicyConfig, PolicyData, TokenInput, TrainConfig, load_policy, train
from ibc_policy.inputs import Normalizer, stack_inputs
from ibc_policy.tokens import TokenEncoder

KINDS, S, F = 3, 6, 9  # F: 5 features (the first the kind), y, x, area, valid


def _tokens(n: int, real: int, seed: int = 0) -> tuple[np.ndarray, np.ndarray]:
    """``n`` frames of ``real`` tokens (then padding) and each real token's kind."""
    rng = np.random.default_rng(seed)
    tokens = np.zeros((n, S, F), np.float32)
    kinds = rng.integers(0, KINDS, size=(n, S))
    tokens[:, :real, :5] = rng.normal(size=(n, real, 5))
    tokens[:, :real, 0] = kinds[:, :real]
    tokens[:, :real, 5:7] = rng.uniform(size=(n, real, 2))
    tokens[:, :real, 7] = rng.uniform(0.01, 0.1, size=(n, real))
    tokens[:, :real, 8] = 1
    return tokens, kinds


def _kind_encoder() -> TokenEncoder:
    """Heads whose keys read a one-hot of the kind (features 0-2) and whose queries are the
    target's one-hot: each attends to the tokens of the queried kind."""
    encoder = TokenEncoder(F, width=KINDS, heads=2, num_targets=KINDS, key_dim=KINDS)
    with torch.no_grad():
        first, second = encoder.embed[0], encoder.embed[2]
        first.weight.zero_(), first.bias.zero_()
        first.weight[:KINDS, :KINDS] = torch.eye(KINDS)
        second.weight.copy_(torch.eye(KINDS)), second.bias.zero_()
        encoder.key.weight.copy_(torch.eye(KINDS).repeat(2, 1)), encoder.key.bias.zero_()
        encoder.query.weight.copy_(40.0 * torch.eye(KINDS).repeat(1, 2))
    return encoder


def _one_hot_kinds(tokens: np.ndarray, kinds: np.ndarray) -> torch.Tensor:
    x = torch.from_numpy(tokens.copy())
    x[..., :KINDS] = torch.nn.functional.one_hot(torch.from_numpy(kinds), KINDS).float()
    x[..., :-1] *= x[..., -1:]  # padding stays zero
    return x[:, None]  # one frame: [B, 1, S, F]


@pytest.mark.parametrize("target", [0, 1, 2])
def test_the_goal_query_picks_the_token_of_the_queried_kind(target):
    tokens, kinds = _tokens(1, real=3)
    kinds[0, :3] = [2, 0, 1]  # one token of each kind, in another order than the kinds'
    weights, _, valid = _kind_encoder().attention(_one_hot_kinds(tokens, kinds),
                                                  torch.tensor([target]))
    picked = int(np.flatnonzero(kinds[0, :3] == target)[0])
    assert weights.shape == (1, 1, 2, S) and valid[0, 0].tolist() == [1, 1, 1, 0, 0, 0]
    assert torch.all(weights[0, 0, :, picked] > 0.99)
    out = _kind_encoder()(_one_hot_kinds(tokens, kinds), torch.tensor([target]))
    where = out[0, :4].view(2, 2)  # each head's expected (y, x): the picked token's
    assert torch.allclose(where, torch.from_numpy(tokens[0, picked, 5:7]).expand(2, 2),
                          atol=1e-3)


def test_padding_counts_for_nothing_and_the_order_does_not_matter():
    torch.manual_seed(0)
    encoder = TokenEncoder(F, width=16, heads=2, num_targets=KINDS)
    tokens, _ = _tokens(4, real=3)
    x = torch.from_numpy(tokens)[:, None]
    target = torch.tensor([0, 1, 2, 0])
    out = encoder(x, target)
    assert out.shape == (4, encoder.frame_dim) and torch.isfinite(out).all()
    noisy = x.clone()
    noisy[..., 3:, :-1] = 5.0  # padding rows (valid 0) with any values
    torch.testing.assert_close(encoder(noisy, target), out)
    shuffled = x[:, :, torch.tensor([4, 2, 0, 5, 1, 3])]
    torch.testing.assert_close(encoder(shuffled, target), out, atol=1e-5, rtol=1e-5)
    empty = torch.zeros_like(x)  # a frame with no token at all: finite
    assert torch.isfinite(encoder(empty, target)).all()


def test_gradients_reach_the_goal_query():
    torch.manual_seed(0)
    encoder = TokenEncoder(F, width=16, heads=2, num_targets=KINDS)
    tokens, _ = _tokens(4, real=4)
    encoder(torch.from_numpy(tokens)[:, None], torch.tensor([0, 1, 2, 1])).sum().backward()
    assert encoder.query.weight.grad.abs().sum() > 0


def test_normalisation_reads_the_real_tokens_and_keeps_padding_zero():
    tokens, _ = _tokens(50, real=2)
    config = PolicyConfig(images=(), image_size=None, tokens=TokenInput("slot_tokens", S, F),
                          num_targets=KINDS, history=1)
    x = stack_inputs({"slot_tokens": torch.from_numpy(tokens)[:, None],
                      "target": torch.zeros(50, 1, dtype=torch.long)}, config)
    normalizer = Normalizer(config).fit(x, torch.zeros(50, 2), 0.05)
    real = tokens[:, :2].reshape(-1, F)
    np.testing.assert_allclose(normalizer.token_mean.numpy(), real[:, :-1].mean(0), atol=1e-5)
    normalised = normalizer.inputs(x).tokens
    assert torch.all(normalised[:, :, 2:] == 0)
    torch.testing.assert_close(normalised[..., -1], x.tokens[..., -1])
    with pytest.raises(ValueError, match=r"'slot_tokens' must be \[B, T, 6, 9\]"):
        stack_inputs({"slot_tokens": torch.zeros(2, 1, 5, F), "target": torch.zeros(2, 1)},
                     config)


def test_board_positions_go_through_the_homography_and_are_egocentric_on_request():
    tokens, _ = _tokens(4, real=2)
    # a homography that scales x by 2, swaps (y, x) to (x, y) and shifts y by 1
    h = (0.0, 2.0, 0.0, 1.0, 0.0, 1.0, 0.0, 0.0, 1.0)
    effector = np.random.default_rng(1).normal(size=(4, 1, 2)).astype(np.float32)
    history = {"slot_tokens": torch.from_numpy(tokens)[:, None],
               "effector_translation": torch.from_numpy(effector),
               "target": torch.zeros(4, 1, dtype=torch.long)}
    for egocentric in (False, True):
        spec = TokenInput("slot_tokens", S, F, h, egocentric)
        config = PolicyConfig(images=(), image_size=None, tokens=spec, num_targets=KINDS,
                              history=1, use_effector=True)
        out = stack_inputs(history, config).tokens[:, 0].numpy()
        want = np.stack([2 * tokens[:, :2, 6], tokens[:, :2, 5] + 1], axis=-1)
        if egocentric:
            want = want - effector[:, :, :]
        np.testing.assert_allclose(out[:, :2, 5:7], want, atol=1e-6)
        assert np.all(out[:, 2:] == 0)  # padding keeps no position
        np.testing.assert_array_equal(out[..., :5], tokens[..., :5])
    with pytest.raises(ValueError, match="egocentric tokens need use_effector"):
        PolicyConfig(images=(), image_size=None, num_targets=KINDS, tokens=spec)
    with pytest.raises(ValueError, match="need board_from_image"):
        TokenInput("slot_tokens", S, F, egocentric=True)
    with pytest.raises(ValueError, match="invertible"):
        TokenInput("slot_tokens", S, F, (0.0,) * 9)


def _task(n: int, seed: int) -> tuple[dict[str, np.ndarray], np.ndarray]:
    """Frames of one token of each kind (in a random order) and padding; the action is the
    queried kind's position."""
    tokens, _ = _tokens(n, real=KINDS, seed=seed)
    rng = np.random.default_rng(seed + 1)
    kinds = np.stack([rng.permutation(KINDS) for _ in range(n)])
    tokens[:, :KINDS, 0] = kinds
    target = rng.integers(0, KINDS, size=n)
    picked = (kinds == target[:, None]).argmax(1)
    actions = tokens[np.arange(n), picked, 5:7] - 0.5
    return {"slot_tokens": tokens, "target": target}, actions


def test_a_tiny_token_policy_learns_to_go_where_the_queried_object_is(tmp_path):
    """The policy has to find the queried kind among the tokens to know where to go."""
    obs, actions = _task(800, seed=1)
    data = PolicyData(obs, actions, np.arange(800) // 8)
    config = PolicyConfig(kind="mse", images=(), image_size=None, num_targets=KINDS,
                          tokens=TokenInput("slot_tokens", S, F), history=1, head_width=64,
                          token_width=32, action_low=(-1, -1), action_high=(1, 1))
    policy = train(config, TrainConfig(steps=500, batch_size=64, log_every=500, device="cpu"),
                   data, tmp_path / "run")
    test_obs, truth = _task(200, seed=5)
    predicted, _ = policy.predict(test_obs)
    error = np.mean((predicted - truth) ** 2)
    baseline = np.mean((truth - actions.mean(0)) ** 2)  # the mean action
    assert error < 0.05 * baseline, (error, baseline)
    again = load_policy(tmp_path / "run" / "final")  # saved and loaded with its tokens
    np.testing.assert_allclose(again.predict(test_obs)[0], predicted, atol=1e-6)


def test_an_auxiliary_explicit_head_trains_beside_the_energy_head(tmp_path):
    obs, actions = _task(200, seed=1)
    data = PolicyData(obs, actions, np.arange(200) // 8)
    config = PolicyConfig(kind="ibc", images=(), image_size=None, num_targets=KINDS,
                          tokens=TokenInput("slot_tokens", S, F), history=1, head_width=32,
                          token_width=16, action_low=(-1, -1), action_high=(1, 1),
                          aux_mse_weight=0.5)
    policy = train(config, TrainConfig(steps=40, batch_size=16, counter_examples=8,
                                       log_every=20, device="cpu"), data, tmp_path / "run")
    lines = [json.loads(s) for s in (tmp_path / "run" / "metrics.jsonl").read_text().splitlines()]
    aux = [m["train/aux_mse"] for m in lines if "train/aux_mse" in m]
    assert len(aux) == 2 and all(np.isfinite(aux))
    again = load_policy(tmp_path / "run" / "final")
    assert again.network.aux_head is not None
    policy.seed(0), again.seed(0)
    np.testing.assert_allclose(again.predict(obs)[0], policy.predict(obs)[0], atol=1e-6)
    with pytest.raises(ValueError, match="only for kinds ibc and mdn"):
        PolicyConfig(kind="mse", aux_mse_weight=1.0)


def test_a_free_head_asks_the_same_whatever_the_target_and_learns():
    torch.manual_seed(0)
    encoder = TokenEncoder(F, width=8, heads=2, num_targets=KINDS, free_heads=1)
    tokens, kinds = _tokens(4, real=4)
    x = _one_hot_kinds(tokens, kinds)
    weights = [encoder.attention(x, torch.full((4,), t))[0] for t in range(KINDS)]
    assert weights[0].shape == (4, 1, 3, S) and encoder.frame_dim == 3 * (2 + 32) + 8
    for other in weights[1:]:
        torch.testing.assert_close(other[:, :, 2], weights[0][:, :, 2])  # the free head
        assert not torch.allclose(other[:, :, :2], weights[0][:, :, :2])  # the goal heads
    encoder(x, torch.zeros(4)).sum().backward()
    assert encoder.free_query.grad.abs().sum() > 0
    with pytest.raises(ValueError, match="free_heads must be 0 without tokens"):
        PolicyConfig(free_heads=1)
