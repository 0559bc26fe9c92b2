"""The localization study of frozen representations (tools/eval_localization.py).

The tool's help says what it does; this module is its body, importable: the pipeline
(slots4robots.reproduce) calls ``main`` with an ``Args`` of its own.
"""

from __future__ import annotations

import json
from dataclasses import asdict, dataclass, field
from pathlib import Path

import matplotlib

matplotlib.use("Agg")  # files only, no display
import matplotlib.pyplot as plt  # noqa: E402

from push_env.data import open_demos  # noqa: E402
from push_env.geometry import BOARD_DEPTH  # noqa: E402
from slot_repr import localization_results as store  # noqa: E402
from slot_repr.checkpoint import read_config, resolve_checkpoint, write_json  # noqa: E402
from slot_repr.localization import ProbeConfig  # noqa: E402
from slot_repr.probe_study import (  # noqa: E402
    ENCODER_OF,
    NEEDS_SEGMENTATION,
    REPRESENTATIONS,
    probe_data,
    probe_one,
    representation_inputs,
)
from slots4robots.superseded import Superseded  # noqa: E402


@dataclass
class Args:
    data: tuple[Path, ...]
    """Datasets collected with --segmentation, e.g. one each of BlockPush1/4/8."""
    out: Path = Path("out/localization")
    """Folder of the results (bp<n>/<representation>.json), tables.md and the plot."""
    slot: tuple[str, ...] = ()
    """A Slot Attention run (or checkpoint) per dataset, in --data order; "-" for none."""
    ae: tuple[str, ...] = ()
    """An autoencoder run per dataset ("-" for none)."""
    moco: tuple[str, ...] = ()
    """A MoCo run per dataset ("-" for none)."""
    only: tuple[str, ...] = REPRESENTATIONS
    """Representations to probe (those without an encoder are skipped)."""
    frame_stride: int = 4
    """Use every this many-th frame of an episode (neighbouring frames are near copies)."""
    val_fraction: float = 0.1
    """Share of the episodes, just before the test ones, on which the probe is validated."""
    test_fraction: float = 0.1
    """Share of the episodes, the last ones, on which the probe is scored."""
    pixel_size: tuple[int, int] = (48, 96)
    """Frame size the raw-pixel CNN sees."""
    probe: ProbeConfig = field(default_factory=ProbeConfig)
    """Training of the probes that read an encoder's output or the GT masks."""
    pixel_probe: ProbeConfig = field(
        default_factory=lambda: ProbeConfig(steps=3000, batch_size=64))
    """The raw-pixel CNN trains end to end: smaller batches."""
    device: str = "auto"
    """Where the encoders run."""
    overwrite: bool = False
    """Redo results of other settings, datasets or encoders in OUT instead of refusing. Old
    results stay until the first new one that replaces them is saved: then those of other
    settings all go, of another dataset that block count's, of another encoder its own."""


def _encoders(args: Args) -> dict[str, tuple[str | None, ...]]:
    """Per encoder kind, one checkpoint per --data: a run folder names its latest checkpoint,
    so a run trained further counts as another encoder."""
    out = {}
    for name in ("slot", "ae", "moco"):
        paths = getattr(args, name)
        if paths and len(paths) != len(args.data):
            raise ValueError(f"--{name} needs one entry per --data ({len(args.data)}), "
                             f"got {len(paths)}: {list(paths)}")
        out[name] = tuple(None if p in ("-", "") else _checkpoint(name, p)
                          for p in paths) or (None,) * len(args.data)
    return out


def _checkpoint(kind: str, path: str) -> str:
    """``path``'s checkpoint, which must hold a model of ``kind`` (slot, ae or moco)."""
    checkpoint = resolve_checkpoint(path)
    found = read_config(checkpoint)["model"]
    if found != kind:
        raise ValueError(f"--{kind} {path} holds a {found} model: --{kind} takes {kind} runs")
    return str(checkpoint)


def settings(args: Args) -> dict[str, object]:
    """What every result depends on besides its dataset and encoder (so datasets can be run
    one at a time into the same OUT, and a new encoder redoes only the results it feeds)."""
    s = asdict(args)
    for k in ("data", "slot", "ae", "moco", "out", "only", "device", "overwrite"):
        s.pop(k)
    return json.loads(json.dumps(s, default=str))


def main(args: Args) -> dict:
    if not args.data:
        raise ValueError("--data: give at least one dataset")
    unknown = sorted(set(args.only) - set(REPRESENTATIONS))
    if unknown:
        raise ValueError(f"--only: unknown representations {unknown}; "
                         f"choose from {list(REPRESENTATIONS)}")
    encoders, current = _encoders(args), settings(args)
    stored, stale = store.stored_results(args.out, current, args.overwrite)
    superseded = Superseded(stale)  # the rule of slots4robots.superseded
    for i, data in enumerate(args.data):
        ds = open_demos(data)
        n = len(ds.block_names)
        wanted = {"settings": current, "encoder": None,
                  "source": {"data": str(data), "env_id": ds.env_id,
                             "episodes": ds.num_episodes}}
        encoder_of = {r: encoders[e][i] for r, e in ENCODER_OF.items()}
        conflicts = store.conflicts(stored, n, wanted, encoder_of, args.overwrite)
        superseded.add(store.result_path(args.out, n, r) for r in conflicts)
        available = {**encoder_of, "pixels": True, **dict.fromkeys(NEEDS_SEGMENTATION,
                                                                   ds.has_segmentation)}
        todo = [r for r in args.only if available[r] and
                ((n, r) not in stored or r in conflicts)]
        if not todo:
            continue
        probed = probe_data(ds.split(args.val_fraction, args.test_fraction), args.frame_stride)
        encoded = {}
        print(f"{ds.env_id}: {len(probed.frames)} frames "
              f"({', '.join(f'{k} {len(v)}' for k, v in probed.parts.items())})", flush=True)
        for name in todo:
            kind, inputs = representation_inputs(name, probed, encoder_of.get(name), encoded,
                                                 args.pixel_size, args.device)
            record = probe_one(kind, inputs, probed, args.pixel_probe if kind == "pixels"
                               else args.probe, 0.1 * BOARD_DEPTH)
            record = {"blocks": n, "representation": name, **wanted,
                      "encoder": encoder_of.get(name), "split": probed.split, **record}
            superseded.remove(keep=[store.save_result(args.out, record)])
            print(f"  {name:13s} mean PCK {record['pck']['mean']:5.1f}  "
                  + " ".join(f"{k} {v:.1f}" for k, v in record["pck"].items() if k != "mean"),
                  flush=True)
    records = [store.read_result(p) for p in store.result_files(args.out)]
    if not records:
        raise ValueError(f"nothing to probe: none of {list(args.only)} has what it needs "
                         "(an encoder per --data, or GT segmentation for gt-*)")
    results = store.aggregate(records)
    write_json(args.out / "results.json", results)
    (args.out / "tables.md").write_text(store.format_tables(results))
    plot_pck(results, args.out / "pck_vs_blocks.png")
    print(f"wrote {len(records)} results in {args.out}/bp*/, their summary results.json, "
          f"tables.md and pck_vs_blocks.png")
    return results


def plot_pck(results: dict, path: Path) -> None:
    fig, ax = plt.subplots(figsize=(5.5, 3.6))
    counts = sorted(results["datasets"], key=int)
    for i, name in enumerate(REPRESENTATIONS):
        points = [(int(n), results["datasets"][n]["representations"][name]["pck"]["mean"])
                  for n in counts if name in results["datasets"][n]["representations"]]
        if points:
            line, = ax.plot(*zip(*points, strict=True), marker="o", label=name, color=f"C{i}")
            paper = [(n, store.PAPER[n][name]["mean"]) for n, _ in points
                     if name in store.PAPER.get(n, {})]
            if paper:
                ax.plot(*zip(*paper, strict=True), ls="--", marker="x", color=line.get_color(),
                        alpha=0.6)
    ax.set_xlabel("blocks")
    ax.set_ylabel("mean PCK@0.1 (%)")
    ax.set_xticks([int(n) for n in counts])
    ax.set_ylim(0, 100)
    ax.grid(alpha=0.3)
    ax.legend(fontsize=7, title="ours (solid), paper (dashed)", title_fontsize=7)
    fig.tight_layout()
    fig.savefig(path, dpi=120)
    plt.close(fig)
