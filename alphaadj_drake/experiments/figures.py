"""The paper's figures from a batch's rows and saved runs (matplotlib, no display needed).

- topdown_2x4.png: warehouse on top, toy below; one trajectory per method per panel;
- alpha_sweep.png: fixed alpha vs path length (left) and time to goal (right), crosses
  for collisions;
- timeline_<scenario>.png: risk, alpha_vlm, alpha_cap (soft, hard), alpha_final over time;
- risk_examples.png: egocentric frames at low, medium and high estimated risk.
"""

from __future__ import annotations

import dataclasses as dc
from collections.abc import Sequence
from pathlib import Path
from typing import Optional

import numpy as np
from matplotlib.figure import Figure

from alphaadj_drake.experiments import report
from alphaadj_drake.experiments.runner import RUNS_DIR, Job, load_artifact
from alphaadj_drake.viz import plot_topdown

METHOD_COLORS = {"alphaadj": "#1f77b4", "no_cap": "#ff7f0e", "fixed_min": "#2ca02c",
                 "fixed_max": "#d62728"}
DPI = 120


@dc.dataclass(frozen=True)
class FigurePlan:
    """Which saved runs the figures use: one variant, one seed."""

    risk: str
    latency: str
    envs: Sequence[str]
    scenarios: Sequence[str]
    methods: Sequence[str]
    seed: int
    frames_job: Optional[Job] = None

    def job(self, env: str, scenario: str, method: str) -> Job:
        return Job(env, scenario, method, self.risk, self.latency, self.seed)


def _artifact(out_dir: Path, job: Job, current: dict) -> Optional[dict]:
    """The job's saved run, if its row is among the current rows (same parameters)."""
    path = out_dir / RUNS_DIR / f"{job.slug()}.npz"
    return load_artifact(path) if job.key() in current and path.is_file() else None


def _note(ax, text: str) -> None:
    ax.text(0.5, 0.5, text, ha="center", va="center", transform=ax.transAxes, fontsize=9,
            wrap=True)
    ax.set_xticks([])
    ax.set_yticks([])


# ------------------------------------------------------------------- top-down

def topdown_2x4(out_path: Path, out_dir: Path, plan: FigurePlan, outcomes: dict) -> Path:
    envs = [e for e in report.ENV_ORDER if e in plan.envs] + \
        [e for e in plan.envs if e not in report.ENV_ORDER]
    ncol = max(1, len(plan.scenarios))
    fig = Figure(figsize=(3.6 * ncol, 2.6 * max(1, len(envs)) + 0.6))
    axes = fig.subplots(max(1, len(envs)), ncol, squeeze=False)
    for i, env in enumerate(envs):
        for j, sc in enumerate(plan.scenarios):
            ax = axes[i][j]
            runs = {m: a for m in plan.methods
                    if (a := _artifact(out_dir, plan.job(env, sc, m), outcomes)) is not None}
            ax.set_title(f"{env.capitalize()}, {report.scenario_label(sc).lower()}", fontsize=9)
            if not runs:
                _note(ax, "no saved run")
                continue
            scenario = next(iter(runs.values()))["scenario"]
            plot_topdown(ax, scenario, {m: a["trajectory"] for m, a in runs.items()},
                         labels={m: report.method_label(m) for m in runs},
                         colors={m: METHOD_COLORS.get(m) for m in runs},
                         outcomes={m: outcomes.get(plan.job(env, sc, m).key()) for m in runs})
            ax.set_xlabel("")
            ax.set_ylabel("")
            ax.tick_params(labelsize=7)
    handles, labels = [], []
    for ax in axes.flat:
        h, lab = ax.get_legend_handles_labels()
        for hh, ll in zip(h, lab, strict=True):
            if ll not in labels:
                handles.append(hh)
                labels.append(ll)
    if handles:
        fig.legend(handles, labels, loc="lower center", ncol=len(labels), fontsize=8,
                   frameon=False)
    fig.suptitle(f"Top-down trajectories, seed {plan.seed} (risk: {plan.risk}); "
                 "x marks a collision", fontsize=10)
    fig.tight_layout(rect=(0, 0.05, 1, 0.96))
    fig.savefig(out_path, dpi=DPI)
    return out_path


# ---------------------------------------------------------------------- sweep

def alpha_sweep(out_path: Path, cells: dict, variant: tuple) -> Path:
    fig = Figure(figsize=(6.0, 3.8))
    ax = fig.subplots()
    points = report.sweep_alphas(cells, variant)
    if not points:
        _note(ax, "no fixed-α sweep was run")
        fig.savefig(out_path, dpi=DPI)
        return out_path
    ax2 = ax.twinx()
    xs = np.array([a for a, _ in points])
    cs = [cells[(*variant, report.SWEEP_ENV, report.SWEEP_SCENARIO, m)] for _, m in points]
    path = np.array([c.path_goal.mean if c.path_goal.n else np.nan for c in cs])
    path_sd = np.array([c.path_goal.std if c.path_goal.n else np.nan for c in cs])
    ttg = np.array([c.time.mean if c.time.n else np.nan for c in cs])
    ttg_sd = np.array([c.time.std if c.time.n else np.nan for c in cs])
    ax.errorbar(xs, path, yerr=path_sd, color="#1f77b4", marker="o", capsize=3,
                label="path length (m)")
    ax2.errorbar(xs, ttg, yerr=ttg_sd, color="#ff7f0e", marker="s", capsize=3,
                 label="time to goal (s)")
    collided = [(x, c) for x, c in zip(xs, cs, strict=True) if c.collisions]
    if collided:
        # Collisions are failed runs: plotted as crosses at the top ("infinite").
        top = np.nanmax(np.concatenate([path + np.nan_to_num(path_sd), [1.0]])) * 1.08
        ax.set_ylim(top=top * 1.05)
        for x, c in collided:
            ax.plot(x, top, "kx", ms=10, mew=2)
            ax.annotate(f"∞ {c.collisions}/{c.runs}", (x, top), textcoords="offset points",
                        xytext=(0, -14), ha="center", fontsize=7)
    ax.set_xlabel("fixed α")
    ax.set_ylabel("path length (m)", color="#1f77b4")
    ax2.set_ylabel("time to goal (s)", color="#ff7f0e")
    ax.set_title(f"Fixed-α sweep, {report.SWEEP_ENV} {report.SWEEP_SCENARIO} "
                 f"(goal-reaching runs; x = collisions)", fontsize=9)
    ax.grid(alpha=0.3)
    h1, l1 = ax.get_legend_handles_labels()
    h2, l2 = ax2.get_legend_handles_labels()
    ax.legend(h1 + h2, l1 + l2, fontsize=8, loc="upper left")
    fig.tight_layout()
    fig.savefig(out_path, dpi=DPI)
    return out_path


# ------------------------------------------------------------------- timeline

def timeline(out_path: Path, artifact: Optional[dict], title: str) -> Path:
    fig = Figure(figsize=(7.5, 4.8))
    ax_r, ax_a = fig.subplots(2, 1, sharex=True, gridspec_kw={"height_ratios": [1, 1.6]})
    if artifact is None:
        _note(ax_a, "no saved run for this scenario")
        ax_r.set_axis_off()
        fig.savefig(out_path, dpi=DPI)
        return out_path
    tr = artifact["trajectory"]
    t = np.asarray(tr["t"], dtype=float)
    ax_r.plot(t, tr["risk"], color="k", drawstyle="steps-post", lw=1.2, label="risk r")
    ax_r.set_ylim(-0.05, 1.05)
    ax_r.set_ylabel("risk")
    for key, color, style, label in (
            ("alpha_vlm", "#9467bd", "-", "α_vlm"),
            ("alpha_cap_soft", "#2ca02c", "--", "α_cap soft"),
            ("alpha_cap_hard", "#d62728", "--", "α_cap hard"),
            ("alpha_final", "#1f77b4", "-", "α_final")):
        if key in tr:
            ax_a.plot(t, tr[key], color=color, ls=style, lw=1.6 if key == "alpha_final" else 1.0,
                      label=label)
    if "stale" in tr and np.any(tr["stale"]):
        stale = np.asarray(tr["stale"], dtype=bool)
        for ax in (ax_r, ax_a):
            ax.fill_between(t, 0, 1, where=stale, transform=ax.get_xaxis_transform(),
                            color="0.8", alpha=0.6, step="post", lw=0,
                            label="stale" if ax is ax_a else None)
    ax_a.set_xlabel("time (s)")
    ax_a.set_ylabel("α (1/s)")
    ax_r.legend(fontsize=7, loc="upper right")
    ax_a.legend(fontsize=7, loc="upper right", ncol=3)
    for ax in (ax_r, ax_a):
        ax.grid(alpha=0.3)
    ax_r.set_title(title, fontsize=9)
    fig.tight_layout()
    fig.savefig(out_path, dpi=DPI)
    return out_path


# --------------------------------------------------------------- risk examples

def pick_risk_examples(frames: Sequence[tuple]) -> list[tuple[str, tuple]]:
    """Low (min), medium (closest to the midpoint) and high (max) estimated risk frames."""
    scored = [f for f in frames if f[2] is not None and np.isfinite(f[2])]
    if not scored:
        return []
    lo = min(scored, key=lambda f: f[2])
    hi = max(scored, key=lambda f: f[2])
    mid_value = 0.5 * (lo[2] + hi[2])
    mid = min(scored, key=lambda f: abs(f[2] - mid_value))
    return [("Low", lo), ("Medium", mid), ("High", hi)]


def risk_examples(out_path: Path, artifact: Optional[dict], source: str) -> Path:
    frames = (artifact or {}).get("frames") or []
    picks = pick_risk_examples(frames)
    if not picks:
        fig = Figure(figsize=(6.0, 2.2))
        ax = fig.subplots()
        why = ("the run saved no camera frames" if artifact is not None and not frames
               else "no frame had a valid risk estimate" if frames
               else "no frame-recording run was saved")
        _note(ax, f"No risk examples: {why}.\n({source})\nRun with an image-based risk, e.g. "
                  "--risk embedded, to record frames.")
        fig.savefig(out_path, dpi=DPI)
        return out_path
    fig = Figure(figsize=(3.4 * len(picks), 3.0))
    axes = fig.subplots(1, len(picks), squeeze=False)[0]
    for ax, (name, (t, rgb, r)) in zip(axes, picks, strict=True):
        ax.imshow(rgb)
        ax.set_title(f"{name} (r={r:.2f}), t={t:.1f} s", fontsize=9)
        ax.set_axis_off()
    h, w = picks[0][1][1].shape[:2]
    fig.suptitle(f"Egocentric frames ({w}x{h}, as rendered for the risk model) and their "
                 f"estimated risk ({source})", fontsize=9)
    fig.tight_layout()
    fig.savefig(out_path, dpi=DPI)
    return out_path


# ----------------------------------------------------------------------- all

def write_figures(out_dir, rows: Sequence[dict], plan: FigurePlan) -> list[Path]:
    out_dir = Path(out_dir)
    ok = [r for r in rows if r.get("error") is None]
    outcomes = {(r["env"], r["scenario"], r["method"], r["risk"], r["latency"], int(r["seed"])):
                r.get("outcome") for r in ok}
    cells = report.summarize(ok)
    variant = (plan.risk, plan.latency)
    paths = [topdown_2x4(out_dir / "topdown_2x4.png", out_dir, plan, outcomes),
             alpha_sweep(out_dir / "alpha_sweep.png", cells, variant)]
    env = next((e for e in report.ENV_ORDER if e in plan.envs), plan.envs[0])
    for sc in plan.scenarios:
        job = plan.job(env, sc, "alphaadj")
        title = (f"AlphaAdj, {env} {report.scenario_label(sc).lower()}, seed {plan.seed}, "
                 f"risk {plan.risk} (grey: stale)")
        paths.append(timeline(out_dir / f"timeline_{Path(sc).stem}.png",
                              _artifact(out_dir, job, outcomes), title))
    fj = plan.frames_job
    source = "no run" if fj is None else (
        f"{fj.env} {report.scenario_label(fj.scenario).lower()}, {report.method_label(fj.method)}"
        f", risk {'oracle (not vision)' if fj.risk == 'oracle' else fj.risk}")
    paths.append(risk_examples(out_dir / "risk_examples.png",
                               None if fj is None else _artifact(out_dir, fj, outcomes), source))
    return paths
