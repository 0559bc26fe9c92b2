"""Oracle demonstrations into a dataset (tools/collect_demos.py): resumes and repairs.

The tool's help says what it does; this module is its body, importable: the pipeline
(slots4robots.reproduce) calls ``main`` with an ``Args`` of its own.
"""

from __future__ import annotations

import time

from tqdm import tqdm

from push_env.collect import CollectConfig, CollectProgress, collect
from slots4robots.run_lock import run_lock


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
