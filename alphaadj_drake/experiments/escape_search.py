"""Was a collision avoidable at all? A privileged search for a trajectory the base can drive.

The Monte-Carlo's attribution (diagrams/collision_attribution.py) says who moved at contact;
it cannot say whether any controller could have kept the robot clear. This search answers
that from the outside. It knows every obstacle's whole future (a layout's motions are
functions of time) and drives the plant's own model (systems/differential_drive_robot.py:
|v| <= v_max, |omega| <= omega_max, the two acceleration limits, exact arcs at 60 Hz). No
filter, no camera, no latency: it bounds what a controller could do, not what ours does.

The method is receding-horizon cross-entropy planning (sampling MPC: Rubinstein and Kroese,
*The Cross-Entropy Method*, 2004; used for control as in Williams et al., MPPI, 2017).
Every ``replan_s`` it samples piecewise-constant commands (one per ``knot_s``) over the next
``window_s``, scores each sample by its least clearance (capped at ``clearance_m``,
above which only progress to the goal counts), refits a Gaussian to the elites for a few
iterations, and commits the best sample's first ``replan_s``. The episode ends as the
rollout's does: a collision (circles touch) beats the goal, which beats the step budget.

The planner is the planning shield's code (systems/planning_shield.py :func:`best_plan`) with
the search's own sizes (256 samples, 5 iterations, clearance capped at 5 cm, a plan every 30
steps); the shield's are smaller and it waits for a trigger, so the search's
'constant_velocity' figures are not the shield's.

A trajectory that reaches the goal or the budget without contact is a **witness**: a base
with these limits could have avoided the collision. Not finding one is evidence, not a
proof: the search is sampled and myopic beyond ``window_s``.
"""

from __future__ import annotations

import dataclasses as dc
import math
from typing import Optional

import numpy as np

from alphaadj_drake.params import CONTROL_DT, PlannerParams, RobotParams
from alphaadj_drake.scenarios.schema import ObstacleMotion, Scenario
from alphaadj_drake.systems.navigation_monitor import Outcome, classify_step
from alphaadj_drake.systems.planning_shield import (
    best_plan,
    clearances,
    drive,
    extrapolated_centers,
    shifted,
)

__all__ = ["PREDICTIONS", "EscapeSearchConfig", "EscapeResult", "search_escape",
           "escape_leads", "layout_escape", "drive", "clearances"]

# What the planner assumes of the obstacles over its window (the committed part is always
# checked against their real motion): "exact", the future itself (privileged);
# "constant_velocity", each obstacle's present centre and velocity extrapolated, which is
# what the CBF rows know at a step (and the planning shield's 'constant_velocity').
PREDICTIONS = ("exact", "constant_velocity")
# A wider sample than the shield's, and clearance above 5 cm earns nothing: the question is
# whether any trajectory stays clear, not by how much.


def search_planner() -> PlannerParams:
    return PlannerParams(samples=256, iterations=5, elites=24, clearance_m=0.05)


@dc.dataclass(frozen=True)
class EscapeSearchConfig:
    planner: PlannerParams = dc.field(default_factory=search_planner)
    prediction: str = "exact"       # see PREDICTIONS
    seed: int = 0

    def validate(self) -> None:
        if self.prediction not in PREDICTIONS:
            raise ValueError(f"escape_search.prediction must be one of {PREDICTIONS}, "
                             f"got {self.prediction!r}")
        self.planner.validate("escape_search.planner")


@dc.dataclass
class EscapeResult:
    outcome: str                       # 'goal', 'timeout' or 'collision'
    steps: int                         # 60 Hz steps until the outcome
    min_clearance_m: float             # over the committed trajectory
    first_contact_s: Optional[float]   # None without contact
    goal_distance_m: float
    states: np.ndarray                 # (steps + 1, 5): x, y, psi, v, omega
    commands: np.ndarray               # (steps, 2): v_cmd, omega_cmd

    @property
    def witness(self) -> bool:
        return self.outcome != "collision"


def _predicted_centers(motion: ObstacleMotion, times: np.ndarray, prediction: str) -> np.ndarray:
    if prediction == "exact":
        return motion.states(times)[0]
    return extrapolated_centers(*motion.states(times[0]), len(times) - 1)


def search_escape(scenario: Scenario, robot: RobotParams = RobotParams(),
                  config: EscapeSearchConfig = EscapeSearchConfig(),
                  max_steps: Optional[int] = None, start_state=None,
                  start_step: int = 0) -> EscapeResult:
    """The privileged receding-horizon search (module doc) on ``scenario``, from its start at
    rest or from ``start_state`` (x, y, psi, v, omega) at step ``start_step`` (e.g. a
    rollout's state some time before its contact), until step ``max_steps`` (default the
    scenario's budget). !Triggered obstacles are not supported (their future depends on the
    robot). The result's steps, states and commands count from ``start_step``."""
    config.validate()
    robot.validate()
    motion = ObstacleMotion(scenario.obstacles)
    if motion.has_triggered:
        raise ValueError("scenario.obstacles: the escape search needs motions that are "
                         "functions of time; !Triggered obstacles depend on the robot")
    budget = int(max_steps if max_steps is not None else scenario.max_steps)
    if not 0 <= start_step < budget:
        raise ValueError(f"start_step must be in [0, max_steps = {budget}), got {start_step!r}")
    rng = np.random.default_rng(config.seed)
    p = config.planner
    m, knots, commit = p.knot_steps(), p.window_knots(), p.replan_knots()
    goal = np.asarray(scenario.goal, dtype=float)
    x = (np.array([*scenario.start[:3], 0.0, 0.0], dtype=float) if start_state is None
         else np.asarray(start_state, dtype=float).reshape(5))
    if not np.all(np.isfinite(x)):
        raise ValueError(f"start_state must be 5 finite numbers, got {x.tolist()!r}")
    plan = np.zeros((knots, 2))
    states, commands = [x], []
    step = int(start_step)
    while step < budget:
        times = (step + np.arange(knots * m + 1)) * CONTROL_DT
        centers = _predicted_centers(motion, times, config.prediction)
        best = best_plan(x, plan, centers, motion.radii, goal, robot, rng,
                         knot_steps=m, samples=p.samples, iterations=p.iterations,
                         elites=p.elites, clearance_m=p.clearance_m)
        held = drive(x, best[None, :commit], robot, m)[0, 1:]
        for k, row in enumerate(held):
            step += 1
            states.append(row)
            commands.append(best[k // m])
            gap = clearances(row[None, None, :2], motion.states(step * CONTROL_DT)[0][None],
                             motion.radii, robot.radius)[0, 0]
            outcome = classify_step(row[0], row[1], gap, step, goal, scenario.goal_tolerance,
                                    budget)
            if outcome != Outcome.RUNNING:
                break
        x = states[-1]
        if outcome != Outcome.RUNNING:
            break
        plan = shifted(best, commit)
    return _result(np.array(states), np.array(commands).reshape(-1, 2), motion, robot,
                   scenario, goal, int(start_step))


def _result(states, commands, motion, robot, scenario, goal, start_step) -> EscapeResult:
    steps = len(states) - 1
    times = (start_step + np.arange(steps + 1)) * CONTROL_DT
    gaps = clearances(states[None, :, :2], motion.states(times)[0], motion.radii,
                      robot.radius)[0]
    touching = np.flatnonzero(gaps < 0.0)
    distance = float(np.linalg.norm(states[-1, :2] - goal))
    if touching.size:
        outcome = "collision"
    elif distance <= scenario.goal_tolerance:
        outcome = "goal"
    else:
        outcome = "timeout"
    return EscapeResult(outcome=outcome, steps=steps, min_clearance_m=float(gaps.min()),
                        first_contact_s=float(times[touching[0]]) if touching.size else None,
                        goal_distance_m=distance, states=states, commands=commands)


def layout_escape(seed: int, family: str, start: str, env: str = "toy",
                  robot: RobotParams = RobotParams(),
                  config: EscapeSearchConfig = EscapeSearchConfig()) -> dict:
    """The search on Monte-Carlo layout ``seed`` (its family and start as the run gave them):
    a row of plain values (outcome, steps, least clearance, first contact, goal distance)."""
    from alphaadj_drake.experiments.layouts import LayoutSpec, random_layout

    scenario = random_layout(int(seed), LayoutSpec(), robot.radius, env, family, start)
    result = search_escape(scenario, robot, config)
    return {"seed": int(seed), "family": family, "start": start,
            "prediction": config.prediction, "outcome": result.outcome, "steps": result.steps,
            "witness": result.witness, "min_clearance_m": result.min_clearance_m,
            "first_contact_s": result.first_contact_s,
            "goal_distance_m": result.goal_distance_m, "n_obstacles": len(scenario.obstacles)}


def escape_leads(scenario: Scenario, trajectory: dict, contact_step: int, leads_s,
                 robot: RobotParams = RobotParams(),
                 config: EscapeSearchConfig = EscapeSearchConfig()) -> list[dict]:
    """From how long before its contact could a rollout still have avoided it? For each lead
    (s), the search from the rollout's own state (x, y, psi, v, omega) at ``contact_step``
    minus the lead; a row per lead (leads that reach before step 0 start at step 0)."""
    rows = []
    for lead in leads_s:
        if not (math.isfinite(lead) and lead > 0.0):
            raise ValueError(f"each lead must be a finite number of seconds > 0, got {lead!r}")
        k = max(0, int(contact_step) - round(lead / CONTROL_DT))
        x0 = [float(trajectory[c][k]) for c in ("x", "y", "psi", "v", "omega")]
        result = search_escape(scenario, robot, config, start_state=x0, start_step=k)
        rows.append({"lead_s": float(lead), "start_step": k, "outcome": result.outcome,
                     "witness": result.witness, "min_clearance_m": result.min_clearance_m})
    return rows
