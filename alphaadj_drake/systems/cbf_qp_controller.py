"""The CBF-QP safety filter of eq. (QP), built once and updated in place.

    min_u 1/2 ||u - u_nom||^2
    s.t.  2 (p - c_j)^T (u - c_dot_j) >= -alpha h_j     for every obstacle j
          ||u|| <= v_max                                  (a Lorentz cone)

Solved by Clarabel. An infeasible or failed solve, or non-finite inputs, never
produce NaN: the controller takes the fallback and reports it on ``qp_status``.
Both programs take the rows scaled to unit normals (approach speeds, m/s).
The fallback is the relaxed program, built once beside the first: each
barrier row gets a slack s_j >= 0 weighted by RELAXED_SLACK_WEIGHT, so u
violates the barriers as little as it can, all obstacles at once. A
degenerate row (zero distance) or a failed relaxed solve brakes.
"""

from __future__ import annotations

import enum
import math

import numpy as np
from pydrake.common.value import AbstractValue
from pydrake.solvers import ClarabelSolver, MathematicalProgram, SolverOptions
from pydrake.systems.framework import BasicVector, LeafSystem, ValueProducer

from alphaadj_drake.systems.obstacle_source import per_obstacle, unpack_obstacle_states

RELAXED_SLACK_WEIGHT = 1e3   # per (m/s)^2 of barrier violation, against 1 per (m/s)^2 of deviation


class QpStatus(enum.IntEnum):
    SOLVED = 0
    FALLBACK_BRAKE = 1     # infeasible or failed; u = 0
    FALLBACK_ESCAPE = 2    # infeasible; u minimises the barriers' violation (the relaxed QP)
    BAD_INPUT = 3          # a non-finite input; u = 0


def barrier_rows(p, centers, velocities, radii_sum, alpha) -> list[tuple[float, float, float]]:
    """The CBF rows a_j . u >= b_j, a_j = 2 (p - c_j), b_j = a_j . c_dot_j - alpha h_j, as
    (a_x, a_y, b) floats, one obstacle at a time (n is small: a loop beats numpy here)."""
    px, py = float(p[0]), float(p[1])
    c = np.asarray(centers, float).reshape(-1, 2).tolist()
    v = np.asarray(velocities, float).reshape(-1, 2).tolist()
    rows = []
    for (cx, cy), (vx, vy), r_j in zip(c, v, per_obstacle(radii_sum, len(c)), strict=True):
        dx, dy = px - cx, py - cy
        ax, ay = 2.0 * dx, 2.0 * dy
        rows.append((ax, ay, (ax * vx + ay * vy) - alpha * (dx * dx + dy * dy - r_j * r_j)))
    return rows


def cbf_constraints(p, centers, velocities, radii_sum, alpha):
    """The rows of barrier_rows as arrays: A u >= b with A (n, 2) and b (n,)."""
    rows = np.array(barrier_rows(p, centers, velocities, radii_sum, alpha)).reshape(-1, 3)
    return rows[:, :2], rows[:, 2]


class CbfQp:
    """The MathematicalProgram, built once for n obstacles; ``solve`` updates it in place."""

    def __init__(self, num_obstacles: int, v_max: float):
        self.v_max = float(v_max)
        self.prog = MathematicalProgram()
        self.u = self.prog.NewContinuousVariables(2, "u")
        self._cost = self.prog.AddQuadraticCost(np.eye(2), np.zeros(2), self.u, is_convex=True)
        self._cbf = None
        if num_obstacles > 0:
            self._cbf = self.prog.AddLinearConstraint(
                np.zeros((num_obstacles, 2)), np.full(num_obstacles, -np.inf),
                np.full(num_obstacles, np.inf), self.u)
        A_cone = np.array([[0.0, 0.0], [1.0, 0.0], [0.0, 1.0]])
        self.prog.AddLorentzConeConstraint(A_cone, np.array([self.v_max, 0.0, 0.0]), self.u)
        self._solver = ClarabelSolver()
        self._eye = np.eye(2)
        self._no_upper = np.full(num_obstacles, np.inf)
        self._build_relaxed(num_obstacles, A_cone)
        # Unit-normal rows keep both programs well conditioned: iterative refinement only
        # costs time (~10% of a solve), the answers agree with the exact solver either way.
        options = SolverOptions()
        options.SetOption(self._solver.id(), "iterative_refinement_enable", False)
        self.prog.SetSolverOptions(options)
        self.relaxed.SetSolverOptions(options)

    def _build_relaxed(self, n: int, A_cone) -> None:
        self.relaxed = MathematicalProgram()
        self._ur = self.relaxed.NewContinuousVariables(2, "u")
        slack = self.relaxed.NewContinuousVariables(n, "s")
        self._relaxed_vars = np.concatenate([self._ur, slack])
        self._relaxed_Q = np.diag(np.r_[1.0, 1.0, np.full(n, RELAXED_SLACK_WEIGHT)])
        self._relaxed_cost = self.relaxed.AddQuadraticCost(
            self._relaxed_Q, np.zeros(2 + n), self._relaxed_vars, is_convex=True)
        self._relaxed_rows = None
        if n > 0:
            self._relaxed_rows = self.relaxed.AddLinearConstraint(
                np.hstack([np.zeros((n, 2)), np.eye(n)]), np.full(n, -np.inf), self._no_upper,
                self._relaxed_vars)
            self.relaxed.AddBoundingBoxConstraint(0.0, np.inf, slack)
        self.relaxed.AddLorentzConeConstraint(A_cone, np.array([self.v_max, 0.0, 0.0]), self._ur)
        self._eye_n = np.eye(n)

    def solve(self, u_nom, A, b):
        """(u, status) for rows A u >= b given with unit-norm rows (see solve_cbf_qp)."""
        self._cost.evaluator().UpdateCoefficients(self._eye, -np.asarray(u_nom, float), 0.0,
                                                  is_convex=True)
        if self._cbf is not None:
            self._cbf.evaluator().UpdateCoefficients(A, b, self._no_upper)
        result = self._solver.Solve(self.prog)
        if not result.is_success():
            return None, QpStatus.FALLBACK_BRAKE
        u = result.get_x_val()
        if not math.isfinite(u[0] + u[1]):
            return None, QpStatus.FALLBACK_BRAKE
        return u, QpStatus.SOLVED

    def solve_relaxed(self, u_nom, A, b):
        """The least-violation fallback: (u, FALLBACK_ESCAPE), or (0, FALLBACK_BRAKE)."""
        q = np.zeros(len(self._relaxed_vars))
        q[:2] = -np.asarray(u_nom, float)
        self._relaxed_cost.evaluator().UpdateCoefficients(self._relaxed_Q, q, 0.0,
                                                          is_convex=True)
        if self._relaxed_rows is not None:
            self._relaxed_rows.evaluator().UpdateCoefficients(
                np.hstack([A, self._eye_n]), b, self._no_upper)
        result = self._solver.Solve(self.relaxed)
        if not result.is_success():
            return np.zeros(2), QpStatus.FALLBACK_BRAKE
        u = result.get_x_val()[:2]
        if not math.isfinite(u[0] + u[1]):
            return np.zeros(2), QpStatus.FALLBACK_BRAKE
        return u, QpStatus.FALLBACK_ESCAPE


def solve_cbf_qp(qp: CbfQp, p, u_nom, centers, velocities, radii_sum, alpha):
    """The safe velocity and its status; never NaN.

    Each row is scaled to a unit normal (the same constraint in m/s): unscaled
    rows, up to 2 |p - c| long, made Clarabel hit its iteration limit on some
    feasible states. When u_nom satisfies every row it is the optimum, and the
    solver is skipped.
    """
    u_nom = np.asarray(u_nom, float)
    ux, uy = float(u_nom[0]), float(u_nom[1])
    alpha_c = alpha if not alpha < 0.0 else 0.0  # max(0, alpha) would turn NaN into 0
    rows = barrier_rows(p, centers, velocities, radii_sum, alpha_c)
    # A sum is finite only if every term is (a NaN or an inf anywhere poisons it; so does an
    # overflow, which only absurd inputs reach).
    if not math.isfinite(sum(ax + ay + b_j for ax, ay, b_j in rows) + ux + uy + alpha):
        return np.zeros(2), QpStatus.BAD_INPUT
    speed_nom = math.hypot(ux, uy)
    # The nominal caps its speed at the same v_max, up to rounding: allow that ulp.
    if speed_nom <= qp.v_max * (1.0 + 1e-9) and all(ax * ux + ay * uy >= b_j
                                                     for ax, ay, b_j in rows):
        return u_nom * min(1.0, qp.v_max / max(speed_nom, 1e-300)), QpStatus.SOLVED
    scaled = []
    for ax, ay, b_j in rows:
        norm = math.hypot(ax, ay)
        if norm < 1e-9:
            if b_j > 0.0:
                return np.zeros(2), QpStatus.FALLBACK_BRAKE  # zero distance: no direction helps
            scaled.append((ax, ay, b_j))
        else:
            scale = 1.0 / norm
            # A unit row with b <= -v_max holds on the whole speed disc: leave it out (b = -inf).
            b_j = b_j * scale if b_j * scale > -qp.v_max else -math.inf
            scaled.append((ax * scale, ay * scale, b_j))
    scaled_rows = np.array(scaled).reshape(-1, 3)
    A, b = scaled_rows[:, :2], scaled_rows[:, 2]
    u, status = qp.solve(u_nom, A, b)
    if u is None:
        u, status = qp.solve_relaxed(u_nom, A, b)
    # Clarabel's tolerance can put ||u|| a hair above v_max.
    speed = math.hypot(u[0], u[1])
    if speed > qp.v_max:
        u = u * (qp.v_max / speed)
    return u, status


class CbfQpController(LeafSystem):
    """Inputs ``robot_state``, ``obstacle_states``, ``u_nom``, ``alpha_final``;
    outputs ``u_safe`` and ``qp_status`` (a QpStatus value).

    With ``lookahead`` l > 0 the barrier guards p + l [cos psi, sin psi] with
    radii grown by l (pair it with UnicycleCommand's 'lookahead' mode).
    """

    def __init__(self, obstacle_radii, robot_radius: float, padding: float, v_max: float,
                 *, lookahead: float = 0.0, use_obstacle_velocity: bool = True):
        super().__init__()
        radii = np.asarray(obstacle_radii, float)
        self._radii_sum = radii + robot_radius + padding + lookahead
        self._lookahead = float(lookahead)
        self._use_obstacle_velocity = use_obstacle_velocity
        self._qp = CbfQp(len(radii), v_max)
        self._state = self.DeclareVectorInputPort("robot_state", 3)
        self._obstacles = self.DeclareVectorInputPort("obstacle_states", 4 * len(radii))
        self._u_nom = self.DeclareVectorInputPort("u_nom", 2)
        self._alpha = self.DeclareVectorInputPort("alpha_final", 1)
        self._solution = self.DeclareCacheEntry(
            "cbf_qp_solution",
            ValueProducer(allocate=lambda: AbstractValue.Make(BasicVector(3)),
                          calc=self._calc_solution),
            {self.all_input_ports_ticket()})
        tickets = {self._solution.ticket()}
        self.DeclareVectorOutputPort("u_safe", 2, self._calc_u_safe, tickets)
        self.DeclareVectorOutputPort("qp_status", 1, self._calc_qp_status, tickets)

    def _calc_solution(self, context, value):
        x = self._state.Eval(context)
        centers, velocities = unpack_obstacle_states(self._obstacles.Eval(context))
        if not self._use_obstacle_velocity:
            velocities = np.zeros_like(velocities)
        u_nom = self._u_nom.Eval(context)
        alpha = float(self._alpha.Eval(context)[0])
        p = np.asarray(x[:2], float)
        if self._lookahead > 0.0:
            p = p + self._lookahead * np.array([math.cos(x[2]), math.sin(x[2])])
        u, status = solve_cbf_qp(self._qp, p, u_nom, centers, velocities, self._radii_sum, alpha)
        value.get_mutable_value().SetFromVector([u[0], u[1], float(status)])

    def _calc_u_safe(self, context, output: BasicVector):
        output.SetFromVector(self._solution.Eval(context).get_value()[:2])

    def _calc_qp_status(self, context, output: BasicVector):
        output.SetAtIndex(0, self._solution.Eval(context).get_value()[2])
