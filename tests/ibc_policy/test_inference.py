"""Samplers and the loss against known answers."""

import math

import torch

from ibc_policy.config import SamplerConfig
from ibc_policy.inference import dfo, langevin, langevin_step_sizes, sample
from ibc_policy.losses import gradient_penalty, info_nce

LOW, HIGH = torch.tensor([-1.0, -1.0]), torch.tensor([1.0, 1.0])
PEAKS = torch.tensor([[0.3, -0.6], [-0.7, 0.2], [0.55, 0.55]])


def quadratic(actions):
    """Logits of a known energy: a peak at PEAKS[b] for observation b."""
    return -((actions - PEAKS[:, None, :]) ** 2).sum(-1) * 50.0


def test_dfo_finds_the_argmax_of_a_known_energy():
    g = torch.Generator().manual_seed(0)
    best = dfo(quadratic, 3, LOW, HIGH, SamplerConfig(), g)  # IBC's 2048 x 3
    assert torch.allclose(best, PEAKS, atol=0.015)


def test_dfo_scores_iterations_x_samples_candidates():
    seen = []
    counting = lambda a: (seen.append(a.shape[1]), quadratic(a))[1]  # noqa: E731
    dfo(counting, 3, LOW, HIGH, SamplerConfig(samples=128, iterations=3),
        torch.Generator().manual_seed(0))
    assert seen == [128, 128, 128]  # the floor of an action: no extra re-scoring round


def test_dfo_with_one_iteration_returns_the_best_uniform_sample():
    g = torch.Generator().manual_seed(1)
    config = SamplerConfig(samples=64, iterations=1)
    best = dfo(quadratic, 3, LOW, HIGH, config, g)
    g = torch.Generator().manual_seed(1)
    candidates = LOW + torch.rand(3, 64, 2, generator=g) * (HIGH - LOW)
    expected = candidates[torch.arange(3), quadratic(candidates).argmax(-1)]
    assert torch.equal(best, expected)


def test_dfo_stays_in_the_box_when_the_peak_is_outside():
    outside = lambda a: -((a - torch.tensor([3.0, 3.0])) ** 2).sum(-1)  # noqa: E731
    best = dfo(outside, 2, LOW, HIGH, SamplerConfig(samples=256),
               torch.Generator().manual_seed(0))
    assert torch.all(best <= HIGH) and torch.allclose(best, HIGH.expand(2, 2), atol=0.05)


def test_langevin_descends_a_known_quadratic():
    g = torch.Generator().manual_seed(0)
    start = torch.rand(3, 64, 2, generator=g) * 2 - 1
    config = SamplerConfig(langevin_steps=100, langevin_noise=0.1)
    end = langevin(quadratic, start, LOW, HIGH, config, g)
    before = (start - PEAKS[:, None]).norm(dim=-1).mean()
    after = (end - PEAKS[:, None]).norm(dim=-1).mean()
    assert after < 0.1 < before
    assert not end.requires_grad


def test_langevin_step_sizes_follow_the_polynomial_schedule():
    config = SamplerConfig(langevin_steps=4, langevin_step_start=0.1, langevin_step_end=0.0001,
                           langevin_power=2)
    expected = [(0.1 - 0.0001) * (1 - i / 4) ** 2 + 0.0001 for i in range(4)]
    assert langevin_step_sizes(config) == expected


def test_langevin_sample_picks_near_the_peak():
    config = SamplerConfig(method="langevin", samples=32, langevin_noise=0.1)
    best = sample(quadratic, 3, LOW, HIGH, config, torch.Generator().manual_seed(0))
    assert torch.allclose(best, PEAKS, atol=0.05)


def test_info_nce_equals_a_hand_computation():
    positive = torch.tensor([2.0, 0.0])
    negatives = torch.tensor([[1.0, 0.0], [3.0, -1.0]])
    first = -(2 - math.log(math.exp(2) + math.exp(1) + math.exp(0)))
    second = -(0 - math.log(math.exp(0) + math.exp(3) + math.exp(-1)))
    assert math.isclose(info_nce(positive, negatives).item(), (first + second) / 2,
                        rel_tol=1e-6)


def test_gradient_penalty_is_zero_on_a_gentle_slope_and_squared_beyond():
    gentle = lambda a: 0.5 * a.sum(-1)  # noqa: E731  (|dE/da|_inf = 0.5)
    steep = lambda a: 3.0 * a[..., 0]  # noqa: E731   (|dE/da|_inf = 3)
    a = torch.zeros(2, 5, 2)
    assert gradient_penalty(gentle, a).item() == 0.0
    assert math.isclose(gradient_penalty(steep, a).item(), (3 - 1) ** 2)
