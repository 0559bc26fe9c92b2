"""The fast reading (fast-bf16 of benchmarks/slot_read_throughput.py) with other colour
posteriors: where a tile's attention map is sharpened by its pixels' colours, estimate each
slot's colour from the core of its attention (weights attention ** gamma) or by EM steps.

    uv run results/slot-cpu/posterior_probe/probe.py [--data FOLDER] [VARIANT ...]

Binding (FG-ARI, each block's best-segment IoU) of the committed BlockPush8 model
(results/slot-cpu/bp8) on the benchmark's held-out frames (without --data it collects them as
the benchmark does: 6 oracle episodes of collection seed 10000). A probe of read-time
settings: nothing here changes slot_repr's reading.
"""

from __future__ import annotations

import importlib.util
import sys
import tempfile
from pathlib import Path

import torch
import torch.nn.functional as F

import slot_repr.tiling as tiling
from slot_repr.checkpoint import load_encoder

VARIANTS = {  # name: the posterior's settings (see posterior), and sigma
    "attention": ({}, 0.4),  # slot_repr's colour_posterior as committed (fast-bf16)
    "em1": ({"steps": 1}, 0.4), "em3": ({"steps": 3}, 0.4),
    "smooth": ({"smooth": True}, 0.4), "colour-variance": ({"steps": 3, "own_variance": True}, 0.4),
    "sigma0.2": ({}, 0.2), "core4": ({"gamma": 4.0}, 0.4), "core16": ({"gamma": 16.0}, 0.4),
    "core16-sigma0.3": ({"gamma": 16.0}, 0.3), "core64-sigma0.3": ({"gamma": 64.0}, 0.3)}


def benchmark():
    """benchmarks/slot_read_throughput.py as a module (its frames and its binding figures)."""
    spec = importlib.util.spec_from_file_location("bench", "benchmarks/slot_read_throughput.py")
    bench = importlib.util.module_from_spec(spec)
    sys.modules["bench"] = bench  # its dataclasses look their module up
    spec.loader.exec_module(bench)
    return bench


def posterior(gamma: float = 1.0, steps: int = 0, smooth: bool = False,
              own_variance: bool = False):
    """A colour posterior (tiling.colour_posterior's signature): each slot's mean colour
    weighted by its attention ** ``gamma``, then ``steps`` EM steps (the mean colours
    re-estimated from the responsibilities, the attention kept as the prior; with
    ``own_variance`` each slot's colour variance too, floored at 0.05 ** 2); ``smooth``: the
    attention averaged over 3x3 pixels first."""
    def colour_posterior(attn, colours, sigma):
        if smooth:
            n, k, p = attn.shape
            side = int(round(p ** 0.5))  # square tiles
            attn = F.avg_pool2d(attn.reshape(n * k, 1, side, side), 3, 1, 1,
                                count_include_pad=False).view(n, k, p)
        prior = attn.clamp_min(1e-6).log()
        weights, variance = attn.pow(gamma), torch.tensor(sigma ** 2)
        for step in range(steps + 1):
            weights = weights / weights.sum(dim=-1, keepdim=True).clamp_min(1e-12)
            error = (colours[:, None] - (weights @ colours)[:, :, None]).pow(2).sum(dim=-1)
            if own_variance and step > 0:
                variance = ((weights * error).sum(-1, keepdim=True) / 3).clamp_min(0.05 ** 2)
            log_post = prior - error / (2 * variance) - 1.5 * variance.log()
            weights = log_post.softmax(dim=1)
        return log_post
    return colour_posterior


def parse(argv: list[str]) -> tuple[Path | None, list[str]]:
    """``[--data FOLDER] NAME ...`` -> the folder (None: collect the frames) and the names."""
    data = Path(argv[argv.index("--data") + 1]) if "--data" in argv else None
    return data, [a for a in argv if a != "--data" and (data is None or a != str(data))]


def setup(argv: list[str]):
    """``argv``'s names (:func:`parse`), the benchmark module, the committed model and the
    held-out frames (frames, GT ids, the id of each name) on one thread."""
    data, names = parse(argv)
    bench = benchmark()
    torch.set_num_threads(1)
    base = load_encoder(Path("results/slot-cpu/bp8")).eval()
    with tempfile.TemporaryDirectory() as workdir:
        frames, ids, layout, _ = bench._frames(bench.Args(data=data), base.config.image_size,
                                               Path(workdir))
    return names, bench, base, frames, ids, layout


def main(argv: list[str]) -> None:
    unknown = [n for n in parse(argv)[1] if n not in VARIANTS]
    if unknown:  # before the model and the frames are loaded
        sys.exit(f"error: unknown variants {unknown}; choose from {list(VARIANTS)}")
    names, bench, base, frames, ids, layout = setup(argv)
    for name in names or list(VARIANTS):
        settings, sigma = VARIANTS[name]
        tiling.colour_posterior = posterior(**settings)
        model = type(base)(base.config.with_reading(inference="fast", posterior_sigma=sigma,
                                                    read_bf16=True))
        model.load_state_dict(base.state_dict())
        f = bench.measure(model.eval(), frames, ids, layout, timed=2)
        blocks = ", ".join(f"{k} {v:.2f}" for k, v in f["block_iou"].items())
        print(f"{name:16s} FG-ARI {f['fg_ari']:.3f}  block IoU min {f['block_iou_min']:.2f} "
              f"mean {f['block_iou_mean']:.2f}  ({blocks})", flush=True)


if __name__ == "__main__":
    main(sys.argv[1:])
