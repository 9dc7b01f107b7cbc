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
