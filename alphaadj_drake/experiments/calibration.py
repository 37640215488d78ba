"""Calibrate the alpha schedule once, on training layouts (never the evaluation scenes).

The layouts are :func:`alphaadj_drake.training.data.random_layout`'s, drawn from a stream of
their own (``CALIBRATION_TAG``), toy and warehouse in turn, keeping those with an obstacle and
no mover faster than the robot's v_max (a faster one can make any alpha collide: it measures
nothing about the schedule), with a step budget of twice the straight-line time plus
``SLACK_S``, so a timeout means stuck. A layout is *visible* when the
geometry sees every hazard in it (no !Triggered obstacle: the barrier rows hold each
obstacle's position and velocity), *hidden* otherwise (a standing person may step out; only
its look says so).

Three stages, each a grid with a stated rule, each on its own layouts:

1. **Hard floor** ``cap.alpha_near_hard``. A stale robot runs on the hard cap alone, blind, against
   every hazard, hidden ones included: ``cap_only`` with the soft floor set to the candidate
   (the base params' M_safe; exact where stage 2 keeps it), run on all the layouts. Rule: the
   fewest collisions, then the largest floor.
2. **Soft cap** ``cap.alpha_near_soft`` and ``cap.m_safe``. The soft cap is the net under vision
   for what geometry sees, so each candidate (floor above the hard one) runs ``cap_only`` on
   the visible layouts. Rule: the fewest collisions, then the fewest timeouts, then the least
   mean time to goal. The aim is the loosest cap that geometry keeps safe.
3. **Risk map** ``risk_map.gamma``, **and the soft floor again**. Here ``alpha_min`` = the hard
   floor (full risk asks for what a blind robot needs) and ``alpha_max`` = ``alpha_far``
   (vision never asks for more than the cap allows). Each candidate, a gamma with a soft floor
   from stage 2's safe ones up to its pick, runs AlphaAdj with the deployed risk model on the
   hidden layouts. Rule: the fewest collisions, then the fewest timeouts, then the least mean
   time to goal, then the looser floor and the smaller gamma. So the soft cap is as loose as
   geometry allows (stage 2) and as the deployed vision keeps safe (stage 3).

:func:`calibrate` runs the three stages and returns every row. :func:`format_report` prints
them, and :func:`chosen_params_yaml` writes the chosen values as a ``--params`` file.
"""

from __future__ import annotations

import dataclasses as dc
import math
from collections.abc import Callable, Sequence
from typing import Optional

import numpy as np

from alphaadj_drake.experiments.pool import map_unordered
from alphaadj_drake.params import CONTROL_DT, AlphaAdjParams, RobotParams
from alphaadj_drake.scenarios.schema import ENVIRONMENTS, Scenario, Triggered

CALIBRATION_TAG = 0xCA11
SLACK_S = 10.0
HARD_FLOORS = (0.3, 0.45, 0.6, 0.8)
SOFT_FLOORS = (0.6, 1.0, 1.5, 2.0, 3.0)
M_SAFES = (1.5, 3.0)
GAMMAS = (1.0, 1.5, 2.0, 3.0, 4.0)
# cap_only ignores r; the estimator only keeps it fresh (valid answers at the modeled latency),
# which the cheap geometric oracle does as well as any model.
KEEP_FRESH = "oracle_geometric"
UNSAFE_OUTCOMES = ("collision", "error")   # what the rules count against a candidate


def is_hidden(scenario: Scenario) -> bool:
    """Whether a hazard of ``scenario`` is one the geometry cannot see coming (a !Triggered
    obstacle stands still until it moves)."""
    return any(isinstance(ob.motion, Triggered) for ob in scenario.obstacles)


def _training_layouts(seed: int):
    """Layout k = 0, 1, ... of the calibration stream, with an obstacle, in env
    ``ENVIRONMENTS[k % 2]``, its step budget set (module doc); yields (k, scenario)."""
    from alphaadj_drake.training.data import random_layout

    robot = RobotParams()
    k = 0
    while True:
        env = ENVIRONMENTS[k % len(ENVIRONMENTS)]
        rng = np.random.default_rng([seed, k, CALIBRATION_TAG])
        scenario = random_layout(rng, env, f"calib_s{seed}_k{k}", robot)
        if scenario.obstacles:
            length = math.dist(scenario.start[:2], scenario.goal)
            scenario.max_steps = int(math.ceil((2.0 * length / robot.v_max + SLACK_S)
                                               / CONTROL_DT))
            yield k, scenario
        k += 1


def has_faster_mover(scenario: Scenario, v_max: Optional[float] = None) -> bool:
    """Whether an obstacle of ``scenario`` ever moves faster than the robot's v_max."""
    return scenario.has_mover_faster_than(RobotParams().v_max if v_max is None else v_max)


def calibration_layouts(n_visible: int, n_hidden: int, seed: int = 0
                        ) -> tuple[list[Scenario], list[Scenario]]:
    """(visible, hidden) training layouts, ``n_visible`` and ``n_hidden`` of them; layout k
    draws from ``default_rng([seed, k, CALIBRATION_TAG])`` in env ``ENVIRONMENTS[k % 2]``."""
    visible: list[Scenario] = []
    hidden: list[Scenario] = []
    for k, scenario in _training_layouts(seed):
        if len(visible) >= n_visible and len(hidden) >= n_hidden:
            break
        if k > 50 * (n_visible + n_hidden) + 100:
            raise RuntimeError("calibration_layouts: too few layouts of one kind were drawn")
        if has_faster_mover(scenario):
            continue
        group = hidden if is_hidden(scenario) else visible
        if len(group) < (n_hidden if group is hidden else n_visible):
            group.append(scenario)
    return visible, hidden


def faster_mover_layouts(n: int, seed: int = 0) -> list[Scenario]:
    """The first ``n`` layouts of the same stream that :func:`calibration_layouts` leaves out:
    those with a mover faster than v_max (the paper's `dynamic` is such a scene)."""
    out: list[Scenario] = []
    for k, scenario in _training_layouts(seed):
        if len(out) >= n:
            break
        if k > 200 * n + 100:
            raise RuntimeError("faster_mover_layouts: too few layouts with a faster mover")
        if has_faster_mover(scenario):
            out.append(scenario)
    return out


@dc.dataclass(frozen=True)
class Candidate:
    stage: str
    values: tuple            # ((section.field, value), ...)

    def params(self, base: AlphaAdjParams) -> AlphaAdjParams:
        p = dc.replace(base, cap=dc.replace(base.cap), risk_map=dc.replace(base.risk_map))
        for key, value in self.values:
            section, field = key.split(".")
            setattr(getattr(p, section), field, value)
        return p.validate()

    def label(self) -> str:
        if self.stage == "hard":   # run as cap_only's soft floor: the stale robot's cap exactly
            return f"floor {self.values[0][1]:g}"
        return ", ".join(f"{k} {v:g}" for k, v in self.values[:self.shown])

    @property
    def shown(self) -> int:
        """How many leading values the stage varies (the rest are fixed or derived)."""
        return {"hard": 1, "soft": 2, "gamma": 2}.get(self.stage, len(self.values))


@dc.dataclass
class StageRow:
    candidate: Candidate
    rollouts: int = 0
    collisions: int = 0
    timeouts: int = 0
    errors: int = 0
    mean_time_to_goal_s: Optional[float] = None   # over the layouts all candidates finished
    common_layouts: int = 0
    min_margin_m: Optional[float] = None
    outcomes: dict = dc.field(default_factory=dict)   # layout index -> outcome ("error" too)

    def key(self) -> tuple:
        t = self.mean_time_to_goal_s if self.mean_time_to_goal_s is not None else math.inf
        return (self.collisions + self.errors, self.timeouts, t)

    def cells(self) -> str:
        """Its collisions, timeouts, errors, mean time (s) and least margin (m) as table
        cells; "-" where nothing finished."""
        t = f"{self.mean_time_to_goal_s:.2f}" if self.mean_time_to_goal_s is not None else "-"
        m = f"{self.min_margin_m:.3f}" if self.min_margin_m is not None else "-"
        return f"{self.collisions} | {self.timeouts} | {self.errors} | {t} | {m}"


def _rollout(task: tuple) -> dict:
    from alphaadj_drake.diagrams.rollout import RolloutConfig, run_rollout
    from alphaadj_drake.models.registry import shared_risk_model

    _, index, scenario, method, risk, params = task
    model = shared_risk_model(risk)
    config = RolloutConfig(scenario=scenario, env=scenario.env, method=method, risk=risk,
                           seed=index, params=params, randomize=False)
    m = run_rollout(config, risk_model=model).metrics
    return {"outcome": m["outcome"], "time_to_goal_s": m["time_to_goal_s"],
            "min_margin_m": m["min_margin_m"]}


def run_stage(candidates: Sequence[Candidate], layouts: Sequence[Scenario], *, method: str,
              risk: str, base: AlphaAdjParams, jobs: int = 2,
              progress: Optional[Callable[[], None]] = None) -> list[StageRow]:
    """Every candidate on every layout; one StageRow per candidate, in the given order."""
    tasks = [(c_i, k, scenario, method, risk, c.params(base))
             for c_i, c in enumerate(candidates) for k, scenario in enumerate(layouts)]
    rows = [StageRow(c) for c in candidates]
    times: list[dict] = [{} for _ in candidates]     # layout index -> time to goal
    margins: list[list[float]] = [[] for _ in candidates]

    def record(c_i: int, k: int, result: Optional[dict]) -> None:
        row = rows[c_i]
        row.rollouts += 1
        row.outcomes[k] = "error" if result is None else result["outcome"]
        if result is None:
            row.errors += 1
        else:
            row.collisions += result["outcome"] == "collision"
            row.timeouts += result["outcome"] == "timeout"
            if result["time_to_goal_s"] is not None:
                times[c_i][k] = result["time_to_goal_s"]
            if result["min_margin_m"] is not None:
                margins[c_i].append(result["min_margin_m"])
        if progress is not None:
            progress()

    if jobs <= 1:
        for task in tasks:
            try:
                result = _rollout(task)
            except Exception:  # as in the pool: a failed rollout counts as an error
                result = None
            record(task[0], task[1], result)
    else:
        for task, result, error in map_unordered(_rollout, tasks, jobs=jobs, threads=1):
            record(task[0], task[1], None if error is not None else result)
    # Times compare on the layouts every candidate finished: a candidate that times out on a
    # hard layout must not look faster for it.
    common = set.intersection(*(set(t) for t in times)) if times else set()
    for row, t, m in zip(rows, times, margins, strict=True):
        row.mean_time_to_goal_s = float(np.mean([t[k] for k in common])) if common else None
        row.common_layouts = len(common)
        row.min_margin_m = float(np.min(m)) if m else None
    return rows


@dc.dataclass(frozen=True)
class PairedCollisions:
    """A candidate against another on the same layouts: where only it is unsafe (collides or
    errs), where only the other is, and the exact two-sided sign test's p on those
    discordant layouts (the shared ones say nothing about which is safer)."""

    only_this: int
    only_other: int
    p_value: float

    def cell(self) -> str:
        return f"{self.only_this} / {self.only_other} (p {self.p_value:.2g})"


def paired_collisions(row: StageRow, other: StageRow) -> PairedCollisions:
    """``row`` against ``other`` layout by layout (:class:`PairedCollisions`)."""
    from scipy.stats import binomtest

    if set(row.outcomes) != set(other.outcomes):
        raise ValueError("paired_collisions: the rows ran on different layouts")
    unsafe, unsafe_other = ({k for k, o in r.outcomes.items() if o in UNSAFE_OUTCOMES}
                            for r in (row, other))
    only_this, only_other = len(unsafe - unsafe_other), len(unsafe_other - unsafe)
    n = only_this + only_other
    p = binomtest(only_this, n, 0.5).pvalue if n else 1.0
    return PairedCollisions(only_this, only_other, float(p))


def pick(rows: Sequence[StageRow], prefer: Callable[[StageRow], object] = lambda r: 0.0
         ) -> StageRow:
    """The row with the least (collisions + errors, timeouts, mean time), ``prefer`` breaking
    the remaining ties (lower first)."""
    return min(rows, key=lambda r: (*r.key(), prefer(r)))


def _looser(row: StageRow) -> tuple:
    """Stage 2's tie-break: the looser cap first (a higher floor, then a smaller M_safe)."""
    values = dict(row.candidate.values)
    return (-values["cap.alpha_near_soft"], values["cap.m_safe"])


def _looser_map(row: StageRow) -> tuple:
    """Stage 3's tie-break: the looser soft floor, then the smaller gamma."""
    values = dict(row.candidate.values)
    return (-values["cap.alpha_near_soft"], values["risk_map.gamma"])


def pick_hard(rows: Sequence[StageRow]) -> StageRow:
    """Stage 1's rule: the fewest collisions (+ errors), then the largest floor."""
    return min(rows, key=lambda r: (r.collisions + r.errors, -r.candidate.values[0][1]))


@dc.dataclass
class Calibration:
    hard: list[StageRow]
    soft: list[StageRow]
    gamma: list[StageRow]
    chosen: dict            # section.field -> value
    layouts: dict           # counts and seed
    risk: str


def calibrate(*, n_visible: int = 40, n_hidden: int = 60, seed: int = 0, risk: str = "embedded",
              jobs: int = 2, base: Optional[AlphaAdjParams] = None,
              hard_floors: Sequence[float] = HARD_FLOORS,
              soft_floors: Sequence[float] = SOFT_FLOORS, m_safes: Sequence[float] = M_SAFES,
              gammas: Sequence[float] = GAMMAS,
              progress: Optional[Callable[[str], None]] = None) -> Calibration:
    """The three stages of the module docstring; ``base`` supplies everything not calibrated."""
    base = (base or AlphaAdjParams()).validate()
    visible, hidden = calibration_layouts(n_visible, n_hidden, seed)
    tick = (lambda stage: (lambda: progress(stage))) if progress else (lambda stage: None)
    soft_top = max(soft_floors)

    hard_c = [Candidate("hard", (("cap.alpha_near_soft", f), ("cap.alpha_near_hard", f * 0.5)))
              for f in hard_floors]
    hard_rows = run_stage(hard_c, visible + hidden, method="cap_only", risk=KEEP_FRESH, base=base,
                          jobs=jobs, progress=tick("hard"))
    hard = pick_hard(hard_rows).candidate.values[0][1]

    soft_c = [Candidate("soft", (("cap.alpha_near_soft", f), ("cap.m_safe", m),
                                 ("cap.alpha_near_hard", hard)))
              for f in soft_floors if f > hard for m in m_safes]
    if not soft_c:
        raise ValueError(f"no soft floor above the hard floor {hard}; widen soft_floors "
                         f"(largest {soft_top})")
    soft_rows = run_stage(soft_c, visible, method="cap_only", risk=KEEP_FRESH, base=base, jobs=jobs,
                          progress=tick("soft"))
    soft_pick = pick(soft_rows, prefer=_looser)
    soft, m_safe = soft_pick.candidate.values[0][1], soft_pick.candidate.values[1][1]

    # Stage 3 may tighten the soft floor: down to the floors stage 2 found as safe, the loosest
    # for which the deployed model keeps the hidden layouts safe.
    safe = min(r.collisions + r.errors for r in soft_rows)
    floors = sorted({r.candidate.values[0][1] for r in soft_rows
                     if r.collisions + r.errors == safe and r.candidate.values[1][1] == m_safe
                     and r.candidate.values[0][1] <= soft}, reverse=True)
    fixed = (("cap.m_safe", m_safe), ("cap.alpha_near_hard", hard), ("risk_map.alpha_min", hard),
             ("risk_map.alpha_max", base.cap.alpha_far))
    gamma_c = [Candidate("gamma", (("risk_map.gamma", g), ("cap.alpha_near_soft", f), *fixed))
               for f in floors for g in gammas]
    gamma_rows = run_stage(gamma_c, hidden, method="alphaadj", risk=risk, base=base, jobs=jobs,
                           progress=tick("gamma"))
    chosen = dict(pick(gamma_rows, prefer=_looser_map).candidate.values)
    return Calibration(hard_rows, soft_rows, gamma_rows, chosen,
                       {"visible": len(visible), "hidden": len(hidden), "seed": seed}, risk)


def _table(rows: Sequence[StageRow], chosen: StageRow) -> list[str]:
    common = rows[0].common_layouts if rows else 0
    out = ["| candidate | rollouts | collisions | timeouts | errors | mean time to goal s "
           f"({common} layouts all finished) | least margin m | unsafe only here / only with "
           "the chosen (sign test) | |",
           "| --- | --- | --- | --- | --- | --- | --- | --- | --- |"]
    for r in rows:
        paired = "-" if r is chosen else paired_collisions(r, chosen).cell()
        out.append(f"| {r.candidate.label()} | {r.rollouts} | {r.cells()} | {paired} | "
                   f"{'chosen' if r is chosen else ''} |")
    return out


def format_report(cal: Calibration) -> str:
    n = cal.layouts
    lines = [f"Calibration on training layouts (seed {n['seed']}: {n['visible']} visible, "
             f"{n['hidden']} hidden), risk {cal.risk}", "",
             "Stage 1, hard floor: cap_only with the soft floor = the candidate, all layouts; "
             "the fewest collisions, then the largest floor", ""]
    lines += _table(cal.hard, pick_hard(cal.hard))
    lines += ["", "Stage 2, soft cap: cap_only on the visible layouts; the fewest collisions, "
              "timeouts, then the least mean time", ""]
    lines += _table(cal.soft, pick(cal.soft, prefer=_looser))
    lines += ["", f"Stage 3, gamma and the soft floor: alphaadj ({cal.risk}) on the hidden "
              "layouts, soft floors from stage 2's safe ones up to its pick; the fewest "
              "collisions, timeouts, then the least mean time, then the looser", ""]
    lines += _table(cal.gamma, pick(cal.gamma, prefer=_looser_map))
    lines += ["", "Chosen: " + ", ".join(f"{k} {v:g}" for k, v in cal.chosen.items())]
    lines += ["", "Sign test: on the layouts where only one of a row and the chosen is unsafe "
              "(a collision or an error), a small p says their unsafe counts differ beyond "
              "chance, a large p that chance may explain the difference. The rules do not "
              "weigh it."]
    return "\n".join(lines)


def chosen_params_yaml(chosen: dict) -> str:
    """The chosen values as a ``--params`` YAML file."""
    sections: dict[str, dict] = {}
    for key, value in chosen.items():
        section, field = key.split(".")
        sections.setdefault(section, {})[field] = float(value)
    return "".join(f"{s}:\n" + "".join(f"  {f}: {v:g}\n" for f, v in fields.items())
                   for s, fields in sections.items())
