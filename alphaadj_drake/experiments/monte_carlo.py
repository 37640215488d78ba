"""Monte-Carlo safety: random layouts, AlphaAdj rollouts, and a SceneGraph cross-check.

The layouts come from :mod:`alphaadj_drake.experiments.layouts`: families (``scatter``,
the original, plus corridors, doorways and gaps, dense fields and crossing flows), each
seeded and validated. With several families, seed s draws family ``families[s % len]``,
so ``scatter`` alone gives the layouts it always gave; start variants (``starts``: facing
away, beside an obstacle) take turns once per round of families.

:func:`run_layout` simulates one layout with AlphaAdj (or another method) and checks its
clearances against SceneGraph's signed-distance query
(``ComputeSignedDistancePairwiseClosestPoints``) on a sample of the recorded states: the
closest approach, the last step and a few seeded others. A collision is attributed with
:func:`~alphaadj_drake.diagrams.collision_attribution.attribute_collision`.
:func:`run_monte_carlo` spreads layouts (and the methods compared) over a spawn-context
process pool; :func:`summarize` gives the collision rates (overall, per family, with and
without a mover faster than v_max), the attribution labels, the non-SOLVED QP statuses
and their audit (each rebuilt from the record and checked for feasibility by another solver:
:mod:`~alphaadj_drake.experiments.qp_audit`), the timeouts' remaining distances, the minimum h and clearance, the cross-check agreement
and, with fixed-alpha results to compare, where AlphaAdj collides and both fixed alphas
reach the goal.
"""

from __future__ import annotations

import dataclasses as dc
import math
import os
import time
import traceback
from collections import Counter, defaultdict
from collections.abc import Callable, Iterable, Mapping, Sequence
from typing import Optional

import numpy as np

from alphaadj_drake.diagrams.collision_attribution import (
    ATTRIBUTION_KEYS,
    LABELS,
    attribute_collision,
)
from alphaadj_drake.experiments.layouts import (  # noqa: F401  (re-exported)
    FAMILIES,
    STARTS,
    LayoutSpec,
    family_of,
    layout_problem,
    motion_kind,
    parse_families,
    parse_starts,
    random_layout,
    start_of,
    static_path_length,
)
from alphaadj_drake.experiments.pool import map_unordered
from alphaadj_drake.experiments.qp_audit import FEASIBLE_MARGIN_MPS, QpAudit, audit_rollout
from alphaadj_drake.params import CONTROL_DT, AlphaAdjParams
from alphaadj_drake.scenarios.schema import Scenario
from alphaadj_drake.systems.navigation_monitor import obstacle_states_at

COMPARE_FIXED = ("fixed_min", "fixed_max")
# Where the compared methods run: every layout, or only those where the main method collides
# (enough for "collides where every compared method reaches the goal", at a fraction of the cost).
COMPARE_ON = ("all", "collisions")


def _require_compare_on(compare_on: str) -> None:
    if compare_on not in COMPARE_ON:
        raise ValueError(f"compare_on: {compare_on!r} is not one of {COMPARE_ON}")


# ---- SceneGraph cross-check ---------------------------------------------------------------
class SceneGraphDistances:
    """Signed robot-obstacle distances from SceneGraph for given (pose, obstacle states)."""

    def __init__(self, scenario: Scenario, env: str, robot_radius: float):
        from pydrake.geometry import Role
        from pydrake.systems.framework import DiagramBuilder

        from alphaadj_drake.diagrams.scene import add_scene

        builder = DiagramBuilder()
        self._handles = add_scene(builder, scenario, env, robot_radius=robot_radius, camera=None)
        src = self._handles.pose_source
        builder.ExportInput(src.GetInputPort("robot_state"), "robot_state")
        builder.ExportInput(src.GetInputPort("obstacle_states"), "obstacle_states")
        self._diagram = builder.Build()
        self._context = self._diagram.CreateDefaultContext()
        sg = self._handles.scene_graph
        self._sg_context = sg.GetMyContextFromRoot(self._context)
        self._query_port = sg.get_query_output_port()
        inspector = sg.model_inspector()
        self._robot = inspector.GetGeometries(self._handles.robot_frame_id, Role.kProximity)[0]
        self._obstacles = {gid: j for j, gid in enumerate(self._handles.obstacle_geometry_ids)}
        self._n = len(scenario.obstacles)

    def distances(self, pose, obstacle_states, max_distance: float = 100.0) -> np.ndarray:
        """(n,) signed distances, robot body to obstacle j (negative: penetration)."""
        self._diagram.GetInputPort("robot_state").FixValue(self._context, np.asarray(pose, float))
        self._diagram.GetInputPort("obstacle_states").FixValue(
            self._context, np.asarray(obstacle_states, float))
        query = self._query_port.Eval(self._sg_context)
        out = np.full(self._n, np.inf)
        for pair in query.ComputeSignedDistancePairwiseClosestPoints(max_distance=max_distance):
            ids = (pair.id_A, pair.id_B)
            if self._robot in ids:
                other = pair.id_B if pair.id_A == self._robot else pair.id_A
                if other in self._obstacles:
                    out[self._obstacles[other]] = pair.distance
        return out


def analytic_clearances(traj: dict, step: int, radii: np.ndarray, robot_radius: float
                        ) -> np.ndarray:
    """(n,) circle clearances at ``step`` from the recorded robot and obstacle positions."""
    p = np.array([traj["x"][step], traj["y"][step]])
    c = np.array([[traj[f"ob{j}_x"][step], traj[f"ob{j}_y"][step]] for j in range(len(radii))])
    return np.linalg.norm(c - p, axis=1) - radii - robot_radius


def sample_steps(traj: dict, seed: int, extra: int) -> list[int]:
    """The closest approach, the last step and ``extra`` seeded steps (distinct, sorted)."""
    n = len(traj["t"])
    steps = {int(np.nanargmin(traj["clearance_m"])), n - 1}
    rng = np.random.default_rng([int(seed), 0x5C6])
    steps.update(int(s) for s in rng.integers(0, n, size=extra))
    return sorted(steps)


@dc.dataclass
class CrossCheck:
    pairs: int = 0                # (state, obstacle) pairs compared
    sign_disagreements: int = 0   # collision by one measure and not by the other
    max_abs_diff_apart_m: float = 0.0   # where both say apart
    monitor_max_diff_m: float = 0.0     # recorded clearance_m vs recomputed min


def cross_check(traj: dict, scenario: Scenario, env: str, robot_radius: float, seed: int,
                extra_states: int = 4) -> CrossCheck:
    radii = np.array([ob.radius for ob in scenario.obstacles])
    check = CrossCheck()
    if not len(radii):
        return check
    sg = SceneGraphDistances(scenario, env, robot_radius)
    n = len(radii)
    for step in sample_steps(traj, seed, extra_states):
        pose = [traj["x"][step], traj["y"][step], traj["psi"][step]]
        d_sg = sg.distances(pose, obstacle_states_at(traj, step, n))
        d_an = analytic_clearances(traj, step, radii, robot_radius)
        check.pairs += n
        check.sign_disagreements += int(np.sum((d_sg < 0.0) != (d_an < 0.0)))
        apart = (d_sg > 0.0) & (d_an > 0.0) & np.isfinite(d_sg)
        if apart.any():
            check.max_abs_diff_apart_m = max(check.max_abs_diff_apart_m,
                                             float(np.max(np.abs(d_sg - d_an)[apart])))
        check.monitor_max_diff_m = max(check.monitor_max_diff_m,
                                       abs(float(traj["clearance_m"][step]) - float(d_an.min())))
    return check


# ---- one layout ---------------------------------------------------------------------------
@dc.dataclass
class LayoutResult:
    seed: int
    n_obstacles: int
    n_moving: int
    outcome: str
    steps: int
    min_clearance_m: float
    min_h: float
    qp_fail_steps: int
    qp_status_counts: dict
    vlm_valid: int
    stale_fraction: float
    xcheck: CrossCheck
    wall_s: float
    collision: Optional[dict] = None   # analysis of a collision, when there is one
    error: Optional[str] = None
    fast_mover: bool = False           # an obstacle's peak speed exceeds cbf.v_max
    family: str = "scatter"
    start: str = "plain"               # the start variant (layouts.STARTS)
    method: str = "alphaadj"
    max_steps: int = 0                 # the layout's step budget
    goal_distance_m: float = math.nan  # robot centre to goal at the end
    attribution: dict = dc.field(default_factory=lambda: dict.fromkeys(ATTRIBUTION_KEYS))
    qp_audit: QpAudit = dc.field(default_factory=QpAudit)   # its non-SOLVED steps, checked


def collision_analysis(traj: dict, scenario: Scenario, robot_radius: float,
                       v_max: float, step: Optional[int] = None) -> dict:
    """What the rollout looked like when the robot touched an obstacle (at ``step``, by
    default the last recorded one)."""
    k = len(traj["t"]) - 1 if step is None else int(step)
    radii = np.array([ob.radius for ob in scenario.obstacles])
    j = int(np.argmin(analytic_clearances(traj, k, radii, robot_radius)))
    ob = scenario.obstacles[j]
    window = slice(max(0, k - 60), k + 1)
    status = traj["qp_status"][window]
    obstacle_speed = float(np.hypot(traj[f"ob{j}_vx"][k], traj[f"ob{j}_vy"][k]))
    # How far u_safe pointed off the heading (the unicycle cannot follow u at once), and how
    # long the robot stood turning (v_cmd = 0) in the last second.
    err = np.arctan2(traj["u_safe_y"][window], traj["u_safe_x"][window]) - traj["psi"][window]
    err = np.abs(np.arctan2(np.sin(err), np.cos(err)))
    return {
        "t_s": float(traj["t"][k]), "obstacle": j, "motion": motion_kind(ob),
        "obstacle_speed": obstacle_speed, "faster_than_robot": obstacle_speed > v_max,
        "robot_speed": float(traj["v"][k]), "alpha_final": float(traj["alpha_final"][k]),
        "stale": bool(traj["stale"][k]), "h_min_1s_before": float(traj["h_min"][max(0, k - 60)]),
        "fallback_steps_last_1s": int(np.sum(status != 0.0)),
        "max_heading_error_deg_last_1s": float(np.degrees(np.max(err))),
        "v_cmd_zero_steps_last_1s": int(np.sum(traj["v_cmd"][window] <= 1e-9)),
        "status_counts_last_1s": {int(s): int(c) for s, c in Counter(status.tolist()).items()},
    }


def _worker_init(risk: str) -> None:
    """One thread per numeric library, and the risk model loaded before the first layout."""
    os.environ.setdefault("OMP_NUM_THREADS", "1")
    os.environ.setdefault("HF_HUB_OFFLINE", "1")
    try:
        import torch

        torch.set_num_threads(1)
    except ImportError:
        pass
    from alphaadj_drake.models.registry import shared_risk_model

    shared_risk_model(risk)


def layout_rollout(seed: int, family: str, start: str, *, risk: str = "embedded",
                   env: str = "toy", latency: str = "modeled", method: str = "alphaadj",
                   spec: LayoutSpec = LayoutSpec(), params: Optional[AlphaAdjParams] = None,
                   model=None):
    """(scenario, RolloutResult) of layout ``seed`` in ``family`` with ``start``, as the
    Monte-Carlo simulates it (the model is the process's shared one unless given)."""
    from alphaadj_drake.diagrams.navigation import parse_method
    from alphaadj_drake.diagrams.rollout import RolloutConfig, run_rollout

    params = params if params is not None else AlphaAdjParams()
    if parse_method(method, params).fixed_alpha is not None:
        model = None   # the rollout skips the camera and the model of a fixed alpha
    else:
        from alphaadj_drake.models.registry import shared_risk_model
        model = model if model is not None else shared_risk_model(risk)
    scenario = random_layout(seed, spec, params.robot.radius, env, family, start)
    config = RolloutConfig(scenario=scenario, env=env, method=method, risk=risk,
                           latency=latency, seed=int(seed), params=params, randomize=False)
    return scenario, run_rollout(config, risk_model=model)


def run_layout(seed: int, *, risk: str = "embedded", env: str = "toy", latency: str = "modeled",
               method: str = "alphaadj", spec: LayoutSpec = LayoutSpec(),
               params: Optional[AlphaAdjParams] = None, model=None,
               xcheck_states: Optional[int] = 4, families: Sequence[str] = ("scatter",),
               starts: Sequence[str] = ("plain",), qp_audit: bool = True) -> LayoutResult:
    """Simulate the layout of ``seed`` (family :func:`family_of`, start :func:`start_of`)
    and cross-check it (see the module doc); ``xcheck_states=None`` skips the cross-check,
    ``qp_audit=False`` the feasibility audit of the non-SOLVED steps (qp_audit.py)."""
    params = params if params is not None else AlphaAdjParams()
    robot_radius = params.robot.radius
    started = time.perf_counter()
    family, start = family_of(seed, families), start_of(seed, families, starts)
    scenario, result = layout_rollout(seed, family, start, risk=risk, env=env, latency=latency,
                                      method=method, spec=spec, params=params, model=model)
    traj, m = result.trajectory, result.metrics
    status = traj["qp_status"]
    xcheck = (cross_check(traj, scenario, env, robot_radius, seed, xcheck_states)
              if xcheck_states is not None else CrossCheck())
    step = int(m["steps"])
    audit = (audit_rollout(traj, [ob.radius for ob in scenario.obstacles], params, step)
             if qp_audit else QpAudit())
    collision = (collision_analysis(traj, scenario, robot_radius, params.cbf.v_max, step)
                 if m["outcome"] == "collision" else None)
    if all(k in m for k in ATTRIBUTION_KEYS):
        attribution = {k: m[k] for k in ATTRIBUTION_KEYS}
    else:   # a rollout.py that does not attribute collisions yet
        attribution = attribute_collision(traj, m["outcome"], step,
                                          [ob.radius for ob in scenario.obstacles],
                                          robot_radius, params.robot.v_max, CONTROL_DT)
    return LayoutResult(
        seed=int(seed), n_obstacles=len(scenario.obstacles),
        n_moving=sum(ob.is_moving for ob in scenario.obstacles), outcome=m["outcome"],
        steps=m["steps"], min_clearance_m=float(np.min(traj["clearance_m"])),
        min_h=float(np.min(traj["h_min"])), qp_fail_steps=int(np.sum(status != 0.0)),
        qp_status_counts={int(s): int(c) for s, c in Counter(status.tolist()).items()},
        vlm_valid=m["vlm_valid"], stale_fraction=m["stale_fraction"], xcheck=xcheck,
        wall_s=time.perf_counter() - started, collision=collision,
        fast_mover=scenario.has_mover_faster_than(params.cbf.v_max),
        family=family, start=start, method=method, max_steps=scenario.max_steps,
        goal_distance_m=float(np.hypot(traj["x"][step] - scenario.goal[0],
                                       traj["y"][step] - scenario.goal[1])),
        attribution=attribution, qp_audit=audit)


def _run_task(task: tuple) -> LayoutResult:
    return _run_one(*task)


def _run_one(seed: int, options: dict) -> LayoutResult:
    try:
        return run_layout(seed, **options)
    except Exception as e:  # one bad layout must not end the batch
        return LayoutResult(seed=int(seed), n_obstacles=0, n_moving=0, outcome="error", steps=0,
                            min_clearance_m=math.nan, min_h=math.nan, qp_fail_steps=0,
                            qp_status_counts={}, vlm_valid=0, stale_fraction=math.nan,
                            xcheck=CrossCheck(), wall_s=0.0, method=options["method"],
                            family=family_of(seed, options["families"]),
                            start=start_of(seed, options["families"], options["starts"]),
                            error=f"{type(e).__name__}: {e}\n{traceback.format_exc(limit=4)}")


def resolve_risk(risk: str) -> tuple[str, Optional[str]]:
    """(risk spec to use, note). 'embedded' falls back to 'oracle' if its weights fail to load."""
    if risk != "embedded":
        return risk, None
    try:
        from alphaadj_drake.models.embedded import EmbeddedRiskModel

        EmbeddedRiskModel.load()
    except (ImportError, OSError, ValueError) as e:
        return "oracle", f"embedded unavailable ({e}); fell back to oracle"
    return risk, None


def run_monte_carlo(seeds: Iterable[int], *, risk: str = "embedded", env: str = "toy",
                    jobs: int = 2, latency: str = "modeled", spec: LayoutSpec = LayoutSpec(),
                    xcheck_states: int = 4, method: str = "alphaadj",
                    params: Optional[AlphaAdjParams] = None,
                    progress: Optional[Callable[[LayoutResult], None]] = None,
                    families: Sequence[str] = ("scatter",), compare: Sequence[str] = (),
                    starts: Sequence[str] = ("plain",),
                    qp_audit: bool = True, compare_on: str = "all") -> list[LayoutResult]:
    """Every layout of ``seeds`` with ``method`` and then each of ``compare`` (on the same
    layouts, without the cross-check; with ``compare_on="collisions"`` only on those where
    ``method`` collided), on ``jobs`` spawn-context processes (jobs=1: in-process); sorted by
    method (in that order), then seed. ``qp_audit`` audits every rollout's non-SOLVED steps
    (qp_audit.py)."""
    seeds = [int(s) for s in seeds]
    families, starts = tuple(families), tuple(starts)
    for f in families:
        if f not in FAMILIES:
            raise ValueError(f"families: {f!r} is not one of {FAMILIES}")
    for s in starts:
        if s not in STARTS:
            raise ValueError(f"starts: {s!r} is not one of {STARTS}")
    _require_compare_on(compare_on)
    methods = (method, *[m for m in compare if m != method])

    def tasks_for(run_methods, run_seeds):
        return [(s, dict(risk=risk, env=env, latency=latency, spec=spec, method=m,
                         params=params, xcheck_states=xcheck_states if m == method else None,
                         families=families, starts=starts, qp_audit=qp_audit))
                for m in run_methods for s in run_seeds]
    if compare_on == "all":
        results = _run_tasks(tasks_for(methods, seeds), risk, jobs, progress)
    else:
        results = _run_tasks(tasks_for(methods[:1], seeds), risk, jobs, progress)
        collided = sorted(r.seed for r in results if r.outcome == "collision")
        results += _run_tasks(tasks_for(methods[1:], collided), risk, jobs, progress)
    return sorted(results, key=lambda r: (methods.index(r.method), r.seed))


def _run_tasks(tasks: list, risk: str, jobs: int,
               progress: Optional[Callable[[LayoutResult], None]]) -> list[LayoutResult]:
    """``_run_one`` over ``tasks``, in-process or on a pool; in the order they finish."""
    results = []
    if not tasks:
        return results
    if jobs <= 1:
        _worker_init(risk)
        for s, options in tasks:
            results.append(_run_one(s, options))
            if progress is not None:
                progress(results[-1])
    else:
        for _, result, error in map_unordered(_run_task, tasks, jobs=jobs,
                                              initializer=_worker_init, initargs=(risk,),
                                              threads=1):
            if error is not None:
                raise error
            results.append(result)
            if progress is not None:
                progress(results[-1])
    return results


# ---- the summary --------------------------------------------------------------------------
def _rate(group) -> float:
    return sum(r.outcome == "collision" for r in group) / len(group) if group else math.nan


def _split(ok) -> dict:
    """Outcomes of a group, all and split by "movers never faster than v_max"."""
    slow = [r for r in ok if not r.fast_mover]
    fast = [r for r in ok if r.fast_mover]
    return {"layouts": len(ok), "outcomes": dict(Counter(r.outcome for r in ok)),
            "collision_rate": _rate(ok),
            "movers_within_v_max": {"layouts": len(slow),
                                    "outcomes": dict(Counter(r.outcome for r in slow))},
            "with_faster_mover": {"layouts": len(fast),
                                  "outcomes": dict(Counter(r.outcome for r in fast))}}


def avoidable_collisions(results: Sequence[LayoutResult],
                         compare: Mapping[str, Sequence[LayoutResult]]) -> list[int]:
    """Seeds where ``results`` collide and every compared method reaches the goal."""
    goal = {m: {r.seed for r in rs if r.outcome == "goal"} for m, rs in compare.items()}
    return [r.seed for r in results if r.outcome == "collision"
            and all(r.seed in seeds for seeds in goal.values())]


def summarize(results: Sequence[LayoutResult],
              compare: Optional[Mapping[str, Sequence[LayoutResult]]] = None,
              compare_on: str = "all") -> dict:
    """The figures of one method's ``results``; ``compare`` maps other methods to their
    results on the same seeds, or (``compare_on="collisions"``) on the seeds where
    ``results`` collide (see :func:`avoidable_collisions`)."""
    _require_compare_on(compare_on)
    ok = [r for r in results if r.outcome != "error"]
    steps = sum(r.steps + 1 for r in ok)   # recorded steps, as in qp_status
    collisions = [r for r in ok if r.outcome == "collision"]
    pairs = sum(r.xcheck.pairs for r in ok)
    disagree = sum(r.xcheck.sign_disagreements for r in ok)
    slow = [r for r in ok if not r.fast_mover]
    by_family, by_start = defaultdict(list), defaultdict(list)
    for r in ok:
        by_family[r.family].append(r)
        by_start[r.start].append(r)
    labels = Counter(r.attribution.get("collision_label") for r in collisions)
    audit = QpAudit()
    for r in ok:
        audit = audit.merge(r.qp_audit)
    non_solved = defaultdict(list)
    for r in ok:
        for status, count in r.qp_status_counts.items():
            if status != 0:
                non_solved[status].append((r.seed, count))
    summary = {
        "layouts": len(results),
        "errors": [r.seed for r in results if r.outcome == "error"],
        "outcomes": dict(Counter(r.outcome for r in results)),
        "collision_rate": len(collisions) / len(ok) if ok else math.nan,
        # Split: a reactive filter cannot outrun an obstacle faster than the robot.
        "layouts_movers_within_v_max": len(slow),
        "collision_rate_movers_within_v_max": _rate(slow),
        "collision_rate_with_faster_mover": _rate([r for r in ok if r.fast_mover]),
        "collision_seeds": [r.seed for r in collisions],
        "collision_seeds_movers_within_v_max": [r.seed for r in collisions if not r.fast_mover],
        "families": {f: _split(by_family[f]) for f in FAMILIES if f in by_family},
        "starts": {s: _split(by_start[s]) for s in STARTS if s in by_start},
        "collision_labels": {label: labels.get(label, 0) for label in LABELS},
        "collision_labels_movers_within_v_max": dict(Counter(
            r.attribution.get("collision_label") for r in collisions if not r.fast_mover)),
        "robot_moving_in_seeds": [r.seed for r in collisions
                                  if r.attribution.get("collision_label") == "robot_moving_in"],
        "qp_failure_step_rate": (sum(r.qp_fail_steps for r in ok) / steps) if steps else math.nan,
        "qp_failure_rollout_rate": (sum(r.qp_fail_steps > 0 for r in ok) / len(ok)
                                    if ok else math.nan),
        "qp_status_counts": dict(sum((Counter(r.qp_status_counts) for r in ok), Counter())),
        # status -> [(seed, steps)], the rollouts with non-SOLVED steps
        "qp_non_solved": {s: v for s, v in sorted(non_solved.items())},
        "qp_audit": dc.asdict(audit),
        "qp_false_fallback_seeds": [r.seed for r in ok if r.qp_audit.false_fallbacks],
        "qp_not_reproduced_seeds": [r.seed for r in ok if r.qp_audit.not_reproduced],
        "timeouts": {r.seed: round(r.goal_distance_m, 3) for r in ok if r.outcome == "timeout"},
        "min_h": min((r.min_h for r in ok), default=math.nan),
        "min_h_seed": min(ok, key=lambda r: r.min_h).seed if ok else None,
        "min_clearance_m": min((r.min_clearance_m for r in ok), default=math.nan),
        "min_clearance_seed": min(ok, key=lambda r: r.min_clearance_m).seed if ok else None,
        "obstacles_mean": float(np.mean([r.n_obstacles for r in ok])) if ok else math.nan,
        "moving_share": (sum(r.n_moving for r in ok) / max(1, sum(r.n_obstacles for r in ok))),
        "xcheck_pairs": pairs,
        "xcheck_sign_agreement": (1.0 - disagree / pairs) if pairs else math.nan,
        "xcheck_max_abs_diff_apart_m": max((r.xcheck.max_abs_diff_apart_m for r in ok), default=0.0),
        "xcheck_monitor_max_diff_m": max((r.xcheck.monitor_max_diff_m for r in ok), default=0.0),
        "mean_wall_s": float(np.mean([r.wall_s for r in ok])) if ok else math.nan,
        "collisions": {r.seed: {**r.attribution, "family": r.family, "start": r.start,
                                **(r.collision or {})}
                       for r in collisions},
    }
    if compare:
        summary["compare"] = {m: dict(Counter(r.outcome for r in rs)) for m, rs in compare.items()}
        summary["compare_on"] = compare_on
        summary["compare_layouts"] = len({r.seed for rs in compare.values() for r in rs})
        summary["collides_where_fixed_reach_goal"] = avoidable_collisions(results, compare)
    return summary


def _outcomes(d: dict) -> str:
    return ", ".join(f"{k} {v}" for k, v in sorted(d.items())) or "-"


def format_audit(s: dict) -> str:
    """The summary's line on the audit of the non-SOLVED steps."""
    a = s["qp_audit"]
    if not a["non_solved_steps"]:
        return "QP audit: no non-SOLVED step to audit"
    largest = f"{a['max_margin_mps']:.3g} m/s" if a["audited_steps"] else "none"
    return (f"QP audit of the {a['non_solved_steps']} non-SOLVED steps (each rebuilt from the "
            f"record; feasibility by HiGHS): {a['audited_steps']} audited, "
            f"{a['false_fallbacks']} on feasible problems (margin > {FEASIBLE_MARGIN_MPS:g} m/s)"
            + (f", seeds {s['qp_false_fallback_seeds']}" if s["qp_false_fallback_seeds"] else "")
            + f", {a['borderline']} borderline, {a['errors']} not checkable; largest margin "
            f"{largest}; {a['not_reproduced']} not reproduced by the rebuilt controller"
            + (f" (seeds {s['qp_not_reproduced_seeds']})" if s["qp_not_reproduced_seeds"]
               else ""))


def format_summary(s: dict) -> str:
    lines = [
        f"layouts: {s['layouts']}  outcomes: {s['outcomes']}  errors: {s['errors'] or 'none'}",
        f"obstacles per layout (mean): {s['obstacles_mean']:.2f}, moving share "
        f"{s['moving_share']:.2f}",
        f"collision rate: {s['collision_rate']:.4f}  ({len(s['collision_seeds'])} layouts"
        + (f": seeds {s['collision_seeds']}" if s["collision_seeds"] else "") + ")",
        f"  layouts whose obstacles never outpace the robot ({s['layouts_movers_within_v_max']}):"
        f" {s['collision_rate_movers_within_v_max']:.4f}"
        + (f" (seeds {s['collision_seeds_movers_within_v_max']})"
           if s["collision_seeds_movers_within_v_max"] else "")
        + f"; with a faster mover: {s['collision_rate_with_faster_mover']:.4f}",
        "per family (all | movers never faster than v_max | with a faster mover):",
    ]
    groups = list(s["families"].items())
    if len(s["starts"]) > 1 or "plain" not in s["starts"]:
        groups += [(f"start {k}", v) for k, v in s["starts"].items()]
    for name, f in groups:
        lines.append(f"  {name:11s} {f['layouts']:4d}: {_outcomes(f['outcomes'])} | "
                     f"{f['movers_within_v_max']['layouts']}: "
                     f"{_outcomes(f['movers_within_v_max']['outcomes'])} | "
                     f"{f['with_faster_mover']['layouts']}: "
                     f"{_outcomes(f['with_faster_mover']['outcomes'])}")
    lines += [
        f"collision labels: {s['collision_labels']}; among layouts whose movers never outpace "
        f"v_max: {s['collision_labels_movers_within_v_max'] or 'none'}"
        + (f"; robot_moving_in seeds {s['robot_moving_in_seeds']}"
           if s["robot_moving_in_seeds"] else ""),
        f"QP-failure rate: {s['qp_failure_step_rate']:.5f} of steps, "
        f"{s['qp_failure_rollout_rate']:.4f} of rollouts; status counts "
        f"{s['qp_status_counts']} (0 solved, 1 brake, 2 escape, 3 bad input)",
    ]
    for status, rows in s["qp_non_solved"].items():
        lines.append(f"  status {status} in {len(rows)} rollouts (seed, steps): {rows[:20]}"
                     + (" ..." if len(rows) > 20 else ""))
    lines.append(format_audit(s))
    if s["timeouts"]:
        lines.append(f"timeouts ({len(s['timeouts'])}), seed: remaining distance to the goal "
                     f"(m): {s['timeouts']}")
    if "compare" in s:
        n = s.get("compare_layouts", s["layouts"])
        scope = (f"the same {n} layouts" if s.get("compare_on", "all") == "all" else
                 f"the {n} layout{'s' if n != 1 else ''} where it collides")
        lines.append(f"compared on {scope}: {s['compare']}; collides where "
                     f"{' and '.join(s['compare'])} {'both' if len(s['compare']) == 2 else 'all'}"
                     " reach the goal: "
                     f"{len(s['collides_where_fixed_reach_goal'])} "
                     f"{s['collides_where_fixed_reach_goal'] or ''}")
    lines += [
        f"minimum h: {s['min_h']:.4f} m^2 (seed {s['min_h_seed']}); minimum clearance "
        f"{s['min_clearance_m']:.4f} m (seed {s['min_clearance_seed']})",
        f"SceneGraph cross-check: {s['xcheck_pairs']} (state, obstacle) pairs, collision-sign "
        f"agreement {s['xcheck_sign_agreement']:.4f}, max |d_sg - d_circle| apart "
        f"{s['xcheck_max_abs_diff_apart_m']:.2e} m, monitor vs recomputed "
        f"{s['xcheck_monitor_max_diff_m']:.2e} m",
        f"mean wall time per layout: {s['mean_wall_s']:.2f} s",
    ]
    for seed, c in s["collisions"].items():
        lines.append(f"  collision seed {seed}: {c}")
    return "\n".join(lines)
