"""Does the paper's `dynamic` pass by design or by phase? Its two sweepers, drawn at any phase.

    python3 benchmarks/dynamic_phase.py [--seeds 25] [--envs toy,warehouse]
        [--methods alphaadj,cap_only,fixed_min,fixed_max] [--phase-rad 3.14159] [--params FILE]

The shipped scene draws each sweeper's phase within +-0.2 rad of the paper's (`randomize:
phase_rad`), so every seed meets them at about the same point of their cycle. The sweepers
outpace the robot (peaks 0.66 and 1.27 m/s against v_max 0.5 m/s), so no barrier on the present
velocity guarantees anything, and the outcome can hinge on that phase. This runs each method on
the scene with the phase drawn within +-``--phase-rad`` instead (pi: the whole cycle), the same
seeds otherwise, and prints per method the outcomes and the mean least margin of the runs
without a collision. `--phase-rad 0.2` is the
shipped scene.

With `--escape`, each seed where the first method collided (in any environment: the geometry
is the same) also gets the escape search of experiments/escape_search.py, with the sweepers'
exact future and with their present velocity extrapolated, and the witnesses are counted:
a witness shows that a base with these limits could have avoided that collision.
"""

from __future__ import annotations

import argparse
import math
import os
import statistics
from collections import defaultdict

os.environ.setdefault("HF_HUB_OFFLINE", "1")
os.environ.setdefault("OMP_NUM_THREADS", "1")

METHODS = ("alphaadj", "cap_only", "fixed_min", "fixed_max")
OUTCOMES = ("goal", "timeout", "collision", "error")


def _run(item):
    from alphaadj_drake.diagrams.rollout import RolloutConfig, run_rollout
    from alphaadj_drake.models.registry import shared_risk_model

    scenario, env, method, seed, params = item
    config = RolloutConfig(scenario=scenario, env=env, method=method, risk="embedded",
                           seed=seed, params=params)
    model = None if method.startswith("fixed") else shared_risk_model("embedded")
    m = run_rollout(config, risk_model=model).metrics
    return m["outcome"], m["min_margin_m"]


def phase_scenario(phase_rad: float, robot_radius: float):
    """The shipped `dynamic` with each sweeper's phase drawn within +-``phase_rad``."""
    from alphaadj_drake.scenarios.schema import load_scenario

    scenario = load_scenario("dynamic", robot_radius=robot_radius)
    scenario.randomize.phase_rad = float(phase_rad)
    scenario.name = f"dynamic:phase{phase_rad:g}"
    return scenario


def collision_seeds(failed_outcomes: dict, method: str) -> list:
    """Sorted seeds where ``method`` collided in any environment, from {(env, method):
    {seed: outcome}}."""
    return sorted({seed for (_, m), by_seed in failed_outcomes.items() if m == method
                   for seed, outcome in by_seed.items() if outcome == "collision"})


def _search(item):
    from alphaadj_drake.experiments.escape_search import EscapeSearchConfig, search_escape

    scenario, seed, prediction, robot = item
    result = search_escape(scenario.randomized(seed), robot,
                           EscapeSearchConfig(prediction=prediction))
    return result.witness


def _names(text: str, known, flag: str, parser) -> list:
    names = [n for n in text.split(",") if n]
    if not names or any(n not in known for n in names) or len(set(names)) != len(names):
        parser.error(f"{flag} must be a comma-separated list of distinct names from "
                     f"{', '.join(known)}, got {text!r}")
    return names


def main(argv=None) -> int:
    from alphaadj_drake.cli.common import load_params
    from alphaadj_drake.experiments.pool import map_unordered
    from alphaadj_drake.scenarios.schema import ENVIRONMENTS

    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--seeds", type=int, default=25, help="seeds 0..N-1, N >= 1")
    parser.add_argument("--envs", default="toy,warehouse")
    parser.add_argument("--methods", default=",".join(METHODS))
    parser.add_argument("--phase-rad", type=float, default=math.pi,
                        help="each sweeper's phase is drawn within +- this (0 to pi)")
    parser.add_argument("--params", default=None, metavar="FILE",
                        help="YAML overrides of AlphaAdjParams, as for alphaadj run")
    parser.add_argument("--escape", action="store_true",
                        help="search for an escape on each seed where the first method collided")
    parser.add_argument("--jobs", type=int, default=2)
    args = parser.parse_args(argv)
    if args.seeds < 1 or args.jobs < 1:
        parser.error("--seeds and --jobs must be >= 1")
    if not (math.isfinite(args.phase_rad) and 0.0 <= args.phase_rad <= math.pi):
        parser.error(f"--phase-rad must be within [0, pi], got {args.phase_rad!r}")
    envs = _names(args.envs, ENVIRONMENTS, "--envs", parser)
    methods = _names(args.methods, METHODS, "--methods", parser)
    try:
        params = load_params(args.params)
    except (OSError, ValueError) as e:
        parser.error(str(e))
    scenario = phase_scenario(args.phase_rad, params.robot.radius)
    items = [(scenario, env, method, seed, params) for env in envs for method in methods
             for seed in range(args.seeds)]
    outcomes = defaultdict(lambda: dict.fromkeys(OUTCOMES, 0))
    margins = defaultdict(list)
    failed = defaultdict(dict)
    for item, result, error in map_unordered(_run, items, jobs=args.jobs):
        key = (item[1], item[2])
        outcome = "error" if error is not None else result[0]
        outcomes[key][outcome] += 1
        if outcome != "goal":
            failed[key][item[3]] = outcome
        if outcome in ("goal", "timeout") and result[1] is not None:
            margins[key].append(result[1])
    print(f"`dynamic` with each sweeper's phase within +-{args.phase_rad:g} rad, {args.seeds} "
          f"seeds, risk embedded, params {args.params or 'defaults'}")
    print("| env | method | goal / timeout / collision / error | mean least margin, no "
          "collision (m) | seeds that fail |")
    print("| --- | --- | --- | --- | --- |")
    for env in envs:
        for method in methods:
            o = outcomes[(env, method)]
            vals = margins[(env, method)]
            mean = f"{statistics.mean(vals):.3f}" if vals else "--"
            print(f"| {env} | {method} | {' / '.join(str(o[k]) for k in OUTCOMES)} | {mean} | "
                  f"{sorted(failed[(env, method)]) or '--'} |")
    if args.escape:
        seeds = collision_seeds(failed, methods[0])
        searches = [(scenario, seed, prediction, params.robot) for seed in seeds
                    for prediction in ("exact", "constant_velocity")]
        found = defaultdict(list)
        for item, witness, error in map_unordered(_search, searches, jobs=args.jobs):
            found[item[2]].append("error" if error is not None else witness)
        print(f"\nescape search on the {len(seeds)} seeds where {methods[0]} collided "
              f"({seeds or '--'}): witness found with the exact future "
              f"{found['exact'].count(True)}, with constant velocity "
              f"{found['constant_velocity'].count(True)}; errors "
              f"{sum(v.count('error') for v in found.values())}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
