"""Which objects a Slot Attention model gives a slot of their own: best-slot IoU per object.

    uv run tools/slot_binding.py --data data/bp4-64x128 --run runs/slot-bp4 runs/slot-bp4-b

On the held-out episodes (DemoDataset.split's test part: the last --heldout fraction, as
tools/train_repr.py holds out; the report records the split), for every GT id of the
dataset's layout (background, each block, rod, effector, arm): the IoU of its pixels with
the slot that overlaps it best, averaged over the frames where it is in view, from the
decoder's masks and from the last attention map; and the reconstruction's squared error on
its pixels (inputs in [-1, 1]). FG-ARI can be high from splitting the arm from the board
alone; this shows which objects are bound, and whether they are drawn at all. Beside each
run, the same scores of K fixed regions (a grid, K = the run's slots) on the same frames,
the trivial partition to read them against; and FG-ARI over the blocks, rod and effector
only (frames with >= 2 of them in view), of the run and of the fixed regions. Prints a
table; --out writes JSON.
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

import numpy as np

from push_env.data import open_demos
from slot_repr.checkpoint import load_encoder, write_json
from slot_repr.device import pick_device
from slot_repr.encoding import resize_frames
from slot_repr.interface import ObjectCentricEncoder
from slot_repr.metrics import binding
from slot_repr.registry import model_name
from slots4robots.cli import run_tool


@dataclass
class Args:
    data: Path
    """Demonstration dataset with GT segmentation (tools/collect_demos.py --segmentation)."""
    run: tuple[Path, ...]
    """Slot Attention run folders or checkpoints (tools/train_repr.py slot)."""
    heldout: float = 0.1
    """Fraction of the episodes (the last ones) held out: the split tools/train_repr.py uses."""
    frames: int = 256
    """Evenly spaced held-out frames scored."""
    out: Path | None = None
    """JSON file for the report (default: print only)."""
    device: str = "auto"
    """Where the encoder runs: auto (CUDA when present), cpu, cuda, cuda:N."""


def main(args: Args) -> dict:
    if not args.run:
        raise ValueError("--run: give at least one Slot Attention run")
    if args.frames < 1:
        raise ValueError(f"--frames must be >= 1, got {args.frames}")
    ds = open_demos(args.data)
    if not ds.has_segmentation:
        raise ValueError(f"{args.data} has no GT segmentation: collect with --segmentation")
    split = ds.split(test_fraction=args.heldout)
    all_frames, all_ids = split.test.frames(), split.test.segmentations()
    pick = np.linspace(0, len(all_frames) - 1, min(args.frames, len(all_frames))).astype(int)
    layout = ds.segmentation_ids
    names = list(layout)
    report = {"data": str(args.data), "split": split.record(), "frames": len(pick),
              "objects": names, "runs": {}}
    device = pick_device(args.device)
    models = {run: load_encoder(run, device) for run in args.run}  # bad paths fail first
    for run, model in models.items():
        if not isinstance(model, ObjectCentricEncoder):
            raise ValueError(f"{run} holds a {model_name(model)} model, which has no slot masks")
    scored = [n for n in names if n not in ("background", "arm")]  # blocks, rod, effector
    report["fg_ari_over"] = scored
    for run, model in models.items():
        size = model.config.image_size
        scores = binding(model, resize_frames(all_frames[pick], size),
                         resize_frames(all_ids[pick], size, nearest=True),
                         list(layout.values()), device, ari_ids=[layout[n] for n in scored])
        aris = {k: scores.pop(k) for k in ("fg_ari", "fixed_regions_fg_ari")}
        report["runs"][str(run)] = {  # None: never in view
            **{k: {n: _number(x) for n, x in zip(names, v, strict=True)}
               for k, v in scores.items()},
            "fg_ari": {"masks": _number(aris["fg_ari"]),
                       "fixed_regions": _number(aris["fixed_regions_fg_ari"])}}
    print(format_table(report))
    if args.out is not None:
        write_json(args.out, report)
    return report


def _number(x) -> float | None:
    return None if np.isnan(x) else float(x)


def _cell(x: float | None) -> str:
    return "-" if x is None else f"{x:.2f}"


def format_table(report: dict) -> str:
    names = report["objects"]
    lines = [f"best-slot IoU (masks, attention, K fixed regions) and reconstruction MSE on "
             f"{report['frames']} held-out frames of {report['data']}",
             "| run | from | " + " | ".join(names) + " |",
             "|---|---|" + "---|" * len(names)]
    for run, scores in report["runs"].items():
        for source, per_object in scores.items():
            if source != "fg_ari":
                lines.append(f"| {run} | {source} | "
                             + " | ".join(_cell(per_object[n]) for n in names) + " |")
    lines += ["", f"FG-ARI over {', '.join(report['fg_ari_over'])}",
              "| run | masks | fixed regions |", "|---|---|---|"]
    lines += [f"| {run} | {_cell(s['fg_ari']['masks'])} | {_cell(s['fg_ari']['fixed_regions'])} |"
              for run, s in report["runs"].items()]
    return "\n".join(lines)


if __name__ == "__main__":
    run_tool(main, Args, description=__doc__)
