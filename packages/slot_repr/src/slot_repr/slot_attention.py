"""Slot Attention (Locatello et al. 2020) with learnable fixed slot initialisation."""

from __future__ import annotations

import torch
from torch import nn


class SlotAttention(nn.Module):
    """Iterative attention that binds ``K`` slots to a set of ``N`` input features.

    Faithful to the paper: LayerNorm on inputs and slots, q/k/v without bias, q scaled by
    ``D^-0.5``, softmax over the *slot* axis, plus ``eps`` and renormalised over the inputs
    (a weighted mean), GRUCell update, then a residual MLP with a pre-LayerNorm.

    Args:
        input_dim: ``C`` of the inputs.
        slot_dim: ``D``.
        iters: attention iterations (3).
        mlp_hidden: hidden width of the residual MLP (128).
        implicit: implicit differentiation (Chang et al. 2022): the last iteration starts from
            detached slots, with a straight-through term that keeps ``slots_init`` trainable.
    """

    def __init__(self, input_dim: int, slot_dim: int = 64, iters: int = 3,
                 mlp_hidden: int = 128, eps: float = 1e-8, implicit: bool = False):
        super().__init__()
        if iters < 1:
            raise ValueError(f"iters must be >= 1, got {iters}")
        self.iters, self.eps, self.implicit = iters, eps, implicit
        self.scale = slot_dim ** -0.5
        self.norm_inputs = nn.LayerNorm(input_dim)
        self.norm_slots = nn.LayerNorm(slot_dim)
        self.norm_mlp = nn.LayerNorm(slot_dim)
        self.to_q = nn.Linear(slot_dim, slot_dim, bias=False)
        self.to_k = nn.Linear(input_dim, slot_dim, bias=False)
        self.to_v = nn.Linear(input_dim, slot_dim, bias=False)
        self.gru = nn.GRUCell(slot_dim, slot_dim)
        self.mlp = nn.Sequential(nn.Linear(slot_dim, mlp_hidden), nn.ReLU(inplace=True),
                                 nn.Linear(mlp_hidden, slot_dim))

    def forward(self, inputs: torch.Tensor, slots_init: torch.Tensor
                ) -> tuple[torch.Tensor, torch.Tensor]:
        """Bind slots to inputs.

        Args:
            inputs: ``[B, N, C]``.
            slots_init: ``[B, K, D]``.

        Returns:
            slots ``[B, K, D]`` and the last iteration's attention ``[B, K, N]`` (softmax over
            slots, so it sums to 1 over K at every input position).
        """
        return self.iterate(*self.project(inputs), slots_init)

    def project(self, inputs: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        """``keys`` and ``values`` ``[..., N, D]`` of ``inputs`` ``[..., N, C]``: position by
        position, so those of a whole frame's inputs, gathered, are those of its crops."""
        inputs = self.norm_inputs(inputs)
        return self.to_k(inputs), self.to_v(inputs)

    def iterate(self, keys: torch.Tensor, values: torch.Tensor, slots_init: torch.Tensor
                ) -> tuple[torch.Tensor, torch.Tensor]:
        """The attention iterations on :meth:`project`'s ``keys`` and ``values``
        ``[B, N, D]``: ``slots [B, K, D]`` and the last iteration's ``attn [B, K, N]``."""
        b, k, d = slots_init.shape
        slots = slots_init
        attn = None
        for i in range(self.iters):
            if self.implicit and i == self.iters - 1:
                slots = slots.detach() + slots_init - slots_init.detach()
            previous = slots
            queries = self.to_q(self.norm_slots(slots)) * self.scale
            attn = torch.einsum("bkd,bnd->bkn", queries, keys).softmax(dim=1)
            weights = (attn + self.eps) / (attn + self.eps).sum(dim=-1, keepdim=True)
            updates = torch.einsum("bkn,bnd->bkd", weights, values)
            slots = self.gru(updates.reshape(-1, d), previous.reshape(-1, d)).reshape(b, k, d)
            slots = slots + self.mlp(self.norm_mlp(slots))
        return slots, attn


class LearnedSlots(nn.Module):
    """K learnable fixed slot vectors, one parameter each (the paper's initialisation).

    With ``noise_steps`` > 0, training adds BO-QSA's noise to them, ``mu + z * sigma *
    |mu|`` (``|mu|`` detached, ``z ~ N(0, 1)`` from torch's global generator), with sigma
    annealed linearly from 1 to 0 over the first ``noise_steps`` training calls: early on the
    slots must compete for objects by content, as sampled slots do, and by the end they are
    the fixed vectors the paper uses. Evaluation never adds noise. The count of training calls
    is a buffer, so a resumed run continues the schedule.
    """

    def __init__(self, num_slots: int, slot_dim: int, noise_steps: int = 0):
        super().__init__()
        if num_slots < 1:
            raise ValueError(f"num_slots must be >= 1, got {num_slots}")
        if noise_steps < 0:
            raise ValueError(f"noise_steps must be >= 0, got {noise_steps}")
        self.slots = nn.Parameter(torch.empty(num_slots, slot_dim))
        nn.init.xavier_uniform_(self.slots)
        self.noise_steps = noise_steps
        if noise_steps:  # only then, so checkpoints without noise keep their parameter names
            self.register_buffer("calls", torch.zeros((), dtype=torch.long))

    def noise_scale(self) -> float:
        """sigma of the next training call (0 once annealed, or without noise)."""
        if not self.noise_steps:
            return 0.0
        return max(0.0, 1.0 - float(self.calls) / self.noise_steps)

    def forward(self, batch_size: int) -> torch.Tensor:
        slots = self.slots.unsqueeze(0).expand(batch_size, -1, -1)
        if not (self.training and self.noise_steps):
            return slots
        sigma = self.noise_scale()
        self.calls += 1
        if sigma == 0.0:
            return slots
        return slots + torch.randn_like(slots) * sigma * self.slots.detach().abs()


class SampledSlots(nn.Module):
    """The original paper's initialisation: K slots drawn from one learned Gaussian
    ``mu + sigma * N(0, 1)`` at every call, so the slots are exchangeable and must compete
    for objects by content (learned fixed slots can settle on fixed regions instead).

    Training draws from torch's global generator (seeded by the training loop); in eval mode
    the draw is fixed (a generator seeded with 0 at each call), so an encoder's features and
    masks are a function of the frame.
    """

    def __init__(self, num_slots: int, slot_dim: int):
        super().__init__()
        if num_slots < 1:
            raise ValueError(f"num_slots must be >= 1, got {num_slots}")
        self.num_slots = num_slots
        self.mu = nn.Parameter(torch.empty(1, 1, slot_dim))
        self.log_sigma = nn.Parameter(torch.empty(1, 1, slot_dim))
        nn.init.xavier_uniform_(self.mu)
        nn.init.xavier_uniform_(self.log_sigma)

    def forward(self, batch_size: int, num_slots: int | None = None) -> torch.Tensor:
        """``[batch_size, K, D]`` with K = ``num_slots`` (default: the constructor's): the
        slots are exchangeable, so a model may run with more of them than it trained with."""
        shape = (batch_size, self.num_slots if num_slots is None else num_slots,
                 self.mu.shape[-1])
        generator = None
        if not self.training:
            generator = torch.Generator(self.mu.device).manual_seed(0)
        noise = torch.randn(shape, generator=generator, device=self.mu.device,
                            dtype=self.mu.dtype)
        return self.mu + self.log_sigma.exp() * noise
