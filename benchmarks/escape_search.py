"""Were the Monte-Carlo's collisions avoidable? A privileged search on each colliding layout.

    python3 benchmarks/monte_carlo.py --layouts 1000 --starts all --json mc.json
    python3 benchmarks/escape_search.py mc.json [--jobs 2] [--seeds 103,2] [--json out.json]

For each layout of the Monte-Carlo JSON whose outcome is a collision (or each of --seeds),
alphaadj_drake/experiments/escape_search.py searches for a trajectory of the same plant
(its limits from the run's params) that avoids every obstacle until the goal or the step
budget, twice: knowing the obstacles' real future ('exact'), and extrapolating each
obstacle's present velocity at every replan ('constant_velocity', what the CBF rows know).
A found trajectory is a witness that the collision was avoidable; none found is evidence,
not proof. Prints one line per layout and the counts per group (movers never faster than
v_max or not; the attribution label).
"""

from __future__ import annotations

import argparse
import json
import math
import os
import sys
import time
from collections import Counter

os.environ.setdefault("OMP_NUM_THREADS", "1")

from alphaadj_drake.experiments.escape_search import (  # noqa: E402
    PREDICTIONS,
    EscapeSearchConfig,
    escape_leads,
    layout_escape,
)
from alphaadj_drake.experiments.monte_carlo import _worker_init, layout_rollout  # noqa: E402
from alphaadj_drake.experiments.pool import map_unordered  # noqa: E402
from alphaadj_drake.params import AlphaAdjParams  # noqa: E402
from alphaadj_drake.scenarios.schema import ENVIRONMENTS  # noqa: E402


def run_params(record: dict) -> AlphaAdjParams:
    """The AlphaAdjParams a Monte-Carlo JSON records (its 'params'; a section it lacks, e.g.
    one added since, keeps its default); ValueError names a field that does not fit."""
    params = AlphaAdjParams()
    if record is not None and not isinstance(record, dict):
        raise ValueError(f"the JSON's 'params' must be an object, got {type(record).__name__}")
    for section, values in (record or {}).items():
        if not hasattr(params, section):
            raise ValueError(f"params.{section} in the JSON is not a section of "
                             f"AlphaAdjParams: was the file written by another version?")
        if not isinstance(values, dict):
            raise ValueError(f"params.{section} in the JSON must be an object of fields, "
                             f"got {values!r}")
        try:
            setattr(params, section, type(getattr(params, section))(**values))
        except TypeError as e:
            raise ValueError(f"params.{section} in the JSON does not fit: {e}") from None
    params.validate()
    if params.robot.lag_tau != 0.0:
        raise ValueError("params.robot.lag_tau in the JSON is not 0: the search models the "
                         "plant without the lag, so it cannot judge this run")
    return params


def _task(item: tuple) -> list[dict]:
    """One layout's rows, one per prediction; with leads the run's rollout runs once for
    both (deterministic: the file's contact step) and each searches from its states."""
    seed, family, start, env, params, leads, risk, method = item
    configs = [EscapeSearchConfig(prediction=p) for p in PREDICTIONS]
    rows = [layout_escape(seed, family, start, env, params.robot, c) for c in configs]
    if leads:
        scenario, rollout = layout_rollout(seed, family, start, risk=risk, env=env,
                                           method=method, params=params)
        step = int(rollout.metrics["steps"])
        collided = rollout.metrics["outcome"] == "collision"
        for row, config in zip(rows, configs, strict=True):
            row["rollout_outcome"], row["rollout_steps"] = rollout.metrics["outcome"], step
            row["leads"] = (escape_leads(scenario, rollout.trajectory, step, leads,
                                         params.robot, config) if collided else [])
    return rows


def collision_rows(data: dict, seeds=None) -> list[dict]:
    """The layout rows of a monte_carlo.py --json file to search: its AlphaAdj collisions, or
    the rows of ``seeds`` (any outcome); ValueError names what is missing."""
    layouts = data.get("layouts") if isinstance(data, dict) else None
    if not isinstance(layouts, list):
        raise ValueError("the JSON has no 'layouts' list: give a file written by "
                         "benchmarks/monte_carlo.py --json")
    if not layouts:
        raise ValueError("the JSON's 'layouts' list is empty")
    if not all(isinstance(r, dict) for r in layouts):
        raise ValueError("every entry of 'layouts' must be an object (a layout row)")
    method = layouts[0].get("method", "alphaadj")   # the run's own; compared ones follow it
    main = [r for r in layouts if r.get("method", "alphaadj") == method]
    for i, r in enumerate(main):
        missing = [k for k in ("seed", "family", "start", "outcome", "steps") if k not in r]
        if missing:
            raise ValueError(f"layouts[{i}] lacks {', '.join(missing)}: rerun "
                             f"benchmarks/monte_carlo.py, which writes them")
    if seeds is None:
        return [r for r in main if r["outcome"] == "collision"]
    if len(set(seeds)) != len(seeds):
        raise ValueError(f"--seeds lists a seed twice: {seeds}")
    by_seed = {r["seed"]: r for r in main}
    absent = [s for s in seeds if s not in by_seed]
    if absent:
        raise ValueError(f"--seeds {','.join(map(str, absent))} are not in the file")
    return [by_seed[s] for s in seeds]


def format_counts(rows: list[dict], searched: dict) -> list[str]:
    """Per group of the Monte-Carlo rows, how many have a witness under each prediction."""
    groups = {"movers never faster than v_max": [r for r in rows if not r.get("fast_mover")],
              "with a faster mover": [r for r in rows if r.get("fast_mover")]}
    labels = Counter((r.get("attribution") or {}).get("collision_label") for r in rows)
    for label in sorted(k for k in labels if k):
        groups[label] = [r for r in rows
                         if (r.get("attribution") or {}).get("collision_label") == label]
    lines = []
    for name, group in groups.items():
        found = ", ".join(
            f"{p} {sum(searched[(r['seed'], p)]['witness'] for r in group)}"
            for p in PREDICTIONS)
        lines.append(f"  {name}: {len(group)} layouts; witness found: {found}")
    return lines


def parse_leads(text: str) -> tuple:
    """'0.5,1,2' -> (0.5, 1.0, 2.0): distinct finite seconds > 0; else ValueError."""
    try:
        leads = tuple(float(t) for t in text.split(","))
    except ValueError:
        raise ValueError(f"--leads must be comma-separated seconds, got {text!r}") from None
    if not leads or any(not (math.isfinite(x) and x > 0.0) for x in leads) \
            or len(set(leads)) != len(leads):
        raise ValueError(f"--leads must be distinct finite seconds > 0, got {text!r}")
    return leads


def format_leads(rows: list[dict], searched: dict, leads: tuple) -> str:
    """Per layout and prediction, whether the search from the rollout's state each lead
    before contact avoids it ('ok') or not ('x'), and the rollout check."""
    lines = ["from the rollout's state, lead before contact (s): "
             + " ".join(f"{x:g}" for x in leads)]
    for r in rows:
        for p in PREDICTIONS:
            row = searched[(r["seed"], p)]
            same = (row["rollout_outcome"], row["rollout_steps"]) == (r["outcome"], r["steps"])
            marks = " ".join("ok" if x["witness"] else "x" for x in row["leads"])
            lines.append(f"  {r['seed']:4d} {p:17s} {marks or '(no collision)'}"
                         + ("" if same else "  (the rerun differs from the file)"))
    return "\n".join(lines)


def main(argv=None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("monte_carlo_json", help="a file written by monte_carlo.py --json")
    parser.add_argument("--seeds", default=None, metavar="LIST",
                        help="comma-separated seeds of the file to search (any outcome); "
                             "default: its collisions")
    parser.add_argument("--leads", default=None, metavar="LIST",
                        help="comma-separated seconds, e.g. 0.5,1,2,4: also rerun each "
                             "layout's rollout (the file's risk and params) and search from "
                             "its state that long before contact")
    parser.add_argument("--jobs", type=int, default=2)
    parser.add_argument("--json", default=None, metavar="FILE", help="also write the rows")
    args = parser.parse_args(argv)
    if args.jobs < 1:
        parser.error("--jobs must be >= 1")
    try:
        with open(args.monte_carlo_json) as f:
            data = json.load(f)
        seeds = None
        if args.seeds is not None:
            try:
                seeds = [int(t) for t in args.seeds.split(",")]
            except ValueError:
                raise ValueError(f"--seeds must be comma-separated integers, "
                                 f"got {args.seeds!r}") from None
        leads = parse_leads(args.leads) if args.leads is not None else ()
        rows = collision_rows(data, seeds)
        params = run_params(data.get("params"))
    except (OSError, ValueError, TypeError) as e:   # json.JSONDecodeError is a ValueError
        parser.error(str(e))
    env = data.get("env", "toy")
    if env not in ENVIRONMENTS:
        parser.error(f"the JSON's env must be one of {ENVIRONMENTS}, got {env!r}")
    risk = data.get("risk", "embedded")
    items = [(r["seed"], r["family"], r["start"], env, params, leads, risk,
              r.get("method", "alphaadj")) for r in rows]
    print(f"{len(rows)} layouts of {args.monte_carlo_json} (env {env}), predictions "
          f"{', '.join(PREDICTIONS)}; {args.jobs} processes", flush=True)
    started = time.perf_counter()
    searched = {}
    failed = []
    for item, found, error in map_unordered(_task, items, jobs=args.jobs, threads=1,
                                            initializer=_worker_init if leads else None,
                                            initargs=(risk,) if leads else ()):
        if error is not None:   # one bad layout must not lose the others' rows
            failed.append(f"layout {item[0]}: {type(error).__name__}: {error}")
            continue
        searched.update({(row["seed"], row["prediction"]): row for row in found})
    for line in failed:
        print(line, file=sys.stderr)
    rows = [r for r in rows if all((r["seed"], p) in searched for p in PREDICTIONS)]
    print("seed  family    start  label                   fast  MC contact s  "
          + "  ".join(f"{p}: outcome, least clearance m" for p in PREDICTIONS))
    for r in rows:
        attribution = r.get("attribution") or {}
        contact = (r.get("collision") or {}).get("t_s")
        cells = "  ".join(
            f"{searched[(r['seed'], p)]['outcome']:9s} {searched[(r['seed'], p)]['min_clearance_m']:+.4f}"
            for p in PREDICTIONS)
        print(f"{r['seed']:4d}  {r['family']:8s}  {r['start']:5s}  "
              f"{str(attribution.get('collision_label')):22s}  {str(bool(r.get('fast_mover'))):5s} "
              f"{'' if contact is None else format(contact, '.2f'):>12s}  {cells}")
        rebuilt = searched[(r["seed"], PREDICTIONS[0])]["n_obstacles"]
        if r.get("n_obstacles", rebuilt) != rebuilt:
            print(f"  layout {r['seed']}: rebuilt with {rebuilt} obstacles, the file says "
                  f"{r['n_obstacles']}: not the run's layout", file=sys.stderr)
    if leads:
        print(format_leads(rows, searched, leads))
    print("\n".join(format_counts(rows, searched)))
    print(f"total wall time: {time.perf_counter() - started:.0f} s")
    if args.json:
        with open(args.json, "w") as f:
            json.dump({"source": args.monte_carlo_json, "rows": list(searched.values()),
                       "failed": failed}, f, indent=1)
    return 1 if failed else 0


if __name__ == "__main__":
    sys.exit(main())
