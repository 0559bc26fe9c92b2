"""Collect oracle demonstrations into a Minari dataset, in parallel; rerun to resume or repair.

    uv run tools/collect_demos.py --env BlockPush8-v0 --num-episodes 1000 --image-size 160 320 \
        --workers 2 --seed 0 --out data/blockpush8-1k

Killed at any moment (Ctrl-C or SIGKILL), the same command resumes; it also checks every
episode already collected against its checksum and collects the damaged or missing ones again,
to the same bytes. A different setting for the same --out is refused, and so is an --num-episodes
smaller than the folder holds (a collection only grows). Failed oracle episodes are dropped
and counted (--keep-failed keeps them). Read the result with push_env.data.open_demos(OUT) or
minari.MinariDataset(OUT/data). Bad input ends with `error: ...` and exit status 2, Ctrl-C
or SIGTERM with status 130; the workers end with the main process, even when it is killed.
A second collection into an --out in use is refused.
"""

from __future__ import annotations

import time

from _cli import run_tool
from _run_lock import run_lock
from tqdm import tqdm

from push_env.collect import CollectConfig, CollectProgress, collect


def main(config: CollectConfig) -> CollectProgress:
    start = time.perf_counter()
    bars: list[tqdm] = []  # made at the first report: a refused command draws no bar
    first: list[int] = []

    def progress(p: CollectProgress) -> None:
        if not bars:
            bars.append(tqdm(total=config.num_episodes, desc=f"{config.env} -> {config.out}",
                             unit="ep"))
            first.append(p.episodes)  # episodes found on disk when resuming
        bar = bars[0]
        bar.n = p.episodes
        bar.set_postfix(attempts=p.attempts, success=f"{p.success_rate:.1%}", refresh=False)
        bar.refresh()

    config.validate()  # before the lock makes --out, so a bad setting leaves no folder
    try:
        with run_lock(config.out, "collect_demos"):  # two collections would mix their files
            status = collect(config, progress)
    finally:
        for bar in bars:
            bar.close()
    elapsed = time.perf_counter() - start
    new = status.episodes - first[0]
    repaired = f"; {status.repaired} damaged or missing collected again" if status.repaired else ""
    print(f"{config.out}: {status.episodes} episodes ({new} new in {elapsed:.1f} s, "
          f"{new / elapsed:.2f} episodes/s{repaired}); {status.failures} failed of "
          f"{status.attempts} attempts (oracle success {status.success_rate:.1%})")
    return status


if __name__ == "__main__":
    run_tool(main, CollectConfig, description=__doc__)
