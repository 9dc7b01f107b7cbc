"""Worker processes for the searches and refinements that run side by side, and the
job server through which the plans of several processes share one machine's cores."""
from __future__ import annotations

import math
import multiprocessing
import os
import signal
from concurrent.futures import Future, ProcessPoolExecutor
from pathlib import Path

#: Environment variable naming a job server (:class:`JobServer`): the path of its FIFO.
JOBSERVER_ENV = "FIBERPOS_JOBSERVER"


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


class JobServer:
    """Cores shared by the plans of several processes on one machine (GNU make's job
    server, FIFO style): a named pipe holding one byte per core that no process is
    using. Every process has its own core; a pool takes bytes before it starts more
    processes than that and gives them back when it closes. A process that dies
    holding bytes loses them: the cores then stay unused, which only costs speed.

    A batch on a local cluster creates one (:meth:`create`) and names it to its
    workers in :data:`JOBSERVER_ENV`; :class:`Workers` finds it there."""

    def __init__(self, path: str | Path) -> None:
        self.path = str(path)
        self.held: int | None = None

    @classmethod
    def create(cls, directory: str | Path, tokens: int = 0) -> JobServer:
        """A new job server in ``directory`` holding ``tokens`` free cores, until
        :meth:`close` (a pipe keeps its bytes only while somebody has it open)."""
        path = Path(directory) / "jobserver.fifo"
        os.mkfifo(path, 0o600)
        server = cls(path)
        server.held = server._open()
        server.give(tokens)
        return server

    def close(self) -> None:
        """Close the job server made by :meth:`create`: its free cores are gone."""
        if self.held is not None:
            os.close(self.held)
            self.held = None

    def __enter__(self) -> JobServer:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()

    @classmethod
    def from_env(cls) -> JobServer | None:
        """The job server named in :data:`JOBSERVER_ENV`, if any."""
        path = os.environ.get(JOBSERVER_ENV)
        return cls(path) if path else None

    def _open(self) -> int:
        # Read-write: opening a FIFO so never blocks, whoever else has it open.
        return os.open(self.path, os.O_RDWR | os.O_NONBLOCK)

    def take(self, most: int) -> int:
        """Take up to ``most`` free cores without waiting; the number taken (0 when
        none is free or the job server is gone)."""
        if most < 1:
            return 0
        try:
            fd = self._open()
        except OSError:
            return 0
        try:
            return len(os.read(fd, most))
        except BlockingIOError:         # empty: every core is in use
            return 0
        finally:
            os.close(fd)

    def give(self, count: int) -> None:
        """Give ``count`` cores back (or add them)."""
        if count < 1:
            return
        try:
            fd = self._open()
        except OSError:
            return                      # the batch that made it has ended
        try:
            os.write(fd, b"+" * count)
        finally:
            os.close(fd)


class Workers:
    """A process pool of up to ``count`` workers, started on the first ``submit``
    (none with ``count`` 1, or inside a daemonic process such as a Dask worker, which
    may not start children). With a job server (``jobserver``, by default the one
    named in the environment, if any) the pool has one process more than the cores
    it could take from it, and where it could take none the jobs run in this process;
    without one, ``count`` processes. Use as a context manager, or ``close`` it.
    How many processes run never changes what the jobs return."""

    def __init__(self, count: int, jobserver: JobServer | None = None) -> None:
        self.count = 1 if multiprocessing.current_process().daemon else count
        self.jobserver = (jobserver or JobServer.from_env()) if self.count > 1 else None
        self.taken = 0
        self.executor: ProcessPoolExecutor | None = None

    def size(self) -> int:
        """The processes the pool has, or would start now: while it has not started,
        this takes what free cores the job server has (up to ``count`` less one)."""
        if self.executor is None and self.jobserver is not None:
            self.taken += self.jobserver.take(self.count - 1 - self.taken)
        return self.count if self.jobserver is None else 1 + self.taken

    def parallel(self, jobs: int, at_least: int = 2) -> bool:
        """Whether ``jobs`` jobs are worth running in the workers."""
        return self.count > 1 and jobs >= at_least and self.size() > 1

    def submit(self, fn, *args) -> Future:
        if self.executor is None:
            self.executor = ProcessPoolExecutor(self.size(),
                                                mp_context=multiprocessing.get_context("fork"),
                                                initializer=_worker_start)
        return self.executor.submit(fn, *args)

    def _release(self) -> None:
        if self.jobserver is not None:
            self.jobserver.give(self.taken)
        self.taken = 0

    def abandon(self) -> None:
        """Drop the jobs submitted so far: those not started are cancelled, the
        worker processes running the others are stopped, and the next ``submit``
        starts a new pool (for results no longer wanted that would hold the
        workers up: a tier of the catch-up that failed)."""
        if self.executor is None:
            self._release()
            return
        # (ProcessPoolExecutor keeps its processes by pid; it cannot stop them.)
        processes = list((getattr(self.executor, "_processes", None) or {}).values())
        self.executor.shutdown(wait=False, cancel_futures=True)
        for process in processes:
            process.terminate()
        for process in processes:
            process.join()
        self.executor = None
        self._release()

    def close(self) -> None:
        if self.executor is not None:
            self.executor.shutdown()
            self.executor = None
        self._release()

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
