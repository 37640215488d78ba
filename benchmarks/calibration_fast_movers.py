"""Can training layouts with a faster mover choose the cap's floors and M_safe?

    python3 benchmarks/calibration_fast_movers.py [--layouts 30] [--jobs 2]

`alphaadj calibrate` leaves out the training layouts with a mover faster than v_max. The
shipped hard floor (0.45) and M_safe (3.0) were then bounded by the paper's `dynamic` scene,
an evaluation scene (docs/CALIBRATION.md). This runs the first ``--layouts`` layouts of the
calibration stream that do have a faster mover (``experiments.calibration.
faster_mover_layouts``) with cap only and with AlphaAdj (embedded model) under each parameter
set below, and prints collisions, timeouts, the mean time on the layouts every set finished
and the least margin. A faster-mover group could replace the evaluation scene only if it
separates the sets.
"""

from __future__ import annotations

import argparse
import os

os.environ.setdefault("HF_HUB_OFFLINE", "1")
os.environ.setdefault("OMP_NUM_THREADS", "1")

# (label, soft floor, M_safe, hard floor = alpha_min)
PARAMETER_SETS = (("calibrated on training layouts", 1.0, 1.5, 0.3),
                  ("shipped defaults", 0.6, 3.0, 0.45),
                  ("soft 0.6, M_safe 1.5, hard 0.45", 0.6, 1.5, 0.45),
                  ("soft 0.6, M_safe 3.0, hard 0.3", 0.6, 3.0, 0.3))


def main(argv=None) -> int:
    from alphaadj_drake.experiments.calibration import (
        KEEP_FRESH,
        Candidate,
        faster_mover_layouts,
        run_stage,
    )
    from alphaadj_drake.params import AlphaAdjParams

    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--layouts", type=int, default=30)
    parser.add_argument("--seed", type=int, default=0, help="calibration stream seed")
    parser.add_argument("--jobs", type=int, default=2)
    args = parser.parse_args(argv)
    if args.layouts < 1 or args.jobs < 1 or args.seed < 0:
        parser.error("--layouts and --jobs must be >= 1, --seed >= 0")
    layouts = faster_mover_layouts(args.layouts, args.seed)
    peaks = sorted(max(ob.motion.peak_speed() for ob in s.obstacles) for s in layouts)
    print(f"{len(layouts)} training layouts with a mover faster than v_max (seed {args.seed}; "
          f"peak speeds {peaks[0]:.2f}-{peaks[-1]:.2f} m/s, median {peaks[len(peaks) // 2]:.2f})")
    candidates = [Candidate("fast", (("cap.alpha_near_soft", soft), ("cap.m_safe", m_safe),
                                     ("cap.alpha_near_hard", hard), ("risk_map.alpha_min", hard)))
                  for _, soft, m_safe, hard in PARAMETER_SETS]
    paired = {}
    print("| method | parameters | collisions | timeouts | errors | mean time s | least margin m |")
    print("| --- | --- | --- | --- | --- | --- | --- |")
    for method, risk in (("cap_only", KEEP_FRESH), ("alphaadj", "embedded")):
        rows = run_stage(candidates, layouts, method=method, risk=risk, base=AlphaAdjParams(),
                         jobs=args.jobs)
        for (label, *_), row in zip(PARAMETER_SETS, rows, strict=True):
            print(f"| {method} | {label} | {row.cells()} |")
        paired[method] = rows
    print()
    for method, rows in paired.items():
        print(f"{method}: mean time over the {rows[0].common_layouts} layouts every set finished")
    # The sets run on the same layouts: the pairs that tell them apart are the discordant ones.
    print("\nPaired (same layouts): collisions of only the first set / only the second")
    for method, rows in paired.items():
        for i in range(len(rows)):
            for j in range(i + 1, len(rows)):
                a, b = discordant_collisions(rows[i].outcomes, rows[j].outcomes)
                print(f"- {method}: {PARAMETER_SETS[i][0]} / {PARAMETER_SETS[j][0]}: {a} / {b}")
    return 0


def discordant_collisions(first: dict, second: dict) -> tuple[int, int]:
    """(layouts where only ``first`` collides, where only ``second`` does), over the layouts
    both ran."""
    common = first.keys() & second.keys()
    only_first = sum(first[k] == "collision" != second[k] for k in common)
    only_second = sum(second[k] == "collision" != first[k] for k in common)
    return only_first, only_second


if __name__ == "__main__":
    raise SystemExit(main())
