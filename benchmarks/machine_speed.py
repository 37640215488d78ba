"""A fixed CPU workload, timed beside the figures, so that runs on a noisy machine compare.

    python3 benchmarks/machine_speed.py     # prints the reference time

The same work takes 8 to 19 ms on the 2-core development machine from one minute to the next;
a figure measured when this reads high was measured on a slow machine, not slow code.
"""

from __future__ import annotations

import math
import statistics
import time

import numpy as np


def _workload() -> float:
    # Plain float math and small numpy calls: the mix of a control step's Python code.
    acc = 0.0
    a = np.linspace(0.0, 1.0, 8)
    for i in range(40_000):
        x = 1e-4 * i
        acc += math.hypot(x, 1.0 - x) + math.atan2(x, 1.0)
        if i % 20 == 0:
            acc += float((a * x).sum())
    return acc


def reference_ms(repeats: int = 5) -> float:
    """Median wall time of the workload, ms."""
    times = []
    for _ in range(repeats):
        t0 = time.perf_counter()
        _workload()
        times.append(time.perf_counter() - t0)
    return 1e3 * statistics.median(times)


if __name__ == "__main__":
    print(f"machine reference workload: {reference_ms(9):.2f} ms (median of 9)")
