"""CLI of the embedded risk model: ``alphaadj make-risk-data | train-risk | eval-risk``.

Each subcommand is a ``configure_*(parser)`` / ``run_*(args) -> int`` pair that
``alphaadj_drake.cli`` registers. Bad input prints a clear error and returns 2.
"""

from __future__ import annotations

import argparse
import json
import sys
import time

from alphaadj_drake.cli import non_negative_int, positive_int


def _error(msg: str) -> int:
    print(f"error: {msg}", file=sys.stderr)
    return 2


# ---------------------------------------------------------------- make-risk-data

def configure_make_data(parser: argparse.ArgumentParser) -> None:
    parser.description = ("Render labelled egocentric frames of randomised scenes (both "
                          "environments) for the embedded risk model.")
    parser.add_argument("--frames", type=positive_int, required=True, help="frames to render")
    parser.add_argument("--seed", type=non_negative_int, required=True,
                        help="scene seed; use another seed for held-out frames")
    parser.add_argument("--out", required=True, help="empty output folder (npz shards + metadata)")
    parser.add_argument("--poses-per-scene", type=positive_int, default=10,
                        help="robot poses rendered per random scene (default 10)")
    parser.add_argument("--workers", type=positive_int, default=1,
                        help="render processes at a time (default 1)")


def run_make_data(args) -> int:
    from alphaadj_drake.models.risk_data import make_risk_data

    t0 = time.perf_counter()

    def progress(made, total):
        print(f"\r{made}/{total} frames", end="", file=sys.stderr, flush=True)

    try:
        meta = make_risk_data(args.frames, args.seed, args.out,
                              poses_per_scene=args.poses_per_scene, workers=args.workers,
                              progress=progress)
    except ValueError as e:
        return _error(str(e))
    print(file=sys.stderr)
    print(f"wrote {meta['frames']} frames of {meta['scenes']} scenes to {args.out} in "
          f"{time.perf_counter() - t0:.1f} s; risk {json.dumps(meta['risk_stats'])}")
    return 0


# ---------------------------------------------------------------- train-risk

def configure_train(parser: argparse.ArgumentParser) -> None:
    parser.description = "Train the embedded risk model; writes safetensors + a model card."
    parser.add_argument("--data", required=True, help="folder made by make-risk-data")
    parser.add_argument("--out", required=True, help="weights file to write (.safetensors)")
    parser.add_argument("--epochs", type=positive_int, default=30)
    parser.add_argument("--seed", type=non_negative_int, default=0)
    parser.add_argument("--heldout", default=None,
                        help="a folder made with another seed, scored into the model card")
    parser.add_argument("--paper-pairs", action="store_true",
                        help="also score the paper's 8 (scenario, env) pairs into the card")
    parser.add_argument("--threads", type=positive_int, default=2, help="torch threads (default 2)")


def run_train(args) -> int:
    from alphaadj_drake.models.risk_train import train

    try:
        summary = train(args.data, args.out, epochs=args.epochs, seed=args.seed,
                        heldout_dir=args.heldout, paper_pairs=args.paper_pairs,
                        threads=args.threads)
    except (ValueError, FileNotFoundError) as e:
        return _error(str(e))
    for name, m in summary["metrics"].items():
        _print_metrics(name, m)
    for name, m in summary.get("paper_pairs", {}).items():
        _print_metrics(f"paper pair {name}", m)
    return 0


# ---------------------------------------------------------------- eval-risk

def configure_eval(parser: argparse.ArgumentParser) -> None:
    parser.description = ("MAE and Spearman rho of the embedded risk model against the "
                           "geometric labels, on a data folder and the paper's 8 pairs.")
    parser.add_argument("--weights", default=None,
                        help="a .safetensors file (default: the shipped weights)")
    parser.add_argument("--data", default=None, help="folder made by make-risk-data")
    parser.add_argument("--no-paper-pairs", action="store_true",
                        help="skip the paper's 8 (scenario, env) pairs")
    parser.add_argument("--json", default=None, help="also write the figures to this JSON file")


def run_eval(args) -> int:
    from alphaadj_drake.models.risk_train import evaluate, evaluate_paper_pairs

    if args.data is None and args.no_paper_pairs:
        return _error("nothing to evaluate: give --data DIR or drop --no-paper-pairs")
    out = {}
    try:
        if args.data is not None:
            out["data"] = evaluate(args.weights, args.data)
            _print_metrics(f"{args.data} (seed {out['data']['data_seed']})", out["data"])
            for env, m in out["data"]["by_env"].items():
                _print_metrics(f"  {env}", m)
        if not args.no_paper_pairs:
            out["paper_pairs"] = evaluate_paper_pairs(args.weights)
            for name, m in out["paper_pairs"].items():
                _print_metrics(f"paper pair {name}", m)
    except (ValueError, FileNotFoundError) as e:
        return _error(str(e))
    if args.json:
        with open(args.json, "w") as f:
            json.dump(out, f, indent=2)
    return 0


def _print_metrics(name: str, m: dict) -> None:
    print(f"{name:40s} n {m['n']:5d}  MAE {m['mae']:.3f}  Spearman rho {m['spearman']:.3f}")


def main(argv=None) -> int:
    """Stand-alone entry (``python -m alphaadj_drake.models.risk_cli CMD ...``) until cli.py
    registers these."""
    ap = argparse.ArgumentParser(prog="alphaadj-risk")
    sub = ap.add_subparsers(dest="cmd", required=True)
    for name, configure, run in (("make-risk-data", configure_make_data, run_make_data),
                                 ("train-risk", configure_train, run_train),
                                 ("eval-risk", configure_eval, run_eval)):
        p = sub.add_parser(name)
        configure(p)
        p.set_defaults(func=run)
    args = ap.parse_args(argv)
    return args.func(args)


if __name__ == "__main__":
    sys.exit(main())
