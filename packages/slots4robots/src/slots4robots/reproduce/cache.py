"""Content-addressed items and stage records, each with a done marker written last.

An *item* is one run of a tool (a dataset, an encoder, a policy trained and evaluated). Its
``spec`` is everything that decides its result, the keys of the items it reads included; its
key is a readable name plus a hash of the spec, and its folder ``OUT/items/KEY/`` holds the
tool's output and ``item.json`` (key, spec hash, result), written atomically at the end: the
done marker. Two stages that need the same run (the ablation's K=16 encoder and the policy's)
share one item.

A *stage record* ``OUT/stages/NAME.json`` holds the stage's hash (its settings and the keys of
the items of earlier stages it reads), its result and wall time, written atomically when the
stage ends. A record or an item.json that does not parse, or whose hash is not the one
expected, counts as missing: the stage or item runs again (the tools underneath resume, so
finished work inside is found, not redone).
"""

from __future__ import annotations

import hashlib
import json
import shutil
import time
from collections.abc import Callable
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from push_env.io import write_json_atomic

ITEM_FILE = "item.json"
ITEMS_DIR, STAGES_DIR = "items", "stages"


def digest(value: Any) -> str:
    """sha256 of a JSON value, key order ignored."""
    text = json.dumps(value, sort_keys=True, default=str, separators=(",", ":"))
    return hashlib.sha256(text.encode()).hexdigest()


def read_record(path: Path, expected_hash: str) -> dict | None:
    """A done marker's content, or None when missing, unreadable or of another hash."""
    try:
        record = json.loads(path.read_text())
    except (OSError, ValueError):
        return None
    if not isinstance(record, dict) or record.get("hash") != expected_hash:
        return None
    return record


@dataclass(frozen=True)
class Item:
    """One tool run: ``run(folder, **spec-derived arguments)`` returns its JSON result.

    ``run`` must be a module-level function (or a functools.partial of one) so that the Ray
    executor can ship it to another process.
    """

    name: str
    spec: dict[str, Any]
    run: Callable[[Path], dict[str, Any]] = field(compare=False)

    @property
    def hash(self) -> str:
        return digest(self.spec)

    @property
    def key(self) -> str:
        return f"{self.name}-{self.hash[:10]}"


def item_folder(out: Path, key: str) -> Path:
    return out / ITEMS_DIR / key


def cached_result(out: Path, item: Item) -> dict | None:
    record = read_record(item_folder(out, item.key) / ITEM_FILE, item.hash)
    return None if record is None else record.get("result")


def execute(out: Path, item: Item) -> tuple[dict[str, Any], str]:
    """The item's result and "cached" or "computed"; runs it (resuming the tool) if needed."""
    result = cached_result(out, item)
    if result is not None:
        return result, "cached"
    folder = item_folder(out, item.key)
    folder.mkdir(parents=True, exist_ok=True)
    start = time.perf_counter()
    result = item.run(folder)
    write_json_atomic(folder / ITEM_FILE, {
        "key": item.key, "hash": item.hash, "spec": item.spec, "result": result,
        "wall_s": time.perf_counter() - start}, indent=1)
    return result, "computed"


def stage_path(out: Path, name: str) -> Path:
    return out / STAGES_DIR / f"{name}.json"


def stage_record(out: Path, name: str, stage_hash: str) -> dict | None:
    return read_record(stage_path(out, name), stage_hash)


def save_stage(out: Path, name: str, stage_hash: str, config: Any, inputs: list[str],
               result: dict[str, Any], wall_s: float, items: dict[str, str],
               runs_wall_s: float) -> dict:
    record = {"stage": name, "hash": stage_hash, "config": config, "inputs": inputs,
              "result": result, "wall_s": wall_s, "runs_wall_s": runs_wall_s, "items": items,
              "finished": time.strftime("%Y-%m-%d %H:%M:%S")}
    path = stage_path(out, name)
    path.parent.mkdir(parents=True, exist_ok=True)
    write_json_atomic(path, record, indent=1)
    return record


def runs_wall_s(out: Path, keys) -> float:
    """The time the items ``keys`` took when they were computed (cached ones included)."""
    total = 0.0
    for key in keys:
        try:
            total += json.loads((item_folder(out, key) / ITEM_FILE).read_text())["wall_s"]
        except (OSError, ValueError, KeyError):
            continue
    return total


def relative(path: Path, out: Path) -> str:
    """A path inside the run folder as the report and results.json name it."""
    return str(Path(path).resolve().relative_to(out.resolve()))


def prune(out: Path, keep: set[str]) -> list[str]:
    """Delete the item folders of ``out`` whose key is not in ``keep`` (runs of settings no
    longer used); returns the keys deleted."""
    items = out / ITEMS_DIR
    gone = sorted(p.name for p in items.iterdir() if p.is_dir() and p.name not in keep) \
        if items.is_dir() else []
    for key in gone:
        shutil.rmtree(items / key)
    return gone
