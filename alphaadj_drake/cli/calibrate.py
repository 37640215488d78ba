"""``alphaadj calibrate``: choose the floors, M_safe and gamma on training layouts."""

from __future__ import annotations

import argparse
import dataclasses as dc
import json
import math
import time
from pathlib import Path

from alphaadj_drake.cli.common import load_params, non_negative_int, positive_int


def _floats(text: str) -> tuple:
    try:
        values = tuple(float(v) for v in text.split(","))
    except ValueError:
        raise argparse.ArgumentTypeError(f"expected comma-separated numbers, got {text!r}") from None
    if not values or any(not (v > 0 and math.isfinite(v)) for v in values):
        raise argparse.ArgumentTypeError(f"every value must be finite and > 0, got {text!r}")
    return values


def check_candidates(args, base) -> None:
    """Every floor below alpha_far, a soft floor above a hard one: ValueError naming the flag."""
    far = base.cap.alpha_far
    for flag, values in (("--hard-floors", args.hard_floors), ("--soft-floors", args.soft_floors)):
        bad = [v for v in values if not v < far]
        if bad:
            raise ValueError(f"{flag}: every floor must be below cap.alpha_far ({far:g}), got "
                             f"{', '.join(f'{v:g}' for v in bad)}")
    if not max(args.soft_floors) > min(args.hard_floors):
        raise ValueError(f"--soft-floors: none is above the smallest of --hard-floors "
                         f"({min(args.hard_floors):g}); the soft floor must exceed the hard one")


def configure_parser(parser: argparse.ArgumentParser) -> None:
    from alphaadj_drake.experiments import calibration as cal

    parser.description = (
        "Calibrate the hard floor, the soft cap (floor, M_safe) and the risk map's gamma on "
        "procedural training layouts (never the evaluation scenes), in three stages with "
        "stated rules (alphaadj_drake/experiments/calibration.py). Writes calibration.md, "
        "calibration.json and params.yaml (a --params file of the chosen values).")
    parser.add_argument("--visible", type=positive_int, default=40,
                        help="layouts whose hazards geometry sees (no !Triggered obstacle)")
    parser.add_argument("--hidden", type=positive_int, default=60,
                        help="layouts with a !Triggered obstacle")
    parser.add_argument("--seed", type=non_negative_int, default=0, help="layout stream")
    parser.add_argument("--risk", default="embedded",
                        help="the risk model stage 3 calibrates gamma for (a registry spec)")
    parser.add_argument("--jobs", type=positive_int, default=2, help="processes")
    parser.add_argument("--hard-floors", type=_floats, default=cal.HARD_FLOORS,
                        help="stage 1 candidates, comma-separated")
    parser.add_argument("--soft-floors", type=_floats, default=cal.SOFT_FLOORS,
                        help="stage 2 floor candidates")
    parser.add_argument("--m-safes", type=_floats, default=cal.M_SAFES,
                        help="stage 2 M_safe candidates (m)")
    parser.add_argument("--gammas", type=_floats, default=cal.GAMMAS,
                        help="stage 3 candidates")
    parser.add_argument("--params", default=None,
                        help="YAML of AlphaAdjParams overrides for everything not calibrated")
    parser.add_argument("--out", required=True, help="output folder")


def run(args) -> int:
    from alphaadj_drake.experiments.calibration import (
        calibrate,
        chosen_params_yaml,
        format_report,
    )
    from alphaadj_drake.models.registry import make_risk_model

    base = load_params(args.params)
    check_candidates(args, base)
    try:
        make_risk_model(args.risk).close()   # a bad spec or weights fail here, not per worker
    except (ValueError, FileNotFoundError, OSError) as e:
        raise ValueError(f"--risk {args.risk!r}: {e}") from None
    out = Path(args.out)
    if out.exists() and not out.is_dir():
        raise ValueError(f"--out {str(out)!r} is a file; give a folder")
    out.mkdir(parents=True, exist_ok=True)
    started = time.perf_counter()
    cal = calibrate(n_visible=args.visible, n_hidden=args.hidden, seed=args.seed,
                    risk=args.risk, jobs=args.jobs, base=base, hard_floors=args.hard_floors,
                    soft_floors=args.soft_floors, m_safes=args.m_safes, gammas=args.gammas)
    seconds = time.perf_counter() - started
    report = format_report(cal) + f"\n\n{seconds:.0f} s on {args.jobs} processes\n"
    (out / "calibration.md").write_text(report)
    (out / "params.yaml").write_text(chosen_params_yaml(cal.chosen))
    (out / "calibration.json").write_text(json.dumps(
        {"chosen": cal.chosen, "layouts": cal.layouts, "risk": cal.risk, "seconds": seconds,
         "stages": {name: [dict(dc.asdict(r), candidate=r.candidate.label())
                           for r in rows]
                    for name, rows in (("hard", cal.hard), ("soft", cal.soft),
                                       ("gamma", cal.gamma))}}, indent=2, default=float))
    print(report)
    print(f"wrote {out / 'calibration.md'}, {out / 'calibration.json'}, {out / 'params.yaml'}")
    return 0
