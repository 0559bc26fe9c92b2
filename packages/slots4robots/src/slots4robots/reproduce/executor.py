"""Running a stage's independent items: in this process or worker processes (local), or as
Ray tasks (ray). An executor that runs items side by side (``concurrent``) lets independent
stages run at once too; it runs an item asked for twice (two stages need it) once."""

from __future__ import annotations

import multiprocessing
import os
import threading
import time
from concurrent.futures import Future, ProcessPoolExecutor
from pathlib import Path
from typing import Any

from slots4robots.reproduce.cache import Item, cached_result, execute


class _Shared:
    """Items submitted once per job: a key already running is waited for, not started again
    in the same folder; a key found done is reported cached."""

    concurrent = True

    def __init__(self):
        self._lock = threading.Lock()
        self._running: dict[str, Any] = {}

    def map(self, out: Path, items: list[Item]) -> list[tuple[dict, str]]:
        handles: dict[str, Any] = {}
        with self._lock:
            for item in items:
                if item.key in handles or cached_result(out, item) is not None:
                    continue
                if item.key not in self._running:
                    self._running[item.key] = self._submit(out, item)
                handles[item.key] = self._running[item.key]
        return [self._result(handles[item.key]) if item.key in handles
                else (cached_result(out, item), "cached") for item in items]

    def _submit(self, out: Path, item: Item) -> Any:
        raise NotImplementedError

    def _result(self, handle: Any) -> tuple[dict, str]:
        raise NotImplementedError

    def close(self) -> None:
        pass


class LocalExecutor(_Shared):
    """The items on this machine: one after another in this process (jobs=1), or ``jobs``
    side by side in worker processes that share the cores (cpus // jobs threads each),
    started once for the job."""

    name = "local"

    def __init__(self, jobs: int = 1):
        if jobs < 1:
            raise ValueError(f"--jobs must be >= 1, got {jobs}")
        super().__init__()
        self.jobs = jobs
        self.concurrent = jobs > 1
        self._pool: ProcessPoolExecutor | None = None

    def map(self, out: Path, items: list[Item]) -> list[tuple[dict, str]]:
        if not self.concurrent:
            return [execute(out, item) for item in items]
        return super().map(out, items)

    def _submit(self, out: Path, item: Item) -> Future:
        if self._pool is None:
            threads = max(1, (os.cpu_count() or 1) // self.jobs)
            # spawn: a forked torch with its threads started can deadlock
            self._pool = ProcessPoolExecutor(
                self.jobs, mp_context=multiprocessing.get_context("spawn"),
                initializer=_job_process, initargs=(threads, os.getpid()))
        return self._pool.submit(execute, out, item)

    def _result(self, handle: Future) -> tuple[dict, str]:
        return handle.result()

    def close(self) -> None:
        if self._pool is not None:
            self._pool.shutdown(cancel_futures=True)
            self._pool = None


def _job_process(threads: int, job: int) -> None:
    """A job process: its share of the cores, and it ends with the job (a killed job leaves
    no worker training on into the folder a rerun writes)."""
    os.environ["OMP_NUM_THREADS"] = os.environ["MKL_NUM_THREADS"] = str(threads)
    import torch

    torch.set_num_threads(threads)
    threading.Thread(target=_end_with, args=(job,), daemon=True).start()


def _end_with(job: int) -> None:
    """Exit when the job process is gone (its pid is no longer this one's parent). Polled:
    the kernel's parent-death signal follows the thread that started the worker, and the
    job's stages start workers from threads that end before the workers should."""
    while os.getppid() == job:
        time.sleep(1)
    os._exit(1)


class RayExecutor(_Shared):
    """Each item a Ray task (one CPU, or one GPU when CUDA is there); Ray is imported here
    only, so the rest of the job runs without it."""

    name = "ray"

    def __init__(self, device: str):
        try:
            import ray
        except ImportError as e:
            raise ValueError("--executor ray needs Ray, which is not installed: pip install "
                             "ray (or use --executor local)") from e
        super().__init__()
        self.ray = ray
        if not ray.is_initialized():  # else: the caller's instance or cluster, as it is
            ray.init()
        # the tasks import slots4robots, installed in the workers' environment as here
        gpus = ray.cluster_resources().get("GPU", 0)
        self.task = ray.remote(num_cpus=1, num_gpus=1 if gpus and device != "cpu" else 0
                               )(execute)

    def _submit(self, out: Path, item: Item) -> Any:
        return self.task.remote(out, item)

    def _result(self, handle: Any) -> tuple[dict, str]:
        return self.ray.get(handle)


def make_executor(name: str, device: str, jobs: int = 1) -> LocalExecutor | RayExecutor:
    if name == "local":
        return LocalExecutor(jobs)
    if name == "ray":
        return RayExecutor(device)
    raise ValueError(f"--executor must be local or ray, got {name!r}")
