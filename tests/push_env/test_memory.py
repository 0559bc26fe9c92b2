"""Long runs stay flat in memory: an env reused for many episodes does not grow."""

import sys
from pathlib import Path

import gymnasium as gym
import pytest

import push_env  # noqa: F401  (registers the envs)

pytestmark = pytest.mark.skipif(not sys.platform.startswith("linux"), reason="reads /proc")


def _rss_mb() -> float:
    resident_pages = int(Path("/proc/self/statm").read_text().split()[1])
    return resident_pages * 4096 / 2**20


@pytest.mark.slow
def test_resets_do_not_grow_memory():
    env = gym.make("BlockPush8-v0", image_size=(8, 8))
    try:
        for seed in range(30):  # warm-up: allocator pools, caches
            env.reset(seed=seed)
        before = _rss_mb()
        for seed in range(300):
            env.reset(seed=seed)
        growth = _rss_mb() - before
    finally:
        env.close()
    # Recreating the blocks with fresh shapes grew ~115 KB a reset (~34 MB here).
    assert growth < 5.0, f"300 resets grew RSS by {growth:.1f} MB"
