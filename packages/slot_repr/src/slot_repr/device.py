"""Where torch work runs: ``"auto"`` is CUDA when present, else the CPU."""

from __future__ import annotations

import torch


def pick_device(name: str | torch.device = "auto") -> torch.device:
    """``"auto"``, ``"cpu"``, ``"cuda"``, ``"cuda:1"``, ... as a ``torch.device``."""
    if name == "auto":
        return torch.device("cuda" if torch.cuda.is_available() else "cpu")
    return torch.device(name)


def bf16_kernels(device: str | torch.device) -> bool:
    """Whether bfloat16 autocast on ``device`` runs on fast kernels: CUDA GPUs with bf16, CPUs
    with AVX-512 BF16 or AMX. Elsewhere PyTorch falls back to reference convolutions and
    matmuls: a BlockPush8 frame's fast reading took 9.4 s under bf16 against 0.21 s in
    float32 on an AVX2 CPU."""
    device = torch.device(device)
    if device.type == "cuda":
        return torch.cuda.is_bf16_supported()
    return device.type == "cpu" and bool(torch.ops.mkldnn._is_mkldnn_bf16_supported())
