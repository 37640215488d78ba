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

MAIN_METHODS = ("alphaadj", "no_cap", "fixed_min", "fixed_max")
METHOD_LABELS = {"alphaadj": "AlphaAdj", "no_cap": "No cap", "fixed_min": "Fixed α_min",
                 "fixed_max": "Fixed α_max"}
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
    )


def variant_of(row: dict) -> tuple:
    return (row["risk"], row["latency"])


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
            f"{p.cbf.padding} m); the paper's collisions come from the point/unicycle mismatch"))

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
               f"{PAPER_SETUP_SUCCESS[m]}/8 / {PAPER_SETUP_COLLISIONS[m]}"]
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

    for v, lab in zip(vs, labels, strict=True):
        if sweep_alphas(cells, v):
            lines += [f"## Fixed-α sweep ({SWEEP_ENV} {SWEEP_SCENARIO}), {lab}", ""]
            lines += sweep_lines(cells, v) + [""]
    return "\n".join(lines)


def write_reports(out_dir, rows: Sequence[dict], *, settings: dict,
                  params: Optional[AlphaAdjParams] = None) -> tuple[Path, Path]:
    """table.md and report.md from the result rows; returns their paths."""
    out_dir = Path(out_dir)
    errors = [r for r in rows if r.get("error") is not None]
    cells = summarize(r for r in rows if r.get("error") is None)
    table = out_dir / "table.md"
    report = out_dir / "report.md"
    table.write_text(render_table_md(cells) + "\n")
    report.write_text(render_report_md(cells, settings=settings, params=params,
                                       error_rows=errors) + "\n")
    return table, report
