"""Collect oracle demonstrations into a Minari dataset, in parallel; rerun to resume.

    uv run tools/collect_demos.py --env BlockPush8-v0 --episodes 1000 --image-size 160 320 \
        --workers 2 --seed 0 --out data/blockpush8-1k

Killed at any moment (Ctrl-C or SIGKILL), the same command resumes; a different setting for
the same --out is refused. Failed oracle episodes are dropped and counted (--keep-failed
keeps them). Read the result with push_env.data.open_demos(OUT) or minari.MinariDataset(OUT/data).
"""

from __future__ import annotations

import logging
import time

import tyro
from tqdm import tqdm

from push_env.collect import CollectConfig, CollectProgress, collect


def main(config: CollectConfig) -> CollectProgress:
    start = time.perf_counter()
    bar = tqdm(total=config.episodes, desc=f"{config.env} -> {config.out}", unit="ep")
    first: list[int] = []

    def progress(p: CollectProgress) -> None:
        if not first:
            first.append(p.episodes)  # episodes found on disk when resuming
        bar.n = p.episodes
        bar.set_postfix(attempts=p.attempts, success=f"{p.success_rate:.1%}", refresh=False)
        bar.refresh()

    try:
        status = collect(config, progress)
    finally:
        bar.close()
    elapsed = time.perf_counter() - start
    new = status.episodes - first[0]
    print(f"{config.out}: {status.episodes} episodes ({new} new in {elapsed:.1f} s, "
          f"{new / elapsed:.2f} episodes/s); {status.failures} failed of {status.attempts} "
          f"attempts (oracle success {status.success_rate:.1%})")
    return status


if __name__ == "__main__":
    logging.basicConfig(level=logging.WARNING)
    main(tyro.cli(CollectConfig))
