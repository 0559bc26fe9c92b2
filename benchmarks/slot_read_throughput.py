"""Reading whole frames with a crop-trained Slot Attention model: speed and binding per mode.

    uv run benchmarks/slot_read_throughput.py                 # BlockPush8, frames it collects
    uv run benchmarks/slot_read_throughput.py --env BlockPush4-v0 \
        --tiled-run results/slot-cpu/bp4 --fast-run results/slot-cpu/bp4-fast --out FILE

Modes, each on the same held-out frames in one run:
- tiled: --tiled-run read tile by tile through the whole model and the decoder's mixture
  posterior (slot_repr.tiling.read_tiled, the committed reading);
- tiled-bf16: the same under bfloat16 autocast; tiled-bf16-stride24: with tiles 24 pixels
  apart instead of 16 (32 tiles instead of 55 on 96x192 frames);
- fast-bf16: the same model read without the decoder, every tile in one batch and its
  attention map (sharpened by the colour posterior) as its masks (slot_repr.tiling.read_fast);
- fast-bf16-gate15: fast-bf16 with tile slots merged only where their mean colours are within
  0.15 (SlotReading.tile_merge_colour: no chain of merges through a slot that holds a block
  and some table);
- fast-bf16-memo: fast-bf16 through a TileMemo (slot_repr.tiling): a tile an earlier frame
  showed is not read again (the same values: checked here);
- shared-phi-bf16: --fast-run, a crop_context model (phi once on the whole frame), read so;
- fast-head-bf16: --head-run, the tiled model with a mask head (tools/train_mask_head.py),
  read fast-bf16 with the head's masks in place of the colour posterior (inference
  fast-head); fast-head-bf16-memo: the same through a TileMemo; fast-head-bf16-stride24(-memo):
  with tiles 24 pixels apart (32 on a 96x192 frame, not 55), -stride28(-memo): 28 apart (28
  tiles: the fewest that still overlap in both directions); shared-phi-head-bf16:
  --shared-head-run, the crop_context model's so. The fast modes take the tiles that show
  the model's median frame (the empty board) from its reading of that frame
  (slot_repr.tiling.BackgroundTiles, exact); fast-head-bf16-stride24-all-tiles and
  -stride28-all-tiles read every tile, for comparison.

Speed is the median latency of one frame at a time (a policy's control loop) on
--threads threads, the modes taking turns frame by frame (a slower spell of a shared machine
falls on all alike); for the -memo modes, the mean over every frame of the first
--timed-episodes episodes read in order, each episode with an empty memo at its start;
binding is scored on --frames frames against their GT
segmentation (slot_repr.metrics.binding): FG-ARI over the blocks, rod and effector, and each
block's best-segment IoU, beside as many fixed regions as each frame has segments. Without
--data the frames are collected here: --episodes oracle episodes of --env at the
model's frame size from collection seed 10000 (the encoders were trained on seed 0's).
"""

from __future__ import annotations

import json
import tempfile
import time
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import torch
import tyro

from push_env.collect import CollectConfig, collect
from push_env.data import open_demos
from push_env.registration import EnvId
from slot_repr.checkpoint import load_encoder
from slot_repr.device import bf16_kernels
from slot_repr.metrics import binding
from slot_repr.modules import to_model_input
from slot_repr.slot_autoencoder import with_reading
from slot_repr.tiling import TileMemo

FAST = {"inference": "fast", "posterior_sigma": 0.4, "read_bf16": True}  # 0.4: best of 0.1-0.4
HEAD = {"inference": "fast-head", "read_bf16": True}
READINGS = {"tiled": ("tiled", {"inference": "tiled"}),
            "tiled-bf16": ("tiled", {"inference": "tiled", "read_bf16": True}),
            "tiled-bf16-stride24": ("tiled", {"inference": "tiled", "read_bf16": True,
                                              "tile_stride": 24}),
            "fast-bf16": ("tiled", FAST),
            "fast-bf16-gate15": ("tiled", {**FAST, "tile_merge_colour": 0.15}),
            "shared-phi-bf16": ("fast", {"inference": "fast", "read_bf16": True}),
            "fast-head-bf16": ("head", HEAD),
            "fast-head-bf16-stride24": ("head", {**HEAD, "tile_stride": 24}),
            "fast-head-bf16-stride28": ("head", {**HEAD, "tile_stride": 28}),
            "shared-phi-head-bf16": ("shared_head", HEAD)}
MODES = {**READINGS, **{f"{mode}-memo": READINGS[mode] for mode in (
    "fast-bf16", "fast-head-bf16", "fast-head-bf16-stride24", "fast-head-bf16-stride28")},
    **{f"{mode}-all-tiles": READINGS[mode] for mode in (
        "fast-head-bf16-stride24", "fast-head-bf16-stride28")}}
"""mode: (which run it reads, the reading settings it sets on that run's own); an -all-tiles
mode reads the median frame's tiles too (read_background_tiles off)."""
NOT_BLOCKS = ("background", "arm", "rod", "effector")


@dataclass
class Args:
    tiled_run: Path = Path("results/slot-cpu/bp8")
    """The crop-trained model read in tiles (a run folder or checkpoint)."""
    fast_run: Path = Path("results/slot-cpu/bp8-fast")
    """A crop_context model, read with phi run once on the frame (shared-phi-bf16)."""
    head_run: Path = Path("results/slot-cpu/bp8-head")
    """The tiled model with its mask head (fast-head-bf16)."""
    shared_head_run: Path = Path("results/slot-cpu/bp8-context-head")
    """The crop_context model with its mask head (shared-phi-head-bf16)."""
    modes: tuple[str, ...] = tuple(MODES)
    """Reading modes to measure (MODES)."""
    data: Path | None = None
    """Dataset with GT segmentation at the models' frame size (default: collect one here)."""
    env: EnvId = "BlockPush8-v0"
    """Task collected without --data."""
    episodes: int = 6
    """Episodes collected without --data."""
    frames: int = 64
    """Evenly spaced frames scored for binding."""
    timed: int = 12
    """Frames read one at a time for the latency."""
    timed_episodes: int = 2
    """Whole episodes read in order for the -memo modes' latency."""
    threads: int = 1
    """torch threads."""
    out: Path | None = None
    """JSON file for the figures."""


def _frames(args: Args, size: tuple[int, int], workdir: Path) -> tuple[np.ndarray, ...]:
    path = args.data
    if path is None:
        path = workdir / "frames"
        collect(CollectConfig(env=args.env, num_episodes=args.episodes, out=path,
                              image_size=size, seed=10_000, segmentation=True))
    ds = open_demos(path)
    if not ds.has_segmentation or tuple(ds.image_size) != tuple(size):
        raise SystemExit(f"error: {path} must hold GT segmentation at {size} (collect with "
                         f"--segmentation --image-size {size[0]} {size[1]}), got "
                         f"{tuple(ds.image_size)}")
    frames, ids = ds.frames(), ds.segmentations()
    pick = np.linspace(0, len(frames) - 1, min(args.frames, len(frames))).astype(int)
    episodes = [ds.episode(i).rgb for i in range(min(args.timed_episodes, ds.num_episodes))]
    return frames[pick], ids[pick], ds.segmentation_ids, episodes


def _latencies(models: dict[str, object], frames: np.ndarray, timed: int) -> dict[str, float]:
    """Median seconds of one frame's read, for every model: the modes take turns on each
    frame, so that a slower spell of a shared machine falls on all of them alike."""
    x = [to_model_input(torch.from_numpy(frames[i:i + 1]))
         for i in np.linspace(0, len(frames) - 1, timed).astype(int)]
    times: dict[str, list[float]] = {mode: [] for mode in models}
    for model in models.values():
        model.read(x[0])  # warm-up
    for frame in x:
        for mode, model in models.items():
            start = time.perf_counter()
            model.read(frame)
            times[mode].append(time.perf_counter() - start)
    return {mode: float(np.median(t)) for mode, t in times.items()}


def _episode_latencies(models: dict[str, object], episodes: list[np.ndarray]
                       ) -> dict[str, float]:
    """Mean seconds a frame of whole episodes read in order through a TileMemo (empty at
    each episode's start), the models taking turns by episode; raises if any reading differs
    from the memo-less one."""
    total = dict.fromkeys(models, 0.0)
    count = sum(len(rgb) for rgb in episodes)
    for rgb in episodes:
        x = to_model_input(torch.from_numpy(rgb))
        for mode, model in models.items():
            memo = TileMemo()
            for frame in x:
                start = time.perf_counter()
                out = model.read(frame[None], memo)
                total[mode] += time.perf_counter() - start
                if not torch.equal(out["masks"], model.read(frame[None])["masks"]):
                    raise SystemExit(f"error: {mode}: the memo's reading differs from the "
                                     f"plain one")
    return {mode: seconds / count for mode, seconds in total.items()}


def scores(model, frames: np.ndarray, ids: np.ndarray, layout: dict[str, int]
           ) -> dict[str, float]:
    """Binding of ``model``'s reading against the GT segmentation ``ids``."""
    names = list(layout)
    scored = [n for n in names if n not in ("background", "arm")]
    blocks = [i for i, n in enumerate(names) if n not in NOT_BLOCKS]
    result = binding(model, frames, ids, list(layout.values()),
                     ari_ids=[layout[n] for n in scored])
    return {"fg_ari": float(result["fg_ari"]),
            "block_iou_min": float(np.nanmin(result["masks"][blocks])),
            "block_iou_mean": float(np.nanmean(result["masks"][blocks])),
            "fixed_regions_fg_ari": float(result["fixed_regions_fg_ari"]),
            "fixed_regions_block_iou_mean": float(np.nanmean(result["fixed_regions"][blocks])),
            "block_iou": {names[i]: float(result["masks"][i]) for i in blocks}}


def main(args: Args) -> dict:
    unknown = sorted(set(args.modes) - set(MODES))
    if unknown or not args.modes:
        raise SystemExit(f"error: --modes: unknown {unknown or 'none given'}; choose from "
                         f"{list(MODES)}")
    torch.set_num_threads(args.threads)
    runs = {"tiled": args.tiled_run, "fast": args.fast_run, "head": args.head_run,
            "shared_head": args.shared_head_run}
    for role in {MODES[m][0] for m in args.modes}:
        if not runs[role].exists():
            flag = role.replace("_", "-")
            raise SystemExit(f"error: --{flag}-run {runs[role]} does not exist")
    models = {role: load_encoder(runs[role]).eval() for role in {MODES[m][0] for m in args.modes}}
    size = next(iter(models.values())).config.image_size
    bf16 = bf16_kernels("cpu")  # without them the -bf16 modes read in float32
    report = {"threads": args.threads, "bf16_kernels": bf16,
              "runs": {k: str(v) for k, v in runs.items()}, "modes": {}}
    with tempfile.TemporaryDirectory() as workdir:
        frames, ids, layout, episodes = _frames(args, size, Path(workdir))
    report["frames"], report["timed"] = len(frames), args.timed
    report["timed_episode_frames"] = sum(len(rgb) for rgb in episodes)
    print(f"{len(frames)} frames of {size[0]}x{size[1]} ({args.data or args.env}), "
          f"{args.timed} timed one at a time on {args.threads} thread(s); bf16 kernels: "
          f"{'yes' if bf16 else 'no (the -bf16 modes run in float32)'}")
    readers = {mode: with_reading(models[MODES[mode][0]], MODES[mode][1]).eval()
               for mode in args.modes}
    for mode, reader in readers.items():
        reader.read_background_tiles = not mode.endswith("-all-tiles")
    memo_modes = {m: r for m, r in readers.items() if m.endswith("-memo")}
    seconds = {**_latencies({m: r for m, r in readers.items() if m not in memo_modes},
                            frames, args.timed),
               **(_episode_latencies(memo_modes, episodes) if memo_modes else {})}
    for mode, model in readers.items():
        figures = {"ms_per_frame": seconds[mode] * 1e3, "frames_per_s": 1 / seconds[mode],
                   **scores(model, frames, ids, layout)}
        report["modes"][mode] = {"run": str(runs[MODES[mode][0]]), **MODES[mode][1], **figures}
        print(f"{mode:13s} {figures['ms_per_frame']:8.1f} ms/frame ({figures['frames_per_s']:6.2f}"
              f" frames/s)  FG-ARI {figures['fg_ari']:.3f} (fixed regions "
              f"{figures['fixed_regions_fg_ari']:.3f})  block IoU min "
              f"{figures['block_iou_min']:.2f} mean {figures['block_iou_mean']:.2f} (fixed "
              f"{figures['fixed_regions_block_iou_mean']:.2f})", flush=True)
    if "tiled" in report["modes"]:
        tiled = report["modes"]["tiled"]["ms_per_frame"]
        for figures in report["modes"].values():
            figures["speedup_over_tiled"] = tiled / figures["ms_per_frame"]
        print("speed-up over tiled: " + ", ".join(
            f"{m} {f['speedup_over_tiled']:.1f}x" for m, f in report["modes"].items()))
    if args.out is not None:
        args.out.parent.mkdir(parents=True, exist_ok=True)
        args.out.write_text(json.dumps(report, indent=1) + "\n")
    return report


if __name__ == "__main__":
    main(tyro.cli(Args, description=__doc__))
