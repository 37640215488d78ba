"""The verified CBF-QP against the exact 2-D solver (tests/qp_reference.py) on random states.

    python3 benchmarks/bench_qp_verify.py [--states 10000] [--seed 0]

Three programs, each on --states random states (tests/qp_reference.random_state, 1-20
obstacles): the paper's (cone only), the executable mode's (wheel box, no cone: it lies inside), and the
paper's with Clarabel stalled (max_iter 2, as when it stops at its iteration limit) so that
every solve goes to SCS. Prints per program: how many states the exact solver finds feasible,
the false fallbacks (feasible, yet not SOLVED: goal 0), the largest error against the exact
optimum (goal <= 1e-5 m/s), how often SCS answered, what the infeasible states reported, and
the solve time of the states that reach a solver.
"""

from __future__ import annotations

import argparse
import collections
import sys
import time
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parents[1] / "tests"))

from qp_reference import (  # noqa: E402
    exact_cbf_qp,
    exact_cbf_qp_in_box,
    random_state,
    random_wheel_state,
)

from alphaadj_drake.params import AlphaAdjParams  # noqa: E402
from alphaadj_drake.systems.cbf_qp_controller import (  # noqa: E402
    VERIFY_TOL_MPS,
    CbfQp,
    QpSolver,
    QpStatus,
    WheelLimits,
    cbf_constraints,
    solve_cbf_qp,
)

OBSTACLE_COUNTS = (1, 2, 4, 8, 20)


def run(label: str, states: int, seed: int, *, executable: bool = False,
        clarabel_options=None) -> dict:
    params = AlphaAdjParams()
    v_max, lookahead = params.cbf.v_max, params.unicycle.lookahead
    r = params.robot
    limits = WheelLimits(min(r.v_max, v_max), r.omega_max, r.accel_max, r.yaw_accel_max)
    cone = np.hypot(limits.v_max, lookahead * limits.omega_max) if executable else v_max
    rng = np.random.default_rng(seed)
    # As CbfQpController builds them: the executable programs leave out the cone (the box lies
    # inside it); the exact solver still gets the cone.
    qps = {n: CbfQp(n, cone, wheel_box=executable, lorentz_cone=not executable,
                    clarabel_options=clarabel_options)
           for n in OBSTACLE_COUNTS}
    stats = collections.Counter()
    infeasible_status = collections.Counter()
    worst_error, worst_violation, times = 0.0, 0.0, []
    for i in range(states):
        n = OBSTACLE_COUNTS[i % len(OBSTACLE_COUNTS)]
        p, u_nom, c, v, radii, alpha = random_state(rng, n, v_max)
        box = random_wheel_state(rng, limits, lookahead)[2] if executable else None
        qp = qps[n]
        t0 = time.perf_counter()
        u, status = solve_cbf_qp(qp, p, u_nom, c, v, radii, alpha, box)
        dt = time.perf_counter() - t0
        A, b = cbf_constraints(p, c, v, radii, alpha)
        exact = (exact_cbf_qp_in_box(u_nom, A, b, cone, box) if executable
                 else exact_cbf_qp(u_nom, A, b, cone))
        if qp.last_solver != QpSolver.NONE or status != QpStatus.SOLVED:
            times.append(dt)
            stats["reach a solver"] += 1
        stats[f"answered by {qp.last_solver.name}"] += 1
        if exact is None:
            stats["infeasible (exact)"] += 1
            infeasible_status[status.name] += 1
            if status == QpStatus.SOLVED:   # feasible within the check's tolerance only
                norms = np.linalg.norm(A, axis=1)
                worst_violation = max(worst_violation, float(np.max((b - A @ u) / norms)))
            continue
        stats["feasible (exact)"] += 1
        if status != QpStatus.SOLVED:
            stats["false fallbacks"] += 1
            continue
        worst_error = max(worst_error, float(np.max(np.abs(u - exact))))
    times = np.array(times) * 1e6
    return {"label": label, "stats": stats, "infeasible": infeasible_status,
            "worst_error": worst_error, "worst_violation": worst_violation, "times_us": times}


def report(r: dict) -> None:
    s = r["stats"]
    print(f"## {r['label']}")
    print(f"  states {sum(v for k, v in s.items() if k.startswith('answered'))}: "
          f"feasible {s['feasible (exact)']}, infeasible {s['infeasible (exact)']}, "
          f"reach a solver {s['reach a solver']}")
    print(f"  false fallbacks: {s['false fallbacks']} (goal 0)")
    print(f"  max |u - exact| over feasible states: {r['worst_error']:.2e} m/s (goal <= 1e-5)")
    print(f"  answered by Clarabel {s['answered by CLARABEL']}, by SCS {s['answered by SCS']}, "
          f"by neither {s['answered by NONE']} (u_nom feasible, or a brake); a relaxed "
          "fallback's solver counts too")
    print(f"  infeasible states reported: {dict(r['infeasible'])}; where SOLVED, the worst "
          f"row violation {r['worst_violation']:.1e} m/s (check tolerance {VERIFY_TOL_MPS:g})")
    t = r["times_us"]
    if len(t):
        print(f"  solve time of the states that reach a solver: median {np.median(t):.1f} us, "
              f"p99 {np.percentile(t, 99):.1f} us, max {np.max(t):.0f} us")


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--states", type=int, default=10000)
    ap.add_argument("--seed", type=int, default=0)
    args = ap.parse_args(argv)
    if args.states < 1:
        ap.error("--states must be >= 1")
    results = [run("paper's program (cone)", args.states, args.seed),
               run("executable mode (wheel box; the cone only in the exact solver)", args.states, args.seed + 1,
                   executable=True),
               run("Clarabel stalled (max_iter 2): SCS answers", args.states, args.seed + 2,
                   clarabel_options={"max_iter": 2})]
    for r in results:
        report(r)
    bad = sum(r["stats"]["false fallbacks"] for r in results)
    worst = max(r["worst_error"] for r in results)
    print(f"verdict: {bad} false fallbacks, max error {worst:.2e} m/s: "
          f"{'PASS' if bad == 0 and worst <= 1e-5 else 'FAIL'}")
    return 0 if bad == 0 and worst <= 1e-5 else 1


if __name__ == "__main__":
    sys.exit(main())
