"""The ``alphaadj`` command line: run | serve | render | reproduce | make-risk-data | train-risk | eval-risk."""

from __future__ import annotations

import argparse
import importlib
import json
import math
import sys
from pathlib import Path

# command -> (module, configure function, run function, help); imported only when used.
COMMANDS = {
    "run": ("alphaadj_drake.cli", "configure_run", "run_run",
            "simulate one rollout; writes metrics.json, trajectory.csv, topdown.png"),
    "serve": ("alphaadj_drake.models.server", "configure_parser", "run",
              "serve a risk model over HTTP (/risk, /health, /v1/chat/completions)"),
    "render": ("alphaadj_drake.render_cli", "configure_parser", "run",
               "save what the robot's camera sees at a given time"),
    "reproduce": ("alphaadj_drake.experiments.reproduce_cli", "configure_parser", "run",
                  "reproduce the paper's table and figures"),
    "make-risk-data": ("alphaadj_drake.models.risk_cli", "configure_make_data", "run_make_data",
                       "render a labelled dataset for the embedded risk model"),
    "train-risk": ("alphaadj_drake.models.risk_cli", "configure_train", "run_train",
                   "train the embedded risk model"),
    "eval-risk": ("alphaadj_drake.models.risk_cli", "configure_eval", "run_eval",
                  "evaluate the embedded risk model (MAE, Spearman rho)"),
}


def non_negative_int(text: str) -> int:
    try:
        v = int(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"expected an integer >= 0, got {text!r}") from None
    if v < 0:
        raise argparse.ArgumentTypeError(f"expected an integer >= 0, got {v}")
    return v


def positive_int(text: str) -> int:
    v = non_negative_int(text)
    if v < 1:
        raise argparse.ArgumentTypeError(f"expected an integer >= 1, got {v}")
    return v


def positive_float(text: str) -> float:
    try:
        v = float(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"expected a number > 0, got {text!r}") from None
    if not (math.isfinite(v) and v > 0):
        raise argparse.ArgumentTypeError(f"expected a finite number > 0, got {text!r}")
    return v


def load_params(path):
    """AlphaAdjParams from a YAML file (fields as in params.py), or the defaults."""
    from alphaadj_drake.params import AlphaAdjParams
    if path is None:
        return AlphaAdjParams()
    from pydrake.common.yaml import yaml_load_typed
    p = Path(path)
    if not p.is_file():
        raise ValueError(f"--params: file {str(p)!r} does not exist")
    try:
        params = yaml_load_typed(schema=AlphaAdjParams, filename=str(p), defaults=AlphaAdjParams())
    except Exception as e:
        raise ValueError(f"--params {p}: {e}") from None
    try:
        return params.validate()
    except ValueError as e:
        raise ValueError(f"--params {p}: {e}") from None


def configure_run(parser: argparse.ArgumentParser) -> None:
    from alphaadj_drake.diagrams.navigation import METHODS_HELP
    from alphaadj_drake.diagrams.rollout import LATENCY_HELP
    from alphaadj_drake.models.registry import RISK_SPEC_HELP
    from alphaadj_drake.params import UNICYCLE_MODES
    parser.add_argument("--scenario", default="frontal",
                        help="frontal | cluttered | dynamic | dynamic_frontal | PATH.yaml")
    parser.add_argument("--env", default="toy", help="toy | warehouse")
    parser.add_argument("--method", default="alphaadj", help=METHODS_HELP)
    parser.add_argument("--risk", default="embedded", help=RISK_SPEC_HELP)
    parser.add_argument("--latency", default="modeled", help=LATENCY_HELP)
    parser.add_argument("--seed", type=non_negative_int, default=0)
    parser.add_argument("--query-every", type=positive_int, default=None,
                        help="control steps between VLM queries (default 30)")
    parser.add_argument("--t-stale", type=positive_float, default=None,
                        help="staleness threshold T_stale in s (default 1.5)")
    parser.add_argument("--unicycle", choices=UNICYCLE_MODES, default=None,
                        help="u_safe -> (v, omega) conversion (default heading, the paper's)")
    parser.add_argument("--params", default=None, help="YAML file of AlphaAdjParams overrides")
    parser.add_argument("--no-randomize", action="store_true",
                        help="run the scenario exactly as written, without the seed's jitter")
    parser.add_argument("--meshcat", action="store_true", help="watch it live in Meshcat")
    parser.add_argument("--out", default="out/run", help="output folder")


def run_run(args) -> int:
    from alphaadj_drake.diagrams.rollout import RolloutConfig, run_rollout
    params = load_params(args.params)
    if args.query_every is not None:
        params.query.every_n_steps = args.query_every
    if args.t_stale is not None:
        params.fusion.t_stale = args.t_stale
    if args.unicycle is not None:
        params.unicycle.mode = args.unicycle
    config = RolloutConfig(scenario=args.scenario, env=args.env, method=args.method,
                           risk=args.risk, latency=args.latency, seed=args.seed, params=params,
                           randomize=not args.no_randomize)
    meshcat = None
    if args.meshcat:
        from pydrake.geometry import StartMeshcat
        meshcat = StartMeshcat()
        print(f"Meshcat: {meshcat.web_url()}")
    result = run_rollout(config, meshcat=meshcat)
    write_run_outputs(result, Path(args.out))
    print(summary_line(result.metrics, Path(args.out)))
    return 0


def write_run_outputs(result, out: Path) -> None:
    import numpy as np
    out.mkdir(parents=True, exist_ok=True)
    (out / "metrics.json").write_text(json.dumps(result.metrics, indent=2, default=float) + "\n")
    columns = list(result.trajectory)
    table = np.column_stack([result.trajectory[c] for c in columns])
    np.savetxt(out / "trajectory.csv", table, delimiter=",", header=",".join(columns),
               comments="", fmt="%.9g")
    from alphaadj_drake.viz import save_topdown
    m = result.metrics
    save_topdown(out / "topdown.png", result.scenario,
                 np.column_stack([result.trajectory["x"], result.trajectory["y"]]),
                 result.trajectory["alpha_final"],
                 f"{m['scenario']} / {m['env']} / {m['method']} / risk {m['risk_backend']}: "
                 f"{m['outcome']}")


def summary_line(m: dict, out: Path) -> str:
    ttg = f"{m['time_to_goal_s']:.2f} s" if m["time_to_goal_s"] is not None else "-"
    margin = f"{m['min_margin_m']:.3f} m" if m["min_margin_m"] is not None else "-"
    return (f"{m['scenario']}/{m['env']} {m['method']} risk={m['risk_backend']} seed={m['seed']}: "
            f"{m['outcome']} time_to_goal={ttg} path={m['path_length_m']:.2f} m "
            f"min_margin={margin} stale={100 * m['stale_fraction']:.1f}% "
            f"qp_failures={m['qp_failures']} vlm={m['vlm_valid']}/{m['vlm_requests']} valid "
            f"-> {out}/metrics.json")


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
    args = parser.parse_args(argv[1:])
    try:
        return int(getattr(module, run_name)(args) or 0)
    except (ValueError, FileNotFoundError) as e:
        print(f"alphaadj {command}: error: {e}", file=sys.stderr)
        return 2


if __name__ == "__main__":
    sys.exit(main())
