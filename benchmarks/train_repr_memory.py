"""Peak memory of representation training against the dataset's size.

    uv run benchmarks/train_repr_memory.py [--data data/bp8-64x128-n2000] \
        [--episodes 200 2000] [--steps 20]

For each episode count, in fresh processes measured side by side in this run: the peak RSS of
`tools/train_repr.py slot` (a small Slot Attention model, --steps steps, its frames
streamed once into a frame file and read a batch at a time), and of loading the same frames
into memory (`DemoDataset.frames()`, what training held before); then the ratio of the
largest count's peak to the smallest's for each. The frame files go to a temporary folder
(their size on disk is printed) unless --frame-cache names one.
"""

from __future__ import annotations

import os
import subprocess
import sys
import tempfile
import time
from dataclasses import dataclass
from pathlib import Path

import tyro

ROOT = Path(__file__).resolve().parents[1]


@dataclass
class Args:
    data: Path = Path("data/bp8-64x128-n2000")
    """Demonstration dataset (tools/collect_demos.py) holding the largest episode count."""
    episodes: tuple[int, ...] = (200, 2000)
    """Episode counts compared (the first this many of --data)."""
    steps: int = 20
    """Training steps of each run (batch 16)."""
    frame_cache: Path | None = None
    """Keep the frame files here (default: a temporary folder, removed at the end)."""


def _peak_mb(command: list[str]) -> tuple[float, float]:
    """(peak RSS in MB, seconds) of a command run to its end."""
    start = time.perf_counter()
    process = subprocess.Popen(command, cwd=ROOT, stdout=subprocess.DEVNULL,
                               stderr=subprocess.PIPE, env={**os.environ, "OMP_NUM_THREADS": "1"})
    _, status, usage = os.wait4(process.pid, 0)
    elapsed = time.perf_counter() - start
    if os.waitstatus_to_exitcode(status) != 0:
        sys.exit(f"error: {' '.join(command[:3])} failed: "
                 f"{process.stderr.read().decode().strip().splitlines()[-1:]}")
    return usage.ru_maxrss / 1024, elapsed  # Linux reports KiB


def main(args: Args) -> None:
    if not (args.data / "collection.json").exists() and not (args.data / "data").exists():
        sys.exit(f"error: {args.data} is not a demonstration dataset (collect one with "
                 f"tools/collect_demos.py --num-episodes {max(args.episodes)})")
    if len(args.episodes) < 2 or min(args.episodes) < 2:
        sys.exit(f"error: --episodes needs two or more counts >= 2, got {args.episodes}")
    with tempfile.TemporaryDirectory() as tmp:
        cache = args.frame_cache or Path(tmp) / "frame_cache"
        peaks: dict[str, dict[int, float]] = {"train_repr": {}, "frames()": {}}
        for n in args.episodes:
            train = [sys.executable, "tools/train_repr.py", "slot", "--data", str(args.data),
                     "--num-episodes", str(n), "--out", f"{tmp}/run-{n}",
                     "--frame-cache", str(cache), "--image-size", "64", "128",
                     "--num-slots", "8", "--channels", "16", "--decoder-channels", "16",
                     "--decoder-grid", "8", "16", "--train.steps", str(args.steps),
                     "--train.batch-size", "16", "--train.eval-every", str(args.steps),
                     "--train.checkpoint-every", str(args.steps), "--train.eval-frames", "16",
                     "--train.image-every", "0", "--train.device", "cpu"]
            loaded = [sys.executable, "-c", "import sys; from push_env.data import open_demos; "
                      "open_demos(sys.argv[1]).select(first=int(sys.argv[2])).frames()",
                      str(args.data), str(n)]
            for name, command in (("train_repr", train), ("frames()", loaded)):
                peak, seconds = _peak_mb(command)
                peaks[name][n] = peak
                print(f"{name:10s} {n:5d} episodes: peak RSS {peak:7.0f} MB ({seconds:.0f} s)")
        disk = sum(p.stat().st_size for p in cache.glob("*.npy"))
        print(f"frame files: {disk / 1e9:.2f} GB on disk for {sum(args.episodes)} episodes' "
              f"frames at 64x128")
        lo, hi = min(args.episodes), max(args.episodes)
        for name, peak in peaks.items():
            print(f"{name}: peak at {hi} episodes / at {lo}: {peak[hi] / peak[lo]:.2f}x")


if __name__ == "__main__":
    main(tyro.cli(Args, description=__doc__))
