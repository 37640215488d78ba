"""A planning shield for the wheel command: when the CBF-QP cannot keep its barriers, a
sampled plan over the next seconds drives instead.

A per-step filter sees one step ahead: a squeeze between movers is decided seconds before
its QP turns infeasible, and then its relaxed program only spreads the violation
(docs/DESIGN_NOTES.md, sessions 9-10). This is model predictive shielding (Bastani, Zhang
and Solar-Lezama, "Safe reinforcement learning with nonlinear dynamics via model predictive
shielding", ACC 2021), with backup plans as in Gurriet et al. (ICCPS 2018): when the state
is not recoverable by the filter alone, a plan found by cross-entropy sampling (Rubinstein
and Kroese, 2004) replaces the command, and the filter takes over again at the first replan
where it is. ``ShieldParams.trigger`` says what "not recoverable" means: the QP reports a
fallback ('fallback'), or braking to a stop would be hit within ``forecast_s`` ('forecast':
either; 'both': the two at once, the default).

The plan is the one :func:`best_plan` scores best: the plant's own model (clamps, rate
limits, arcs: :func:`drive`), each obstacle's present centre and velocity extrapolated over
``window_s`` (all the CBF rows know; with ``prediction`` 'acceleration', the default, also
the acceleration measured over the last step), least clearance first (capped at ``clearance_m``),
then progress to the goal. The plan and the time it was made are discrete state, and each
plan's draws come from a generator seeded by (seed, step), so a fresh context replays the
same run.
"""

from __future__ import annotations

import math

import numpy as np
from pydrake.systems.framework import BasicVector, LeafSystem

from alphaadj_drake.params import CONTROL_DT, RobotParams, ShieldParams
from alphaadj_drake.systems.differential_drive_robot import step_differential_drive
from alphaadj_drake.systems.obstacle_source import OBSTACLE_STATE_SIZE, unpack_obstacle_states

CLEARANCE_WEIGHT = 100.0   # 1 cm of clearance (below the cap) outweighs 1 m of progress


def drive(x0, commands: np.ndarray, robot: RobotParams, knot_steps: int,
          dt: float = CONTROL_DT) -> np.ndarray:
    """States (N, S * knot_steps + 1, 5) of the plant from ``x0`` (x, y, psi, v, omega) under
    commands (N, S, 2), each held for ``knot_steps`` steps: the clamps, rate limits and arcs
    of :func:`step_differential_drive`, vectorized over samples and steps (lag_tau must be 0)."""
    xy, sin_next, cos_next, v, w = _arcs(x0, commands, robot, knot_steps, dt)
    states = np.empty(xy.shape[:2] + (5,))
    states[..., :2] = xy
    states[:, 0, 2:] = x0[2:]
    states[:, 1:, 2] = np.arctan2(sin_next, cos_next)
    states[:, 1:, 3], states[:, 1:, 4] = v, w
    return states


def drive_positions(x0, commands: np.ndarray, robot: RobotParams, knot_steps: int,
                    dt: float = CONTROL_DT) -> np.ndarray:
    """(N, S * knot_steps + 1, 2): the x, y columns of :func:`drive`, without the rest."""
    return _arcs(x0, commands, robot, knot_steps, dt)[0]


def _arcs(x0, commands, robot: RobotParams, knot_steps: int, dt: float) -> tuple:
    """Positions (N, K + 1, 2), and per step sin and cos of the heading after it, v, omega."""
    if robot.lag_tau != 0.0:
        raise ValueError(f"robot.lag_tau must be 0 for a sampled plan, got {robot.lag_tau!r}")
    x0 = np.asarray(x0, dtype=float)
    commands = np.asarray(commands, dtype=float)
    n, s = commands.shape[:2]
    target_v = np.clip(commands[..., 0], -robot.v_max, robot.v_max)
    target_w = np.clip(commands[..., 1], -robot.omega_max, robot.omega_max)
    within = np.arange(1, knot_steps + 1) * dt
    v = np.empty((n, s * knot_steps))
    w = np.empty_like(v)
    v_now, w_now = np.full(n, float(x0[3])), np.full(n, float(x0[4]))
    for k in range(s):   # after j steps toward a held target: v0 + clip(dv, +-j a dt), exactly
        cols = slice(k * knot_steps, (k + 1) * knot_steps)
        v[:, cols] = v_now[:, None] + np.clip((target_v[:, k] - v_now)[:, None],
                                              -robot.accel_max * within,
                                              robot.accel_max * within)
        w[:, cols] = w_now[:, None] + np.clip((target_w[:, k] - w_now)[:, None],
                                              -robot.yaw_accel_max * within,
                                              robot.yaw_accel_max * within)
        v_now, w_now = v[:, cols.stop - 1], w[:, cols.stop - 1]
    psi_prev = float(x0[2]) + np.concatenate((np.zeros((n, 1)),
                                              np.cumsum(w[:, :-1] * dt, axis=1)), axis=1)
    psi_next = psi_prev + w * dt
    sin_next, cos_next = np.sin(psi_next), np.cos(psi_next)
    sin_prev, cos_prev = np.sin(psi_prev), np.cos(psi_prev)
    turning = np.abs(w) >= 1e-9
    safe_w = np.where(turning, w, 1.0)
    dx = np.where(turning, v / safe_w * (sin_next - sin_prev), v * dt * cos_prev)
    dy = np.where(turning, -v / safe_w * (cos_next - cos_prev), v * dt * sin_prev)
    xy = np.empty((n, s * knot_steps + 1, 2))
    xy[:, 0] = x0[:2]
    xy[:, 1:, 0] = float(x0[0]) + np.cumsum(dx, axis=1)
    xy[:, 1:, 1] = float(x0[1]) + np.cumsum(dy, axis=1)
    return xy, sin_next, cos_next, v, w


def clearances(xy: np.ndarray, centers: np.ndarray, radii: np.ndarray,
               robot_radius: float) -> np.ndarray:
    """(N, K): the least circle clearance to any obstacle of robot centres ``xy`` (N, K, 2)
    against obstacle centres (K, n, 2) at the same steps (or (1, n, 2): fixed), ``radii``
    (n,) or one for all; +inf without obstacles."""
    least = np.full(xy.shape[:2], np.inf)
    x, y = xy[..., 0], xy[..., 1]
    for j, radius in enumerate(np.broadcast_to(radii, centers.shape[1:2])):
        # One obstacle at a time: no (N, K, n, 2) temporary, the same sums as a norm.
        dx, dy = x - centers[:, j, 0], y - centers[:, j, 1]
        np.minimum(least, np.sqrt(dx * dx + dy * dy) - radius - robot_radius, out=least)
    return least


def extrapolated_centers(centers: np.ndarray, velocities: np.ndarray, steps: int,
                         dt: float = CONTROL_DT, accelerations=None,
                         accel_s: float = 0.0) -> np.ndarray:
    """(steps + 1, n, 2): each centre moved on at its present velocity, or with
    ``accelerations`` (n, 2) also at that acceleration for ``accel_s``, then at the velocity
    it reached."""
    t = (np.arange(steps + 1) * dt)[:, None, None]
    moved = centers + velocities * t
    if accelerations is not None:
        held = np.minimum(t, accel_s)
        moved = moved + accelerations * (held * t - 0.5 * held ** 2)
    return moved


def primitives(robot: RobotParams, knots: int) -> np.ndarray:
    """Constant commands over a window: stop, straight either way, turns and spins."""
    v, w = robot.v_max, robot.omega_max
    pairs = [(0, 0), (v, 0), (-v, 0), (v, w), (v, -w), (-v, w), (-v, -w), (0, w), (0, -w),
             (v / 2, w), (v / 2, -w), (-v / 2, w), (-v / 2, -w)]
    return np.repeat(np.array(pairs, dtype=float)[:, None, :], knots, axis=1)


def window_scores(x, candidates, centers, radii, goal, robot, knot_steps: int,
                  clearance_m: float) -> np.ndarray:
    """Per candidate: CLEARANCE_WEIGHT x its least clearance capped at ``clearance_m``,
    minus its nearest approach to the goal."""
    goal = np.asarray(goal, dtype=float).reshape(2)
    xy = drive_positions(x, candidates, robot, knot_steps)
    least = clearances(xy, centers, radii, robot.radius).min(axis=1)
    dx, dy = xy[..., 0] - goal[0], xy[..., 1] - goal[1]
    to_goal = np.sqrt(dx * dx + dy * dy).min(axis=1)
    return CLEARANCE_WEIGHT * np.minimum(least, clearance_m) - to_goal


def shifted(plan: np.ndarray, knots: int) -> np.ndarray:
    """``plan`` (K, 2) once ``knots`` of its knots have driven: the rest, then its last knot
    held, as the next plan's warm start."""
    return np.concatenate((plan[knots:], np.repeat(plan[-1:], knots, axis=0)))


def best_plan(x, plan, centers, radii, goal, robot: RobotParams, rng, *, knot_steps: int,
              samples: int, iterations: int, elites: int, clearance_m: float) -> np.ndarray:
    """Cross-entropy iterations from ``plan`` (knots, 2), e.g. the previous one shifted, with
    the obstacles at ``centers`` (knots * knot_steps + 1, n, 2); the best candidate seen."""
    knots = plan.shape[0]
    limits = np.array([robot.v_max, robot.omega_max])
    mean, std = plan, np.tile(limits * 0.5, (knots, 1))
    best, best_score = plan, -np.inf
    for it in range(iterations):
        drawn = np.clip(mean + std * rng.standard_normal((samples, knots, 2)), -limits, limits)
        extra = [mean[None], best[None]] + ([primitives(robot, knots)] if it == 0 else [])
        candidates = np.concatenate([drawn] + extra)
        scores = window_scores(x, candidates, centers, radii, goal, robot, knot_steps,
                               clearance_m)
        order = np.argsort(scores)[::-1]
        if scores[order[0]] > best_score:
            best, best_score = candidates[order[0]], float(scores[order[0]])
        elite = candidates[order[:elites]]
        mean, std = elite.mean(axis=0), elite.std(axis=0) + 0.02 * limits
    return best


class PlanningShield(LeafSystem):
    """Inputs ``command`` (v, omega: the filter's), ``qp_status``, ``robot_state``,
    ``velocity`` and ``obstacle_states``; outputs ``command`` (to the wheels) and
    ``shield_active`` (1 while a plan drives). Discrete state: [active, t_plan, plan (2K)],
    and with prediction 'acceleration' the last step's obstacle velocities (2n) and a flag
    saying they were seen."""

    def __init__(self, goal, obstacle_radii, robot: RobotParams, params: ShieldParams,
                 seed: int = 0):
        super().__init__()
        params.validate()
        robot.validate()
        if robot.lag_tau != 0.0:
            raise ValueError("shield.mode 'sampling' needs robot.lag_tau = 0 (its plans use "
                             "the plant without the lag)")
        if int(seed) < 0:
            raise ValueError(f"the shield's seed must be >= 0, got {seed!r}")
        self._goal = np.asarray(goal, dtype=float).reshape(2)
        self._radii = np.asarray(obstacle_radii, dtype=float).reshape(-1)
        self._robot, self._p, self._seed = robot, params, int(seed)
        self._knot_steps = params.knot_steps()
        self._knots = params.window_knots()
        self._command = self.DeclareVectorInputPort("command", 2)
        self._status = self.DeclareVectorInputPort("qp_status", 1)
        self._pose = self.DeclareVectorInputPort("robot_state", 3)
        self._velocity = self.DeclareVectorInputPort("velocity", 2)
        self._obstacles = self.DeclareVectorInputPort(
            "obstacle_states", OBSTACLE_STATE_SIZE * len(self._radii))
        # [active, t_plan, plan (2K)], then with 'acceleration' [last velocities (2n), seen].
        self._plan_end = 2 + 2 * self._knots
        self._accelerating = params.prediction == "acceleration"
        memory = 2 * len(self._radii) + 1 if self._accelerating else 0
        self._state = self.DeclareDiscreteState(BasicVector(np.zeros(self._plan_end + memory)))
        self.DeclarePeriodicDiscreteUpdateEvent(CONTROL_DT, 0.0, self._update)
        self.DeclareVectorOutputPort("command", 2, self._calc_command,
                                     {self.all_state_ticket(), self.time_ticket(),
                                      self._command.ticket()})
        self.DeclareVectorOutputPort("shield_active", 1, self._calc_active,
                                     {self.all_state_ticket()})

    def _planned_command(self, t: float, s: np.ndarray) -> np.ndarray:
        k = int(math.floor((t - s[1]) / self._p.knot_s + 1e-9))
        k = min(max(k, 0), self._knots - 1)
        return s[2 + 2 * k: 4 + 2 * k]

    def _applied(self, context, s: np.ndarray) -> np.ndarray:
        if s[0] > 0.5:
            return self._planned_command(context.get_time(), s)
        return np.asarray(self._command.Eval(context), dtype=float)

    def _calc_command(self, context, output):
        output.SetFromVector(self._applied(context, self._discrete(context)))

    def _calc_active(self, context, output):
        output.SetAtIndex(0, float(self._discrete(context)[0] > 0.5))

    def _discrete(self, context) -> np.ndarray:
        return context.get_discrete_state(self._state).get_value()

    def _needed(self, solved: bool, x, centers, velocities, accelerations=None) -> bool:
        """Whether a plan should drive now (ShieldParams.trigger)."""
        trigger = self._p.trigger
        if trigger == "fallback" or (trigger == "both" and solved):
            return not solved
        if trigger == "forecast" and not solved:
            return True
        return not self._brakes_clear(x, centers, velocities, accelerations)

    def _predicted(self, centers, velocities, accelerations, steps) -> np.ndarray:
        return extrapolated_centers(centers, velocities, steps, accelerations=accelerations,
                                    accel_s=self._p.accel_s)

    def _brakes_clear(self, x, centers, velocities, accelerations=None) -> bool:
        """Braking to a stop from ``x`` keeps clear of every obstacle, as predicted, for
        forecast_s."""
        steps = max(1, round(self._p.forecast_s / CONTROL_DT))
        xy = drive_positions(x, np.zeros((1, 1, 2)), self._robot, steps)
        predicted = self._predicted(centers, velocities, accelerations, steps)
        return bool(clearances(xy, predicted, self._radii,
                               self._robot.radius).min() >= 0.0)

    def _accelerations(self, s: np.ndarray, velocities: np.ndarray):
        """'acceleration': each obstacle's over the last step (0 on the first), and the
        memory updated in ``s``; else None."""
        if not self._accelerating:
            return None
        memory = s[self._plan_end:]
        last = memory[:-1].reshape(-1, 2)
        accelerations = (velocities - last) / CONTROL_DT if memory[-1] > 0.5 \
            else np.zeros_like(velocities)
        jumped = np.linalg.norm(accelerations, axis=1) > self._p.max_accel
        accelerations[jumped] = 0.0   # a velocity jump, not a motion to extrapolate
        if np.all(np.isfinite(velocities)):
            memory[:-1], memory[-1] = velocities.reshape(-1), 1.0
        return accelerations

    def _update(self, context, discrete_state):
        s = self._discrete(context).copy()
        obstacles = np.asarray(self._obstacles.Eval(context), dtype=float)
        centers, velocities = unpack_obstacle_states(obstacles)
        accelerations = self._accelerations(s, velocities)
        self._plan_if_due(context, s, centers, velocities, accelerations)
        discrete_state.get_mutable_vector(self._state).SetFromVector(s)

    def _plan_if_due(self, context, s, centers, velocities, accelerations) -> None:
        t = context.get_time()
        due = s[0] < 0.5 or t - s[1] >= self._p.replan_s - 1e-9
        if not due:
            return
        solved = int(round(float(self._status.Eval(context)[0]))) == 0
        x = np.concatenate((self._pose.Eval(context), self._velocity.Eval(context)))
        finite = bool(np.all(np.isfinite(x)) and np.all(np.isfinite(centers))
                      and np.all(np.isfinite(velocities))
                      and (accelerations is None or np.all(np.isfinite(accelerations))))
        if not finite or not self._needed(solved, x, centers, velocities, accelerations):
            s[0] = 0.0   # the filter drives (a bad input is the controller's to stop)
            return
        # The plan starts one step on: this step's command is already on the wheels.
        x_next = step_differential_drive(x, self._applied(context, s), self._robot)
        horizon = self._knots * self._knot_steps
        predicted = self._predicted(centers, velocities, accelerations, horizon + 1)[1:]
        warm = (shifted(s[2:self._plan_end].reshape(self._knots, 2), self._p.replan_knots())
                if s[0] > 0.5 else np.zeros((self._knots, 2)))
        rng = np.random.default_rng([self._seed, int(round(t / CONTROL_DT))])
        plan = best_plan(x_next, warm, predicted, self._radii, self._goal, self._robot, rng,
                         knot_steps=self._knot_steps, samples=self._p.samples,
                         iterations=self._p.iterations, elites=self._p.elites,
                         clearance_m=self._p.clearance_m)
        s[0], s[1], s[2:self._plan_end] = 1.0, t + CONTROL_DT, plan.reshape(-1)
