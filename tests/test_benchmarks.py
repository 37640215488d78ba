"""The benchmarks' own plumbing: what they record from the package's code paths."""

import sys
from pathlib import Path

import numpy as np

BENCHMARKS = Path(__file__).resolve().parents[1] / "benchmarks"


def test_bench_control_records_every_qp_input_of_a_heading_rollout():
    # bench_control wraps solve_cbf_qp to record a rollout's states; a signature change of
    # solve_cbf_qp must not break it (it did once: the slack_weights argument).
    sys.path.insert(0, str(BENCHMARKS))
    try:
        import bench_control
    finally:
        sys.path.remove(str(BENCHMARKS))
    states = bench_control.rollout_qp_states()
    assert len(states) > 1000
    p, u_nom, centers, velocities, radii, alpha = states[0]
    assert p.shape == (2,) and u_nom.shape == (2,) and centers.shape == velocities.shape
    assert np.isfinite(alpha)
    t_qp, t_exact, binding, _ = bench_control.time_qp(states[:50], len(radii), passes=1)
    assert t_qp.shape == (1, 50) and np.all(t_qp > 0) and binding.shape == (50,)
