"""The shared process pool: results, errors, and a worker that dies."""

import os

from alphaadj_drake.experiments.pool import WORKER_DIED, map_unordered


def _work(x):
    if x == 2:
        os._exit(1)          # the worker process dies, every time it gets this item
    if x == 3:
        raise ValueError("bad item 3")
    return 10 * x


def test_results_errors_and_a_dying_worker_are_each_reported_once():
    out = {item: (result, error) for item, result, error in map_unordered(_work, [1, 2, 3, 4],
                                                                         jobs=2)}
    assert sorted(out) == [1, 2, 3, 4]
    assert out[1] == (10, None) and out[4] == (40, None)
    assert out[3][0] is None and isinstance(out[3][1], ValueError)
    assert out[2][0] is None and str(out[2][1]) == WORKER_DIED


def test_workers_run_more_tasks_where_memory_allows_within_the_bounds():
    from alphaadj_drake.experiments import pool

    # 24 GiB free, 2 workers: a 4 GiB cap each, over 40 MB a task.
    assert pool.tasks_per_worker(2, 24 * 1024) == 4096 // pool.LEAK_PER_TASK_MB
    assert pool.tasks_per_worker(16, 48 * 1024) == 1536 // pool.LEAK_PER_TASK_MB
    assert pool.tasks_per_worker(2, 1000) == pool.MIN_TASKS_PER_WORKER
    assert pool.tasks_per_worker(1, 10**7) == pool.WORKER_MEMORY_CAP_MB // pool.LEAK_PER_TASK_MB
    for unknown in (0.0, -5.0, float("nan")):
        assert pool.tasks_per_worker(2, unknown) == pool.MIN_TASKS_PER_WORKER
    avail = pool.available_memory_mb()
    assert avail is None or avail > 0
