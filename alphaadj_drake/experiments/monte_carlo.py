"""Monte-Carlo safety: random layouts, AlphaAdj rollouts, and a SceneGraph cross-check.

A layout (:func:`random_layout`) is drawn from its seed: 1 to 6 cylinders of radius 0.2 to
0.5 m between the start (0, 0) and the goal (9, 0); each is static, a ``SinusoidY`` crossing
or a ``Linear`` mover heading for the start. Draws that overlap the start or the goal (at
t = 0, and while the robot is still near the start for movers) or another obstacle are
redrawn.

:func:`run_layout` simulates one layout with AlphaAdj and checks its clearances against
SceneGraph's signed-distance query (``ComputeSignedDistancePairwiseClosestPoints``) on a
sample of the recorded states: the closest approach, the last step and a few seeded others.
:func:`run_monte_carlo` spreads layouts over a spawn-context process pool;
:func:`summarize` gives the collision rate, the QP-failure rate (steps and rollouts), the
minimum h and clearance, the outcomes and the cross-check agreement.
"""

from __future__ import annotations

import concurrent.futures as cf
import dataclasses as dc
import math
import multiprocessing
import os
import time
import traceback
from collections import Counter
from collections.abc import Callable, Iterable, Sequence
from typing import Optional

import numpy as np

from alphaadj_drake.params import CONTROL_DT, AlphaAdjParams
from alphaadj_drake.scenarios.schema import (
    Linear,
    Obstacle,
    Scenario,
    SinusoidY,
    Static,
    obstacle_center,
)

MOTIONS = ("static", "sinusoid", "linear")


@dc.dataclass(frozen=True)
class LayoutSpec:
    """The distribution layouts are drawn from."""

    goal: tuple = (9.0, 0.0)
    count: tuple = (1, 6)                 # inclusive
    radius: tuple = (0.2, 0.5)            # m
    x: tuple = (1.5, 8.0)                 # m, obstacle centres (start at x = 0)
    y: tuple = (-1.5, 1.5)                # m
    motion_probs: tuple = (0.4, 0.3, 0.3)  # static, SinusoidY, Linear
    amplitude: tuple = (0.3, 1.5)         # m, SinusoidY
    omega: tuple = (0.3, 0.9)             # rad/s, SinusoidY
    speed: tuple = (0.1, 0.4)             # m/s, Linear, toward -x
    drift: tuple = (-0.1, 0.1)            # m/s, Linear's y velocity
    start_clearance: float = 0.5          # m, robot circle to obstacle at t = 0
    goal_clearance: float = 0.2           # m, at t = 0 (movers: over the whole run)
    start_window_s: float = 3.0           # movers keep start_clearance/2 for this long
    obstacle_gap: float = 0.05            # m between obstacles at t = 0
    max_steps: int = 1800


def _draw_obstacle(rng: np.random.Generator, spec: LayoutSpec, j: int) -> Obstacle:
    motion_kind = MOTIONS[int(rng.choice(3, p=np.asarray(spec.motion_probs, float)))]
    center = [float(rng.uniform(*spec.x)), float(rng.uniform(*spec.y))]
    radius = float(rng.uniform(*spec.radius))
    if motion_kind == "sinusoid":
        motion = SinusoidY(amplitude=float(rng.uniform(*spec.amplitude)),
                           omega=float(rng.uniform(*spec.omega)),
                           phase=float(rng.uniform(0.0, 2.0 * math.pi)))
    elif motion_kind == "linear":
        motion = Linear(velocity=[-float(rng.uniform(*spec.speed)), float(rng.uniform(*spec.drift))])
    else:
        motion = Static()
    color = [float(c) for c in rng.uniform(0.15, 0.9, 3)]
    return Obstacle(name=f"o{j}_{motion_kind}", center=center, radius=radius, height=0.6,
                    color=color, motion=motion)


def layout_problem(ob: Obstacle, others: Sequence[Obstacle], spec: LayoutSpec,
                   robot_radius: float) -> Optional[str]:
    """Why ``ob`` may not join the layout, or None."""
    start, goal = np.zeros(2), np.asarray(spec.goal, float)
    c0 = obstacle_center(ob, 0.0)
    if np.linalg.norm(c0 - start) - ob.radius - robot_radius < spec.start_clearance:
        return "start"
    horizon = np.arange(0.0, spec.max_steps * CONTROL_DT, 0.25) if ob.is_moving else [0.0]
    for t in horizon:
        c = obstacle_center(ob, t)
        if np.linalg.norm(c - goal) - ob.radius - robot_radius < spec.goal_clearance:
            return "goal"
        if t <= spec.start_window_s and (
                np.linalg.norm(c - start) - ob.radius - robot_radius < 0.5 * spec.start_clearance):
            return "start"
    for other in others:
        gap = np.linalg.norm(c0 - obstacle_center(other, 0.0)) - ob.radius - other.radius
        if gap < spec.obstacle_gap:
            return "overlap"
    return None


def random_layout(seed: int, spec: LayoutSpec = LayoutSpec(), robot_radius: float = 0.30,
                  env: str = "toy") -> Scenario:
    """The layout of ``seed``: deterministic, valid for the robot (see the module doc)."""
    rng = np.random.default_rng([int(seed), 0x4D43])
    n = int(rng.integers(spec.count[0], spec.count[1] + 1))
    obstacles: list[Obstacle] = []
    for j in range(n):
        for _ in range(200):
            ob = _draw_obstacle(rng, spec, j)
            if layout_problem(ob, obstacles, spec, robot_radius) is None:
                obstacles.append(ob)
                break
    scenario = Scenario(name=f"mc{int(seed)}", description=f"Monte-Carlo layout {seed}",
                        start=[0.0, 0.0, 0.0], goal=list(spec.goal), obstacles=obstacles,
                        env=env, max_steps=spec.max_steps)
    return scenario.validate(robot_radius=robot_radius)


def motion_kind(ob: Obstacle) -> str:
    return {Static: "static", SinusoidY: "sinusoid", Linear: "linear"}[type(ob.motion)]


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
        states = np.hstack([[traj[f"ob{j}_{k}"][step] for k in ("x", "y", "vx", "vy")]
                            for j in range(n)])
        d_sg = sg.distances(pose, states)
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


def collision_analysis(traj: dict, scenario: Scenario, robot_radius: float,
                       v_max: float) -> dict:
    """What the rollout looked like when the robot touched an obstacle."""
    k = len(traj["t"]) - 1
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


_MODEL = None   # the risk model of this worker process


def _worker_init(risk: str) -> None:
    global _MODEL
    os.environ.setdefault("OMP_NUM_THREADS", "1")
    os.environ.setdefault("HF_HUB_OFFLINE", "1")
    try:
        import torch

        torch.set_num_threads(1)
    except ImportError:
        pass
    from alphaadj_drake.models.registry import make_risk_model

    _MODEL = make_risk_model(risk)


def run_layout(seed: int, *, risk: str = "embedded", env: str = "toy", latency: str = "modeled",
               method: str = "alphaadj", spec: LayoutSpec = LayoutSpec(),
               params: Optional[AlphaAdjParams] = None, model=None,
               xcheck_states: int = 4) -> LayoutResult:
    """Simulate the layout of ``seed`` and cross-check it (see the module doc)."""
    from alphaadj_drake.diagrams.rollout import RolloutConfig, run_rollout

    params = params if params is not None else AlphaAdjParams()
    robot_radius = params.robot.radius
    model = model if model is not None else _MODEL
    started = time.perf_counter()
    scenario = random_layout(seed, spec, robot_radius, env)
    config = RolloutConfig(scenario=scenario, env=env, method=method, risk=risk,
                           latency=latency, seed=int(seed), params=params, randomize=False)
    result = run_rollout(config, risk_model=model)
    traj, m = result.trajectory, result.metrics
    status = traj["qp_status"]
    xcheck = cross_check(traj, scenario, env, robot_radius, seed, xcheck_states)
    collision = (collision_analysis(traj, scenario, robot_radius, params.cbf.v_max)
                 if m["outcome"] == "collision" else None)
    return LayoutResult(
        seed=int(seed), n_obstacles=len(scenario.obstacles),
        n_moving=sum(ob.is_moving for ob in scenario.obstacles), outcome=m["outcome"],
        steps=m["steps"], min_clearance_m=float(np.min(traj["clearance_m"])),
        min_h=float(np.min(traj["h_min"])), qp_fail_steps=int(np.sum(status != 0.0)),
        qp_status_counts={int(s): int(c) for s, c in Counter(status.tolist()).items()},
        vlm_valid=m["vlm_valid"], stale_fraction=m["stale_fraction"], xcheck=xcheck,
        wall_s=time.perf_counter() - started, collision=collision,
        fast_mover=any(ob.motion.peak_speed() > params.cbf.v_max for ob in scenario.obstacles))


def _run_one(seed: int, options: dict) -> LayoutResult:
    try:
        return run_layout(seed, **options)
    except Exception as e:  # one bad layout must not end the batch
        return LayoutResult(seed=int(seed), n_obstacles=0, n_moving=0, outcome="error", steps=0,
                            min_clearance_m=math.nan, min_h=math.nan, qp_fail_steps=0,
                            qp_status_counts={}, vlm_valid=0, stale_fraction=math.nan,
                            xcheck=CrossCheck(), wall_s=0.0,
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
                    progress: Optional[Callable[[LayoutResult], None]] = None
                    ) -> list[LayoutResult]:
    """Every layout of ``seeds`` on ``jobs`` spawn-context processes (jobs=1: in-process)."""
    seeds = [int(s) for s in seeds]
    options = dict(risk=risk, env=env, latency=latency, spec=spec, xcheck_states=xcheck_states,
                   method=method, params=params)
    results = []
    if jobs <= 1:
        _worker_init(risk)
        for s in seeds:
            results.append(_run_one(s, options))
            if progress is not None:
                progress(results[-1])
        return sorted(results, key=lambda r: r.seed)
    ctx = multiprocessing.get_context("spawn")  # pydrake is not fork-safe
    with cf.ProcessPoolExecutor(max_workers=jobs, mp_context=ctx, initializer=_worker_init,
                                initargs=(risk,)) as pool:
        futures = [pool.submit(_run_one, s, options) for s in seeds]
        for f in cf.as_completed(futures):
            results.append(f.result())
            if progress is not None:
                progress(results[-1])
    return sorted(results, key=lambda r: r.seed)


# ---- the summary --------------------------------------------------------------------------
def summarize(results: Sequence[LayoutResult]) -> dict:
    ok = [r for r in results if r.outcome != "error"]
    steps = sum(r.steps + 1 for r in ok)   # recorded steps, as in qp_status
    collisions = [r for r in ok if r.outcome == "collision"]
    pairs = sum(r.xcheck.pairs for r in ok)
    disagree = sum(r.xcheck.sign_disagreements for r in ok)
    slow = [r for r in ok if not r.fast_mover]

    def rate(group):
        return sum(r.outcome == "collision" for r in group) / len(group) if group else math.nan

    return {
        "layouts": len(results),
        "errors": [r.seed for r in results if r.outcome == "error"],
        "outcomes": dict(Counter(r.outcome for r in results)),
        "collision_rate": len(collisions) / len(ok) if ok else math.nan,
        # Split: a reactive filter cannot outrun an obstacle faster than the robot.
        "layouts_movers_within_v_max": len(slow),
        "collision_rate_movers_within_v_max": rate(slow),
        "collision_rate_with_faster_mover": rate([r for r in ok if r.fast_mover]),
        "collision_seeds": [r.seed for r in collisions],
        "qp_failure_step_rate": (sum(r.qp_fail_steps for r in ok) / steps) if steps else math.nan,
        "qp_failure_rollout_rate": (sum(r.qp_fail_steps > 0 for r in ok) / len(ok)
                                    if ok else math.nan),
        "qp_status_counts": dict(sum((Counter(r.qp_status_counts) for r in ok), Counter())),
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
        "collisions": {r.seed: r.collision for r in collisions},
    }


def format_summary(s: dict) -> str:
    lines = [
        f"layouts: {s['layouts']}  outcomes: {s['outcomes']}  errors: {s['errors'] or 'none'}",
        f"obstacles per layout (mean): {s['obstacles_mean']:.2f}, moving share "
        f"{s['moving_share']:.2f}",
        f"collision rate: {s['collision_rate']:.4f}  ({len(s['collision_seeds'])} layouts"
        + (f": seeds {s['collision_seeds']}" if s["collision_seeds"] else "") + ")",
        f"  layouts whose obstacles never outpace the robot ({s['layouts_movers_within_v_max']}):"
        f" {s['collision_rate_movers_within_v_max']:.4f}; with a faster mover: "
        f"{s['collision_rate_with_faster_mover']:.4f}",
        f"QP-failure rate: {s['qp_failure_step_rate']:.5f} of steps, "
        f"{s['qp_failure_rollout_rate']:.4f} of rollouts; status counts "
        f"{s['qp_status_counts']} (0 solved, 1 brake, 2 escape, 3 bad input)",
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
