"""The job: run the stages, each skipped when its record matches, then the report.

Stages run in order; with an executor that runs items side by side (--jobs > 1, Ray) each
stage starts as soon as the stages it reads have finished, so independent ones run at once.

A stage's hash covers its own settings and the keys of the items of earlier stages it reads
(each key a hash of that item's settings and of its own inputs' keys), so a changed setting
recomputes the stages whose inputs it changes, and no other. A stage that fails
is reported with its error; the stages that read it are reported as not run; the others go on.
"""

from __future__ import annotations

import contextlib
import fcntl
import logging
import os
import platform
import subprocess
import threading
import time
import traceback
from pathlib import Path
from typing import Any

from push_env.io import write_json_atomic
from slots4robots.reproduce import cache, report
from slots4robots.reproduce.executor import make_executor
from slots4robots.reproduce.presets import STAGES, Config, as_dict
from slots4robots.reproduce.stages import (
    INPUTS,
    STAGE_FUNCTIONS,
    Context,
    input_items,
    stage_settings,
)

logger = logging.getLogger(__name__)
ROOT = Path(__file__).resolve().parents[2]
LOCK_FILE = ".lock"


def stage_inputs(config: Config, out: Path) -> dict[str, list[str]]:
    """Per stage, the keys of the earlier stages' items it reads."""
    ctx = Context(config, out, None)
    return {name: sorted({i.key for i in input_items(ctx, name)}) for name in STAGES}


def stage_hashes(config: Config, out: Path) -> dict[str, str]:
    """Per stage, the hash of its settings and of the items it reads."""
    inputs = stage_inputs(config, out)
    return {name: cache.digest({"stage": name, "settings": stage_settings(config, name),
                                "inputs": inputs[name]}) for name in STAGES}


def needed(selected: tuple[str, ...]) -> list[str]:
    """The selected stages and every stage they read, in pipeline order."""
    want = set(selected)
    for name in reversed(STAGES):
        if name in want:
            want.update(INPUTS[name])
    return [s for s in STAGES if s in want]


def machine() -> dict[str, Any]:
    import torch

    gpu = torch.cuda.get_device_name(0) if torch.cuda.is_available() else None
    # The CPU's kernels (AVX2, AVX512...) decide float sums: results of one preset can
    # differ in the last digits between machines, and by a little more after training.
    return {"cpus": os.cpu_count(), "cpu": cpu_model(),
            "cpu_kernels": torch.backends.cpu.get_cpu_capability(), "gpu": gpu,
            "platform": platform.platform(), "python": platform.python_version(),
            "torch": torch.__version__}


def cpu_model() -> str:
    """The processor's name (/proc/cpuinfo's on Linux, where platform.processor() is empty)."""
    try:
        with open("/proc/cpuinfo") as f:
            for line in f:
                if line.startswith("model name"):
                    return line.split(":", 1)[1].strip()
    except OSError:
        pass
    return platform.processor() or "unknown"


def git_commit() -> str | None:
    try:
        head = subprocess.run(["git", "rev-parse", "HEAD"], cwd=ROOT, capture_output=True,
                              text=True, timeout=10).stdout.strip()
        dirty = subprocess.run(["git", "status", "--porcelain", "--untracked-files=no"],
                               cwd=ROOT, capture_output=True, text=True, timeout=10).stdout
    except (OSError, subprocess.SubprocessError):
        return None
    return f"{head}{' (uncommitted changes)' if dirty.strip() else ''}" if head else None


@contextlib.contextmanager
def exclusive(out: Path):
    """Hold OUT/.lock for the job: a second job into the same folder would write the same
    checkpoints. The lock goes with the process (kill -9 included), so a stale one cannot
    block a rerun."""
    out.mkdir(parents=True, exist_ok=True)
    with open(out / LOCK_FILE, "a+") as lock:
        try:
            fcntl.flock(lock, fcntl.LOCK_EX | fcntl.LOCK_NB)
        except BlockingIOError:
            lock.seek(0)
            raise ValueError(f"{out} is in use by another reproduce.py job (pid "
                             f"{lock.read().strip() or '?'}); wait for it to end or choose "
                             f"another --out") from None
        lock.truncate(0)
        lock.write(str(os.getpid()))
        lock.flush()
        yield


def run(config: Config, echo=print) -> dict[str, Any]:
    """Run the job into ``config.folder``; returns what results.json holds."""
    out = config.folder.resolve()
    with exclusive(out):
        return _run(config, out, echo)


def _run(config: Config, out: Path, echo) -> dict[str, Any]:
    write_json_atomic(out / "preset.json", as_dict(config), indent=1)
    inputs, todo = stage_inputs(config, out), needed(config.stages)
    hashes = stage_hashes(config, out)
    executor = make_executor(config.executor, config.device, config.jobs)
    start = time.perf_counter()

    def stage(name: str, finished: dict[str, dict[str, Any]]) -> dict[str, Any]:
        if name not in todo:
            return {"status": "not run", "reason": "not selected with --stages"}
        broken = [i for i in INPUTS[name] if finished[i]["status"] not in ("cached", "computed")]
        if broken:
            return {"status": "not run", "reason": f"its input stage {broken[0]} did not finish"}
        record = cache.stage_record(out, name, hashes[name])
        if record is not None:
            echo(f"[{name}] cached ({record['wall_s']:.1f} s when computed)")
            return {**record, "status": "cached"}
        echo(f"[{name}] running")
        ctx = Context(config, out, executor)
        began = time.perf_counter()
        try:
            result = STAGE_FUNCTIONS[name](ctx)
        except (KeyboardInterrupt, SystemExit):
            raise
        except Exception as error:
            logger.debug("stage %s failed", name, exc_info=True)
            echo(f"[{name}] failed: {type(error).__name__}: {error}")
            return {"status": "failed", "reason": f"{type(error).__name__}: {error}",
                    "traceback": traceback.format_exc(), "items": ctx.items}
        wall = time.perf_counter() - began
        record = cache.save_stage(out, name, hashes[name], stage_settings(config, name),
                                  inputs[name], result, wall, ctx.items,
                                  cache.runs_wall_s(out, ctx.items))
        echo(f"[{name}] done in {wall:.1f} s ({sum(s == 'cached' for s in ctx.items.values())}"
             f" of {len(ctx.items)} runs found cached)")
        return {**record, "status": "computed"}

    try:
        stages = _side_by_side(stage) if executor.concurrent else _in_order(stage)
    finally:
        executor.close()
    results = {"preset": config.preset, "config": as_dict(config), "git_commit": git_commit(),
               "machine": machine(), "wall_s": time.perf_counter() - start, "stages": stages}
    if config.prune:
        _prune(out, stages, echo)
    write_json_atomic(out / "results.json", results, indent=1)
    report.write(out, results)
    echo(f"wrote {out / 'report.md'}, {out / 'report.html'} and {out / 'results.json'}")
    return results


def _in_order(stage) -> dict[str, dict[str, Any]]:
    stages: dict[str, dict[str, Any]] = {}
    for name in STAGES:
        stages[name] = stage(name, stages)
    return stages


def _side_by_side(stage) -> dict[str, dict[str, Any]]:
    """Each stage in a thread of its own, started when the stages it reads have finished:
    independent stages (localization, policy, action, ablation) share the executor's
    workers instead of waiting for each other."""
    stages: dict[str, dict[str, Any]] = {}
    done = {name: threading.Event() for name in STAGES}

    def run(name: str) -> None:
        try:
            for needed_stage in INPUTS[name]:
                done[needed_stage].wait()
            stages[name] = stage(name, stages)
        except BaseException as error:  # an item interrupted in its worker
            stages[name] = {"status": "failed", "reason": f"{type(error).__name__}: {error}"}
        finally:
            done[name].set()

    threads = [threading.Thread(target=run, args=(name,), daemon=True) for name in STAGES]
    for thread in threads:
        thread.start()
    for thread in threads:
        while thread.is_alive():  # a timed join keeps Ctrl-C working in this thread
            thread.join(0.5)
    return {name: stages[name] for name in STAGES}


def _prune(out: Path, stages: dict[str, dict[str, Any]], echo) -> None:
    unfinished = [n for n, s in stages.items() if s["status"] not in ("cached", "computed")]
    if unfinished:
        echo(f"not pruning: stage {unfinished[0]} did not finish in this run, so the runs it "
             f"would use are unknown")
        return
    gone = cache.prune(out, {key for s in stages.values() for key in s.get("items", {})})
    echo(f"pruned {len(gone)} runs of earlier settings from {out / cache.ITEMS_DIR}")
