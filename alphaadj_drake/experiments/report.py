"""Tables and the reproduction report, computed from results.csv rows.

Definitions (written into the files too):
- success: the run reached the goal; a setup succeeds when every run of it did;
- a setup collides when at least one of its runs collided;
- time to goal: mean +- sample std over the runs that reached the goal;
- min margin and path length: over the runs that did not collide (goal or timeout),
  as the paper reports them for a timed-out run but not for a collision;
- error rows (a rollout that raised) are left out of every statistic and listed.
"""

from __future__ import annotations

import dataclasses as dc
import math
from collections.abc import Iterable, Sequence
from pathlib import Path
from typing import Optional

import numpy as np

from alphaadj_drake.params import AlphaAdjParams
from alphaadj_drake.scenarios.schema import SEMANTIC_SCENARIOS

MAIN_METHODS = ("alphaadj", "cap_only", "no_cap", "fixed_min", "fixed_max")
METHOD_LABELS = {"alphaadj": "AlphaAdj", "cap_only": "Cap only", "no_cap": "No cap",
                 "fixed_min": "Fixed α_min", "fixed_max": "Fixed α_max"}
SCENARIO_LABELS = {"frontal": "Frontal", "cluttered": "Cluttered", "dynamic": "Dynamic",
                   "dynamic_frontal": "Dynamic frontal"}
ENV_ORDER = ("warehouse", "toy")          # the paper's figure: warehouse on top
SWEEP_ENV, SWEEP_SCENARIO = "warehouse", "cluttered"

# The paper's warehouse table (success, time to goal s, min margin m, path length m).
PAPER_WAREHOUSE = {
    ("frontal", "alphaadj"): (True, 8.733, 0.542, 9.967),
    ("frontal", "no_cap"): (True, 8.583, 0.522, 9.825),
    ("frontal", "fixed_min"): (True, 10.550, 2.766, 12.192),
    ("frontal", "fixed_max"): (False, None, None, None),
    ("cluttered", "alphaadj"): (True, 11.717, 0.246, 12.985),
    ("cluttered", "no_cap"): (False, None, None, None),
    ("cluttered", "fixed_min"): (True, 13.050, 1.551, 14.982),
    ("cluttered", "fixed_max"): (False, None, None, None),
    ("dynamic", "alphaadj"): (True, 10.267, 0.334, 11.689),
    ("dynamic", "no_cap"): (True, 10.667, 0.225, 12.165),
    ("dynamic", "fixed_min"): (False, None, 2.651, 24.180),   # timed out, did not collide
    ("dynamic", "fixed_max"): (True, 10.383, 0.067, 10.986),
    ("dynamic_frontal", "alphaadj"): (True, 10.850, 0.114, 12.051),
    ("dynamic_frontal", "no_cap"): (False, None, None, None),
    ("dynamic_frontal", "fixed_min"): (True, 11.633, 3.095, 13.651),
    ("dynamic_frontal", "fixed_max"): (False, None, None, None),
}
# The paper's headlines over its 8 setups (Discussion section).
PAPER_SETUP_SUCCESS = {"alphaadj": 8, "no_cap": 6, "fixed_min": 7, "fixed_max": 2}
PAPER_SETUP_COLLISIONS = {"alphaadj": 0, "no_cap": 2, "fixed_min": 0, "fixed_max": 6}
PAPER_MIN_EXTRA_PATH = (3.21, 18.5)       # m, %
PAPER_MIN_EXTRA_TIME = (1.27, 10.8)       # s, %
PAPER_NOCAP_EXTRA_TIME = (0.53, 4.5)      # s, %

DEFINITIONS = (
    "Success = runs that reached the goal / runs. Time to goal: mean ± sample std over the "
    "runs that reached the goal. Min margin and path length: over the runs that did not "
    "collide (goal or timeout). '(n=k)' marks a statistic over fewer runs than the setup has; "
    "'--' means no run counts. Rollouts that raised an error are excluded and listed.")


# ------------------------------------------------------------------ statistics

@dc.dataclass(frozen=True)
class Stat:
    mean: Optional[float]
    std: Optional[float]
    n: int

    @staticmethod
    def of(values: Iterable) -> Stat:
        x = np.array([float(v) for v in values if v is not None and math.isfinite(float(v))])
        if x.size == 0:
            return Stat(None, None, 0)
        return Stat(float(x.mean()), float(x.std(ddof=1)) if x.size > 1 else 0.0, int(x.size))


@dc.dataclass(frozen=True)
class Cell:
    """One (variant, env, scenario, method) group of runs."""

    runs: int
    success: int
    collisions: int
    timeouts: int
    errors: int
    time: Stat
    margin: Stat
    path: Stat
    path_goal: Stat             # path length over the goal-reaching runs only
    vision_bind: Stat = Stat(None, None, 0)          # fresh steps with alpha_vlm < soft cap
    vision_bind_active: Stat = Stat(None, None, 0)   # ... among the steps the filter acts on

    @property
    def all_success(self) -> bool:
        return self.runs > 0 and self.success == self.runs

    @property
    def collided(self) -> bool:
        return self.collisions > 0


def cell_of(rows: Sequence[dict]) -> Cell:
    ok = [r for r in rows if r.get("error") is None]
    safe = [r for r in ok if r.get("outcome") != "collision"]
    return Cell(
        runs=len(ok),
        success=sum(1 for r in ok if r.get("success")),
        collisions=sum(1 for r in ok if r.get("outcome") == "collision"),
        timeouts=sum(1 for r in ok if r.get("outcome") == "timeout"),
        errors=len(rows) - len(ok),
        time=Stat.of(r.get("time_to_goal_s") for r in ok if r.get("success")),
        margin=Stat.of(r.get("min_margin_m") for r in safe),
        path=Stat.of(r.get("path_length_m") for r in safe),
        path_goal=Stat.of(r.get("path_length_m") for r in ok if r.get("success")),
        vision_bind=Stat.of(r.get("vision_bind_fraction") for r in ok),
        vision_bind_active=Stat.of(r.get("vision_bind_active_fraction") for r in ok),
    )


def summarize(rows: Iterable[dict]) -> dict[tuple, Cell]:
    """(risk, latency, env, scenario, method) -> Cell."""
    groups: dict[tuple, list] = {}
    for r in rows:
        groups.setdefault((r["risk"], r["latency"], r["env"], r["scenario"], r["method"]),
                          []).append(r)
    return {k: cell_of(v) for k, v in groups.items()}


def _ordered(values: Iterable[str], order: Sequence[str]) -> list[str]:
    values = set(values)
    return [v for v in order if v in values] + sorted(values - set(order))


def variants(cells: dict) -> list[tuple]:
    return sorted({k[:2] for k in cells}, key=lambda v: (v[0] != "embedded", v))


def envs_of(cells: dict, variant: tuple) -> list[str]:
    return _ordered((k[2] for k in cells if k[:2] == variant), ENV_ORDER)


def scenarios_of(cells: dict, variant: tuple, env: Optional[str] = None) -> list[str]:
    return _ordered((k[3] for k in cells if k[:2] == variant and (env is None or k[2] == env)
                     and k[4] in MAIN_METHODS), tuple(SCENARIO_LABELS))


def methods_of(cells: dict, variant: tuple) -> list[str]:
    return [m for m in MAIN_METHODS if any(k[:2] == variant and k[4] == m for k in cells)]


def sweep_alphas(cells: dict, variant: tuple) -> list[tuple[float, str]]:
    out = []
    for k in cells:
        if k[:2] == variant and k[2] == SWEEP_ENV and k[3] == SWEEP_SCENARIO \
                and k[4].startswith("fixed:"):
            out.append((float(k[4].split(":", 1)[1]), k[4]))
    return sorted(set(out))


def variant_label(variant: tuple, all_variants: Sequence[tuple]) -> str:
    risk, latency = variant
    name = "oracle (not vision)" if risk == "oracle" else risk
    if len({v[1] for v in all_variants}) > 1:
        name += f", latency {latency}"
    return name


def method_label(method: str) -> str:
    if method.startswith("fixed:"):
        return f"Fixed α={method.split(':', 1)[1]}"
    return METHOD_LABELS.get(method, method)


def scenario_label(scenario: str) -> str:
    return SCENARIO_LABELS.get(scenario, Path(scenario).stem)


# ------------------------------------------------------------------ formatting

def fmt_stat(s: Stat, runs: int, digits: int = 3) -> str:
    if s.n == 0:
        return "--"
    text = f"{s.mean:.{digits}f} ± {s.std:.{digits}f}"
    return text if s.n == runs else f"{text} (n={s.n})"


def _fmt_mean(s: Stat, digits: int = 3) -> str:
    return "--" if s.n == 0 else f"{s.mean:.{digits}f}"


def _md_table(header: Sequence[str], rows: Iterable[Sequence[str]]) -> list[str]:
    lines = ["| " + " | ".join(header) + " |", "|" + "---|" * len(header)]
    lines += ["| " + " | ".join(str(c) for c in row) + " |" for row in rows]
    return lines


def table_lines(cells: dict, variant: tuple, env: str) -> list[str]:
    rows = []
    for sc in scenarios_of(cells, variant, env):
        for m in methods_of(cells, variant):
            c = cells.get((*variant, env, sc, m))
            if c is None:
                continue
            rows.append([scenario_label(sc), method_label(m), f"{c.success}/{c.runs}",
                         c.collisions, c.timeouts, fmt_stat(c.time, c.runs),
                         fmt_stat(c.margin, c.runs), fmt_stat(c.path, c.runs)])
    return _md_table(["Scenario", "Method", "Success", "Collisions", "Timeouts",
                      "Time to goal (s)", "Min margin (m)", "Path length (m)"], rows)


def sweep_lines(cells: dict, variant: tuple) -> list[str]:
    rows = []
    for alpha, m in sweep_alphas(cells, variant):
        c = cells[(*variant, SWEEP_ENV, SWEEP_SCENARIO, m)]
        rows.append([f"{alpha:g}", f"{c.success}/{c.runs}", c.collisions, c.timeouts,
                     fmt_stat(c.time, c.runs), fmt_stat(c.margin, c.runs),
                     fmt_stat(c.path, c.runs)])
    return _md_table(["Fixed α", "Success", "Collisions", "Timeouts", "Time to goal (s)",
                      "Min margin (m)", "Path length (m)"], rows)


def render_table_md(cells: dict) -> str:
    lines = ["# Results per environment", "", DEFINITIONS, ""]
    vs = variants(cells)
    for v in vs:
        for env in envs_of(cells, v):
            if not scenarios_of(cells, v, env):
                continue
            lines += [f"## {env.capitalize()} — risk: {variant_label(v, vs)}, latency: {v[1]}",
                      ""]
            lines += table_lines(cells, v, env) + [""]
        if sweep_alphas(cells, v):
            lines += [f"## Fixed-α sweep, {SWEEP_ENV} {SWEEP_SCENARIO} — risk: "
                      f"{variant_label(v, vs)}", ""]
            lines += sweep_lines(cells, v) + [""]
    return "\n".join(lines)


# ------------------------------------------------------------------ headlines

@dc.dataclass(frozen=True)
class Delta:
    """Mean over setups of (method - reference), over the setups where both reached the goal."""

    absolute: Optional[float]
    percent: Optional[float]
    setups: int


def setups_of(cells: dict, variant: tuple) -> list[tuple[str, str]]:
    return [(e, s) for e in envs_of(cells, variant) for s in scenarios_of(cells, variant, e)]


def mean_delta(cells: dict, variant: tuple, method: str, reference: str, metric: str) -> Delta:
    diffs, refs = [], []
    for env, sc in setups_of(cells, variant):
        a, b = cells.get((*variant, env, sc, method)), cells.get((*variant, env, sc, reference))
        if a is None or b is None or a.time.n == 0 or b.time.n == 0:
            continue
        # Both reached the goal: compare their goal-reaching runs only.
        field = {"time": "time", "path": "path_goal"}[metric]
        sa, sb = getattr(a, field), getattr(b, field)
        diffs.append(sa.mean - sb.mean)
        refs.append(sb.mean)
    if not diffs:
        return Delta(None, None, 0)
    d = float(np.mean(diffs))
    return Delta(d, 100.0 * d / float(np.mean(refs)), len(diffs))


@dc.dataclass(frozen=True)
class Headline:
    method: str
    setups: int
    setups_success: int
    setups_collided: int
    runs: int
    runs_success: int
    runs_collided: int


def headlines(cells: dict, variant: tuple) -> dict[str, Headline]:
    out = {}
    setups = setups_of(cells, variant)
    for m in methods_of(cells, variant):
        cs = [cells[(*variant, e, s, m)] for e, s in setups if (*variant, e, s, m) in cells]
        out[m] = Headline(m, len(cs), sum(c.all_success for c in cs),
                          sum(c.collided for c in cs), sum(c.runs for c in cs),
                          sum(c.success for c in cs), sum(c.collisions for c in cs))
    return out


# --------------------------------------------------------------------- claims

@dc.dataclass(frozen=True)
class Claim:
    text: str
    passed: Optional[bool]      # None: not enough data to judge
    evidence: str
    hint: str = ""

    @property
    def verdict(self) -> str:
        return {True: "PASS", False: "DIFFERS", None: "N/A"}[self.passed]


def _setup_name(env: str, sc: str) -> str:
    return f"{env} {scenario_label(sc).lower()}"


def check_claims(cells: dict, variant: tuple,
                 params: Optional[AlphaAdjParams] = None) -> list[Claim]:
    """The paper's qualitative pattern, judged from our cells."""
    p = params or AlphaAdjParams()
    setups = setups_of(cells, variant)
    cell = {m: {(e, s): cells.get((*variant, e, s, m)) for e, s in setups} for m in MAIN_METHODS}
    have = {m: [k for k, c in cell[m].items() if c is not None and c.runs > 0]
            for m in MAIN_METHODS}
    claims = []

    aa = have["alphaadj"]
    if aa:
        bad = [k for k in aa if not cell["alphaadj"][k].all_success]
        coll = sum(cell["alphaadj"][k].collisions for k in aa)
        claims.append(Claim(
            f"AlphaAdj reaches the goal in every run of all {len(aa)} setups, 0 collisions",
            not bad and coll == 0,
            f"{len(aa) - len(bad)}/{len(aa)} setups all-success, {coll} colliding runs"
            + (": short in " + ", ".join(
                f"{_setup_name(*k)} ({cell['alphaadj'][k].success}/{cell['alphaadj'][k].runs})"
                for k in bad) if bad else ""),
            "check the cap floors (cap.alpha_near_soft/hard), fusion.t_stale and the latency "
            "of the risk backend in the failing setups"))
    else:
        claims.append(Claim("AlphaAdj reaches the goal in every run, 0 collisions", None,
                            "AlphaAdj was not run"))

    mx = have["fixed_max"]
    if mx:
        coll = [k for k in mx if cell["fixed_max"][k].collided]
        claims.append(Claim(
            "fixed α_max collides in most setups", len(coll) > len(mx) / 2,
            f"collides in {len(coll)}/{len(mx)} setups (paper: 6/8)"
            + (": " + ", ".join(_setup_name(*k) for k in coll) if coll else ""),
            f"with α_max = {p.risk_map.alpha_max} the CBF may already be conservative enough "
            f"for this robot model (unicycle.mode = {p.unicycle.mode!r}, padding "
            f"{p.cbf.padding} m); the paper's collisions come from the point/unicycle mismatch, "
            "which the executable mode removes (`--unicycle heading` is the paper's)"))

    mn = have["fixed_min"]
    if mn:
        coll = [k for k in mn if cell["fixed_min"][k].collided]
        claims.append(Claim(
            "fixed α_min never collides", not coll,
            f"{sum(cell['fixed_min'][k].collisions for k in mn)} colliding runs"
            + (" in " + ", ".join(_setup_name(*k) for k in coll) if coll else ""),
            f"α_min = {p.risk_map.alpha_min} may be too permissive for fast obstacles"))
        for metric, word in (("time", "is the slowest"), ("path", "takes the longest paths")):
            others = [m for m in MAIN_METHODS if m != "fixed_min" and have[m]]
            deltas = {m: mean_delta(cells, variant, "fixed_min", m, metric) for m in others}
            judged = {m: d for m, d in deltas.items() if d.setups > 0}
            unit = "s" if metric == "time" else "m"
            claims.append(Claim(
                f"fixed α_min {word} (vs every other method, setups where both "
                f"reached the goal)",
                all(d.absolute > 0 for d in judged.values()) if judged else None,
                "; ".join(f"vs {method_label(m)}: {d.absolute:+.2f} {unit} over {d.setups} "
                          f"setups" if d.setups else f"vs {method_label(m)}: no common success"
                          for m, d in deltas.items()),
                "a small α_min gap to the other methods' effective α makes the detour small"))

    nc = have["no_cap"]
    if nc and aa:
        where = [k for k in nc if cell["no_cap"][k].collided and k in cell["alphaadj"]
                 and cell["alphaadj"][k] is not None and not cell["alphaadj"][k].collided]
        claims.append(Claim(
            "no cap collides in some setups where AlphaAdj does not", bool(where),
            f"{len(where)} such setups (paper: 2)"
            + (": " + ", ".join(_setup_name(*k) for k in where) if where else ""),
            "the uncapped α_vlm is only dangerous when the risk estimate is late or too low "
            "near an obstacle; an accurate, fresh risk (e.g. the oracle) leaves little for "
            "the cap to fix"))
    return claims


# --------------------------------------------------------------------- report

def _pct(d: Delta, unit: str) -> str:
    if d.setups == 0:
        return "-- (no setup where both reached the goal)"
    return f"{d.absolute:+.2f} {unit} ({d.percent:+.1f}%), {d.setups} setups"


def _paper_cell(sc: str, m: str) -> tuple:
    return PAPER_WAREHOUSE.get((sc, m), (None, None, None, None))


def _paper_fmt(x) -> str:
    if x is None:
        return "--"
    if isinstance(x, bool):
        return "✓" if x else "✗"
    return f"{x:.3f}"


def render_report_md(cells: dict, *, settings: dict, params: Optional[AlphaAdjParams] = None,
                     error_rows: Sequence[dict] = ()) -> str:
    vs = variants(cells)
    labels = [variant_label(v, vs) for v in vs]
    lines = ["# Reproduction report", ""]
    lines += [f"- {k}: {v}" for k, v in settings.items()]
    lines += [f"- variants (risk backend, latency): {', '.join(f'{a} ({b})' for a, b in vs)}",
              "- the oracle reads ground truth: it is an upper bound, not vision", "",
              DEFINITIONS, ""]
    if error_rows:
        lines += [f"**{len(error_rows)} rollouts raised an error and are excluded:**", ""]
        lines += [f"- {r['env']} {r['scenario']} {r['method']} {r['risk']} seed {r['seed']}: "
                  f"{r['error']}" for r in error_rows[:10]]
        lines += ["- ..."] if len(error_rows) > 10 else []
        lines += [""]

    # Warehouse table beside the paper's.
    if any("warehouse" in envs_of(cells, v) for v in vs):
        lines += ["## Warehouse: ours beside the paper's table", "",
                  "Paper: one ✓/✗ per setup; ours: runs that reached the goal / runs, and "
                  "means over the counted runs (full statistics in table.md).", ""]
        header = ["Scenario", "Method"]
        for metric in ("Success", "Time (s)", "Min margin (m)", "Path (m)"):
            header += [f"{metric} paper"] + [f"{metric} {lab}" for lab in labels]
        rows = []
        scs = _ordered({s for v in vs for s in scenarios_of(cells, v, "warehouse")},
                       tuple(SCENARIO_LABELS))
        for sc in scs:
            for m in MAIN_METHODS:
                ours = [cells.get((*v, "warehouse", sc, m)) for v in vs]
                if all(c is None for c in ours):
                    continue
                paper = _paper_cell(sc, m)
                row = [scenario_label(sc), method_label(m)]
                row += [_paper_fmt(paper[0])] + [
                    "--" if c is None else f"{c.success}/{c.runs}" for c in ours]
                for i, attr in ((1, "time"), (2, "margin"), (3, "path")):
                    row += [_paper_fmt(paper[i])] + [
                        "--" if c is None else _fmt_mean(getattr(c, attr)) for c in ours]
                rows.append(row)
        lines += _md_table(header, rows) + [""]

    # Headlines.
    lines += ["## Headlines, recomputed", "",
              "A setup succeeds when every run reached the goal, and collides when any run "
              "collided. Extra path and time are means over the setups where both methods "
              "reached the goal (goal-reaching runs only); the percentage is relative to the "
              "reference method's mean over the same setups.", ""]
    heads = {v: headlines(cells, v) for v in vs}
    header = ["Headline", "Paper"] + labels
    rows = []
    for m in MAIN_METHODS:
        if not any(m in heads[v] for v in vs):
            continue
        row = [f"{method_label(m)}: setups all-success / setups colliding",
               (f"{PAPER_SETUP_SUCCESS[m]}/8 / {PAPER_SETUP_COLLISIONS[m]}"
                if m in PAPER_SETUP_SUCCESS else "--")]
        for v in vs:
            h = heads[v].get(m)
            row.append("--" if h is None else
                       f"{h.setups_success}/{h.setups} / {h.setups_collided} "
                       f"(runs: {h.runs_success}/{h.runs} goal, {h.runs_collided} collided)")
        rows.append(row)
    for label, method, ref, metric, unit, paper in (
            ("Fixed α_min extra path vs AlphaAdj", "fixed_min", "alphaadj", "path", "m",
             PAPER_MIN_EXTRA_PATH),
            ("Fixed α_min extra time to goal vs AlphaAdj", "fixed_min", "alphaadj", "time", "s",
             PAPER_MIN_EXTRA_TIME),
            ("No cap extra time to goal vs AlphaAdj", "no_cap", "alphaadj", "time", "s",
             PAPER_NOCAP_EXTRA_TIME)):
        rows.append([label, f"{paper[0]:+.2f} {unit} ({paper[1]:+.1f}%)"] + [
            _pct(mean_delta(cells, v, method, ref, metric), unit) for v in vs])
    lines += _md_table(header, rows) + [""]

    # Claims.
    lines += ["## The paper's qualitative pattern", ""]
    differs = []
    for v, lab in zip(vs, labels, strict=True):
        lines += [f"### {lab}", ""]
        for c in check_claims(cells, v, params):
            lines.append(f"- **{c.verdict}** {c.text}: {c.evidence}")
            if c.passed is False:
                differs.append((lab, c))
        lines.append("")
    if differs:
        lines += ["### What does not reproduce", ""]
        for lab, c in differs:
            lines.append(f"- [{lab}] {c.text} does not reproduce ({c.evidence}). "
                         f"Things to look at: {c.hint}.")
        lines.append("")
    else:
        lines += ["Every judged claim reproduces.", ""]

    # What vision costs.
    if len(vs) > 1 and any(v[0] == "oracle" for v in vs):
        ref = next(v for v in vs if v[0] == "oracle")
        lines += ["## AlphaAdj: each risk backend against the oracle", "",
                  "Positive numbers: slower / longer than with the oracle's risk.", ""]
        for v in vs:
            if v == ref:
                continue
            rows = []
            for env, sc in setups_of(cells, v):
                a, o = cells.get((*v, env, sc, "alphaadj")), cells.get((*ref, env, sc, "alphaadj"))
                if a is None or o is None:
                    continue
                dt = (f"{a.time.mean - o.time.mean:+.3f}" if a.time.n and o.time.n else "--")
                dp = (f"{a.path.mean - o.path.mean:+.3f}" if a.path.n and o.path.n else "--")
                rows.append([_setup_name(env, sc), f"{a.success}/{a.runs}",
                             f"{o.success}/{o.runs}", dt, dp])
            lines += [f"### {variant_label(v, vs)} vs oracle", ""]
            lines += _md_table(["Setup", "Success", "Success (oracle)", "Δ time (s)",
                                "Δ path (m)"], rows) + [""]

    lines += vision_lines(cells, vs, labels)
    for v, lab in zip(vs, labels, strict=True):
        if sweep_alphas(cells, v):
            lines += [f"## Fixed-α sweep ({SWEEP_ENV} {SWEEP_SCENARIO}), {lab}", ""]
            lines += sweep_lines(cells, v) + [""]
    return "\n".join(lines)


def vision_lines(cells: dict, vs: Sequence[tuple], labels: Sequence[str]) -> list[str]:
    """Where the risk, not the cap, sets alpha, and what AlphaAdj gains over the cap alone."""
    lines = ["## Where vision binds", "",
             "Bind: the share of fresh steps on which alpha_vlm < alpha_cap_soft, i.e. the risk "
             "and not the cap sets alpha_final (mean over the runs); active: the same among the "
             "steps where the filter changes the command. At 0 % AlphaAdj is the cap-only "
             "controller: the camera changes nothing.", ""]
    rows = []
    for v, lab in zip(vs, labels, strict=True):
        for env, sc in setups_of(cells, v):
            a, c = cells.get((*v, env, sc, "alphaadj")), cells.get((*v, env, sc, "cap_only"))
            if a is None or a.vision_bind.n == 0:
                continue
            row = [lab, _setup_name(env, sc), f"{100 * a.vision_bind.mean:.1f} %",
                   "--" if a.vision_bind_active.n == 0 else
                   f"{100 * a.vision_bind_active.mean:.1f} %",
                   f"{a.success}/{a.runs}, {a.collisions} coll"]
            if c is None:
                row += ["--", "--", "--"]
            else:
                dt = (f"{a.time.mean - c.time.mean:+.3f}" if a.time.n and c.time.n else "--")
                dm = (f"{a.margin.mean - c.margin.mean:+.3f}" if a.margin.n and c.margin.n
                      else "--")
                row += [f"{c.success}/{c.runs}, {c.collisions} coll", dt, dm]
            rows.append(row)
    if not rows:
        return lines + ["AlphaAdj was not run.", ""]
    return lines + _md_table(["Variant", "Setup", "Bind", "Bind (active)", "AlphaAdj",
                              "Cap only", "Δ time vs cap only (s)",
                              "Δ min margin vs cap only (m)"], rows) + [""]


def split_suites(rows: Iterable[dict]) -> tuple[list[dict], list[dict]]:
    """(the paper's rows, the semantic suite's rows): the paper's claims are about its scenes."""
    rows = list(rows)
    semantic = [r for r in rows if r["scenario"] in SEMANTIC_SCENARIOS]
    return [r for r in rows if r["scenario"] not in SEMANTIC_SCENARIOS], semantic


def write_reports(out_dir, rows: Sequence[dict], *, settings: dict,
                  params: Optional[AlphaAdjParams] = None) -> tuple[Path, Path]:
    """table.md and report.md from the result rows; returns their paths."""
    out_dir = Path(out_dir)
    errors = [r for r in rows if r.get("error") is not None]
    ok = [r for r in rows if r.get("error") is None]
    paper_rows, semantic_rows = split_suites(ok)
    table = out_dir / "table.md"
    report = out_dir / "report.md"
    table.write_text(render_table_md(summarize(ok)) + "\n")
    text = render_report_md(summarize(paper_rows), settings=settings, params=params,
                            error_rows=errors)
    if semantic_rows:
        text += "\n" + "\n".join(semantic_lines(summarize(semantic_rows)))
    report.write_text(text + "\n")
    return table, report


# ------------------------------------------------------------ the semantic suite

SEMANTIC_METHODS = ("alphaadj", "cap_only", "no_cap", "fixed_min", "fixed_max")
BIND_ACTIVE_TARGET = 0.10        # vision sets alpha on >= 10 % of the steps the filter acts on
MARGIN_LOSS_TARGET = 0.30        # cap_only loses >= 30 % of AlphaAdj's minimum margin ...
MARGIN_LOSS_SCENES = 2           # ... (or collides) in at least this many semantic scenes
TIME_GAIN_TARGET = 0.10          # AlphaAdj >= 10 % faster than fixed_min where both arrive


def base_risk(risk: str) -> str:
    """The risk an attribution variant is derived from: blind:X and X@uniform -> X."""
    return risk.removeprefix("blind:").split("@", 1)[0]


def is_attribution(risk: str) -> bool:
    return risk != base_risk(risk)


def _margin_loss(a: Optional[Cell], c: Optional[Cell]) -> Optional[float]:
    """How much of a's mean minimum margin c loses (1 = all of it); None without data."""
    if a is None or c is None or not a.margin.n or not c.margin.n or a.margin.mean <= 0:
        return None
    return 1.0 - c.margin.mean / a.margin.mean


def semantic_claims(cells: dict, variant: tuple) -> list[Claim]:
    """The issue's targets for one (risk, latency) of the semantic suite."""
    setups = setups_of(cells, variant)
    get = {m: {k: cells.get((*variant, *k, m)) for k in setups} for m in SEMANTIC_METHODS}
    claims = []
    aa = [c for c in get["alphaadj"].values() if c is not None]
    if not aa:
        return [Claim("AlphaAdj on the semantic scenes", None, "AlphaAdj was not run")]
    coll = sum(c.collisions for c in aa)
    active = Stat.of(c.vision_bind_active.mean for c in aa if c.vision_bind_active.n)
    claims.append(Claim(
        f"AlphaAdj: 0 collisions and vision binds on >= {100 * BIND_ACTIVE_TARGET:.0f} % of "
        "the steps the filter acts on",
        False if coll else (None if active.n == 0 else active.mean >= BIND_ACTIVE_TARGET),
        f"{coll} colliding runs of {sum(c.runs for c in aa)}; binds on "
        + ("--" if active.n == 0 else f"{100 * active.mean:.1f} %") + " of active steps "
        "(mean over setups)"))
    hurt = {}
    for k in setups:
        a, c = get["alphaadj"][k], get["cap_only"][k]
        loss = _margin_loss(a, c)
        if c is not None and (c.collided or (loss is not None and loss >= MARGIN_LOSS_TARGET)):
            hurt.setdefault(k[1], []).append(
                f"{_setup_name(*k)}: " + (f"{c.collisions} collisions" if c.collided
                                          else f"margin -{100 * loss:.0f} %"))
    have_cap = any(get["cap_only"][k] is not None for k in setups)
    claims.append(Claim(
        f"Cap only collides or loses >= {100 * MARGIN_LOSS_TARGET:.0f} % of AlphaAdj's minimum "
        f"margin in >= {MARGIN_LOSS_SCENES} semantic scenes (else the suite does not test vision)",
        None if not have_cap else len(hurt) >= MARGIN_LOSS_SCENES,
        f"{len(hurt)} scenes" + (": " + "; ".join(x for v in hurt.values() for x in v)
                                 if hurt else "")))
    gains, slow = [], []
    for k in setups:
        a, m = get["alphaadj"][k], get["fixed_min"][k]
        if a is None or m is None or not m.time.n:
            continue
        if a.success < m.success:   # fixed α_min arrives where AlphaAdj does not
            slow.append(f"{_setup_name(*k)} (AlphaAdj {a.success}/{a.runs} reach the goal, "
                        f"fixed α_min {m.success}/{m.runs})")
        elif a.time.n and m.time.mean > 0:
            gain = 1.0 - a.time.mean / m.time.mean
            gains.append(gain)
            if gain < TIME_GAIN_TARGET:
                slow.append(f"{_setup_name(*k)} {100 * gain:+.1f} %")
    claims.append(Claim(
        f"AlphaAdj reaches the goal >= {100 * TIME_GAIN_TARGET:.0f} % sooner than fixed α_min "
        "wherever both do", None if not (gains or slow) else not slow,
        (f"time saved {100 * min(gains):.1f} to {100 * max(gains):.1f} %" if gains else "--")
        + (f"; short of it in {', '.join(slow)}" if slow else "")))
    return claims


def attribution_claims(cells: dict, variant: tuple, variants_all: Sequence[tuple]) -> list[Claim]:
    """Does the benefit over cap only vanish when the image is taken away (blind) or its cue
    is (uniform looks)? A benefit that stays is not the image's."""
    claims = []
    for v in variants_all:
        if not is_attribution(v[0]) or (base_risk(v[0]), v[1]) != variant:
            continue
        kept = []   # (setup, share of the gain the variant keeps, its collisions)
        for k in setups_of(cells, variant):
            a = cells.get((*variant, *k, "alphaadj"))
            x = cells.get((*v, *k, "alphaadj"))
            c = cells.get((*variant, *k, "cap_only"))
            if None in (a, x, c) or a.collided:
                continue   # no benefit of AlphaAdj's to attribute here
            if c.collided:   # the benefit is a collision avoided: kept unless x collides too
                kept.append((_setup_name(*k), 0.0 if x.collided else 1.0, x.collisions))
                continue
            if not (a.margin.n and c.margin.n) or a.margin.mean - c.margin.mean <= 0.01:
                continue   # no margin gain to remove here
            gain = a.margin.mean - c.margin.mean
            left = 0.0 if not x.margin.n else (x.margin.mean - c.margin.mean) / gain
            kept.append((_setup_name(*k), left, x.collisions))
        what = "blind (constant grey frame)" if v[0].startswith("blind:") else \
            "appearance swap (every kind the same cylinder)"
        claims.append(Claim(
            f"{what}: AlphaAdj's margin gain over cap only falls to <= 1/2, or it collides",
            None if not kept else all(left <= 0.5 or n > 0 for _, left, n in kept),
            "; ".join(f"{s}: keeps {100 * left:.0f} % of the gain"
                      + (f", {n} collisions" if n else "") for s, left, n in kept)
            or "no setup where AlphaAdj beats cap only by > 1 cm"))
    return claims


def semantic_lines(cells: dict) -> list[str]:
    """report.md's section on the semantic suite: why use vision if we have a cap?"""
    vs = variants(cells)
    labels = {v: variant_label(v, vs) for v in vs}
    lines = ["# The semantic suite: why use the VLM if we have a cap?", "",
             "Scenes whose hazard only an obstacle's look announces: a person who steps out, a "
             "cart pushed out of a bay, a forklift backing out, and benign static clutter with "
             "a person who never moves. Attribution variants of AlphaAdj: `blind:<risk>` (the "
             "model sees a constant grey frame) and `<risk>@uniform` (every obstacle drawn as "
             "the same plain cylinder).", ""]
    header = ["Setup", "Method", "Success", "Coll.", "Time (s)", "Min margin (m)", "Path (m)",
              "Bind", "Bind (active)"]
    for v in vs:
        rows = []
        for env, sc in setups_of(cells, v):
            for m in methods_of(cells, v):
                c = cells.get((*v, env, sc, m))
                if c is None:
                    continue
                rows.append([_setup_name(env, sc), method_label(m), f"{c.success}/{c.runs}",
                             str(c.collisions), _fmt_mean(c.time), _fmt_mean(c.margin),
                             _fmt_mean(c.path),
                             "--" if not c.vision_bind.n else f"{100 * c.vision_bind.mean:.1f} %",
                             "--" if not c.vision_bind_active.n
                             else f"{100 * c.vision_bind_active.mean:.1f} %"])
        lines += [f"## {labels[v]}", ""] + _md_table(header, rows) + [""]
    lines += ["## Targets", ""]
    for v in vs:
        if is_attribution(v[0]):
            continue
        lines += [f"### {labels[v]}", ""]
        for c in semantic_claims(cells, v) + attribution_claims(cells, v, vs):
            lines.append(f"- **{c.verdict}** {c.text}: {c.evidence}")
        lines.append("")
    return lines
