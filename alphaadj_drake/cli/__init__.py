"""The ``alphaadj`` command line: run | serve | render | reproduce | scenarios | make-risk-data |
train-risk | eval-risk | calibrate. One module per command; nothing below this package imports it."""

from __future__ import annotations

import argparse
import importlib
import sys

from alphaadj_drake.cli.common import SHOW_DEFAULTS, show_defaults

# command -> (module, configure function, run function, help); imported only when used.
COMMANDS = {
    "run": ("alphaadj_drake.cli.run", "configure_parser", "run",
            "simulate one rollout; writes metrics.json, trajectory.csv, topdown.png"),
    "serve": ("alphaadj_drake.cli.serve", "configure_parser", "run",
              "serve a risk model over HTTP (/risk, /health, /v1/chat/completions)"),
    "render": ("alphaadj_drake.cli.render", "configure_parser", "run",
               "save what the robot's camera sees at a given time"),
    "reproduce": ("alphaadj_drake.cli.reproduce", "configure_parser", "run",
                  "reproduce the paper's table and figures"),
    "scenarios": ("alphaadj_drake.cli.scenarios", "configure_parser", "run",
                  "list the scenarios, or write one's YAML to edit (--export NAME)"),
    "make-risk-data": ("alphaadj_drake.cli.make_risk_data", "configure_parser", "run",
                       "render a labelled dataset for the embedded risk model"),
    "train-risk": ("alphaadj_drake.cli.train_risk", "configure_parser", "run",
                   "train the embedded risk model"),
    "eval-risk": ("alphaadj_drake.cli.eval_risk", "configure_parser", "run",
                  "evaluate the embedded risk model (MAE, Spearman rho)"),
    "calibrate": ("alphaadj_drake.cli.calibrate", "configure_parser", "run",
                  "choose the floors, M_safe and gamma on training layouts"),
}

def _top_level_help() -> str:
    lines = ["usage: alphaadj COMMAND [options]   (alphaadj COMMAND --help for its options)", "",
             "commands:"]
    lines += [f"  {name:15s} {spec[3]}" for name, spec in COMMANDS.items()]
    return "\n".join(lines)


def main(argv=None) -> int:
    argv = list(sys.argv[1:] if argv is None else argv)
    if not argv or argv[0] in ("-h", "--help"):
        print(_top_level_help())
        return 0 if argv else 2
    command = argv[0]
    if command not in COMMANDS:
        print(f"alphaadj: unknown command {command!r}\n\n{_top_level_help()}", file=sys.stderr)
        return 2
    module_name, configure_name, run_name, help_text = COMMANDS[command]
    module = importlib.import_module(module_name)
    parser = argparse.ArgumentParser(prog=f"alphaadj {command}", description=help_text)
    getattr(module, configure_name)(parser)
    if command in SHOW_DEFAULTS:
        show_defaults(parser)
    args = parser.parse_args(argv[1:])
    try:
        return int(getattr(module, run_name)(args) or 0)
    except (ValueError, FileNotFoundError) as e:
        print(f"alphaadj {command}: error: {e}", file=sys.stderr)
        return 2


if __name__ == "__main__":
    sys.exit(main())
