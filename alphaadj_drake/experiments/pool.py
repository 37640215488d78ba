"""The one process pool of the batch runs (reproduce's runner and the Monte-Carlo).

Spawn-context workers (pydrake is not fork-safe once renderers exist), one thread each
unless told otherwise, Ctrl-C left to the parent, one restart if a worker dies.
"""

from __future__ import annotations

import concurrent.futures as cf
import multiprocessing
import os
import signal
from collections.abc import Callable, Iterable, Iterator
from typing import Any, Optional

import psutil

WORKER_DIED = "worker process died (twice)"
# A rollout leaves up to about 35 MB behind in its process (a warehouse scene's diagram is
# never freed; the toy one leaks 3 MB), so a pool is replaced after tasks_per_worker() items
# per worker. Each new pool costs its workers' start (imports, model load: about 3 s), so the
# count follows the memory there is. (ProcessPoolExecutor's max_tasks_per_child hung here on
# Python 3.11.)
LEAK_PER_TASK_MB = 40
WORKER_MEMORY_CAP_MB = 4096          # what one worker may grow to before it is replaced
MIN_TASKS_PER_WORKER = 20


def available_memory_mb() -> Optional[float]:
    """The memory available to new processes (psutil's ``available``), MB; None if unknown."""
    try:
        return psutil.virtual_memory().available / 2**20
    except (OSError, RuntimeError, AttributeError):   # psutil's errors on odd platforms
        return None


def tasks_per_worker(jobs: int, available_mb: Optional[float] = None) -> int:
    """Items a worker runs before its pool is replaced: half the available memory shared by
    ``jobs`` workers, at most WORKER_MEMORY_CAP_MB each, over LEAK_PER_TASK_MB a task."""
    available_mb = available_memory_mb() if available_mb is None else available_mb
    if available_mb is None or not available_mb > 0:
        return MIN_TASKS_PER_WORKER
    budget = min(WORKER_MEMORY_CAP_MB, 0.5 * available_mb / max(1, jobs))
    return int(max(MIN_TASKS_PER_WORKER, budget // LEAK_PER_TASK_MB))


def init_worker(threads: int, then: Optional[Callable] = None, then_args: tuple = ()) -> None:
    """Each worker: Ctrl-C is the parent's to handle (it stops the workers), ``threads``
    threads per numeric library, the model hub offline; then ``then(*then_args)``."""
    signal.signal(signal.SIGINT, signal.SIG_IGN)
    os.environ.setdefault("OMP_NUM_THREADS", str(threads))
    os.environ.setdefault("MKL_NUM_THREADS", str(threads))
    os.environ.setdefault("HF_HUB_OFFLINE", "1")
    if then is not None:
        then(*then_args)


def stop_workers(pool: cf.ProcessPoolExecutor) -> None:
    """Cancel what is queued and end the running work now."""
    kill = getattr(pool, "kill_workers", None)  # Python >= 3.14
    # Before 3.14 there is no public way; shutdown() forgets the processes, so take them first.
    procs = [] if kill else list((getattr(pool, "_processes", None) or {}).values())
    if kill is not None:
        kill()
    for proc in procs:
        proc.terminate()
    pool.shutdown(wait=False, cancel_futures=True)


def map_unordered(fn: Callable, items: Iterable, *, jobs: int,
                  initializer: Optional[Callable] = None, initargs: tuple = (),
                  threads: Optional[int] = None) -> Iterator[tuple[Any, Any, Optional[Exception]]]:
    """Yield (item, fn(item), None) as each item finishes, or (item, None, error) where fn
    raised. Items whose worker died run again on a fresh pool, then alone; an item whose own
    worker dies then is yielded with a RuntimeError(WORKER_DIED). An exception in the caller
    (Ctrl-C) stops the workers at once."""
    pending = list(items)
    if threads is None:
        threads = max(1, (os.cpu_count() or 1) // max(1, jobs))
    init = (threads, initializer, tuple(initargs))
    # Chunks on fresh pools (bounded memory), the broken items once more on a shared pool, then
    # each still broken alone, so an item that only shared a pool with the one that kills its
    # worker is not blamed for it.
    chunk = max(1, jobs * tasks_per_worker(jobs))
    broken = []
    for start in range(0, len(pending), chunk):
        part = pending[start:start + chunk]
        broken += yield from _round(fn, part, min(jobs, len(part)), init)
    pending = yield from _round(fn, broken, min(jobs, len(broken)), init)
    for item in pending:
        left = yield from _round(fn, [item], 1, init)
        for dead in left:
            yield dead, None, RuntimeError(WORKER_DIED)


def _round(fn, items, jobs, init):
    """One pool over ``items``; yields what finished and returns the items whose worker died."""
    if not items:
        return []
    pool = cf.ProcessPoolExecutor(max_workers=jobs, initializer=init_worker, initargs=init,
                                  mp_context=multiprocessing.get_context("spawn"))
    broken = []
    try:
        futures = {pool.submit(fn, item): item for item in items}
        for fut in cf.as_completed(futures):
            item = futures[fut]
            try:
                result = fut.result()
            except cf.process.BrokenProcessPool:
                broken.append(item)
                continue
            except Exception as e:  # fn raised, or its result did not pickle
                yield item, None, e
                continue
            yield item, result, None
    except BaseException:
        stop_workers(pool)
        raise
    pool.shutdown(wait=True)
    return broken
