"""The planning shield's cost: one plan (systems/planning_shield.py best_plan) at the default
ShieldParams sizes, on Monte-Carlo layouts grouped by obstacle count.

    python3 benchmarks/bench_shield.py [--layouts 30] [--repeats 5]

Each plan starts from the layout's start at 0.3 m/s, with every obstacle extrapolated at its
velocity at t = 0 over the window (the extrapolation is made before the clock starts, so the
prediction does not change the figure), and its previous plan empty, as at a first trigger.
A plan is made at most once per replan_s (0.25 s) while the shield drives, so the figure says
whether a plan fits inside one 60 Hz step (16.7 ms), as a real-time loop would need.
"""

from __future__ import annotations

import argparse
import statistics
import sys
import time
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parent))

from machine_speed import reference_ms  # noqa: E402

from alphaadj_drake.experiments.layouts import FAMILIES, random_layout  # noqa: E402
from alphaadj_drake.params import RobotParams, ShieldParams  # noqa: E402
from alphaadj_drake.scenarios.schema import ObstacleMotion  # noqa: E402
from alphaadj_drake.systems.planning_shield import best_plan, extrapolated_centers  # noqa: E402

GROUPS = ((0, 5), (6, 10), (11, 99))   # obstacle counts, inclusive
STEP_MS = 1e3 / 60.0


def plan_ms(scenario, params: ShieldParams, robot: RobotParams, repeats: int) -> float:
    """Median wall time of one plan from the scenario's start, ms."""
    motion = ObstacleMotion(scenario.obstacles)
    centers, velocities = motion.states(0.0)
    steps = params.window_knots() * params.knot_steps()
    predicted = extrapolated_centers(centers, velocities, steps + 1)[1:]
    x = np.array([*scenario.start[:3], 0.3, 0.0])
    times = []
    for repeat in range(repeats):
        rng = np.random.default_rng(repeat)
        t0 = time.perf_counter()
        best_plan(x, np.zeros((params.window_knots(), 2)), predicted, motion.radii,
                  np.asarray(scenario.goal, dtype=float), robot, rng,
                  knot_steps=params.knot_steps(), samples=params.samples,
                  iterations=params.iterations, elites=params.elites,
                  clearance_m=params.clearance_m)
        times.append(time.perf_counter() - t0)
    return 1e3 * statistics.median(times)


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__,
                                 formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--layouts", type=int, default=30,
                    help="Monte-Carlo layouts (seeds 0..N-1, families in turn), >= 1")
    ap.add_argument("--repeats", type=int, default=5, help="plans per layout, >= 1")
    args = ap.parse_args(argv)
    if args.layouts < 1 or args.repeats < 1:
        ap.error("--layouts and --repeats must be >= 1")
    params, robot = ShieldParams(mode="sampling"), RobotParams()
    ref = reference_ms()
    by_group: dict[tuple, list] = {g: [] for g in GROUPS}
    for seed in range(args.layouts):
        scenario = random_layout(seed, family=FAMILIES[seed % len(FAMILIES)])
        n = len(scenario.obstacles)
        group = next(g for g in GROUPS if g[0] <= n <= g[1])
        by_group[group].append(plan_ms(scenario, params, robot, args.repeats))
    print(f"| plan ({params.samples} samples x {params.iterations} iterations, "
          f"{params.window_s:g} s window), obstacles | layouts | median | max of the layouts' "
          f"medians | inside one 60 Hz step ({STEP_MS:.1f} ms) |")
    print("| --- | --- | --- | --- | --- |")
    for (lo, hi), values in by_group.items():
        if values:
            median = statistics.median(values)
            print(f"| {lo}{'-' + str(hi) if hi < 99 else '+'} | {len(values)} | {median:.1f} ms | "
                  f"{max(values):.1f} ms | {'met' if median <= STEP_MS else 'missed'} |")
    print(f"machine ref {ref:.1f} ms (benchmarks/machine_speed.py), {reference_ms():.1f} ms after")
    return 0


if __name__ == "__main__":
    sys.exit(main())
