"""Monte-Carlo safety of AlphaAdj over random layouts, with a SceneGraph cross-check.

    python3 benchmarks/monte_carlo.py --layouts 1000 --compare-fixed

Layouts (seeds N0..N0+N-1) come from the families of alphaadj_drake/experiments/layouts.py,
round-robin over --families (default all: scatter, corridor, doorway, dense, crossing;
--families scatter gives the original 1-6 cylinder layouts, seed for seed). AlphaAdj with
the embedded RGB model and modeled latency (falls back to the oracle, and says so, if the
embedded weights do not load); env 'toy' by default (the camera sees the toy floor; the
warehouse is slower to render). Spread over a spawn-context process pool (--jobs 2).
Prints the outcomes (overall, per family, and split by "movers never faster than v_max"),
the collision attribution labels, the QP-failure rate and every rollout with a non-SOLVED
status, the audit of those steps (each rebuilt from the record; HiGHS says whether the program
was feasible, so whether a fallback was forced; --no-qp-audit skips it), each timeout's remaining distance to the goal, the minimum h and clearance, the
SceneGraph signed-distance cross-check on sampled states, and an analysis of every
collision. --starts all adds starts facing away from the goal and starts 0.05-0.2 m from an
obstacle (in turn, once per round of families). --compare-fixed also runs fixed_min and
fixed_max on the same layouts (no camera, no model) and counts the layouts where AlphaAdj
collides and both reach the goal; --compare-fixed collisions runs them only on the layouts
where AlphaAdj collided, which gives that count for a fraction of the rollouts (the other
layouts cannot add to it). --params FILE applies YAML overrides of AlphaAdjParams to
every method, e.g. `unicycle: {mode: heading_safe}`. --seeds 103,410 runs those layouts only
(their family and start are the ones they get in the full run), e.g. another --method on an
earlier run's collision seeds.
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

from alphaadj_drake.cli.common import load_params  # noqa: E402
from alphaadj_drake.experiments.monte_carlo import (  # noqa: E402
    COMPARE_FIXED,
    COMPARE_ON,
    format_summary,
    parse_families,
    parse_starts,
    resolve_risk,
    run_monte_carlo,
    summarize,
)
from alphaadj_drake.experiments.runner import params_sha  # noqa: E402
from alphaadj_drake.scenarios.schema import ENVIRONMENTS  # noqa: E402


def main(argv=None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--layouts", type=int, default=None, help="default 1000")
    parser.add_argument("--first-seed", type=int, default=None, help="default 0")
    parser.add_argument("--seeds", default=None, metavar="LIST",
                        help="comma-separated layout seeds to run instead of --layouts from "
                             "--first-seed (e.g. the collision seeds of an earlier run)")
    parser.add_argument("--jobs", type=int, default=2)
    parser.add_argument("--risk", default="embedded", help="embedded | oracle | ...")
    parser.add_argument("--env", choices=ENVIRONMENTS, default="toy")
    parser.add_argument("--method", default="alphaadj")
    parser.add_argument("--xcheck-states", type=int, default=4,
                        help="seeded extra states per layout for the SceneGraph check")
    parser.add_argument("--families", default="all",
                        help="'all' or a comma-separated list of scatter, corridor, doorway, "
                             "dense, crossing (seed s gets family s mod their count)")
    parser.add_argument("--starts", default="plain",
                        help="'all' or a comma-separated list of plain, away (facing away from "
                             "the goal), close (an obstacle 0.05-0.2 m from the robot)")
    parser.add_argument("--compare-fixed", nargs="?", const="all", default=None,
                        choices=COMPARE_ON,
                        help="also run fixed_min and fixed_max on every layout ('all', what "
                             "the flag alone means), or only where AlphaAdj collided "
                             "('collisions')")
    parser.add_argument("--no-qp-audit", action="store_true",
                        help="skip the feasibility audit of the non-SOLVED QP steps "
                             "(experiments/qp_audit.py; a few ms per audited step)")
    parser.add_argument("--json", default=None, metavar="FILE",
                        help="also write the summary and per-layout rows as JSON")
    parser.add_argument("--params", default=None, metavar="FILE",
                        help="YAML overrides of AlphaAdjParams, as for alphaadj run (e.g. "
                             "unicycle: {mode: heading}, the paper's conversion); default: the defaults")
    args = parser.parse_args(argv)
    if args.seeds is not None and (args.layouts is not None or args.first_seed is not None):
        parser.error("give --seeds or --layouts/--first-seed, not both")
    layouts = 1000 if args.layouts is None else args.layouts
    first_seed = 0 if args.first_seed is None else args.first_seed
    if layouts < 1 or args.jobs < 1 or first_seed < 0:
        parser.error("--layouts and --jobs must be >= 1, --first-seed >= 0")
    try:
        seeds = (parse_seeds(args.seeds) if args.seeds is not None
                 else list(range(first_seed, first_seed + layouts)))
    except ValueError as e:
        parser.error(f"--seeds: {e}")
    try:
        families = parse_families(args.families)
        starts = parse_starts(args.starts)
    except ValueError as e:
        parser.error(f"--families/--starts: {e}")
    try:
        params = load_params(args.params)
    except ValueError as e:
        parser.error(str(e))
    compare = COMPARE_FIXED if args.compare_fixed else ()
    compare_on = args.compare_fixed or "all"
    # With 'collisions' the compared rollouts' count is known only after the first pass.
    total = len(seeds) * (1 + (len(compare) if compare_on == "all" else 0))

    risk, note = resolve_risk(args.risk)
    print(f"risk {risk}{' (' + note + ')' if note else ''}; env {args.env}; method "
          f"{args.method}; latency modeled; {_seeds_line(seeds)}; "
          f"families {','.join(families)}; starts {','.join(starts)}; compared: "
          f"{', '.join(compare) or 'none'}"
          f"{' (on the collision layouts)' if compare and compare_on == 'collisions' else ''}"
          f"; unicycle {params.unicycle.mode}; params "
          f"{args.params or 'defaults'} (sha {params_sha(params)}); {args.jobs} processes",
          flush=True)
    started, done = time.perf_counter(), [0]

    def progress(_):
        done[0] += 1
        extra = done[0] - total   # 'collisions': the compared rollouts, after the first pass
        due = extra % 10 == 0 if extra > 0 else done[0] % 50 == 0 or done[0] == total
        if due:
            rate = done[0] / (time.perf_counter() - started)
            count = f"{done[0]}/{total}" if extra <= 0 else f"{total}/{total} + {extra} compared"
            print(f"  {count} rollouts, {rate:.2f}/s", file=sys.stderr, flush=True)

    results = run_monte_carlo(seeds, risk=risk,
                              env=args.env, jobs=args.jobs, method=args.method,
                              xcheck_states=args.xcheck_states, progress=progress,
                              families=families, compare=compare, starts=starts,
                              params=params, qp_audit=not args.no_qp_audit,
                              compare_on=compare_on)
    by_method = {m: [r for r in results if r.method == m] for m in (args.method, *compare)}
    summary = summarize(by_method.pop(args.method), by_method or None, compare_on=compare_on)
    print(format_summary(summary))
    print(f"total wall time: {time.perf_counter() - started:.0f} s")
    for r in results:
        if r.error:
            print(f"layout {r.seed} failed: {r.error}", file=sys.stderr)
    if args.json:
        with open(args.json, "w") as f:
            json.dump({"risk": risk, "note": note, "env": args.env,
                       "params": dc.asdict(params), "params_sha": params_sha(params),
                       "summary": summary,
                       "layouts": [dc.asdict(r) for r in results]}, f, indent=1, default=str)
    return 0


def parse_seeds(text: str) -> list[int]:
    """'3,17,40' -> [3, 17, 40]: distinct ints >= 0, in the given order; else ValueError."""
    items = [t.strip() for t in text.split(",")]
    if not text.strip() or any(not t.isdigit() for t in items):
        raise ValueError(f"give comma-separated integers >= 0, e.g. 3,17,40; got {text!r}")
    seeds = [int(t) for t in items]
    if len(set(seeds)) != len(seeds):
        raise ValueError(f"a seed is listed twice in {text!r}")
    return seeds


def _seeds_line(seeds: list[int]) -> str:
    if seeds == list(range(seeds[0], seeds[0] + len(seeds))):
        return f"{len(seeds)} layouts from seed {seeds[0]}"
    return f"{len(seeds)} layouts, seeds {','.join(map(str, seeds))}"


if __name__ == "__main__":
    sys.exit(main())
