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

from push_env.collect import CollectConfig
from slots4robots.cli import run_tool
from slots4robots.jobs.collect_demos import main

if __name__ == "__main__":
    run_tool(main, CollectConfig, description=__doc__)
