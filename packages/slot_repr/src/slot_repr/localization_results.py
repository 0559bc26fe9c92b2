"""The localization study's results: one JSON file per (block count, representation), and the
tables built from all of them beside the paper's numbers.

``OUT/bp<n>/<representation>.json`` holds one probe's scores with what they depend on:
``settings`` (the probe settings and split fractions), ``source`` (dataset path, env id,
episode count), ``encoder`` (the checkpoint, or None), and the dataset ``split`` it used.
Each file is written atomically (:func:`slot_repr.checkpoint.write_json`): runs of different
block counts or representations into the same OUT never overwrite each other's results, and a
killed write leaves the old file or none. The tables are built by reading every file.
"""

from __future__ import annotations

import json
from pathlib import Path
from typing import Any

from slot_repr.checkpoint import write_json
from slot_repr.probe_study import REPRESENTATIONS

DEPENDS_ON = ("settings", "source", "encoder")
"""What a result depends on: a result that differs in any of them is another run's."""

# The paper's Tables I-III (PCK@0.1, %), by block count: Heravi et al., "Visuomotor Control in
# Multi-Object Scenes Using Object-Aware Representations", ICRA 2023.
PAPER: dict[int, dict[str, dict[str, float]]] = {
    1: {"moco": {"mean": 61.5, "effector": 83.1, "blue_cube": 39.9},
        "ae": {"mean": 49.0, "effector": 82.5, "blue_cube": 15.5},
        "slot": {"mean": 95.8, "effector": 97.2, "blue_cube": 94.4}},
    4: {"moco": {"mean": 22.9, "effector": 66.3, "red_moon": 15.2, "blue_cube": 14.7,
                 "green_star": 10.3, "yellow_pentagon": 8.2},
        "ae": {"mean": 21.2, "effector": 57.6, "red_moon": 12.4, "blue_cube": 11.1,
               "green_star": 11.8, "yellow_pentagon": 13.2},
        "slot": {"mean": 95.1, "effector": 94.7, "red_moon": 94.6, "blue_cube": 96.4,
                 "green_star": 94.5, "yellow_pentagon": 95.2}},
    8: {"moco": {"mean": 16.0, "effector": 58.4},
        "ae": {"mean": 13.8, "effector": 41.0},
        "slot": {"mean": 51.8, "effector": 60.1, "red_moon": 79.8, "blue_cube": 79.4,
                 "green_star": 20.2, "yellow_pentagon": 18.4, "red_pentagon": 86.9,
                 "blue_moon": 83.0, "green_cube": 23.0, "yellow_star": 15.6}},
}


def result_path(out: Path, blocks: int, representation: str) -> Path:
    return Path(out) / f"bp{blocks}" / f"{representation}.json"


def save_result(out: Path, record: dict[str, Any]) -> Path:
    """Write one result (``blocks``, ``representation``, :data:`DEPENDS_ON`, scores)."""
    path = result_path(out, record["blocks"], record["representation"])
    path.parent.mkdir(parents=True, exist_ok=True)
    write_json(path, record)
    return path


def read_result(path: Path) -> dict[str, Any]:
    """One result file; ValueError naming it when it is not one of this layout."""
    try:
        record = json.loads(Path(path).read_text())
        missing = [k for k in ("blocks", "representation", *DEPENDS_ON, "pck")
                   if k not in record]
        if missing:
            raise ValueError(f"no {', '.join(missing)}")
        if result_path(Path(path).parents[1], record["blocks"], record["representation"]) \
                != Path(path):
            raise ValueError(f"it holds {record['blocks']} blocks, {record['representation']}")
    except (ValueError, TypeError, AttributeError) as e:
        raise ValueError(f"{path} is not a localization result file ({e})") from e
    return record


def result_files(out: Path) -> list[Path]:
    return sorted(Path(out).glob("bp*/*.json"))


def differences(record: dict[str, Any], wanted: dict[str, Any]) -> list[str]:
    """The keys of :data:`DEPENDS_ON` (``settings.<name>`` within settings) where a stored
    result differs from ``wanted``."""
    out = []
    for key in DEPENDS_ON:
        if key not in wanted or record.get(key) == wanted[key]:
            continue
        if isinstance(wanted[key], dict) and isinstance(record.get(key), dict):
            old, new = record[key], wanted[key]
            out += [f"{key}.{k}" for k in sorted({*old, *new}) if old.get(k) != new.get(k)]
        else:
            out.append(key)
    return out


def stored_results(out: Path, settings: dict[str, Any], overwrite: bool = False
                   ) -> tuple[dict[tuple[int, str], dict[str, Any]], list[Path]]:
    """The results in ``out`` by (blocks, representation), and the files of other settings or
    not results at all: those are refused (ValueError naming the file and what differs)
    unless ``overwrite``, which lists them to be removed once a new result is saved."""
    stored, stale = {}, []
    for path in result_files(out):
        try:
            record = read_result(path)
        except ValueError as e:
            if not overwrite:
                raise ValueError(f"{e}; move it away or pass --overwrite") from e
            stale.append(path)
            continue
        differ = differences(record, {"settings": settings})
        if differ and not overwrite:
            raise ValueError(f"{path} holds a result of other settings (differ: "
                             f"{', '.join(differ)}); pass --overwrite or another --out")
        if differ:
            stale.append(path)
        else:
            stored[record["blocks"], record["representation"]] = record
    return stored, stale


def conflicts(stored: dict[tuple[int, str], dict[str, Any]], blocks: int,
              wanted: dict[str, Any], encoder_of: dict[str, str | None],
              overwrite: bool = False) -> dict[str, str]:
    """The ``blocks``-block results made from another dataset (``wanted["source"]``) or, for
    a representation given an encoder now (``encoder_of``), from another encoder: refused,
    naming both, unless ``overwrite``; returned as {representation: what differs}."""
    out = {}
    for (n, rep), record in stored.items():
        encoder = encoder_of.get(rep)
        mine = {"source": wanted["source"], **({"encoder": encoder} if encoder else {})}
        differ = differences(record, mine) if n == blocks else []
        if differ == ["encoder"]:
            out[rep] = f"{rep}: {record['encoder']} -> {encoder}"
        elif differ:
            out[rep] = f"{rep}: {', '.join(differ)}"
    if out and not overwrite:
        raise ValueError(f"the {blocks}-block results of {', '.join(out)} came from another "
                         f"dataset or encoder ({'; '.join(out.values())}); pass --overwrite "
                         "to redo them or another --out")
    return out


def aggregate(records: list[dict[str, Any]]) -> dict[str, Any]:
    """All results as one view: ``{"settings", "datasets": {"<n>": {"source",
    "representations": {name: record}}}}`` (representations in :data:`REPRESENTATIONS`
    order); ValueError when they do not share settings and, per block count, a source."""
    view: dict[str, Any] = {"settings": None, "datasets": {}}
    order = {name: i for i, name in enumerate(REPRESENTATIONS)}
    for record in sorted(records, key=lambda r: (r["blocks"],
                                                 order.get(r["representation"], len(order)))):
        if view["settings"] is None:
            view["settings"] = record["settings"]
        elif record["settings"] != view["settings"]:
            raise ValueError(f"the {record['blocks']}-block {record['representation']} result "
                             "has other settings than the rest: they do not make one table")
        entry = view["datasets"].setdefault(str(record["blocks"]),
                                            {"source": record["source"], "representations": {}})
        if entry["source"] != record["source"]:
            raise ValueError(f"the {record['blocks']}-block results come from more than one "
                             f"dataset: {entry['source']}, {record['source']}")
        entry["representations"][record["representation"]] = record
    return view


def _cell(value: float | None) -> str:
    return "" if value is None else f"{value:.1f}"


def format_tables(results: dict[str, Any]) -> str:
    """One markdown table per block count of an :func:`aggregate` view: rows ours and the
    paper's, columns the mean and every object."""
    lines = ["PCK@0.1 (%, within 4.5 cm) on the test episodes; paper rows from Heravi et al."]
    for n_key in sorted(results["datasets"], key=int):
        entry = results["datasets"][n_key]
        reps = entry["representations"]
        if not reps:
            continue
        objects = [k for k in next(iter(reps.values()))["pck"] if k != "mean"]
        paper = PAPER.get(int(n_key), {})
        title = f"{n_key} block{'s' if n_key != '1' else ''} ({entry['source']['env_id']})"
        lines += ["", f"### {title}", "",
                  "| representation | mean | " + " | ".join(objects) + " |",
                  "|---|" + "---|" * (len(objects) + 1)]
        for name in REPRESENTATIONS:
            if name in reps:
                p = reps[name]["pck"]
                lines.append(f"| {name} | **{_cell(p['mean'])}** | "
                             + " | ".join(_cell(p[o]) for o in objects) + " |")
            if name in paper and name in reps:
                p = paper[name]
                lines.append(f"| *{name} (paper)* | *{_cell(p['mean'])}* | "
                             + " | ".join(f"*{_cell(p.get(o))}*" if o in p else ""
                                          for o in objects) + " |")
    return "\n".join(lines) + "\n"
