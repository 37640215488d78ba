"""``alphaadj run``: simulate one rollout; writes metrics.json, trajectory.csv, topdown.png."""

from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path

from alphaadj_drake.cli.common import (
    STALE_WARN_FRACTION,
    add_unicycle_option,
    load_params,
    method_queries_risk,
    non_negative_int,
    positive_float,
    positive_int,
    risk_kind,
)

DEFAULT_OUT_ROOT = Path("out")


def configure_parser(parser: argparse.ArgumentParser) -> None:
    from alphaadj_drake.diagrams.navigation import METHODS_HELP
    from alphaadj_drake.diagrams.rollout import LATENCY_HELP
    from alphaadj_drake.models.registry import RISK_SPEC_HELP
    from alphaadj_drake.scenarios.schema import ENVIRONMENTS
    parser.add_argument("--scenario", default="frontal",
                        help="frontal | cluttered | dynamic | dynamic_frontal | PATH.yaml "
                             "(alphaadj scenarios --export NAME writes one to edit)")
    parser.add_argument("--env", choices=ENVIRONMENTS, default=None,
                        help="the scene the camera sees (default: the scenario file's env:, "
                             "toy where it has none)")
    parser.add_argument("--method", default="alphaadj", help=METHODS_HELP)
    parser.add_argument("--risk", default="embedded", help=RISK_SPEC_HELP)
    parser.add_argument("--latency", default="modeled", help=LATENCY_HELP)
    parser.add_argument("--seed", type=non_negative_int, default=0)
    parser.add_argument("--query-every", type=positive_int, default=None,
                        help="control steps between VLM queries (default: the params file's "
                             "query.every_n_steps, 30)")
    parser.add_argument("--t-stale", type=positive_float, default=None,
                        help="staleness threshold T_stale in s (default: the params file's "
                             "fusion.t_stale, 1.5)")
    add_unicycle_option(parser)
    parser.add_argument("--params", default=None, help="YAML file of AlphaAdjParams overrides")
    parser.add_argument("--no-randomize", action="store_true",
                        help="run the scenario exactly as written, without the seed's jitter")
    parser.add_argument("--no-preflight", action="store_true",
                        help="with --risk http://...: skip the check that the server answers "
                             "(/health, or /v1/models for a .../v1 URL) before the run")
    parser.add_argument("--meshcat", action="store_true",
                        help="record the run as a Meshcat animation (simulated time, played "
                             "back at real time in the browser) and keep the Meshcat server up "
                             "until Enter or Ctrl-C; without a terminal on stdin it does not wait")
    parser.add_argument("--out", default=None,
                        help=f"output folder (default: a fresh {DEFAULT_OUT_ROOT}/run-<time> per "
                             "run); a folder that already holds a run needs --force")
    parser.add_argument("--force", action="store_true",
                        help="write into an --out folder that already holds files")
    parser.add_argument("--video", default=None, metavar="PATH.mp4|PATH.gif",
                        help="also write a video: camera frames, top-down view and a timeline "
                             "of risk, alpha_vlm, the caps, alpha_final and stale (default: none)")

def fresh_out_dir(root: Path = DEFAULT_OUT_ROOT) -> Path:
    """root/run-<YYYYmmdd-HHMMSS>, with -2, -3, ... where that name is taken (created)."""
    import time
    stem = "run-" + time.strftime("%Y%m%d-%H%M%S")
    root.mkdir(parents=True, exist_ok=True)
    for i in range(1, 1000):
        path = root / (stem if i == 1 else f"{stem}-{i}")
        try:
            path.mkdir()
            return path
        except FileExistsError:
            continue
    raise ValueError(f"--out: no free run folder under {root}; pass --out")


def check_out_dir(out: Path, force: bool) -> Path:
    if out.exists() and not out.is_dir():
        raise ValueError(f"--out {str(out)!r} is a file, not a folder")
    if out.is_dir() and any(out.iterdir()) and not force:
        raise ValueError(f"--out {str(out)!r} already holds files; pass --force to write into "
                         "it, or leave --out out for a fresh folder")
    return out


def run(args) -> int:
    from alphaadj_drake.diagrams.rollout import RolloutConfig, run_rollout
    from alphaadj_drake.scenarios.schema import load_scenario
    params = load_params(args.params)
    if args.query_every is not None:
        params.query.every_n_steps = args.query_every
    if args.t_stale is not None:
        params.fusion.t_stale = args.t_stale
    if args.unicycle is not None:
        params.unicycle.mode = args.unicycle
    params.validate()
    scenario = load_scenario(args.scenario, robot_radius=params.robot.radius)
    env = args.env or scenario.env       # the flag, then the file, then the schema's default
    queries = method_queries_risk(args.method, params)
    out = check_out_dir(Path(args.out), args.force) if args.out is not None else None
    from alphaadj_drake.models.preflight import check_endpoint, is_http_spec
    if queries and is_http_spec(args.risk) and not args.no_preflight:
        check_endpoint(args.risk)
    config = RolloutConfig(scenario=scenario, env=env, method=args.method,
                           risk=args.risk, latency=args.latency, seed=args.seed, params=params,
                           randomize=not args.no_randomize)
    if args.video is not None:
        from alphaadj_drake.experiments.video import check_video_path
        video = check_video_path(args.video, "--video")
        config.record_frames = True
    meshcat = None
    if args.meshcat:
        from pydrake.geometry import StartMeshcat
        meshcat = StartMeshcat()
        meshcat.StartRecording(set_visualizations_while_recording=True)
        print(f"Meshcat: {meshcat.web_url()} (recording; the animation is published there "
              "when the run ends)", flush=True)
    result = run_rollout(config, meshcat=meshcat)
    out = out if out is not None else fresh_out_dir()
    write_run_outputs(result, out)
    if args.video is not None:
        from alphaadj_drake.experiments.video import write_run_video
        print(f"wrote {write_run_video(result, video)}")
    print(summary_line(result.metrics, out, queries=queries))
    warning = run_warning(result.metrics, queries=queries)
    if warning:
        print(warning, file=sys.stderr)
    if meshcat is not None:
        meshcat.StopRecording()
        meshcat.PublishRecording()
        hold_meshcat(meshcat)
    return 0


def hold_meshcat(meshcat, stdin=None) -> None:
    """Keep the Meshcat server (and its recording) up until Enter or Ctrl-C on a terminal."""
    stdin = sys.stdin if stdin is None else stdin
    url = meshcat.web_url()
    try:
        interactive = stdin is not None and stdin.isatty()
    except (ValueError, OSError):  # closed or detached
        interactive = False
    if not interactive:
        print(f"Meshcat: stdin is not a terminal, so not waiting; the server at {url} stops now",
              file=sys.stderr)
        return
    print(f"Meshcat: the run is recorded at {url}: open it, then the Controls panel > "
          "Animations > play. Press Enter or Ctrl-C to stop the server.", flush=True)
    try:
        stdin.readline()
    except KeyboardInterrupt:
        pass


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


def summary_line(m: dict, out: Path, *, queries: bool = True) -> str:
    """One line per run; the risk counts only for methods that query the risk."""
    ttg = f"{m['time_to_goal_s']:.2f} s" if m["time_to_goal_s"] is not None else "-"
    margin = f"{m['min_margin_m']:.3f} m" if m["min_margin_m"] is not None else "-"
    fallbacks = m.get("qp_fallback_steps", m.get("qp_failures"))
    line = (f"{m['scenario']}/{m['env']} {m['method']} seed={m['seed']}: "
            f"{m['outcome']} time_to_goal={ttg} path={m['path_length_m']:.2f} m "
            f"min_margin={margin} qp_fallbacks={fallbacks}")
    if queries:
        line += (f" stale={100 * m['stale_fraction']:.1f}% "
                 f"risk({risk_kind(m['risk_backend'])})={m['vlm_valid']}/{m['vlm_requests']} valid")
    return f"{line} -> {out}/metrics.json"


def run_warning(m: dict, *, queries: bool) -> str | None:
    """A WARNING line when a risk-reading run got no valid estimate or was mostly stale."""
    if not queries:
        return None
    valid, requests, stale = m["vlm_valid"], m["vlm_requests"], m["stale_fraction"]
    if valid == 0:
        problem = f"no valid risk estimate from {m['risk_backend']} in {requests} requests"
    elif stale > STALE_WARN_FRACTION:
        problem = (f"the risk estimate from {m['risk_backend']} was stale "
                   f"{100 * stale:.1f}% of the time")
    else:
        return None
    errors = m.get("vlm_errors") or {}
    counts = ", ".join(f"{k}: {v}" for k, v in sorted(errors.items(), key=lambda kv: -kv[1]))
    return (f"WARNING: {problem} (valid {valid}/{requests}, timeouts {m.get('vlm_timeouts', 0)}, "
            f"skipped busy {m.get('vlm_skipped_busy', 0)}; errors: {counts or 'none'}); "
            "stale steps ran on the hard cap")
