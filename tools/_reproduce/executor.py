"""Running a stage's independent items: in this process or worker processes (local), or as
Ray tasks (ray)."""

from __future__ import annotations

import contextlib
import ctypes
import multiprocessing
import os
import signal
from concurrent.futures import ProcessPoolExecutor
from pathlib import Path

from _reproduce.cache import Item, cached_result, execute

TOOLS = Path(__file__).resolve().parents[1]


class LocalExecutor:
    """The items on this machine: one after another in this process (jobs=1), or ``jobs``
    side by side in worker processes that share the cores (cpus // jobs threads each)."""

    name = "local"

    def __init__(self, jobs: int = 1):
        if jobs < 1:
            raise ValueError(f"--jobs must be >= 1, got {jobs}")
        self.jobs = jobs

    def map(self, out: Path, items: list[Item]) -> list[tuple[dict, str]]:
        todo = [item for item in items if cached_result(out, item) is None]
        if self.jobs == 1 or len(todo) < 2:
            return [execute(out, item) for item in items]
        threads = max(1, (os.cpu_count() or 1) // self.jobs)
        # spawn: a forked torch with its threads started can deadlock
        with ProcessPoolExecutor(min(self.jobs, len(todo)), initializer=_job_process,
                                 initargs=(threads,),
                                 mp_context=multiprocessing.get_context("spawn")) as pool:
            futures = {item.key: pool.submit(execute, out, item) for item in todo}
            return [futures[item.key].result() if item.key in futures
                    else (cached_result(out, item), "cached") for item in items]


def _job_process(threads: int) -> None:
    """A job process: its share of the cores, and it ends with the job (a killed job leaves
    no worker training on into the folder a rerun writes)."""
    os.environ["OMP_NUM_THREADS"] = os.environ["MKL_NUM_THREADS"] = str(threads)
    import torch

    torch.set_num_threads(threads)
    # not Linux (no libc.so.6): the worker still ends, when the job's queue closes
    with contextlib.suppress(OSError, AttributeError):
        ctypes.CDLL("libc.so.6", use_errno=True).prctl(1, signal.SIGKILL)  # PR_SET_PDEATHSIG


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


def make_executor(name: str, device: str, jobs: int = 1) -> LocalExecutor | RayExecutor:
    if name == "local":
        return LocalExecutor(jobs)
    if name == "ray":
        return RayExecutor(device)
    raise ValueError(f"--executor must be local or ray, got {name!r}")
