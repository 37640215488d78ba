"""Monte-Carlo safety of AlphaAdj over random layouts, with a SceneGraph cross-check.

    python3 benchmarks/monte_carlo.py --layouts 1000

Each layout (seeds 0..N-1) has 1-6 cylinders (radius 0.2-0.5 m) between the start and the
goal, static, SinusoidY or Linear; AlphaAdj with the embedded RGB model and modeled latency
(falls back to the oracle, and says so, if the embedded weights do not load); env 'toy' by
default (the camera sees the toy floor; the warehouse is slower to render). Spread over a
spawn-context process pool (--jobs 2). Prints the outcomes, the collision rate, the
QP-failure rate (steps and rollouts with qp_status != 0), the minimum h and clearance, the
SceneGraph signed-distance cross-check on sampled states, and an analysis of every collision
(seed, obstacle, motion, speeds, alpha, QP status in the last second). About 1.5-2 s per
layout per core on the project machine: 1000 layouts take 13-17 min on 2 cores.
"""

from __future__ import annotations

import argparse
import dataclasses as dc
import json
import os
import sys
import time

os.environ.setdefault("HF_HUB_OFFLINE", "1")
os.environ.setdefault("OMP_NUM_THREADS", "1")

from alphaadj_drake.experiments.monte_carlo import (  # noqa: E402
    format_summary,
    resolve_risk,
    run_monte_carlo,
    summarize,
)
from alphaadj_drake.scenarios.schema import ENVIRONMENTS  # noqa: E402


def main(argv=None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--layouts", type=int, default=1000)
    parser.add_argument("--first-seed", type=int, default=0)
    parser.add_argument("--jobs", type=int, default=2)
    parser.add_argument("--risk", default="embedded", help="embedded | oracle | ...")
    parser.add_argument("--env", choices=ENVIRONMENTS, default="toy")
    parser.add_argument("--method", default="alphaadj")
    parser.add_argument("--xcheck-states", type=int, default=4,
                        help="seeded extra states per layout for the SceneGraph check")
    parser.add_argument("--json", default=None, metavar="FILE",
                        help="also write the summary and per-layout rows as JSON")
    args = parser.parse_args(argv)
    if args.layouts < 1 or args.jobs < 1:
        parser.error("--layouts and --jobs must be >= 1")

    risk, note = resolve_risk(args.risk)
    print(f"risk {risk}{' (' + note + ')' if note else ''}; env {args.env}; method "
          f"{args.method}; latency modeled; {args.layouts} layouts from seed {args.first_seed}; "
          f"{args.jobs} processes", flush=True)
    started, done = time.perf_counter(), [0]

    def progress(_):
        done[0] += 1
        if done[0] % 50 == 0 or done[0] == args.layouts:
            rate = done[0] / (time.perf_counter() - started)
            print(f"  {done[0]}/{args.layouts} layouts, {rate:.2f}/s", file=sys.stderr,
                  flush=True)

    results = run_monte_carlo(range(args.first_seed, args.first_seed + args.layouts), risk=risk,
                              env=args.env, jobs=args.jobs, method=args.method,
                              xcheck_states=args.xcheck_states, progress=progress)
    summary = summarize(results)
    print(format_summary(summary))
    print(f"total wall time: {time.perf_counter() - started:.0f} s")
    for r in results:
        if r.error:
            print(f"layout {r.seed} failed: {r.error}", file=sys.stderr)
    if args.json:
        with open(args.json, "w") as f:
            json.dump({"risk": risk, "note": note, "env": args.env, "summary": summary,
                       "layouts": [dc.asdict(r) for r in results]}, f, indent=1, default=str)
    return 0


if __name__ == "__main__":
    sys.exit(main())
