"""The energy head's fast inference path computes the same scores as the plain one."""

import torch

from ibc_policy.networks import EnergyHead


def _plain(head: EnergyHead, embedding: torch.Tensor, actions: torch.Tensor) -> torch.Tensor:
    """The head written out: relu(block(embed_in(e) + action_in(a))) -> out."""
    h = head.embed_in(embedding)[:, None, :] + head.action_in(actions)
    for block in head.blocks:
        h = h + block.fc2(torch.relu(block.fc1(torch.relu(h))))
    return head.out(torch.relu(h)).squeeze(-1)


def test_chunked_scoring_equals_the_plain_head_with_and_without_gradients():
    torch.manual_seed(0)
    head = EnergyHead(12, 2, 32, 2)
    head.chunk_elements = 64 * 32  # 64 rows: 3 x 1000 candidates in chunks of 21
    embedding, actions = torch.randn(3, 12), torch.randn(3, 1000, 2)
    expected = _plain(head, embedding, actions)
    with torch.no_grad():
        torch.testing.assert_close(head(embedding, actions), expected)
    actions.requires_grad_(True)
    (grad,) = torch.autograd.grad(head(embedding, actions).sum(), actions)
    (want,) = torch.autograd.grad(_plain(head, embedding, actions).sum(), actions)
    torch.testing.assert_close(grad, want)


def test_bf16_autocast_scores_close_to_float32():
    torch.manual_seed(0)
    head = EnergyHead(12, 2, 32, 1)
    embedding, actions = torch.randn(2, 12), torch.randn(2, 600, 2)
    with torch.no_grad(), torch.autocast("cpu", dtype=torch.bfloat16):
        low = head(embedding, actions)
    assert low.dtype == torch.bfloat16 and low.shape == (2, 600)
    torch.testing.assert_close(low.float(), _plain(head, embedding, actions).detach(),
                               atol=0.05, rtol=0.05)
