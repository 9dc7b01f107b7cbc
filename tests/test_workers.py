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


def test_a_job_server_lends_its_free_cores_and_gets_them_back(tmp_path):
    """A pool takes from the job server only the cores it may use beyond its own,
    runs its jobs here where it could take none, and gives every core back when it
    closes (the results are the same either way)."""
    from planner.workers import JobServer

    calls = [(2, 10), (3, 2), (5, 3)]
    with JobServer.create(tmp_path, tokens=0) as server:
        with Workers(4, server) as workers:
            assert not workers.parallel(3)                    # nothing free: here
            assert run_all(workers, pow, calls) == [1024, 9, 125]
            assert workers.executor is None
            server.give(2)                                    # two workers idle now
            assert workers.parallel(3) and workers.size() == 3
            assert run_all(workers, pow, calls) == [1024, 9, 125]
            assert workers.executor is not None
            assert server.take(5) == 0                        # both lent out
        assert server.take(5) == 2                            # ... and back
        server.give(1)
        with Workers(1, server) as workers:                   # one process: takes none
            assert not workers.parallel(3)
        assert server.take(5) == 1


def test_a_job_server_keeps_its_cores_only_while_open(tmp_path):
    """Free cores live in the pipe while the job server that made it is open; once
    it is closed or gone, pools find none and run their jobs here."""
    from planner.workers import JobServer

    server = JobServer.create(tmp_path, tokens=3)
    other = JobServer(server.path)                           # as a worker sees it
    assert other.take(2) == 2
    other.give(2)
    server.close()
    assert other.take(3) == 0
    (tmp_path / "jobserver.fifo").unlink()
    with Workers(2, JobServer(tmp_path / "jobserver.fifo")) as workers:
        assert not workers.parallel(2)
        assert run_all(workers, pow, [(2, 3), (3, 3)]) == [8, 27]
