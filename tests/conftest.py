"""Settings of every test process."""

import os

if os.environ.get("PYTEST_XDIST_WORKER"):
    # two workers share the two cores: torch on one thread each, not two apiece fighting
    # (set before torch is imported, which reads it once)
    os.environ.setdefault("OMP_NUM_THREADS", "1")
