"""Worker processes: calls run side by side give what one process gives."""
from __future__ import annotations

from planner.workers import Workers, run_all


def test_run_all_gives_the_results_in_order_in_workers_and_in_one_process():
    calls = [(2, 10), (3, 2), (5, 3)]
    with Workers(2) as workers:
        side_by_side = run_all(workers, pow, calls)
        assert workers.executor is not None, "no worker process ran"
    with Workers(2) as workers:
        assert run_all(workers, pow, calls[:1]) == [1024]     # one call: here
        assert workers.executor is None
    assert side_by_side == run_all(None, pow, calls) == [1024, 9, 125]


def test_abandoned_jobs_stop_and_the_next_job_runs_at_once():
    """Two jobs of 60 s run and a third waits: abandoned, none of them gives a
    result (cancelled, or failed with its worker stopped), and a job submitted
    next runs in a new pool without waiting for them."""
    import time
    with Workers(2) as workers:
        jobs = [workers.submit(time.sleep, 60) for _ in range(3)]
        time.sleep(0.5)
        t0 = time.perf_counter()
        workers.abandon()
        assert workers.executor is None
        assert all(job.cancelled() or job.exception(timeout=10) is not None for job in jobs)
        assert workers.submit(pow, 2, 5).result(timeout=30) == 32
        assert time.perf_counter() - t0 < 30
