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

from slots4robots.cli import run_tool  # noqa: E402


@dataclass
class Args:
    run: Path
    """Run folder holding metrics.jsonl."""
    out: Path = Path("out/curve.png")
    """PNG to write."""
    keys: tuple[str, ...] = ("eval/loss", "eval/fg_ari")
    """Metrics to plot, one panel each."""


def read_metrics(run: Path) -> list[dict]:
    path = run / "metrics.jsonl"
    if not path.exists():
        raise FileNotFoundError(f"{path} does not exist: not a training run")
    records = []
    for number, line in enumerate(path.read_text().splitlines(), 1):
        if not line.strip():
            continue
        try:
            records.append(json.loads(line))
        except ValueError as e:  # e.g. a line cut off by a kill
            raise ValueError(f"{path}, line {number}, is not JSON: {e}") from e
    return records


def main(args: Args) -> Path:
    if not args.keys:
        raise ValueError("--keys: give at least one metric")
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
    run_tool(main, Args, description=__doc__)
