"""Demonstration data throughput: collection with 1 and 2 workers, size on disk, decoding.

    uv run benchmarks/data_throughput.py [--env BlockPush8-v0] [--num-episodes 24] \
        [--image-size 180 320] [--workers 2]

Prints, measured in this run: episodes/s and frames/s of collection for 1 and W workers and
their ratio, bytes per frame on disk (JPEG and lossless), and decoded frames/s of the loader
(frames(), and transitions(history=2)).
"""

from __future__ import annotations

import tempfile
import time
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import tyro

from push_env.collect import CollectConfig, collect
from push_env.data import open_demos
from push_env.registration import EnvId


@dataclass
class Args:
    env: EnvId = "BlockPush8-v0"
    """Environment whose demonstrations are collected."""
    num_episodes: int = 24
    """Episodes collected per worker count (the lossless check collects 2)."""
    image_size: tuple[int, int] = (180, 320)
    """Frame size (H, W)."""
    workers: int = 2
    """Worker count compared with 1 worker."""


def _disk_bytes(path: Path) -> int:
    return sum(f.stat().st_size for f in (path / "data").rglob("*.arrow"))


def main(args: Args) -> None:
    size = tuple(args.image_size)
    with tempfile.TemporaryDirectory() as tmp:
        rates = {}
        for workers in (1, args.workers):
            out = Path(tmp) / f"w{workers}"
            start = time.perf_counter()
            collect(CollectConfig(env=args.env, num_episodes=args.num_episodes, image_size=size,
                                  workers=workers, out=out))
            elapsed = time.perf_counter() - start
            frames = open_demos(out).num_frames
            rates[workers] = args.num_episodes / elapsed
            print(f"collect {args.env} {size[0]}x{size[1]}, {workers} worker(s): "
                  f"{args.num_episodes / elapsed:.2f} episodes/s, {frames / elapsed:.0f} frames/s "
                  f"({elapsed:.1f} s, startup included)")
        print(f"speed-up with {args.workers} workers: {rates[args.workers] / rates[1]:.2f}x")

        ds = open_demos(Path(tmp) / "w1")
        print(f"on disk (JPEG): {_disk_bytes(ds.path) / ds.num_frames / 1e3:.1f} KB per frame "
              f"(raw {size[0] * size[1] * 3 / 1e3:.1f} KB)")
        start = time.perf_counter()
        frames = ds.frames()
        elapsed = time.perf_counter() - start
        print(f"decode frames(): {len(frames) / elapsed:.0f} frames/s")
        start = time.perf_counter()
        n = sum(1 for _ in ds.transitions(history=2))
        print(f"transitions(history=2): {n / (time.perf_counter() - start):.0f} transitions/s")

        lossless = Path(tmp) / "lossless"
        collect(CollectConfig(env=args.env, num_episodes=2, image_size=size, out=lossless,
                              lossless=True))
        lds = open_demos(lossless)
        print(f"on disk (lossless): {_disk_bytes(lossless) / lds.num_frames / 1e3:.1f} KB per "
              "frame")
        start = time.perf_counter()
        frames = lds.frames()
        print(f"decode frames() lossless: {len(frames) / (time.perf_counter() - start):.0f} "
              "frames/s")
        # The same seeds, so the same episodes: what JPEG changes in a frame.
        raw = lds.episode(0).rgb.astype(np.float64)
        jpeg = ds.episode(0).rgb.astype(np.float64)
        mse = np.mean((raw - jpeg) ** 2)
        print(f"JPEG vs lossless, episode 0: mean |error| {np.abs(raw - jpeg).mean():.2f} / 255,"
              f" PSNR {10 * np.log10(255**2 / mse):.1f} dB")


if __name__ == "__main__":
    main(tyro.cli(Args, description=__doc__))
