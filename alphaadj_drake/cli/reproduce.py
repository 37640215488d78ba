"""``alphaadj reproduce``: the paper's table, figures and headlines in one command.

    alphaadj reproduce --runs 25 --risk embedded --out results/
    alphaadj reproduce --quick --risk embedded,oracle --out /tmp/quick
    alphaadj reproduce --suite all --runs 25 --risk embedded,oracle --out results/

``--suite semantic`` runs the semantic scenes (hazards only an obstacle's look announces) and,
for every image-reading risk backend, two attribution variants of AlphaAdj: ``blind:<risk>``
(the model fed a constant grey frame) and ``<risk>@uniform`` (every obstacle drawn as the same
plain cylinder).
"""

from __future__ import annotations

import argparse
import dataclasses as dc
import os
import sys
import time
from pathlib import Path
from typing import Optional

import numpy as np

from alphaadj_drake.experiments import figures, report, runner
from alphaadj_drake.experiments.video import reproduce_videos
from alphaadj_drake.params import AlphaAdjParams
from alphaadj_drake.scenarios.schema import BUILTIN_SCENARIOS, ENVIRONMENTS, SEMANTIC_SCENARIOS

PAPER_RUNS = 25
# The paper sweeps its [alpha_min, alpha_max] = [0.1, 0.6] in 6 points; we sweep ours.
SWEEP_POINTS = 6
QUICK_SWEEP_POINTS = 3
SWEEP_RUNS = 10                      # the paper's sweep averages 10 runs
QUICK_SCENARIOS = ("frontal", "cluttered")   # the sweep needs cluttered
SUITES = {"paper": BUILTIN_SCENARIOS, "semantic": SEMANTIC_SCENARIOS,
          "all": BUILTIN_SCENARIOS + SEMANTIC_SCENARIOS}
QUICK_SUITES = {"paper": QUICK_SCENARIOS, "semantic": ("person_steps_out", "benign_clutter"),
                "all": QUICK_SCENARIOS + ("person_steps_out", "benign_clutter")}
ATTRIBUTION_METHOD = "alphaadj"
CAP_ONLY = "cap_only"                # reads when answers arrive, not their risk


def _csv_list(text: str) -> list[str]:
    return [t.strip() for t in str(text).split(",") if t.strip()]


def _flat(values) -> list[str]:
    """--envs a b, --envs a,b and repeated flags all give [a, b]."""
    out = []
    for v in values or []:
        out += _csv_list(v)
    return list(dict.fromkeys(out))


def configure_parser(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("--out", required=True, help="output folder (resumes if it has results)")
    parser.add_argument("--runs", type=int, default=None,
                        help=f"seeds per setup (default: {PAPER_RUNS}; 1 with --quick)")
    parser.add_argument("--risk", default="embedded",
                        help="risk backend(s), comma-separated: embedded, oracle, tiny, "
                             "llava:PATH, http://HOST:PORT[/v1]")
    parser.add_argument("--latency", default="modeled",
                        help="latency mode(s), comma-separated: modeled | modeled:<mean_s> | wall")
    parser.add_argument("--suite", choices=tuple(SUITES), default="paper",
                        help="paper: the paper's 4 scenes; semantic: the semantic scenes and "
                             "the attribution variants; all: both")
    parser.add_argument("--quick", action="store_true",
                        help="reduced run that still writes every file: 1 seed, frontal and "
                             "cluttered in both environments, a 3-point sweep; it leaves out "
                             "the dynamic scenes and says so (stdout and report.md)")
    parser.add_argument("--no-preflight", action="store_true",
                        help="with an http:// risk: skip the check that the server answers "
                             "before any rollout")
    parser.add_argument("--jobs", type=int, default=None,
                        help="parallel rollouts (default: the number of CPUs)")
    parser.add_argument("--executor", choices=runner.EXECUTORS, default="process")
    parser.add_argument("--ray-address", default=None,
                        help="Ray cluster address for --executor ray (default: a local Ray)")
    parser.add_argument("--envs", nargs="+", default=None,
                        help=f"environments (default: {' '.join(ENVIRONMENTS)})")
    parser.add_argument("--scenarios", nargs="+", default=None,
                        help="built-in names or YAML paths (default: all four; "
                             "frontal cluttered with --quick)")
    parser.add_argument("--methods", nargs="+", default=None,
                        help="default: " + " ".join(report.MAIN_METHODS))
    parser.add_argument("--sweep-alphas", default=None,
                        help="fixed alphas for the sweep in the warehouse cluttered field, "
                             "comma-separated (default: 6 points from alpha_min to alpha_max, "
                             "3 with --quick; 'none' to skip)")
    parser.add_argument("--sweep-runs", type=int, default=None,
                        help=f"seeds per sweep alpha (default min(runs, {SWEEP_RUNS}))")
    parser.add_argument("--seed", type=int, default=0, help="first seed")
    parser.add_argument("--params", default=None,
                        help="YAML file of AlphaAdjParams (default: the built-in values)")
    from alphaadj_drake.cli.common import add_unicycle_option
    add_unicycle_option(parser)
    parser.add_argument("--report-only", action="store_true",
                        help="rewrite the tables and figures from results.csv, run nothing")
    parser.add_argument("--no-progress", action="store_true", help="hide the progress bar")
    # For tests and other simulators: 'module:function' with a RolloutConfig beside it.
    parser.add_argument("--rollout", default=runner.DEFAULT_ROLLOUT, help=argparse.SUPPRESS)


class UsageError(ValueError):
    pass


def _check_method(m: str, params: AlphaAdjParams) -> str:
    """The method as results.csv keys it, checked by the same parser as ``alphaadj run``."""
    from alphaadj_drake.diagrams.navigation import parse_method
    try:
        spec = parse_method(m, params)
    except ValueError as e:
        raise UsageError(f"--methods: {e}") from None
    return f"fixed:{spec.fixed_alpha:g}" if m.strip().startswith("fixed:") else spec.name


def _check_scenario(s: str) -> str:
    """A scenario name or YAML path, loaded (and so validated) as ``alphaadj run`` loads it."""
    from alphaadj_drake.scenarios.schema import load_scenario
    try:
        load_scenario(s)
    except ValueError as e:
        raise UsageError(f"--scenarios: {e}") from None
    return s


def _check_latency(text: str, params: AlphaAdjParams) -> str:
    from alphaadj_drake.diagrams.rollout import apply_latency_spec
    try:
        apply_latency_spec(text, params)
    except ValueError as e:
        raise UsageError(f"--latency: {e}") from None
    return text


def _check_risk(spec: str, *, preflight: bool = False) -> str:
    """Build the backend once here, so a bad spec fails before any rollout; with
    ``preflight``, an http:// backend must answer its health check."""
    from alphaadj_drake.diagrams.rollout import split_risk_appearance
    from alphaadj_drake.models.registry import make_risk_model
    try:
        model = make_risk_model(split_risk_appearance(spec)[0])
    except ValueError as e:
        raise UsageError(f"--risk: {e}") from None
    except Exception as e:  # a backend that cannot load (missing weights, bad folder)
        raise UsageError(f"--risk {spec!r} cannot be used: {type(e).__name__}: {e}") from None
    try:
        model.close()
    except Exception:
        pass
    from alphaadj_drake.models.preflight import check_endpoint, is_http_spec
    if preflight and is_http_spec(spec):
        try:
            check_endpoint(spec)
        except ValueError as e:
            raise UsageError(f"--risk: {e}") from None
    return spec


def quick_left_out(args: argparse.Namespace, plan: Plan) -> list[str]:
    """What --quick's defaults leave out of the full reproduction (an option given
    explicitly keeps its value and is not listed)."""
    if not args.quick:
        return []
    from alphaadj_drake.scenarios.schema import load_scenario
    out = []
    missing = [s for s in SUITES[plan.suite] if s not in plan.scenarios]
    if args.scenarios is None and missing:
        moving = [s for s in missing
                  if any(ob.motion.peak_speed() > 0.0 for ob in load_scenario(s).obstacles)]
        what = "the moving-obstacle scenes, " if moving == missing else ""
        out.append(f"scenarios {', '.join(missing)} ({what}where the methods differ most; "
                   f"claims that rest on them may read DIFFERS here; add them with "
                   f"--scenarios {' '.join(SUITES[plan.suite])})")
    if args.runs is None and plan.runs < PAPER_RUNS:
        out.append(f"seeds {plan.seed + plan.runs}..{plan.seed + PAPER_RUNS - 1} ({plan.runs} "
                   f"per setup instead of {PAPER_RUNS}: single outcomes, no spread)")
    if plan.has_sweep and args.sweep_alphas is None and len(plan.sweep_alphas) < SWEEP_POINTS:
        out.append(f"sweep points: {len(plan.sweep_alphas)} of {SWEEP_POINTS}")
    if plan.has_sweep and args.sweep_runs is None and plan.sweep_runs < SWEEP_RUNS:
        out.append(f"sweep seeds: {plan.sweep_runs} per alpha instead of {SWEEP_RUNS}")
    return out


def risk_warnings(rows, params: AlphaAdjParams) -> list[str]:
    """One WARNING per risk backend whose rollouts (of risk-reading methods) got no valid
    estimate or were stale most of the time."""
    import json

    from alphaadj_drake.cli.common import STALE_WARN_FRACTION, method_queries_risk
    bad: dict = {}
    for r in rows:
        if r.get("error") is not None or not method_queries_risk(r["method"], params):
            continue
        entry = bad.setdefault(r["risk"], [0, 0, 0, {}])
        entry[0] += 1
        no_valid = (r.get("vlm_valid") or 0) == 0
        stale = (r.get("stale_fraction") or 0.0) > STALE_WARN_FRACTION
        entry[1] += no_valid
        entry[2] += stale and not no_valid
        if no_valid or stale:
            raw = r.get("vlm_errors")
            try:
                errors = raw if isinstance(raw, dict) else json.loads(raw or "{}")
            except (TypeError, ValueError):
                errors = {}
            for k, v in (errors.items() if isinstance(errors, dict) else ()):
                entry[3][k] = entry[3].get(k, 0) + int(v)
    lines = []
    for risk, (n, no_valid, stale, errors) in bad.items():
        if no_valid or stale:
            counts = ", ".join(f"{k}: {v}" for k, v in sorted(errors.items(), key=lambda kv: -kv[1]))
            lines.append(f"WARNING: risk {risk}: {no_valid} of {n} rollouts got no valid "
                         f"estimate and {stale} more were stale over {100 * STALE_WARN_FRACTION:.0f}% "
                         f"of the time (errors: {counts or 'none'})")
    return lines


@dc.dataclass
class Plan:
    out: Path
    runs: int
    risks: list
    latencies: list
    envs: list
    scenarios: list
    methods: list
    sweep_alphas: list
    sweep_runs: int
    seed: int
    params: AlphaAdjParams
    jobs: int
    executor: str
    ray_address: Optional[str]
    progress: bool
    rollout: str = runner.DEFAULT_ROLLOUT
    suite: str = "paper"

    @property
    def attribution_risks(self) -> list[str]:
        """The attribution variants of each image-reading risk, for the semantic scenes."""
        if not any(s in SEMANTIC_SCENARIOS for s in self.scenarios) \
                or ATTRIBUTION_METHOD not in self.methods:
            return []
        image_risks = [r for r in self.risks if not r.startswith(("oracle", "blind:"))
                       and "@" not in r]
        return [v for r in image_risks for v in (f"blind:{r}", f"{r}@uniform")]

    @property
    def seeds(self) -> list[int]:
        return list(range(self.seed, self.seed + self.runs))

    @property
    def has_sweep(self) -> bool:
        return bool(self.sweep_alphas) and report.SWEEP_ENV in self.envs \
            and report.SWEEP_SCENARIO in self.scenarios


def default_sweep_alphas(params: AlphaAdjParams, points: int) -> list[float]:
    """``points`` alphas evenly from alpha_min to alpha_max (4 significant digits)."""
    lo, hi = params.risk_map.alpha_min, params.risk_map.alpha_max
    return sorted({float(f"{a:.4g}") for a in np.linspace(lo, hi, points)})


def build_plan(args: argparse.Namespace) -> Plan:
    """Checks every option; UsageError names the option and the fix."""
    quick = bool(args.quick)
    runs = args.runs if args.runs is not None else (1 if quick else PAPER_RUNS)
    if runs < 1:
        raise UsageError(f"--runs must be >= 1, got {runs}")
    jobs = args.jobs if args.jobs is not None else (os.cpu_count() or 1)
    if jobs < 1:
        raise UsageError(f"--jobs must be >= 1, got {jobs}")
    envs = _flat(args.envs) or list(ENVIRONMENTS)
    for e in envs:
        if e not in ENVIRONMENTS:
            raise UsageError(f"--envs: unknown environment {e!r}; use {', '.join(ENVIRONMENTS)}")
    from alphaadj_drake.cli.common import load_params
    try:
        params = load_params(args.params)
    except ValueError as e:
        raise UsageError(str(e)) from None
    if args.unicycle is not None:
        params.unicycle.mode = args.unicycle
        try:
            params.validate()
        except ValueError as e:
            raise UsageError(f"--unicycle {args.unicycle}: {e}") from None
    default_scenarios = (QUICK_SUITES if quick else SUITES)[args.suite]
    scenarios = [_check_scenario(s) for s in (_flat(args.scenarios) or list(default_scenarios))]
    methods = list(dict.fromkeys(_check_method(m, params) for m in
                                 (_flat(args.methods) or list(report.MAIN_METHODS))))
    risks = _csv_list(args.risk)
    if not risks:
        raise UsageError("--risk needs at least one backend, e.g. --risk embedded")
    latencies = [_check_latency(x, params) for x in _csv_list(args.latency)] or ["modeled"]
    if args.sweep_alphas is None:
        alphas = default_sweep_alphas(params, QUICK_SWEEP_POINTS if quick else SWEEP_POINTS)
    elif args.sweep_alphas.strip().lower() == "none":
        alphas = []
    else:
        try:
            alphas = [float(a) for a in _csv_list(args.sweep_alphas)]
        except ValueError:
            raise UsageError(f"--sweep-alphas must be comma-separated numbers or 'none', got "
                             f"{args.sweep_alphas!r}") from None
        if any(not a > 0 for a in alphas):
            raise UsageError(f"--sweep-alphas must all be > 0, got {alphas}")
    sweep_runs = args.sweep_runs if args.sweep_runs is not None else min(runs, SWEEP_RUNS)
    if sweep_runs < 1:
        raise UsageError(f"--sweep-runs must be >= 1, got {sweep_runs}")
    return Plan(out=Path(args.out), runs=runs, risks=risks, latencies=latencies, envs=envs,
                scenarios=scenarios, methods=methods, sweep_alphas=alphas,
                sweep_runs=sweep_runs, seed=int(args.seed), params=params,
                jobs=jobs, executor=args.executor, ray_address=args.ray_address,
                progress=not args.no_progress, rollout=args.rollout, suite=args.suite)


def frames_job(plan: Plan) -> runner.Job:
    """The run whose camera frames feed risk_examples.png: an image-based risk if any."""
    risk = next((r for r in plan.risks if r != "oracle"), plan.risks[0])
    env = report.SWEEP_ENV if report.SWEEP_ENV in plan.envs else plan.envs[0]
    scenario = "frontal" if "frontal" in plan.scenarios else plan.scenarios[0]
    method = "alphaadj" if "alphaadj" in plan.methods else plan.methods[0]
    return runner.Job(env, scenario, method, risk, plan.latencies[0], plan.seed)


def plan_tasks(plan: Plan) -> list[runner.Task]:
    """The tasks that run: every planned one but those whose row is shared (shared_job)."""
    return [t for t in _planned_tasks(plan) if shared_job(plan, t.job) is None]


def _planned_tasks(plan: Plan) -> list[runner.Task]:
    tasks = [runner.Task(j, save_trajectory=j.seed == plan.seed) for j in runner.make_jobs(
        plan.envs, plan.scenarios, plan.methods, plan.risks, plan.latencies, plan.seeds)]
    semantic = [s for s in plan.scenarios if s in SEMANTIC_SCENARIOS]
    if plan.attribution_risks:
        tasks += [runner.Task(j) for j in runner.make_jobs(
            plan.envs, semantic, [ATTRIBUTION_METHOD], plan.attribution_risks, plan.latencies,
            plan.seeds)]
    if plan.has_sweep:
        sweep = [f"fixed:{a:g}" for a in plan.sweep_alphas]
        tasks += [runner.Task(j) for j in runner.make_jobs(
            [report.SWEEP_ENV], [report.SWEEP_SCENARIO], sweep, plan.risks, plan.latencies,
            range(plan.seed, plan.seed + plan.sweep_runs))]
    tasks.append(runner.Task(frames_job(plan), save_trajectory=True, record_frames=True))
    return runner.merge_tasks(tasks)


def shared_job(plan: Plan, job: runner.Job) -> Optional[runner.Job]:
    """The job whose run stands for ``job``, or None when ``job`` runs itself.

    A method that never reads the risk (the fixed alphas) gives the same trajectory under
    every risk backend, so it runs once, under the figures' risk, and its row is shared by the
    others. Cap only reads no risk value either, only when answers arrive; under modeled
    latency that is the same for every backend that answers each query validly, so a backend
    that does so by construction (the oracles) shares cap only's row too, provided that the
    run it shares answered every query (shared_row_stands)."""
    from alphaadj_drake.cli.common import method_queries_risk
    from alphaadj_drake.models.registry import answers_every_query
    risk = figure_plan(plan).risk
    # A stand-in simulator (--rollout) may read the risk whatever the method.
    if job.risk == risk or plan.rollout != runner.DEFAULT_ROLLOUT:
        return None
    if not method_queries_risk(job.method, plan.params) or (
            job.method == CAP_ONLY and job.latency.startswith("modeled")
            and answers_every_query(job.risk)):
        return dc.replace(job, risk=risk)
    return None


def shared_row_stands(job: runner.Job, row: dict) -> bool:
    """Whether ``row`` (the run of shared_job(plan, job)) stands for ``job``: always for a
    fixed alpha; for cap only, when none of that run's answers was invalid and it had no error
    (a query still in flight at the end is no answer, for any backend)."""
    if job.method != CAP_ONLY:
        return True
    return not row.get("error") and row.get("vlm_invalid") == 0


def _stand_in(plan: Plan, job: runner.Job, rows: dict) -> tuple[Optional[dict], bool]:
    """The row in ``rows`` of the run that stands for ``job`` (None: it has none, or none yet)
    and whether that row stands (shared_row_stands)."""
    source = shared_job(plan, job)
    row = rows.get(source.key()) if source is not None else None
    return row, row is not None and shared_row_stands(job, row)


def unshared_tasks(plan: Plan) -> list[runner.Task]:
    """The shared jobs whose stand-in's row (in results.csv) cannot stand for them: they run."""
    rows = runner.latest_rows(runner.read_results(plan.out / runner.RESULTS_FILE),
                              runner.params_sha(plan.params))
    out = []
    for task in _planned_tasks(plan):
        row, stands = _stand_in(plan, task.job, rows)
        if row is not None and not stands:
            out.append(task)
    return out


def planned_jobs(plan: Plan) -> list[runner.Job]:
    """Every job the report reads: the ones that run, then the ones whose row is shared."""
    jobs = [t.job for t in _planned_tasks(plan)]
    shared = {j for j in jobs if shared_job(plan, j) is not None}
    return [j for j in jobs if j not in shared] + [j for j in jobs if j in shared]


def figure_plan(plan: Plan) -> figures.FigurePlan:
    ordered = report.variants({(r, la): None for r in plan.risks for la in plan.latencies})
    risk, latency = ordered[0]
    # The 2x4 figure and the timelines are the paper's scenes (or the semantic ones alone).
    paper = [s for s in plan.scenarios if s not in SEMANTIC_SCENARIOS]
    return figures.FigurePlan(risk=risk, latency=latency, envs=plan.envs,
                              scenarios=paper or plan.scenarios, methods=plan.methods, seed=plan.seed,
                              frames_job=frames_job(plan))


def plan_rows(plan: Plan, jobs: Optional[list] = None) -> tuple[list[dict], int, list]:
    """The rows of ``jobs`` (default planned_jobs(plan); the latest per job, current params
    only; a shared job's row is its stand-in's, under its own risk), how many rows of
    results.csv were made with other parameters, and the jobs whose row is a stand-in's."""
    all_rows = runner.read_results(plan.out / runner.RESULTS_FILE)
    sha = runner.params_sha(plan.params)
    rows = runner.latest_rows(all_rows, sha)
    stale = sum(1 for r in all_rows if r.get("params_sha") != sha)
    out, shared = [], []
    for job in planned_jobs(plan) if jobs is None else jobs:
        row, stands = _stand_in(plan, job, rows)
        if stands:
            # A shared row says which backend it stands for, as a row of its own would.
            out.append({**row, "risk": job.risk, "risk_backend": job.risk})
            shared.append(job)
        elif job.key() in rows:   # its own run (e.g. an older results.csv)
            out.append(rows[job.key()])
    return out, stale, shared


def shared_rows_text(plan: Plan, shared: list) -> str:
    """report.md's line on the rows that are another risk's run (plan_rows' ``shared``)."""
    fixed = sum(1 for j in shared if j.method != CAP_ONLY)
    cap_only = len(shared) - fixed
    parts = ([f"{fixed} of the fixed alphas (they never read the risk)"] if fixed else []) + (
        [f"{cap_only} of cap only under modeled latency, for the oracles (it reads only when "
         "answers arrive, and they answer every query)"] if cap_only else [])
    return (f"{' and '.join(parts)}: each is the run under risk {figure_plan(plan).risk} with "
            "the same seed, held once in results.csv")


def run(args: argparse.Namespace) -> int:
    started = time.perf_counter()
    try:
        plan = build_plan(args)
        if not args.report_only:
            from alphaadj_drake.cli.common import method_queries_risk
            queries = any(method_queries_risk(m, plan.params) for m in plan.methods)
            for spec in plan.risks:
                _check_risk(spec, preflight=queries and not args.no_preflight)
    except UsageError as e:
        print(f"alphaadj reproduce: error: {e}", file=sys.stderr)
        return 2
    plan.out.mkdir(parents=True, exist_ok=True)
    from pydrake.common.yaml import yaml_dump_typed
    (plan.out / "params.yaml").write_text(yaml_dump_typed(plan.params))
    tasks = plan_tasks(plan)
    summary = None
    if not args.report_only:
        try:
            summary = runner.run_batch(tasks, plan.out, params=plan.params, jobs=plan.jobs,
                                       executor=plan.executor, ray_address=plan.ray_address,
                                       progress=plan.progress, rollout=plan.rollout)
            unshared = unshared_tasks(plan)
            if unshared:
                summary = summary.merged(runner.run_batch(
                    unshared, plan.out, params=plan.params, jobs=plan.jobs,
                    executor=plan.executor, ray_address=plan.ray_address,
                    progress=plan.progress, rollout=plan.rollout))
        except ValueError as e:  # e.g. an old results.csv with other columns
            print(f"alphaadj reproduce: error: {e}", file=sys.stderr)
            return 2
        except KeyboardInterrupt:
            print("interrupted: finished rows are in results.csv; rerun the same command to "
                  "resume", file=sys.stderr)
            return 130
    jobs = planned_jobs(plan)
    rows, other_params, shared = plan_rows(plan, jobs)
    if other_params:
        print(f"note: {other_params} rows of {plan.out / runner.RESULTS_FILE} were made with "
              "other parameters and are ignored (their jobs rerun unless --report-only)",
              file=sys.stderr)
    n_planned = len(jobs)
    settings = {
        "runs per setup": f"{plan.runs} (seeds {plan.seed}..{plan.seed + plan.runs - 1})",
        "environments": ", ".join(plan.envs), "scenarios": ", ".join(plan.scenarios),
        "methods": ", ".join(plan.methods), "suite": plan.suite,
        **({"attribution variants": ", ".join(plan.attribution_risks)}
           if plan.attribution_risks else {}),
        "sweep": (f"fixed α {', '.join(f'{a:g}' for a in plan.sweep_alphas)}, "
                  f"{plan.sweep_runs} runs each" if plan.has_sweep else "not run"),
        **({"shared rows": shared_rows_text(plan, shared)} if shared else {}),
        "unicycle": plan.params.unicycle.mode,
        "params": f"params.yaml (sha {runner.params_sha(plan.params)})",
        "rows in this report": f"{len(rows)} of {n_planned} planned ({len(shared)} shared)",
    }
    if other_params:
        settings["ignored"] = f"{other_params} rows made with other parameters"
    left_out = quick_left_out(args, plan)
    if left_out:
        settings["left out by --quick"] = "; ".join(left_out)
    if summary is not None:
        settings["this invocation"] = (
            f"{summary.ran} rollouts run, {summary.skipped} resumed from results.csv, "
            f"{summary.wall_s:.1f} s with {plan.jobs} {plan.executor} jobs")
    table, rep = report.write_reports(plan.out, rows, settings=settings, params=plan.params)
    figs = figures.write_figures(plan.out, rows, figure_plan(plan))
    figs += reproduce_videos(plan, quick=args.quick, report_only=args.report_only)
    paper_rows, semantic_rows = report.split_suites(r for r in rows if r.get("error") is None)
    cells = report.summarize(paper_rows)
    for v in report.variants(cells):
        for c in report.check_claims(cells, v, plan.params):
            print(f"[{report.variant_label(v, report.variants(cells))}] {c.verdict}: {c.text}"
                  f" -- {c.evidence}")
    cells = report.summarize(semantic_rows)
    vs = report.variants(cells)
    for v in vs:
        if report.is_attribution(v[0]):
            continue
        for c in report.semantic_claims(cells, v) + report.attribution_claims(cells, v, vs):
            print(f"[semantic, {report.variant_label(v, vs)}] {c.verdict}: {c.text} -- "
                  f"{c.evidence}")
    if left_out:
        print("note: --quick left out " + "; ".join(left_out))
    for line in risk_warnings(rows, plan.params):
        print(line, file=sys.stderr)
    errors = [r for r in rows if r.get("error") is not None]
    for p in [plan.out / runner.RESULTS_FILE, table, rep, *figs]:
        print(f"wrote {p}")
    print(f"reproduce: {len(rows)} rows, {len(errors)} errors, "
          f"{time.perf_counter() - started:.1f} s")
    if errors:
        print(f"alphaadj reproduce: {len(errors)} rollouts failed (see report.md); rerun to "
              "retry them", file=sys.stderr)
        return 1
    return 0


def main(argv=None) -> int:
    from alphaadj_drake.cli.common import RawDescriptionDefaultsHelpFormatter, show_defaults
    parser = argparse.ArgumentParser(prog="alphaadj reproduce", description=__doc__)
    configure_parser(parser)
    show_defaults(parser, RawDescriptionDefaultsHelpFormatter)
    return run(parser.parse_args(argv))


if __name__ == "__main__":
    sys.exit(main())
