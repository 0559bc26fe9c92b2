"""Copy what a cpu-preset job has made so far into a folder small enough to commit.

    uv run results/reproduce-cpu/save_partial.py [--finished] [RUN] [DEST]

(defaults: runs/reproduce-cpu, results/reproduce-cpu/partial). A session ends before the
job does; copying DEST/items back into RUN/items lets the next one resume (see DEST's
README). ``--finished`` copies only the items that are done, so no resume state (optimizer
moments) is committed; the unfinished ones then start over on a fresh machine. Once the job
has written a report with every stage done, ``report.html`` (self-contained),
``results.json`` and ``preset.json`` go beside DEST (results/reproduce-cpu); before, the
report there is left as it is. Per item folder
of RUN/items:

- datasets (``data-*``) are left out: the collect stage makes the same bytes again;
- an encoder run keeps its result, metrics, last mask picture and the checkpoint its
  ``latest.json`` names (with the optimizer state only while the run is unfinished);
- any other item keeps every file, but its ``checkpoint/`` (the resume state) only while it
  is unfinished (no ``item.json`` yet), and a ``final/`` policy only where it differs from
  ``best/`` beside it (a run whose last validation was its best keeps one copy), and no
  ``best/`` where the item was adopted from committed runs (``adopted_from`` in its
  item.json names them).

Files over 20 MB are left out and named.
"""

from __future__ import annotations

import json
import shutil
import sys
from pathlib import Path

MAX_BYTES = 20 << 20
REPORT_FILES = ("report.html", "results.json", "preset.json")


def wanted_files(item: Path) -> list[Path]:
    finished = (item / "item.json").exists()
    latest = item / "run" / "latest.json"
    if latest.exists():  # an encoder run
        step = item / "run" / json.loads(latest.read_text())["checkpoint"]
        masks = sorted((item / "run").glob("masks_*.png"))[-1:]
        weights = [p for p in step.iterdir()
                   if not (finished and p.name.startswith("optimizer"))]
        return [item / "item.json"] * finished + [item / "run" / "metrics.jsonl", latest,
                                                   *masks, *sorted(weights)]
    files = [p for p in item.rglob("*") if p.is_file() and not p.name.startswith(".")]
    if finished:
        files = [p for p in files if "checkpoint" not in p.relative_to(item).parts]
        if "adopted_from" in json.loads((item / "item.json").read_text()):
            # its weights are the committed runs' it names (adopt_runs.py): no second copy
            files = [p for p in files if "best" not in p.relative_to(item).parts]
    return sorted(p for p in files if not _same_as_best(p))


def _same_as_best(path: Path) -> bool:
    """Whether ``path`` is in a final/ policy folder whose every file equals best/'s."""
    if path.parent.name != "final":
        return False
    best = path.parent.parent / "best"
    finals = [p for p in path.parent.iterdir() if p.is_file()]
    return best.is_dir() and all((best / p.name).is_file() and
                                 (best / p.name).read_bytes() == p.read_bytes() for p in finals)


def main() -> None:
    args = sys.argv[1:]
    if {"-h", "--help"} & set(args):
        print(__doc__)
        return
    finished_only = "--finished" in args
    args = [a for a in args if a != "--finished"]
    run = Path(args[0] if args else "runs/reproduce-cpu")
    dest = Path(args[1] if len(args) > 1 else "results/reproduce-cpu/partial")
    if not (run / "items").is_dir():
        sys.exit(f"error: {run}/items is not a folder")
    for item in sorted((run / "items").iterdir()):
        if item.name.startswith("data-") or not item.is_dir():
            continue
        if finished_only and not (item / "item.json").exists():
            print(f"{item.name}: in progress, left out")
            continue
        target = dest / "items" / item.name
        if target.exists():  # a stale resume state must not outlive the finished run
            shutil.rmtree(target)
        for path in wanted_files(item):
            if path.stat().st_size > MAX_BYTES:
                print(f"left out {path} ({path.stat().st_size >> 20} MB)")
                continue
            out = target / path.relative_to(item)
            out.parent.mkdir(parents=True, exist_ok=True)
            shutil.copy2(path, out)
        state = "done" if (item / "item.json").exists() else "in progress"
        print(f"{item.name}: {state}")
    if not finished_report(run):
        print(f"{run} has no report with every stage done: the one beside {dest} is kept")
        return
    for name in REPORT_FILES:
        shutil.copy2(run / name, dest.parent / name)
        print(f"{name} -> {dest.parent / name}")


def finished_report(run: Path) -> bool:
    """Whether ``run`` holds a report whose every stage was computed or found cached."""
    if not all((run / name).is_file() for name in REPORT_FILES):
        return False
    stages = json.loads((run / "results.json").read_text())["stages"].values()
    return all(s["status"] in ("computed", "cached") for s in stages)


if __name__ == "__main__":
    main()
