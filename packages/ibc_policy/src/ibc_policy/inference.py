"""Inference of an implicit policy: derivative-free optimisation and Langevin MCMC.

Both take a :data:`~ibc_policy.losses.ScoreFn` over normalised actions, the box to search
(``low``/``high`` ``[A]``) and an explicit ``torch.Generator`` (or one per batch row); they
never touch global RNG state, so a seeded generator makes an action reproducible.
"""

from __future__ import annotations

from collections.abc import Callable, Sequence

import torch

from ibc_policy.config import SamplerConfig
from ibc_policy.losses import ScoreFn

Generators = torch.Generator | Sequence[torch.Generator]
"""One generator for the whole batch, or one per row: each row's draws then come from its own
generator alone (an evaluation episode's actions depend on its seed, not on the envs beside
it in the batch)."""


def _draw(fn: Callable[..., torch.Tensor], shape: tuple[int, ...], generator: Generators,
          device: torch.device) -> torch.Tensor:
    """``fn(shape)`` (torch.rand, torch.randn) from ``generator``, or row by row from each
    row's generator, on ``device``."""
    if isinstance(generator, torch.Generator):
        return fn(shape, generator=generator, device=generator.device).to(device)
    if len(generator) != shape[0]:
        raise ValueError(f"{len(generator)} generators for a batch of {shape[0]} rows")
    return torch.stack([fn(shape[1:], generator=g, device=g.device).to(device)
                        for g in generator])


def _multinomial(probs: torch.Tensor, n: int, generator: Generators) -> torch.Tensor:
    """``n`` indices per row of ``probs [B, M]``, drawn with replacement."""
    if isinstance(generator, torch.Generator):
        return torch.multinomial(probs.to(generator.device), n, replacement=True,
                                 generator=generator).to(probs.device)
    return torch.stack([torch.multinomial(p.to(g.device), n, replacement=True, generator=g)
                        .to(probs.device) for p, g in zip(probs, generator, strict=True)])


def uniform(batch: int, n: int, low: torch.Tensor, high: torch.Tensor,
            generator: Generators) -> torch.Tensor:
    """``[batch, n, A]`` uniform samples in the box, on ``low``'s device."""
    return low + _draw(torch.rand, (batch, n, len(low)), generator, low.device) * (high - low)


def _normal(like: torch.Tensor, generator: Generators) -> torch.Tensor:
    return _draw(torch.randn, tuple(like.shape), generator, like.device)


@torch.no_grad()
def dfo(score: ScoreFn, batch: int, low: torch.Tensor, high: torch.Tensor,
        config: SamplerConfig, generator: Generators) -> torch.Tensor:
    """IBC's derivative-free optimiser: the best of ``config.samples`` candidates, ``[B, A]``.

    ``config.iterations`` rounds each score the candidates; between rounds they are resampled
    by softmax of their logits and perturbed with Gaussian noise that shrinks each round. The
    answer is the argmax of the last round's scores over the candidates those scores belong to
    (IBC's public code takes the argmax of probabilities misaligned with the resampled set),
    so an action costs ``iterations x samples`` scored candidates.
    """
    samples = uniform(batch, config.samples, low, high, generator)
    noise = config.noise
    rows = torch.arange(batch, device=low.device)[:, None]
    for i in range(config.iterations):
        logits = score(samples).float()
        if i == config.iterations - 1:
            break
        probs = torch.softmax(logits, dim=-1)
        idx = _multinomial(probs, config.samples, generator)
        samples = samples[rows, idx]
        samples = torch.clamp(samples + noise * _normal(samples, generator), low, high)
        noise *= config.noise_shrink
    return samples[rows[:, 0], logits.argmax(dim=-1)]


def langevin_step_sizes(config: SamplerConfig) -> list[float]:
    """IBC's polynomial schedule from ``langevin_step_start`` to ``langevin_step_end``."""
    n, p = config.langevin_steps, config.langevin_power
    a, b = config.langevin_step_start, config.langevin_step_end
    return [(a - b) * (1 - i / n) ** p + b for i in range(n)]


def langevin(score: ScoreFn, actions: torch.Tensor, low: torch.Tensor, high: torch.Tensor,
             config: SamplerConfig, generator: Generators) -> torch.Tensor:
    """Langevin MCMC on ``actions [B, N, A]``: ascend the logit with noise, stay in the box.

    ``a <- clip(a + s * (0.5 * dlogit/da + noise * eps))`` with each step's move clipped to a
    tenth of the box width. The result is detached.

    This is IBC's update as its reference implementation writes it (and as its paper's
    appendix does): the noise is scaled by the step size ``s``, where Langevin dynamics
    scales it by ``sqrt(2 s)``. With IBC's schedule (0.1 down to 1e-5) the noise thus fades
    faster than the drift and the chain ends as noisy gradient ascent on the logit, which is
    what IBC's results were measured with; the code keeps it so.
    """
    max_move = 0.1 * (high - low)
    a = actions.detach()
    for step in langevin_step_sizes(config):
        a.requires_grad_(True)
        with torch.enable_grad():
            (grad,) = torch.autograd.grad(score(a).sum(), a)
        move = step * (0.5 * grad + config.langevin_noise * _normal(a, generator))
        a = torch.clamp(a.detach() + torch.clamp(move, -max_move, max_move), low, high)
    return a


def sample(score: ScoreFn, batch: int, low: torch.Tensor, high: torch.Tensor,
           config: SamplerConfig, generator: Generators) -> torch.Tensor:
    """The action ``[B, A]`` the configured method picks."""
    if config.method == "dfo":
        return dfo(score, batch, low, high, config, generator)
    a = langevin(score, uniform(batch, config.samples, low, high, generator), low, high,
                 config, generator)
    with torch.no_grad():
        best = score(a).float().argmax(dim=-1)
    return a[torch.arange(batch, device=low.device), best]
