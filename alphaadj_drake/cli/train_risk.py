"""``alphaadj train-risk``: train the embedded risk model."""

from __future__ import annotations

import argparse

from alphaadj_drake.cli.common import error as _error
from alphaadj_drake.cli.common import non_negative_int, positive_int, print_risk_metrics


def configure_parser(parser: argparse.ArgumentParser) -> None:
    parser.description = "Train the embedded risk model; writes safetensors + a model card."
    parser.add_argument("--data", required=True, help="folder made by make-risk-data")
    parser.add_argument("--out", required=True, help="weights file to write (.safetensors)")
    parser.add_argument("--epochs", type=positive_int, default=30)
    parser.add_argument("--seed", type=non_negative_int, default=0)
    parser.add_argument("--heldout", default=None,
                        help="a folder made with another seed, scored into the model card")
    parser.add_argument("--paper-pairs", action="store_true",
                        help="also score the paper's 8 (scenario, env) pairs into the card")
    parser.add_argument("--kind-probe", action="store_true",
                        help="also score each kind at the same places into the card "
                             "(training.train.kind_probe)")
    parser.add_argument("--threads", type=positive_int, default=2, help="torch threads (default 2)")


def run(args) -> int:
    from alphaadj_drake.training.train import train

    try:
        summary = train(args.data, args.out, epochs=args.epochs, seed=args.seed,
                        heldout_dir=args.heldout, paper_pairs=args.paper_pairs,
                        probe_kinds=args.kind_probe, threads=args.threads)
    except (ValueError, FileNotFoundError) as e:
        return _error(str(e))
    for name, m in summary["metrics"].items():
        print_risk_metrics(name, m)
    for name, m in summary.get("paper_pairs", {}).items():
        print_risk_metrics(f"paper pair {name}", m)
    return 0
