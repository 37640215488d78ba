"""How much can vision gain in a step-out scene? The semantic hazards under small changes of
their trigger and heading, with cap only against the most cautious controllers.

    python3 benchmarks/semantic_sensitivity.py [--seeds 3] [--envs warehouse] [--jobs 2]

For each semantic scene with a !Triggered obstacle it builds variants of that obstacle: the
trigger distance as shipped, 1.8 m and 2.6 m (inside the training range 1.2-3.2 m, where the
hazard is ahead in the camera's view when it fires), each with the shipped velocity and with
the velocity turned 27 degrees toward the oncoming robot (the shipped forklift's heading); the
speed and the duration stay. It runs cap only, fixed alpha_min, and AlphaAdj with the
predictive oracle (perfect vision: the label itself) and with the embedded model, and prints
per variant the mean least margin of each and cap only's loss against each of the others.

Cap only's loss against the oracle bounds what any risk model can gain on the scene with the
shipped schedule (the oracle is the label a model learns); fixed alpha_min is the most cautious
schedule. The issue's target asks for a 30 % loss in two scenes.
"""

from __future__ import annotations

import argparse
import copy
import dataclasses as dc
import math
import os
import statistics
from collections import defaultdict

os.environ.setdefault("HF_HUB_OFFLINE", "1")
os.environ.setdefault("OMP_NUM_THREADS", "1")

# As reproduce runs them: cap only's estimator (which only keeps it fresh) is the embedded model.
METHODS = (("cap_only", "embedded"), ("fixed_min", "embedded"), ("alphaadj", "oracle"),
           ("alphaadj", "embedded"))
TRIGGERS = (None, 1.8, 2.6)       # None: as shipped
TOWARD_ROBOT_RAD = math.radians(27.0)
LOSS_TARGET = 0.30


def hazard_variants(scenario):
    """(label, Scenario) for each trigger distance and heading of the scene's !Triggered
    obstacle; an empty list when it has none."""
    from alphaadj_drake.scenarios.schema import Triggered

    idx = [i for i, ob in enumerate(scenario.obstacles) if isinstance(ob.motion, Triggered)]
    if not idx:
        return []
    i = idx[0]
    motion = scenario.obstacles[i].motion
    vx, vy = motion.velocity
    # Turn toward -x (the robot drives +x): counter-clockwise when moving +y, clockwise for -y.
    turn = TOWARD_ROBOT_RAD if vy > 0 else -TOWARD_ROBOT_RAD
    c, s = math.cos(turn), math.sin(turn)
    headings = (("shipped", [vx, vy]), ("toward", [c * vx - s * vy, s * vx + c * vy]))
    out = []
    triggers = dict.fromkeys(motion.trigger_distance if d is None else d for d in TRIGGERS)
    for trigger in triggers:
        for heading, velocity in headings:
            if heading == "toward" and (vx < 0.0 or vy == 0.0):
                continue    # already heads toward the robot (the forklift), or never crosses
            v = copy.deepcopy(scenario)
            v.obstacles[i].motion = dc.replace(
                motion, trigger_distance=trigger, velocity=[float(velocity[0]), float(velocity[1])])
            d = v.obstacles[i].motion.trigger_distance
            v.name = f"{scenario.name}:trigger{d:g}:{heading}"
            out.append((f"trigger {d:g} m, {heading}", v))
    return out


def _run(item):
    from alphaadj_drake.diagrams.rollout import RolloutConfig, run_rollout
    from alphaadj_drake.models.registry import shared_risk_model

    _, scenario, env, method, risk, seed = item
    config = RolloutConfig(scenario=scenario, env=env, method=method, risk=risk, seed=seed)
    model = None if method.startswith("fixed") else shared_risk_model(risk)
    m = run_rollout(config, risk_model=model).metrics
    return m["outcome"], m["min_margin_m"]


def _loss(cap: float, other: float) -> float:
    return 1.0 - cap / other if other > 0 else math.nan


def main(argv=None) -> int:
    from alphaadj_drake.experiments.pool import map_unordered
    from alphaadj_drake.scenarios.schema import ENVIRONMENTS, SEMANTIC_SCENARIOS, load_scenario

    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--seeds", type=int, default=3)
    parser.add_argument("--envs", default="warehouse")
    parser.add_argument("--jobs", type=int, default=2)
    args = parser.parse_args(argv)
    if args.seeds < 1 or args.jobs < 1:
        parser.error("--seeds and --jobs must be >= 1")
    envs = [e for e in args.envs.split(",") if e]
    if not envs or any(e not in ENVIRONMENTS for e in envs):
        parser.error(f"--envs must be a comma-separated subset of {', '.join(ENVIRONMENTS)}, "
                     f"got {args.envs!r}")
    variants = [(name, label, v) for name in SEMANTIC_SCENARIOS
                for label, v in hazard_variants(load_scenario(name))]
    items = [(k, v, env, m, r, seed) for k, (_, _, v) in enumerate(variants) for env in envs
             for m, r in METHODS for seed in range(args.seeds)]
    margins = defaultdict(list)
    outcomes = defaultdict(list)
    for item, result, error in map_unordered(_run, items, jobs=args.jobs):
        key = (item[0], item[2], item[3], item[4])
        if error is not None:
            outcomes[key].append("error")
            continue
        outcomes[key].append(result[0])
        if result[1] is not None:
            margins[key].append(result[1])
    names = [f"{m} ({r})" if m == "alphaadj" else m for m, r in METHODS]
    print(f"Mean least margin (m) over {args.seeds} seeds; cap only's loss against fixed "
          "alpha_min, the oracle and the embedded model (positive: cap only keeps less)")
    print("| scene | variant | env | " + " | ".join(names) + " | loss vs fixed_min | "
          "loss vs oracle | loss vs embedded | collisions | errors |")
    print("|" + " --- |" * (len(names) + 8))
    hits = defaultdict(int)
    for k, (name, label, _) in enumerate(variants):
        for env in envs:
            mean = {}
            for m, r in METHODS:
                vals = margins[(k, env, m, r)]
                mean[(m, r)] = statistics.mean(vals) if vals else math.nan
            cap = mean[METHODS[0]]
            losses = [_loss(cap, mean[mr]) for mr in METHODS[1:]]
            for tag, loss in zip(("fixed_min", "oracle", "embedded"), losses, strict=True):
                hits[tag] += loss >= LOSS_TARGET
            runs = [o for m, r in METHODS for o in outcomes[(k, env, m, r)]]
            print(f"| {name} | {label} | {env} | "
                  + " | ".join(f"{mean[mr]:.3f}" for mr in METHODS) + " | "
                  + " | ".join(f"{loss:+.0%}" for loss in losses)
                  + f" | {runs.count('collision')} | {runs.count('error')} |")
    total = len(variants) * len(envs)
    print(f"\nvariants where cap only loses >= {LOSS_TARGET:.0%}: against fixed alpha_min "
          f"{hits['fixed_min']}/{total}, against the oracle {hits['oracle']}/{total}, "
          f"against the embedded model {hits['embedded']}/{total}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
