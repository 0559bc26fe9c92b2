"""Plot a training run's metrics.jsonl (held-out loss and FG-ARI against steps) to a PNG.

    uv run tools/plot_metrics.py --run runs/slot-bp4-48x96 --out results/slot-bp4-cpu/curve.png
"""

from __future__ import annotations

import json
from dataclasses import dataclass
from pathlib import Path

import matplotlib

matplotlib.use("Agg")  # files only, no display
import matplotlib.pyplot as plt  # noqa: E402
import tyro  # noqa: E402


@dataclass
class Args:
    run: Path
    """Run folder holding metrics.jsonl."""
    out: Path = Path("out/curve.png")
    keys: tuple[str, ...] = ("eval/loss", "eval/fg_ari")
    """Metrics to plot, one panel each."""


def read_metrics(run: Path) -> list[dict]:
    path = run / "metrics.jsonl"
    if not path.exists():
        raise FileNotFoundError(f"{path} does not exist: not a training run")
    return [json.loads(line) for line in path.read_text().splitlines() if line.strip()]


def main(args: Args) -> Path:
    records = read_metrics(args.run)
    fig, axes = plt.subplots(1, len(args.keys), figsize=(4.5 * len(args.keys), 3.2))
    for ax, key in zip(list(axes) if len(args.keys) > 1 else [axes], args.keys, strict=True):
        points = [(r["step"], r[key]) for r in records if key in r]
        if not points:
            raise ValueError(f"{args.run}/metrics.jsonl has no {key!r}")
        ax.plot(*zip(*points, strict=True), marker="o", markersize=3)
        ax.set_xlabel("step")
        ax.set_title(key)
        ax.grid(alpha=0.3)
    fig.suptitle(str(args.run))
    fig.tight_layout()
    args.out.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(args.out, dpi=120)
    print(f"wrote {args.out}")
    return args.out


if __name__ == "__main__":
    main(tyro.cli(Args))
