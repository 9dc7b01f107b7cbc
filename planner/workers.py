"""Worker processes for the searches and refinements that run side by side."""
from __future__ import annotations

import math
import multiprocessing
import os
import signal
from concurrent.futures import Future, ProcessPoolExecutor
from pathlib import Path


def available_cores() -> int:
    """The cores this process may use: its CPU affinity, capped by a cgroup CPU quota
    (``cpu.max``, as in containers and batch schedulers), at least 1."""
    try:
        cores = len(os.sched_getaffinity(0))
    except (AttributeError, OSError):
        cores = os.cpu_count() or 1
    try:
        quota, period = Path("/sys/fs/cgroup/cpu.max").read_text().split()[:2]
        if quota != "max":
            cores = min(cores, math.ceil(int(quota) / int(period)))
    except (OSError, ValueError):
        pass
    return max(1, cores)


def _worker_start() -> None:
    """In each worker process: Ctrl-C is the parent's to handle (it stops the pool),
    and SIGTERM ends the worker quietly, whatever handlers the parent had."""
    signal.signal(signal.SIGINT, signal.SIG_IGN)
    signal.signal(signal.SIGTERM, signal.SIG_DFL)


class Workers:
    """A process pool of ``count`` workers, started on the first ``submit`` (none
    with ``count`` 1, or inside a daemonic process such as a Dask worker, which
    may not start children). Use as a context manager, or ``close`` it."""

    def __init__(self, count: int) -> None:
        self.count = 1 if multiprocessing.current_process().daemon else count
        self.executor: ProcessPoolExecutor | None = None

    def parallel(self, jobs: int, at_least: int = 2) -> bool:
        """Whether ``jobs`` jobs are worth running in the workers."""
        return self.count > 1 and jobs >= at_least

    def submit(self, fn, *args) -> Future:
        if self.executor is None:
            self.executor = ProcessPoolExecutor(self.count,
                                                mp_context=multiprocessing.get_context("fork"),
                                                initializer=_worker_start)
        return self.executor.submit(fn, *args)

    def abandon(self) -> None:
        """Drop the jobs submitted so far: those not started are cancelled, the
        worker processes running the others are stopped, and the next ``submit``
        starts a new pool (for results no longer wanted that would hold the
        workers up: a tier of the catch-up that failed)."""
        if self.executor is None:
            return
        # (ProcessPoolExecutor keeps its processes by pid; it cannot stop them.)
        processes = list((getattr(self.executor, "_processes", None) or {}).values())
        self.executor.shutdown(wait=False, cancel_futures=True)
        for process in processes:
            process.terminate()
        for process in processes:
            process.join()
        self.executor = None

    def close(self) -> None:
        if self.executor is not None:
            self.executor.shutdown()
            self.executor = None

    def __enter__(self) -> Workers:
        return self

    def __exit__(self, kind, exc, tb) -> None:
        if kind is not None and not issubclass(kind, Exception):
            self.abandon()               # interrupted: stop the workers, do not wait
        else:
            self.close()


def run_all(workers: Workers | None, fn, calls: list[tuple]) -> list:
    """``fn(*args)`` for each ``args`` of ``calls``, the results in their order:
    side by side in ``workers`` where there are several calls (see
    :meth:`Workers.parallel`), else one after another in this process."""
    if workers is not None and workers.parallel(len(calls)):
        return [job.result() for job in [workers.submit(fn, *args) for args in calls]]
    return [fn(*args) for args in calls]
