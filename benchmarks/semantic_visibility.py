"""Can the camera see a semantic hazard when it matters? Per semantic scene: where the
!Triggered obstacle is in the egocentric view when it fires, and what the embedded model and
the predictive oracle say then.

    python3 benchmarks/semantic_visibility.py [--seeds 10] [--envs toy,warehouse] [--jobs 2]

For each (scene with a !Triggered obstacle, env, seed) it runs AlphaAdj with the embedded model
and with the oracle (modeled latency, the defaults) and prints, over the seeds: in how many runs
the obstacle that fires is inside the camera's horizontal field of view at its trigger, the
seconds since it was last in view, and the fresh risk each backend holds at the trigger and its
largest fresh risk over the 3 s before it (medians, with the number of runs behind each).

"In view" is a plan-view test: some part of the obstacle's footprint circle lies within the
horizontal wedge of a level camera (75 degrees for 96x72 frames at a 60-degree vertical field).
The real camera pitches 8 degrees down, which widens the wedge to about +-40 degrees at the
bottom corners and narrows it to +-36 at the top; occlusion and range are not modelled.
"""

from __future__ import annotations

import argparse
import math
from collections import defaultdict

import numpy as np

LOOKBACK_S = 3.0


def in_view(x, y, psi, cx, cy, radius, mount_forward, hfov) -> bool:
    """Whether any part of the circle (cx, cy, radius) lies within the horizontal field of
    view of a camera mount_forward ahead of (x, y) looking along psi."""
    ex, ey = x + mount_forward * math.cos(psi), y + mount_forward * math.sin(psi)
    dx, dy = cx - ex, cy - ey
    d = math.hypot(dx, dy)
    if d <= radius:
        return True
    bearing = math.atan2(dy, dx) - psi
    bearing = math.atan2(math.sin(bearing), math.cos(bearing))
    return abs(bearing) - math.asin(radius / d) <= hfov / 2.0


def _run(task):
    scene, env, risk, seed = task
    from alphaadj_drake.diagrams.rollout import RolloutConfig, run_rollout
    from alphaadj_drake.models.embedded import EmbeddedRiskModel
    from alphaadj_drake.params import AlphaAdjParams
    from alphaadj_drake.scenarios.schema import Triggered

    params = AlphaAdjParams()
    result = run_rollout(RolloutConfig(scenario=scene, env=env, method="alphaadj", risk=risk,
                                       seed=seed, params=params))
    tr, sc = result.trajectory, result.scenario
    camera = params.camera.resolved(EmbeddedRiskModel.image_size)
    hfov = camera.horizontal_fov_rad()
    fresh = tr["stale"] < 0.5
    out = []
    for j, ob in enumerate(sc.obstacles):
        if not isinstance(ob.motion, Triggered):
            continue
        moving = np.hypot(tr[f"ob{j}_vx"], tr[f"ob{j}_vy"]) > 1e-9
        if not moving.any():
            out.append((scene, env, risk, None))
            continue
        k = int(np.argmax(moving))
        seen = [in_view(tr["x"][i], tr["y"][i], tr["psi"][i], tr[f"ob{j}_x"][i],
                        tr[f"ob{j}_y"][i], ob.radius, params.camera.mount_forward, hfov)
                for i in range(k + 1)]
        last = max((i for i, s in enumerate(seen) if s), default=None)
        window = (tr["t"] >= tr["t"][k] - LOOKBACK_S) & (np.arange(len(tr["t"])) <= k) & fresh
        out.append((scene, env, risk, {
            "in_view": seen[k],
            "since_seen_s": None if last is None else float(tr["t"][k] - tr["t"][last]),
            "risk_at_trigger": float(tr["risk"][k]) if fresh[k] else math.nan,
            "risk_max_before": float(np.max(tr["risk"][window])) if window.any() else math.nan,
            "x_at_trigger": float(tr["x"][k]),
        }))
    return out


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__)
    ap.add_argument("--seeds", type=int, default=10)
    ap.add_argument("--envs", default="toy,warehouse")
    ap.add_argument("--jobs", type=int, default=2)
    args = ap.parse_args()
    if args.seeds < 1 or args.jobs < 1:
        ap.error("--seeds and --jobs must be >= 1")
    from alphaadj_drake.experiments.pool import map_unordered
    from alphaadj_drake.scenarios.schema import (
        ENVIRONMENTS,
        SEMANTIC_SCENARIOS,
        Triggered,
        load_scenario,
    )

    envs = [e.strip() for e in args.envs.split(",") if e.strip()]
    if not envs or any(e not in ENVIRONMENTS for e in envs):
        ap.error(f"--envs must name some of {', '.join(ENVIRONMENTS)}, got {args.envs!r}")
    scenes = [s for s in SEMANTIC_SCENARIOS
              if any(isinstance(ob.motion, Triggered) for ob in load_scenario(s).obstacles)]
    tasks = [(s, e, r, seed) for s in scenes for e in envs
             for r in ("embedded", "oracle") for seed in range(args.seeds)]
    cells = defaultdict(list)
    for task, rows, error in map_unordered(_run, tasks, jobs=args.jobs):
        if error is not None:
            raise SystemExit(f"{task}: {error}")
        for scene, env, risk, row in rows:
            cells[(scene, env, risk)].append(row)
    print(f"{args.seeds} seeds per row; risks are the fresh estimate held at the trigger step "
          f"and the largest over the {LOOKBACK_S:g} s before it; (n) = runs behind a median")
    print(f"{'scene':18s} {'env':9s} {'risk':8s} fired  in view  since seen s (n)  "
          f"r at trigger (n)  r max before (n)  x at trigger")
    for (scene, env, risk), rows in sorted(cells.items()):
        fired = [r for r in rows if r is not None]
        if not fired:
            print(f"{scene:18s} {env:9s} {risk:8s} 0/{len(rows)}")
            continue
        since = [r["since_seen_s"] for r in fired if r["since_seen_s"] is not None]
        at = [r["risk_at_trigger"] for r in fired if math.isfinite(r["risk_at_trigger"])]
        before = [r["risk_max_before"] for r in fired if math.isfinite(r["risk_max_before"])]
        print(f"{scene:18s} {env:9s} {risk:8s} {len(fired)}/{len(rows):<3d} "
              f"{sum(r['in_view'] for r in fired):>3d}/{len(fired):<4d} "
              f"{_median(since):>9.2f} ({len(since)})  {_median(at):>10.2f} ({len(at)})  "
              f"{_median(before):>10.2f} ({len(before)})  "
              f"{np.median([r['x_at_trigger'] for r in fired]):>12.2f}")


def _median(values) -> float:
    return float(np.median(values)) if len(values) else math.nan


if __name__ == "__main__":
    main()
