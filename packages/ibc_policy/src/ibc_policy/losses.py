"""The training objectives: InfoNCE for the implicit policy, IBC's gradient penalty."""

from __future__ import annotations

from collections.abc import Callable

import torch
import torch.nn.functional as F

ScoreFn = Callable[[torch.Tensor], torch.Tensor]
"""``score(actions [B, N, A]) -> logits [B, N]`` for a fixed batch of observations; higher
is better (the energy is the negative logit)."""


def info_nce(positive: torch.Tensor, negatives: torch.Tensor) -> torch.Tensor:
    """Mean InfoNCE loss at temperature 1: ``-log softmax([positive, negatives])[0]``.

    Args:
        positive: ``[B]`` logits of the demonstrated actions.
        negatives: ``[B, M]`` logits of the counter-examples.
    """
    logits = torch.cat([positive[:, None], negatives], dim=1)
    return F.cross_entropy(logits, torch.zeros(len(logits), dtype=torch.long,
                                               device=logits.device))


def gradient_penalty(score: ScoreFn, actions: torch.Tensor, margin: float = 1.0) -> torch.Tensor:
    """IBC's penalty ``mean(max(0, ||dE/da||_inf - margin)^2)`` at ``actions [B, N, A]``.

    Keeps the energy landscape smooth enough for Langevin sampling; differentiable in the
    network's weights.
    """
    actions = actions.detach().requires_grad_(True)
    (grad,) = torch.autograd.grad(score(actions).sum(), actions, create_graph=True)
    return (grad.abs().amax(dim=-1) - margin).clamp_min(0).pow(2).mean()
