"""Running benchmark jobs in worker processes, with a callback as each one finishes."""

from __future__ import annotations

from collections.abc import Callable, Sequence
from concurrent.futures import ProcessPoolExecutor, as_completed
from typing import Any, TypeVar

J = TypeVar("J")


def run_jobs(
    jobs: Sequence[J],
    run_job: Callable[[J], Any],
    workers: int,
    finished: Callable[[int, J, Any], None],
) -> None:
    """``finished(k, job, result)`` for each job as it completes (k = 1, 2, ...): in this
    process when ``workers`` is 1 or there is one job, else in a pool of ``workers`` processes
    (``run_job`` must then be a module-level function, picklable with its jobs)."""
    if workers == 1 or len(jobs) <= 1:
        for k, job in enumerate(jobs, 1):
            finished(k, job, run_job(job))
        return
    with ProcessPoolExecutor(min(workers, len(jobs))) as pool:
        futures = {pool.submit(run_job, job): job for job in jobs}
        for k, future in enumerate(as_completed(futures), 1):
            finished(k, futures[future], future.result())
