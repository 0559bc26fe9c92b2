"""Running a stage's independent items: one after another (local) or as Ray tasks (ray)."""

from __future__ import annotations

import os
from pathlib import Path

from _reproduce.cache import Item, execute

TOOLS = Path(__file__).resolve().parents[1]


class LocalExecutor:
    """Each item in this process, in order."""

    name = "local"

    def map(self, out: Path, items: list[Item]) -> list[tuple[dict, str]]:
        return [execute(out, item) for item in items]


class RayExecutor:
    """Each item a Ray task (one CPU, or one GPU when CUDA is there); Ray is imported here
    only, so the rest of the job runs without it."""

    name = "ray"

    def __init__(self, device: str):
        try:
            import ray
        except ImportError as e:
            raise ValueError("--executor ray needs Ray, which is not installed: pip install "
                             "ray (or use --executor local)") from e
        self.ray = ray
        if not ray.is_initialized():  # else: the caller's instance or cluster, as it is
            ray.init()
        # The tasks import the tools' modules: tools/ by its path here (a local instance) and
        # relative to the working directory (where Ray's uv integration unpacks the repo).
        path = os.pathsep.join(p for p in (str(TOOLS), "tools", os.environ.get("PYTHONPATH"))
                               if p)
        self.runtime_env = {"env_vars": {"PYTHONPATH": path}}
        gpus = ray.cluster_resources().get("GPU", 0)
        self.gpus = 1 if gpus and device != "cpu" else 0

    def map(self, out: Path, items: list[Item]) -> list[tuple[dict, str]]:
        task = self.ray.remote(num_cpus=1, num_gpus=self.gpus,
                               runtime_env=self.runtime_env)(execute)
        return self.ray.get([task.remote(out, item) for item in items])


def make_executor(name: str, device: str) -> LocalExecutor | RayExecutor:
    if name == "local":
        return LocalExecutor()
    if name == "ray":
        return RayExecutor(device)
    raise ValueError(f"--executor must be local or ray, got {name!r}")
