"""IBC cost: training steps/s and the latency of one action, against the floor of an action.

    uv run benchmarks/ibc_throughput.py              # CPU and paper sizes, on this machine
    uv run benchmarks/ibc_throughput.py --sizes cpu --methods dfo   # both encoders, quickly
    uv run benchmarks/ibc_throughput.py --sizes cpu --recipes ibc mse-h1   # + the MSE recipe
    uv run benchmarks/ibc_throughput.py --sizes cpu --encoders spatial tokens --recipes mse-h1

Sizes: "cpu" = 64x128 RGB, head width 256, batch 64 with 64 counter-examples (the CPU
recipe of results/ibc-cpu); "paper" = IBC's pixel setting: 180x240 RGB, head width 1024,
batch 128 with 256 counter-examples. Both: 8 targets, and each image encoder in turn,
measured in one run: ConvMaxpool 32/64/128/256 (IBC's and the paper's) and
the position-reading spatial encoder (CoordConv 32/64/64 at strides 2/2/1, 32 keypoints, a
4-head goal query: ibc_policy.spatial), and, reading no pixels but a glimpse, the object
tokens of results/policies-cpu's slot-tokens rows (64 tokens of a 64-d slot, position, area
and valid flag, on the board from the effector, each with a 9x9 glimpse of the frame; 4 goal
heads and 2 free ones: ibc_policy.tokens; the token reading itself is
benchmarks/slot_read_throughput.py's). Latency is one predict for 1 observation and for a
batch of 8 (a VectorEnv's), with DFO (2048 samples, 3 scoring rounds: 3 x 2048 scored
candidates, the floor's count), in float32 and under bfloat16 autocast, and Langevin (100
steps).

Recipes: "ibc" = the energy head on a 2-frame history (IBC's and the paper's setting);
"mse-h1" = the recipe behind results/policies-cpu's BlockPush8 rows: the MSE head on one
frame, the effector position, the readout norm, batch 32 (no counter-examples, no sampler:
an action is one forward pass).

The floor of an action is the head's matrix multiplies for 6,144 candidates (2048 x 3) as
bare float32 GEMMs of the same shapes, in the head's row chunks, into preallocated outputs
(and, printed beside it, in bfloat16); latency / floor (float32) says how close inference is
to that.
"""

from __future__ import annotations

import time
from dataclasses import dataclass

import numpy as np
import torch
import tyro

from ibc_policy import (
    ImageInput,
    PolicyConfig,
    PolicyData,
    SamplerConfig,
    TokenInput,
    TrainConfig,
)
from ibc_policy.networks import EnergyHead
from ibc_policy.policy import make_policy, pick_device
from ibc_policy.training import fit_statistics, loss_fn

SIZES = {
    "cpu": {"image_size": (64, 128), "head_width": 256, "batch": 64, "negatives": 64},
    "paper": {"image_size": (180, 240), "head_width": 1024, "batch": 128, "negatives": 256},
}


@dataclass
class Args:
    sizes: tuple[str, ...] = ("cpu", "paper")
    """Which sizes to measure (cpu, paper)."""
    repeats: int = 5
    """Timed repeats of each measurement (the median is printed)."""
    device: str = "auto"
    """Where to run: auto (CUDA when present), cpu, cuda."""
    methods: tuple[str, ...] = ("dfo", "dfo-bf16", "langevin")
    """Which samplers to time (Langevin at the paper size takes minutes)."""
    encoders: tuple[str, ...] = ("convmaxpool", "spatial")
    """Which encoders to measure (convmaxpool, spatial, tokens)."""
    recipes: tuple[str, ...] = ("ibc",)
    """Which training recipes (ibc: energy head, 2 frames; mse-h1: MSE head, 1 frame)."""


def _median_time(fn, repeats: int, sync) -> float:
    fn()  # warm-up
    return float(np.median([_once(fn, sync) for _ in range(repeats)]))


def _data(size, n=256) -> PolicyData:
    rng = np.random.default_rng(0)
    tokens = rng.normal(size=(n, TOKENS.count, TOKENS.width)).astype(np.float32)
    tokens[..., -4:-2] = rng.uniform(0, 1, (n, TOKENS.count, 2))  # (y, x) in the frame
    tokens[..., -2:] = (0.01, 1.0)  # area, valid
    return PolicyData({"rgb": rng.integers(0, 256, (n, *size, 3), dtype=np.uint8),
                       "effector_translation": rng.uniform(-0.3, 0.3, (n, 2)).astype(np.float32),
                       "effector_target_translation": rng.uniform(-0.3, 0.3, (n, 2)).astype(
                           np.float32),
                       "slot_tokens": tokens, "target": rng.integers(0, 8, n)},
                      rng.uniform(-0.1, 0.1, (n, 2)).astype(np.float32), np.arange(n) // 16)


def floor_gemms(width: int, blocks: int, candidates: int, device, dtype=torch.float32):
    """The head's GEMMs for candidates actions: action-in, 2 per block, out; in the row
    chunks the head scores them in (EnergyHead.rows_per_chunk, its fastest measured blocking)
    and into preallocated outputs, so the floor is the arithmetic alone. Returns the call."""
    rows = min(candidates, EnergyHead.rows_per_chunk(width))
    a = torch.randn(rows, 2, device=device, dtype=dtype)
    w_in = torch.randn(2, width, device=device, dtype=dtype)
    h = torch.randn(rows, width, device=device, dtype=dtype)
    w = torch.randn(width, width, device=device, dtype=dtype)
    w_out = torch.randn(width, 1, device=device, dtype=dtype)
    out, score = torch.empty_like(h), torch.empty(rows, 1, device=device, dtype=dtype)

    def gemms():
        for _ in range(-(-candidates // rows)):
            torch.mm(a, w_in, out=out)
            for _ in range(2 * blocks):
                torch.mm(h, w, out=out)
            torch.mm(h, w_out, out=score)

    return gemms


def _paired(fn, floor, repeats: int, sync) -> tuple[float, float]:
    """Median seconds of ``fn`` and median of its time over the floor's, each repeat timing
    the floor right before ``fn``: on a shared machine the load drifts, and a ratio of two
    neighbouring timings is steadier than a ratio of two medians taken minutes apart."""
    fn()
    times, ratios = [], []
    for _ in range(repeats):
        below = _once(floor, sync)
        times.append(_once(fn, sync))
        ratios.append(times[-1] / below)
    return float(np.median(times)), float(np.median(ratios))


def _once(fn, sync) -> float:
    sync()
    start = time.perf_counter()
    fn()
    sync()
    return time.perf_counter() - start


SAMPLERS = {"dfo": ("dfo 2048x3", SamplerConfig()),
            "dfo-bf16": ("dfo bf16", SamplerConfig(bf16=True)),
            "langevin": ("langevin 100", SamplerConfig(method="langevin"))}


ENCODERS = ("convmaxpool", "spatial", "tokens")
TOKENS = TokenInput("slot_tokens", 64, 68, egocentric=True, board_from_image=(
    1.209, 0.0, 0.069, 0.0, 1.401, -0.700, 0.856, 0.0, 1.254))  # the camera's, rounded
TOKEN_NETWORK = {"images": (), "image_size": None, "tokens": TOKENS, "use_effector": True,
                 "use_setpoint": True, "goal_heads": 4, "free_heads": 2, "token_width": 128,
                 "glimpse": 9}
"""The slot-tokens rows' network (results/policies-cpu), images in only as glimpses."""
# the PolicyConfig and batch each recipe changes from the size's (IBC) setting
RECIPES = {"ibc": ({}, None),
           "mse-h1": ({"kind": "mse", "history": 1, "use_effector": True,
                       "readout_norm": True}, 32)}


def measure(name: str, repeats: int, device: torch.device, sync,
            methods: tuple[str, ...] = tuple(SAMPLERS), encoder: str = "convmaxpool",
            recipe: str = "ibc") -> None:
    s = SIZES[name]
    changes, recipe_batch = RECIPES[recipe]
    inputs = TOKEN_NETWORK if encoder == "tokens" else {
        "images": (ImageInput("rgb", 3, "hwc"),), "image_size": s["image_size"],
        "image_encoder": encoder}
    config = PolicyConfig(num_targets=8, head_width=s["head_width"], **{**inputs, **changes})
    policy = make_policy(config).to(device)
    data = _data(s["image_size"])
    fit_statistics(policy, data, 0.05, torch.Generator().manual_seed(0))
    batch_size = recipe_batch or s["batch"]
    train = TrainConfig(batch_size=batch_size, counter_examples=s["negatives"],
                        device=str(device))
    optimizer = torch.optim.Adam(policy.network.parameters(), lr=1e-3)
    generator = torch.Generator().manual_seed(0)
    rows = np.arange(batch_size) % len(data)

    def step():
        loss, _ = loss_fn(policy, policy.network.encoder, data, rows, train, policy.sampler,
                          generator, device)
        optimizer.zero_grad()
        loss.backward()
        optimizer.step()

    step_s = _median_time(step, repeats, sync)
    scored = (f"{s['negatives']} counter-examples" if config.kind == "ibc"
              else "the MSE head")
    what = f"{TOKENS.count} tokens + 9x9 glimpses of " if encoder == "tokens" else ""
    print(f"\n[{name}, {encoder}, {recipe}] {what}{s['image_size'][0]}x{s['image_size'][1]} rgb, "
          f"{config.history} frame(s), head width {s['head_width']}, batch {batch_size} x "
          f"{scored}: {1 / step_s:.2f} train steps/s ({step_s * 1e3:.0f} ms/step)")
    obs_of = {b: {k: v[:b] for k, v in data.observations.items()} for b in (1, 8)}
    if config.kind == "mse":  # one forward pass an action: no sampler, no floor
        for batch in (1, 8):
            latency = _median_time(lambda o=obs_of[batch]: policy.predict(o), repeats, sync)
            print(f"  forward       batch {batch}: {latency * 1e3:8.1f} ms per call, "
                  f"{latency / batch * 1e3:8.1f} ms per action")
        return
    floor = floor_gemms(s["head_width"], config.head_blocks, 6144, device)
    floor_bf16 = floor_gemms(s["head_width"], config.head_blocks, 6144, device, torch.bfloat16)
    print(f"  floor: head GEMMs for 6,144 candidates "
          f"{_median_time(floor, repeats, sync) * 1e3:.2f} ms in float32, "
          f"{_median_time(floor_bf16, repeats, sync) * 1e3:.2f} ms in bfloat16 "
          f"(ratios below: each timing over the float32 floor timed just before it)")
    for method, sampler in (SAMPLERS[m] for m in methods):
        policy.sampler = sampler
        for batch in (1, 8):
            latency, ratio = _paired(lambda o=obs_of[batch]: policy.predict(o), floor,
                                     repeats, sync)
            print(f"  {method:13s} batch {batch}: {latency * 1e3:8.1f} ms per call, "
                  f"{latency / batch * 1e3:8.1f} ms per action, "
                  f"{ratio / batch:6.2f}x the floor")


def main(args: Args) -> None:
    device = pick_device(args.device)
    sync = torch.cuda.synchronize if device.type == "cuda" else (lambda: None)
    print(f"device {device}, torch threads {torch.get_num_threads()}")
    unknown = (set(args.sizes) - set(SIZES) | set(args.methods) - set(SAMPLERS)
               | set(args.encoders) - set(ENCODERS) | set(args.recipes) - set(RECIPES))
    if unknown:
        raise SystemExit(f"error: unknown size, method, encoder or recipe {sorted(unknown)}; "
                         f"sizes {sorted(SIZES)}, methods {sorted(SAMPLERS)}, encoders "
                         f"{list(ENCODERS)}, recipes {list(RECIPES)}")
    for name in args.sizes:
        for recipe in args.recipes:
            for encoder in args.encoders:
                measure(name, args.repeats, device, sync, args.methods, encoder, recipe)


if __name__ == "__main__":
    main(tyro.cli(Args, description=__doc__))
