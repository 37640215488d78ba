"""The CBF-QP safety filter of eq. (QP), built once and updated in place, and verified.

    min_u 1/2 ||u - u_nom||^2
    s.t.  2 (p - c_j)^T (u - c_dot_j) >= -alpha h_j     for every obstacle j
          ||u|| <= v_max                                  (a Lorentz cone; left out where
                                                           the box lies inside it)
          lo <= R(psi)^T u <= hi                          (the wheel box, executable mode only)

Both programs take the rows scaled to unit normals (approach speeds, m/s). Every
answer is checked: its solver must report full accuracy, and it must meet each
row, the cone and the box within VERIFY_TOL_MPS. Clarabel solves first; when it
fails or its answer fails the check, SCS (bundled with Drake, no licence) solves
the same program, and only when both fail, or Clarabel certifies infeasibility,
does the controller fall back. The
fallback is the relaxed program, built once beside the first: each barrier row
gets a slack s_j >= 0, so u violates the barriers as little as it can, all
obstacles at once, while the speed limits (the cone, or the wheel box) stay hard.
The controller weighs each slack by the inverse square of the base's clearance to
that obstacle once it is within cbf.padding (0.15 m) of contact
(escape_slack_weights; Clarabel's default gaps leave the relaxed answer within
about 5e-5 m/s of the weighted optimum at the largest weights): squeezed, the
escape gives up the barrier of the obstacle furthest from contact first (see
docs/DESIGN_NOTES.md). A degenerate row (zero distance) or a failed relaxed solve
brakes. Non-finite inputs never produce NaN: they brake and report BAD_INPUT.

The executable mode (``wheel_limits``) makes the commanded (v, omega) keep the
barrier, not only u. The barrier guards the look-ahead point
p_l = p + l [cos psi, sin psi] with radii grown by l; its velocity is exactly
R(psi) [v, l omega] (the single-integrator-to-unicycle map of the Robotarium's
software, ``create_si_to_uni_mapping``; Wilson et al., "The Robotarium", IEEE
Control Systems Magazine 40(1), 2020). In body coordinates w = R(psi)^T u =
[v, l omega] the wheel limits |v| <= v_max, |omega| <= omega_max and what the
acceleration limits reach in one control step from the measured (v, omega) form
a box, so u_safe maps to a (v, omega) that the base executes in one step. Each
obstacle keeps its own row, which certifies the minimum of the barriers, a
nonsmooth barrier (Glotfelter, Cortes, Egerstedt, "Nonsmooth Barrier Functions
With Applications to Multi-Robot Systems", IEEE Control Systems Letters 1(2), 2017).

``brake_bound`` (executable mode) keeps passive motion safety where the barriers are given
up: the relaxed program's box holds the base's forward speed to what braking stops in each
obstacle's gap (braking_speed_bounds; Fraichard, "A Short Paper About Motion Safety", ICRA
2007), so the escape never drives the base into an obstacle; what it cannot outrun may still
reach it. The solved program needs no cut: its look-ahead disc contains the base's disc.
"""

from __future__ import annotations

import dataclasses as dc
import enum
import functools
import math
from collections.abc import Callable

import numpy as np
from pydrake.common.value import AbstractValue
from pydrake.solvers import (
    ClarabelSolver,
    MathematicalProgram,
    ScsSolver,
    SolutionResult,
    SolverOptions,
)
from pydrake.systems.framework import BasicVector, LeafSystem, ValueProducer

from alphaadj_drake.params import BRAKE_BOUNDS, CONTROL_DT
from alphaadj_drake.systems.obstacle_source import (
    OBSTACLE_STATE_SIZE,
    per_obstacle,
    unpack_obstacle_states,
)

RELAXED_SLACK_WEIGHT = 1e3   # per (m/s)^2 of barrier violation, against 1 per (m/s)^2 of deviation
# The controller weighs each slack by max(1, (reference / clearance_j)^2), the base's own
# clearance to obstacle j floored at ESCAPE_CLEARANCE_FLOOR: the escape gives up the barrier
# of the obstacle that is furthest from contact first (escape_slack_weights). from_params
# takes the reference from cbf.padding.
ESCAPE_CLEARANCE_REF = 0.15     # m: nearer than this to contact, a slack weighs more
ESCAPE_CLEARANCE_FLOOR = 0.005  # m: the weight stops growing 5 mm from contact (900x at most)
# yield_straight: an obstacle whose disc closes on the look-ahead point faster than this, from
# nearer than the clearance below (ahead or behind), is one the base yields to.
YIELD_CLOSING_MPS = 0.05
YIELD_CLEARANCE_M = 1.0
VERIFY_TOL_MPS = 1e-6        # how far an accepted answer may miss a unit row, the cone or the box
# Clarabel's default gap tolerance (1e-8) is loose against costs of 1e-8 (u_nom a hair outside
# the cone): its answers missed the exact optimum by up to 3e-5 m/s. 1e-10 costs no time.
CLARABEL_OPTIONS = {"iterative_refinement_enable": False, "tol_gap_abs": 1e-10,
                    "tol_gap_rel": 1e-10}
RELAXED_CLARABEL_OPTIONS = {"iterative_refinement_enable": False}
SCS_OPTIONS = {"eps_abs": 1e-9, "eps_rel": 1e-9, "max_iters": 20000}
SCS_SOLVED = 1               # SCS's status code for a solve to full accuracy (glbopts.h)


class QpStatus(enum.IntEnum):
    SOLVED = 0             # by Clarabel, or by SCS after Clarabel failed (see CbfQp.last_solver)
    FALLBACK_BRAKE = 1     # infeasible or failed; u = 0 (the box point nearest 0 with a box)
    FALLBACK_ESCAPE = 2    # infeasible; u minimises the barriers' violation (the relaxed QP)
    BAD_INPUT = 3          # a non-finite input; u = 0


class QpSolver(enum.IntEnum):
    """Which solver gave the last answer of a CbfQp."""

    NONE = 0       # none: u_nom was feasible, the input was rejected, or both solvers failed
    CLARABEL = 1
    SCS = 2        # the second solver, after Clarabel failed or its answer failed the check


@dc.dataclass(frozen=True)
class WheelLimits:
    """The base's limits for the executable mode: |v| <= v_max, |omega| <= omega_max, and
    |dv/dt| <= accel_max, |domega/dt| <= yaw_accel_max over a control step of dt seconds."""

    v_max: float
    omega_max: float
    accel_max: float
    yaw_accel_max: float
    dt: float = CONTROL_DT

    def validate(self) -> None:
        for f in dc.fields(self):
            x = getattr(self, f.name)
            if not (isinstance(x, (int, float)) and math.isfinite(x) and x > 0.0):
                raise ValueError(f"WheelLimits.{f.name} must be a finite number > 0, got {x!r}")


def wheel_box(velocity, limits: WheelLimits, lookahead: float):
    """The body-frame box lo <= [v, l omega] <= hi that one step can reach from the measured
    (v, omega) within the limits; never empty (the measured velocity is clamped in first)."""
    v, w = float(velocity[0]), float(velocity[1])
    if not math.isfinite(v + w):   # min/max would clamp a NaN away: let solve_cbf_qp reject it
        return np.full(2, math.nan), np.full(2, math.nan)
    v = min(limits.v_max, max(-limits.v_max, v))
    w = min(limits.omega_max, max(-limits.omega_max, w))
    dv, dw = limits.accel_max * limits.dt, limits.yaw_accel_max * limits.dt
    lo = np.array([max(-limits.v_max, v - dv), lookahead * max(-limits.omega_max, w - dw)])
    hi = np.array([min(limits.v_max, v + dv), lookahead * min(limits.omega_max, w + dw)])
    return lo, hi


def turn_reach(omega: float, omega_max: float, yaw_accel: float, duration: float):
    """(left, right): the most the heading can turn to each side (rad, >= 0) within
    ``duration`` s from the yaw rate ``omega``, under |omega| <= omega_max and |d omega / dt| <=
    yaw_accel: the rate ramps toward that side at yaw_accel and saturates. Turning the other
    way first counts against it; a side it cannot reach at all gives 0."""
    def reach(w0: float) -> float:
        w0 = min(omega_max, max(-omega_max, w0))
        ramp = min(duration, (omega_max - w0) / yaw_accel)
        turned = w0 * ramp + 0.5 * yaw_accel * ramp * ramp + omega_max * (duration - ramp)
        return max(0.0, turned)
    return reach(float(omega)), reach(-float(omega))


def braking_speed_bounds(p, psi, centers, velocities, radii, accel: float,
                         dt: float = CONTROL_DT, turn=0.0):
    """Bounds (lo, hi) on the forward speed v for which the base's disc, driven at
    v [cos psi, sin psi] for one step of ``dt`` and then braked at ``accel``, is at rest before
    it touches any obstacle's disc (``radii``: robot plus obstacle radius). Passive safety:
    whatever else fails, the base is not moving when something touches it.

    Along a heading at angle theta to an obstacle's direction the centre distance falls by at
    most k s over s metres, k = cos theta. While the base stops the heading may turn toward
    the obstacle, by up to ``turn`` rad (to either side), or by (left, right) rad (turn_reach),
    so k = cos(max(0, theta - turn toward it)). An obstacle that
    closes at w m/s (its velocity toward the base; a receding one counts 0) covers w t while
    the base stops in t = v / a + dt. With gap g, the base is at rest in time while
    k v^2 / (2 a) + (k dt + w / a) v + w dt <= g, the bound on v ahead; the mirror bound
    behind. Where w dt alone exceeds g the bound is 0: not moving toward it is all the base
    can do."""
    px, py = float(p[0]), float(p[1])
    c, s = math.cos(psi), math.sin(psi)
    turn_left, turn_right = (turn, turn) if np.isscalar(turn) else (float(t) for t in turn)
    centers = np.asarray(centers, float).reshape(-1, 2)
    lo, hi = -math.inf, math.inf
    for (cx, cy), (vx, vy), r in zip(centers.tolist(),
                                     np.asarray(velocities, float).reshape(-1, 2).tolist(),
                                     per_obstacle(radii, len(centers)), strict=True):
        dx, dy = cx - px, cy - py
        d = math.hypot(dx, dy)
        if d <= 0.0:
            return 0.0, 0.0
        theta = math.acos(max(-1.0, min(1.0, (dx * c + dy * s) / d)))
        left = (c * dy - s * dx) >= 0.0     # the obstacle is to the left of the heading
        w = max(0.0, -(vx * dx + vy * dy) / d)
        gap = d - float(r)
        # Behind, the left side of the reverse direction is the heading's right.
        for forward, angle, toward in ((True, theta, turn_left if left else turn_right),
                                       (False, math.pi - theta,
                                        turn_right if left else turn_left)):
            k = math.cos(max(0.0, angle - toward))
            if k <= 1e-9:
                continue
            qa, qb, qc = k / (2.0 * accel), k * dt + w / accel, w * dt - gap
            bound = 0.0 if qc >= 0.0 else (-qb + math.sqrt(qb * qb - 4.0 * qa * qc)) / (2.0 * qa)
            if forward:
                hi = min(hi, bound)
            else:
                lo = max(lo, -bound)
    return lo, hi


def brake_box(box, v_lo: float, v_hi: float):
    """``box`` (R^T, lo, hi) with its forward row [lo[0], hi[0]] cut to [v_lo, v_hi]; where the
    cut leaves nothing the one step reaches, the reachable speed nearest to the cut (the
    hardest braking), and where the bounds conflict, the reachable speed nearest to 0."""
    Rt, lo, hi = box
    r_lo, r_hi = float(lo[0]), float(hi[0])
    if v_lo > v_hi:
        v_lo = v_hi = 0.0
    a = min(r_hi, max(r_lo, v_lo))
    b = min(r_hi, max(r_lo, v_hi))
    lo, hi = np.array(lo, float), np.array(hi, float)
    lo[0], hi[0] = a, b
    return Rt, lo, hi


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


def heading_speed_bounds(p, psi, centers, velocities, radii_sum, alpha, v_max,
                         reach=None, brake_accel=None) -> tuple[float, float]:
    """Bounds lo <= v <= hi on the forward speed for which the base's centre, moving at
    v [cos psi, sin psi], keeps every barrier row (the paper's rows, on the centre): a unit row
    a . u >= b gives k v >= b with k = a . [cos psi, sin psi], a lower bound where k > 0 and an
    upper one where k < 0. Within [-v_max, v_max] and ``reach`` (lo, hi), what one step's
    acceleration reaches (reverse allowed). When the rows conflict there, lo = hi = the v of
    least worst violation. Rows across the heading (|k| < 1e-9) leave v free: only turning
    changes them. With ``brake_accel`` a (m/s^2), the robot's own approach speed -k v toward
    each obstacle is also kept within what braking at a |k| stops in the gap
    g_j = |p - c_j| - radii_sum_j: -k v <= sqrt(2 a |k| g_j), the braking-aware bound (a
    mover's own approach is the barrier row's: braking cannot undo it). A zero-distance row
    brakes (v nearest 0 within reach), as the QP does. A non-finite input gives (nan, nan)."""
    lo_lim, hi_lim = -float(v_max), float(v_max)
    if reach is not None:
        r_lo, r_hi = float(reach[0]), float(reach[1])
        if not (math.isfinite(r_lo) and math.isfinite(r_hi)):
            return math.nan, math.nan   # min/max would clamp a NaN away
        if r_lo > r_hi:
            raise ValueError(f"heading_speed_bounds: reach must be (lo, hi) with lo <= hi, "
                             f"got {(r_lo, r_hi)!r}")
        lo_lim, hi_lim = max(lo_lim, r_lo), min(hi_lim, r_hi)
    if not math.isfinite(psi):
        return math.nan, math.nan
    c, s = math.cos(psi), math.sin(psi)
    rows = _finite_rows(p, centers, velocities, radii_sum, alpha, c + s + lo_lim + hi_lim)
    if rows is None:
        return math.nan, math.nan
    lo, hi, ks, bs = lo_lim, hi_lim, [], []
    radii = per_obstacle(radii_sum, len(rows))
    for j, (ax, ay, b) in enumerate(rows):
        norm = math.hypot(ax, ay)
        if norm < 1e-9:
            if b > 0.0:   # zero distance: no direction helps
                stop = min(hi_lim, max(lo_lim, 0.0))
                return stop, stop
            continue
        k, b = (ax * c + ay * s) / norm, b / norm
        if abs(k) <= 1e-9:
            continue
        if brake_accel is not None:
            gap = 0.5 * norm - float(radii[j])
            # k v >= -sqrt(2 a |k| gap): a row like the barrier's.
            b = max(b, -math.sqrt(2.0 * brake_accel * abs(k) * max(gap, 0.0)))
        if k > 0.0:
            lo = max(lo, b / k)
        else:
            hi = min(hi, b / k)
        ks.append(k)
        bs.append(b)
    if lo <= hi:
        return lo, hi
    v = _least_worst_violation(np.array(ks), np.array(bs), lo_lim, hi_lim)
    return v, v


def closing_on(p, centers, velocities, radii_sum, closing_mps: float = YIELD_CLOSING_MPS,
               clearance_m: float = YIELD_CLEARANCE_M) -> bool:
    """Whether an obstacle moves toward p faster than ``closing_mps`` while its disc
    (``radii_sum``) is nearer than ``clearance_m`` to p, from any side. It reads the velocities
    the barrier uses, so with ``cbf.use_obstacle_velocity`` off it never fires."""
    for (cx, cy), (vx, vy), r in zip(np.asarray(centers, float).tolist(),
                                     np.asarray(velocities, float).tolist(),
                                     np.asarray(radii_sum, float).tolist(), strict=True):
        dx, dy = p[0] - cx, p[1] - cy
        d = math.hypot(dx, dy)
        if d - r < clearance_m and d > 0.0 and (vx * dx + vy * dy) / d > closing_mps:
            return True
    return False


def along_heading(u_nom, psi: float) -> np.ndarray:
    """u_nom's component along the heading psi (its sideways part, a turn, dropped)."""
    c, s = math.cos(psi), math.sin(psi)
    a = c * float(u_nom[0]) + s * float(u_nom[1])
    return np.array([a * c, a * s])


def require_escape_bounds(reference: float, floor: float = ESCAPE_CLEARANCE_FLOOR) -> None:
    """escape_slack_weights' bounds: finite, 0 < floor <= reference, else ValueError."""
    if not (math.isfinite(reference) and math.isfinite(floor) and 0.0 < floor <= reference):
        raise ValueError(f"escape_slack_weights needs 0 < floor <= reference, got "
                         f"floor={floor!r}, reference={reference!r}")


def escape_slack_weights(clearances, reference: float = ESCAPE_CLEARANCE_REF,
                         floor: float = ESCAPE_CLEARANCE_FLOOR) -> np.ndarray:
    """The relaxed program's weight on each barrier's slack: RELAXED_SLACK_WEIGHT
    max(1, (reference / max(clearance_j, floor))^2), from the base's clearance to obstacle j
    (m, the robot's disc to the obstacle's). Within ``reference`` of contact, violating a
    barrier costs more the nearer its obstacle is; further out every row weighs
    RELAXED_SLACK_WEIGHT, as without weights. A NaN clearance counts as contact."""
    require_escape_bounds(reference, floor)
    c = np.asarray(clearances, float).reshape(-1)
    c = np.where(np.isnan(c), floor, np.clip(c, floor, reference))
    return RELAXED_SLACK_WEIGHT * (reference / c) ** 2


def _finite_rows(p, centers, velocities, radii_sum, alpha, extra: float):
    """barrier_rows with a negative alpha read as 0, or None when a row or ``extra`` (a sum of
    the caller's other inputs) is not finite. A sum is finite only if every term is: a NaN or
    an inf anywhere poisons it, and so does an overflow, which only absurd inputs reach."""
    alpha_c = alpha if not alpha < 0.0 else 0.0  # max(0, alpha) would turn NaN into 0
    rows = barrier_rows(p, centers, velocities, radii_sum, alpha_c)
    if not math.isfinite(sum(ax + ay + b for ax, ay, b in rows) + extra):
        return None
    return rows


def _least_worst_violation(k, b, lo, hi) -> float:
    """argmin over [lo, hi] of f(v) = max_j (b_j - k_j v), exactly: f is the upper envelope of
    lines, so its minimum lies at an end of the interval or where a falling line (k > 0) meets
    a rising one (k < 0)."""
    rising, falling = k < 0.0, k > 0.0
    candidates = [np.array([lo, hi])]
    if rising.any() and falling.any():
        dk = k[falling][:, None] - k[rising][None, :]
        candidates.append(((b[falling][:, None] - b[rising][None, :]) / dk).ravel())
    v = np.clip(np.concatenate(candidates), lo, hi)
    worst = np.max(b[:, None] - k[:, None] * v[None, :], axis=0)
    return float(v[int(np.argmin(worst))])


def _options(prog: MathematicalProgram, clarabel: dict) -> None:
    options = SolverOptions()
    for solver_id, values in ((ClarabelSolver.id(), clarabel), (ScsSolver.id(), SCS_OPTIONS)):
        for key, value in values.items():
            options.SetOption(solver_id, key, value)
    prog.SetSolverOptions(options)


class CbfQp:
    """The MathematicalProgram, built once for n obstacles; ``solve`` updates it in place.

    ``v_max`` is the cone's radius. With ``wheel_box`` both programs carry the two body rows
    lo <= R(psi)^T u <= hi, set on each solve. ``lorentz_cone=False`` leaves the cone out of
    both programs, for a caller whose every box lies inside it (the executable mode's cone
    circumscribes its box: the cone could never bind, and a pure QP solves faster); the check
    still holds every answer to ||u|| <= v_max. ``last_solver`` says which solver answered.
    ``clarabel_options`` override CLARABEL_OPTIONS (tests use it to make Clarabel fail).
    """

    def __init__(self, num_obstacles: int, v_max: float, *, wheel_box: bool = False,
                 lorentz_cone: bool = True, clarabel_options: dict | None = None):
        if not (wheel_box or lorentz_cone):
            raise ValueError("CbfQp: without wheel_box the Lorentz cone is the only speed "
                             "limit: lorentz_cone=False needs wheel_box=True")
        self.v_max = float(v_max)
        self.prog = MathematicalProgram()
        self.u = self.prog.NewContinuousVariables(2, "u")
        self._cost = self.prog.AddQuadraticCost(np.eye(2), np.zeros(2), self.u, is_convex=True)
        self._cbf = None
        if num_obstacles > 0:
            self._cbf = self.prog.AddLinearConstraint(
                np.zeros((num_obstacles, 2)), np.full(num_obstacles, -np.inf),
                np.full(num_obstacles, np.inf), self.u)
        self._lorentz_cone = lorentz_cone
        A_cone = np.array([[0.0, 0.0], [1.0, 0.0], [0.0, 1.0]]) if lorentz_cone else None
        self._add_cone(self.prog, self.u, A_cone)
        self._box = self._add_box(self.prog, self.u) if wheel_box else None
        # Drake reports Clarabel's AlmostSolved and SCS's solved-inaccurate as success: only
        # a full-accuracy status counts (AlmostSolved answers missed the optimum by 1e-4 m/s).
        self._solvers = ((ClarabelSolver(), QpSolver.CLARABEL,
                          lambda result: result.get_solver_details().status == "Solved"),
                         (ScsSolver(), QpSolver.SCS,
                          lambda result: result.get_solver_details().scs_status == SCS_SOLVED))
        self.last_solver = QpSolver.NONE
        self._eye = np.eye(2)
        self._no_upper = np.full(num_obstacles, np.inf)
        self._build_relaxed(num_obstacles, A_cone, wheel_box)
        _options(self.prog, {**CLARABEL_OPTIONS, **(clarabel_options or {})})
        # The relaxed program keeps Clarabel's default gaps: at 1e-10 it ended AlmostSolved on
        # 2 of 215 infeasible random states (20 obstacles), which then cost an SCS solve.
        _options(self.relaxed, {**RELAXED_CLARABEL_OPTIONS, **(clarabel_options or {})})

    def _add_cone(self, prog, u, A_cone) -> None:
        if A_cone is not None:
            prog.AddLorentzConeConstraint(A_cone, np.array([self.v_max, 0.0, 0.0]), u)

    @staticmethod
    def _add_box(prog, u):
        return prog.AddLinearConstraint(np.eye(2), -np.ones(2), np.ones(2), u)

    def _build_relaxed(self, n: int, A_cone, wheel_box: bool) -> None:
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
        self._add_cone(self.relaxed, self._ur, A_cone)
        self._relaxed_box = self._add_box(self.relaxed, self._ur) if wheel_box else None
        self._eye_n = np.eye(n)

    def _set_box(self, binding, box) -> None:
        if binding is not None:
            if box is None:
                raise ValueError("CbfQp built with wheel_box=True needs box=(R^T, lo, hi)")
            if not self._lorentz_cone:
                self._require_box_inside_cone(box)
            binding.evaluator().UpdateCoefficients(box[0], box[1], box[2])

    def _require_box_inside_cone(self, box) -> None:
        """Without the cone in the programs, the box must lie inside it (its farthest corner
        within v_max; R^T is a rotation and keeps lengths), or every answer would fail the
        check and the controller would brake."""
        (lo0, lo1), (hi0, hi1) = np.asarray(box[1], float).tolist(), np.asarray(box[2], float).tolist()
        corner = math.hypot(max(abs(lo0), abs(hi0)), max(abs(lo1), abs(hi1)))
        if corner > self.v_max * (1.0 + 1e-9):
            raise ValueError(f"CbfQp built with lorentz_cone=False needs a box inside the cone: "
                             f"its farthest corner is {corner!r} m/s, v_max {self.v_max!r}")

    def within_limits(self, u, box):
        """A new array: u moved onto the cone and the box when it is within VERIFY_TOL_MPS of
        them, else None. (Plain floats: this runs after every solve; numpy cost 9 us here.)"""
        ux, uy = float(u[0]), float(u[1])
        if not math.isfinite(ux + uy):
            return None
        speed = math.hypot(ux, uy)
        if speed > self.v_max + VERIFY_TOL_MPS:
            return None
        if speed > self.v_max:
            ux, uy = ux * (self.v_max / speed), uy * (self.v_max / speed)
        if box is not None:
            (r00, r01, r10, r11), (lo0, lo1), (hi0, hi1) = _box_floats(box)
            w0, w1 = r00 * ux + r01 * uy, r10 * ux + r11 * uy
            if (w0 < lo0 - VERIFY_TOL_MPS or w1 < lo1 - VERIFY_TOL_MPS
                    or w0 > hi0 + VERIFY_TOL_MPS or w1 > hi1 + VERIFY_TOL_MPS):
                return None
            w0, w1 = min(hi0, max(lo0, w0)), min(hi1, max(lo1, w1))
            ux, uy = r00 * w0 + r10 * w1, r01 * w0 + r11 * w1
        return np.array([ux, uy])

    def _first_verified(self, prog, accept):
        """The first solver's answer that ``accept`` keeps (it returns None to reject). A
        certificate of infeasibility from Clarabel is an answer, not a failure: SCS is not
        asked then (on infeasible states it took 0.2 ms median, 20 ms at p99)."""
        self.last_solver = QpSolver.NONE
        for solver, tag, converged in self._solvers:
            result = solver.Solve(prog)
            if result.is_success() and converged(result):
                u = accept(result.get_x_val())
                if u is not None:
                    self.last_solver = tag
                    return u
            elif result.get_solution_result() == SolutionResult.kInfeasibleConstraints:
                return None
        return None

    def solve(self, u_nom, A, b, box=None):
        """(u, status) for rows A u >= b given with unit-norm rows (see solve_cbf_qp); u is
        None when neither solver gives an answer that passes the check."""
        self._cost.evaluator().UpdateCoefficients(self._eye, -np.asarray(u_nom, float), 0.0,
                                                  is_convex=True)
        if self._cbf is not None:
            self._cbf.evaluator().UpdateCoefficients(A, b, self._no_upper)
        self._set_box(self._box, box)

        def accept(x):
            u = self.within_limits(x, box)
            if u is None or (len(b) and float((b - A @ u).max()) > VERIFY_TOL_MPS):
                return None
            return u
        u = self._first_verified(self.prog, accept)
        return u, (QpStatus.SOLVED if u is not None else QpStatus.FALLBACK_BRAKE)

    def solve_relaxed(self, u_nom, A, b, box=None, slack_weights=None):
        """The least-violation fallback: (u, FALLBACK_ESCAPE), or (None, FALLBACK_BRAKE).
        ``slack_weights`` (n,) replace RELAXED_SLACK_WEIGHT on each row's slack."""
        q = np.zeros(len(self._relaxed_vars))
        q[:2] = -np.asarray(u_nom, float)
        Q = self._relaxed_Q
        if slack_weights is not None:
            Q = Q.copy()
            Q[2:, 2:] = np.diag(_valid_weights(slack_weights, len(b)))
        self._relaxed_cost.evaluator().UpdateCoefficients(Q, q, 0.0, is_convex=True)
        if self._relaxed_rows is not None:
            self._relaxed_rows.evaluator().UpdateCoefficients(
                np.hstack([A, self._eye_n]), b, self._no_upper)
        self._set_box(self._relaxed_box, box)
        u = self._first_verified(self.relaxed, lambda x: self.within_limits(x[:2], box))
        return u, (QpStatus.FALLBACK_ESCAPE if u is not None else QpStatus.FALLBACK_BRAKE)


def _valid_weights(weights, n: int) -> np.ndarray:
    w = np.asarray(weights, float).reshape(-1)
    if w.shape != (n,) or not np.all(np.isfinite(w) & (w > 0.0)):
        raise ValueError(f"slack_weights must be {n} finite numbers > 0, got {weights!r}")
    return w


def _box_floats(box):
    """((R^T row-major), lo, hi) of a box as float lists."""
    return (np.asarray(box[0], float).ravel().tolist(), np.asarray(box[1], float).tolist(),
            np.asarray(box[2], float).tolist())


def _forward_part(box, u) -> float:
    """u's component along the heading, the first row of a box's R^T."""
    c, s = box[0][0].tolist()
    return c * float(u[0]) + s * float(u[1])


def _brake(box):
    """u = 0, or with a wheel box its point nearest to a stop (the hardest reachable braking)."""
    if box is None:
        return np.zeros(2)
    Rt, lo, hi = box
    return Rt.T @ np.clip(np.zeros(2), lo, hi)


def solve_cbf_qp(qp: CbfQp, p, u_nom, centers, velocities, radii_sum, alpha, box=None,
                 slack_weights=None, escape_box=None):
    """The safe velocity and its status; never NaN.

    Each row is scaled to a unit normal (the same constraint in m/s): unscaled
    rows, up to 2 |p - c| long, made Clarabel hit its iteration limit on some
    feasible states. When u_nom satisfies every row it is the optimum, and the
    solver is skipped; with a box, the same holds for u_nom clipped to the box.
    ``box`` is (R(psi)^T, lo, hi) for a CbfQp with a wheel box (see wheel_box), else None.
    ``slack_weights`` weigh each row's slack in the relaxed fallback (escape_slack_weights):
    an array, or a function that returns one, called only when the fallback runs.
    ``escape_box`` replaces ``box`` in the relaxed fallback and its brake (default: ``box``):
    a box, or a function that returns one, called only when the fallback runs.
    """
    u_nom = np.asarray(u_nom, float)
    ux, uy = float(u_nom[0]), float(u_nom[1])
    qp.last_solver = QpSolver.NONE
    extra = ux + uy + alpha
    if box is not None:
        (r00, r01, r10, r11), (lo0, lo1), (hi0, hi1) = _box_floats(box)
        extra += r00 + r01 + r10 + r11 + lo0 + lo1 + hi0 + hi1
    rows = _finite_rows(p, centers, velocities, radii_sum, alpha, extra)
    if rows is None:
        return np.zeros(2), QpStatus.BAD_INPUT
    if box is None:
        speed_nom = math.hypot(ux, uy)
        # The nominal caps its speed at the same v_max, up to rounding: allow that ulp.
        if speed_nom <= qp.v_max * (1.0 + 1e-9) and all(ax * ux + ay * uy >= b_j
                                                         for ax, ay, b_j in rows):
            return u_nom * min(1.0, qp.v_max / max(speed_nom, 1e-300)), QpStatus.SOLVED
    else:
        # The cost is rotation invariant, so over the box alone the optimum is u_nom clipped
        # in body coordinates; where that point meets every row and the cone it is the optimum.
        w0 = min(hi0, max(lo0, r00 * ux + r01 * uy))
        w1 = min(hi1, max(lo1, r10 * ux + r11 * uy))
        cx, cy = r00 * w0 + r10 * w1, r01 * w0 + r11 * w1   # R w, R = (R^T)^T
        if math.hypot(cx, cy) <= qp.v_max * (1.0 + 1e-9) and all(ax * cx + ay * cy >= b_j
                                                                  for ax, ay, b_j in rows):
            return np.array([cx, cy]), QpStatus.SOLVED
    scaled = []
    for ax, ay, b_j in rows:
        norm = math.hypot(ax, ay)
        if norm < 1e-9:
            if b_j > 0.0:
                return _brake(_resolved(escape_box, box)), QpStatus.FALLBACK_BRAKE  # no help
            scaled.append((ax, ay, b_j))
        else:
            scale = 1.0 / norm
            # A unit row with b <= -v_max holds on the whole speed disc: leave it out (b = -inf).
            b_j = b_j * scale if b_j * scale > -qp.v_max else -math.inf
            scaled.append((ax * scale, ay * scale, b_j))
    scaled_rows = np.array(scaled).reshape(-1, 3)
    A, b = scaled_rows[:, :2], scaled_rows[:, 2]
    u, status = qp.solve(u_nom, A, b, box)
    if u is None:
        weights = slack_weights() if callable(slack_weights) else slack_weights
        escape_box = _resolved(escape_box, box)
        u, status = qp.solve_relaxed(u_nom, A, b, escape_box, weights)
        if u is None:
            u = _brake(escape_box)
    return u, status


def _resolved(escape_box, box):
    """solve_cbf_qp's relaxed box: ``escape_box`` (called if it is a function), else ``box``."""
    if escape_box is None:
        return box
    return escape_box() if callable(escape_box) else escape_box


@dc.dataclass(frozen=True)
class CbfProgram:
    """What CbfQpController solves at one step: solve_cbf_qp's arguments (``p`` the guarded
    point, ``box`` None or (R^T, lo, hi)), the heading, the robot state and ``v_max``, the speed
    limit its answers are held to (the program's cone, or with a box the cone around it). The
    arrays may be the controller's own: read them, do not write them."""

    p: np.ndarray
    u_nom: np.ndarray
    centers: np.ndarray
    velocities: np.ndarray
    radii_sum: np.ndarray
    alpha: float
    box: tuple | None
    heading: float
    state: np.ndarray
    v_max: float
    # The relaxed fallback's box where it differs from box, or a function that returns it.
    escape_box: tuple | Callable[[], tuple] | None = None


class CbfQpController(LeafSystem):
    """Inputs ``robot_state``, ``obstacle_states``, ``u_nom``, ``alpha_final`` (and
    ``velocity`` (v, omega) with ``wheel_limits``); outputs ``u_safe`` and ``qp_status`` (a
    QpStatus value).

    With ``lookahead`` l > 0 the barrier guards p + l [cos psi, sin psi] with
    radii grown by l (pair it with UnicycleCommand's 'lookahead' mode). With
    ``wheel_limits`` too (the executable mode, pair it with 'executable'), u is
    kept in the box of body velocities [v, l omega] that the base reaches in one
    step from the measured ``velocity``, so the command maps back to u_safe exactly. With
    ``speed_limits`` (the heading_safe mode, no look-ahead) it also reads ``velocity`` and
    outputs ``v_bounds``: heading_speed_bounds on the base's centre, the barrier
    ``safe_margin`` from contact, within one step's reach and the braking bound.
    ``escape_reference`` (m) is the base's clearance within which the relaxed fallback weighs
    a barrier's slack more (escape_slack_weights; from_params uses cbf.padding).
    ``yield_straight`` (executable mode only): while the command backs the base (the answer's
    forward part is negative, whether the barriers or the one-step box make it so) and an
    obstacle closes on p_l (closing_on), the QP is solved again with u_nom along the heading
    (along_heading), so the base does not turn for the nominal while it backs; the second
    answer is taken where it is SOLVED or has the first one's status. The constructor's
    default is off (it needs ``wheel_limits``); ``from_params`` passes
    ``unicycle.yield_straight``, on by default, in the executable mode.
    ``brake_bound`` (executable mode only): 'escape' cuts the relaxed fallback's box to
    braking_speed_bounds (brake_box), 'always' both programs' boxes, 'off' neither (the
    constructor's default; ``from_params`` passes ``unicycle.brake_bound``, 'escape').
    """

    def __init__(self, obstacle_radii, robot_radius: float, padding: float, v_max: float,
                 *, lookahead: float = 0.0, use_obstacle_velocity: bool = True,
                 wheel_limits: WheelLimits | None = None,
                 speed_limits: WheelLimits | None = None, safe_margin: float = 0.0,
                 escape_reference: float = ESCAPE_CLEARANCE_REF, yield_straight: bool = False,
                 brake_bound: str = "off"):
        super().__init__()
        radii = np.asarray(obstacle_radii, float)
        self._radii_sum = radii + robot_radius + padding + lookahead
        self._radii_body = (radii + robot_radius).tolist()
        require_escape_bounds(escape_reference)   # here, not mid-run
        self._escape_reference = float(escape_reference)
        self._lookahead = float(lookahead)
        self._use_obstacle_velocity = use_obstacle_velocity
        self._limits = None
        cone = v_max
        if wheel_limits is not None:
            wheel_limits.validate()
            if not self._lookahead > 0.0:
                raise ValueError("CbfQpController: wheel_limits need lookahead > 0 (the box "
                                 f"is on [v, lookahead * omega]), got lookahead={lookahead!r}")
            # |v| is capped by both speed limits; the cone then only encloses the box.
            self._limits = dc.replace(wheel_limits, v_max=min(wheel_limits.v_max, v_max))
            cone = math.hypot(self._limits.v_max, self._lookahead * self._limits.omega_max)
        if yield_straight and self._limits is None:
            raise ValueError("CbfQpController: yield_straight needs wheel_limits (the "
                             "executable mode), where u maps to (v, omega) exactly")
        self._yield_straight = bool(yield_straight)
        if brake_bound not in BRAKE_BOUNDS:
            raise ValueError(f"CbfQpController: brake_bound must be one of "
                             f"{', '.join(BRAKE_BOUNDS)}, got {brake_bound!r}")
        if brake_bound != "off" and self._limits is None:
            raise ValueError("CbfQpController: brake_bound needs wheel_limits (the "
                             "executable mode), where the box holds the base's speed")
        self._brake_bound = brake_bound
        # The executable box lies inside this cone: the programs leave the cone out.
        self._qp = CbfQp(len(radii), cone, wheel_box=self._limits is not None,
                         lorentz_cone=self._limits is None)
        self._state = self.DeclareVectorInputPort("robot_state", 3)
        self._obstacles = self.DeclareVectorInputPort("obstacle_states", OBSTACLE_STATE_SIZE * len(radii))
        self._u_nom = self.DeclareVectorInputPort("u_nom", 2)
        self._alpha = self.DeclareVectorInputPort("alpha_final", 1)
        self._speed_limits = None
        if speed_limits is not None:
            speed_limits.validate()
            if self._limits is not None or self._lookahead > 0.0:
                raise ValueError("CbfQpController: speed_limits (the heading_safe mode) bound "
                                 "the centre's speed: use them without lookahead and "
                                 "wheel_limits")
            if not (math.isfinite(safe_margin) and 0.0 <= safe_margin <= padding):
                raise ValueError("CbfQpController: safe_margin must be within [0, padding] "
                                 f"= [0, {padding}], got {safe_margin!r}")
            self._speed_limits = dc.replace(speed_limits, v_max=min(speed_limits.v_max, v_max))
            # The speed filter keeps the centre safe_margin clear (the QP's rows keep the
            # padding): the point barrier shapes the path, the filter rules out contact.
            self._speed_radii_sum = radii + robot_radius + safe_margin
        self._velocity = (self.DeclareVectorInputPort("velocity", 2)
                          if self._limits is not None or self._speed_limits is not None
                          else None)
        self._solution = self.DeclareCacheEntry(
            "cbf_qp_solution",
            ValueProducer(allocate=lambda: AbstractValue.Make(BasicVector(3)),
                          calc=self._calc_solution),
            {self.all_input_ports_ticket()})
        tickets = {self._solution.ticket()}
        self.DeclareVectorOutputPort("u_safe", 2, self._calc_u_safe, tickets)
        self.DeclareVectorOutputPort("qp_status", 1, self._calc_qp_status, tickets)
        if self._speed_limits is not None:
            self.DeclareVectorOutputPort("v_bounds", 2, self._calc_v_bounds,
                                         {self.all_input_ports_ticket()})

    @classmethod
    def from_params(cls, obstacle_radii, params) -> CbfQpController:
        """The controller that ``params.unicycle.mode`` needs (an AlphaAdjParams): the
        look-ahead point for 'lookahead' and 'executable', the wheel box for 'executable', the
        speed bounds (``v_bounds``) for 'heading_safe'."""
        mode = params.unicycle.mode
        lookahead = params.unicycle.lookahead if mode in ("lookahead", "executable") else 0.0
        r = params.robot
        base = WheelLimits(r.v_max, r.omega_max, r.accel_max, r.yaw_accel_max)
        limits = base if mode == "executable" else None
        speed_limits = base if mode == "heading_safe" else None
        padding = params.cbf.padding
        if lookahead > 0.0 and params.unicycle.lookahead_in_padding:
            padding = max(padding - lookahead, 0.0)
        return cls(obstacle_radii, params.robot.radius, padding, params.cbf.v_max,
                   lookahead=lookahead, use_obstacle_velocity=params.cbf.use_obstacle_velocity,
                   wheel_limits=limits, speed_limits=speed_limits,
                   safe_margin=params.unicycle.safe_margin if speed_limits is not None else 0.0,
                   # padding 0 leaves no zone of priority: every slack then weighs W
                   escape_reference=max(params.cbf.padding, ESCAPE_CLEARANCE_FLOOR),
                   yield_straight=params.unicycle.yield_straight and limits is not None,
                   brake_bound=params.unicycle.brake_bound if limits is not None else "off")

    def _obstacles_seen(self, context):
        """The obstacles' centres and the velocities the barrier uses (zero if it ignores them)."""
        centers, velocities = unpack_obstacle_states(self._obstacles.Eval(context))
        if not self._use_obstacle_velocity:
            velocities = np.zeros_like(velocities)
        return centers, velocities

    def program(self, context) -> CbfProgram:
        """The program this controller solves at ``context`` (its inputs there)."""
        x = self._state.Eval(context)
        centers, velocities = self._obstacles_seen(context)
        p = np.asarray(x[:2], float)
        psi, box, escape_box = float(x[2]), None, None
        if self._lookahead > 0.0:
            # math.cos raises on inf; NaN makes solve_cbf_qp say BAD_INPUT
            c, s = (math.cos(psi), math.sin(psi)) if math.isfinite(psi) else (math.nan, math.nan)
            p = p + self._lookahead * np.array([c, s])
            if self._limits is not None:
                velocity = self._velocity.Eval(context)
                lo, hi = wheel_box(velocity, self._limits, self._lookahead)
                box = (np.array([[c, s], [-s, c]]), lo, hi)
                if self._brake_bound == "always" and math.isfinite(psi):
                    box = self._braked(box, x, psi, centers, velocities, velocity[1])
                elif self._brake_bound == "escape" and math.isfinite(psi):
                    # Only the fallback needs it (a few % of steps): made there, at most once.
                    escape_box = functools.cache(functools.partial(
                        self._braked, box, x, psi, centers, velocities, float(velocity[1])))
        return CbfProgram(p, np.asarray(self._u_nom.Eval(context), float), centers, velocities,
                          self._radii_sum, float(self._alpha.Eval(context)[0]), box, psi,
                          np.asarray(x, float), self._qp.v_max, escape_box)

    def _calc_solution(self, context, value):
        prog = self.program(context)
        p, u_nom, centers, velocities, alpha, box = (prog.p, prog.u_nom, prog.centers,
                                                     prog.velocities, prog.alpha, prog.box)
        escape_box = prog.escape_box
        # Called only by the fallback, at most once per step (the re-solve below reuses it).
        weights = functools.cache(lambda: self._escape_weights(prog.state, centers))
        u, status = solve_cbf_qp(self._qp, p, u_nom, centers, velocities, self._radii_sum,
                                 alpha, box, weights, escape_box)
        if self._yield_straight and box is not None and _forward_part(box, u) < 0.0 \
                and closing_on(p, centers, velocities, self._radii_sum):
            u2, status2 = solve_cbf_qp(self._qp, p, along_heading(u_nom, prog.heading), centers,
                                       velocities, self._radii_sum, alpha, box, weights,
                                       escape_box)
            if status2 == QpStatus.SOLVED or status2 == status:
                u, status = u2, status2
        value.get_mutable_value().SetFromVector([u[0], u[1], float(status)])

    def _braked(self, box, x, psi, centers, velocities, omega: float):
        """``box`` cut to braking_speed_bounds, the heading's turn from the measured yaw rate
        ``omega`` over the stop from any speed the box reaches (turn_reach)."""
        lim = self._limits
        speed = max(abs(float(box[1][0])), abs(float(box[2][0])))
        turn = turn_reach(omega, lim.omega_max, lim.yaw_accel_max, speed / lim.accel_max + lim.dt)
        return brake_box(box, *braking_speed_bounds(x[:2], psi, centers, velocities,
                                                    self._radii_body, lim.accel_max, lim.dt,
                                                    turn))

    def _escape_weights(self, x, centers) -> np.ndarray:
        """escape_slack_weights from the base's own clearances (its centre, not p_l)."""
        d = np.hypot(centers[:, 0] - x[0], centers[:, 1] - x[1])
        return escape_slack_weights(d - self._radii_body, self._escape_reference)

    def _calc_v_bounds(self, context, output: BasicVector):
        x = self._state.Eval(context)
        centers, velocities = self._obstacles_seen(context)
        alpha = float(self._alpha.Eval(context)[0])
        lo, hi = wheel_box(self._velocity.Eval(context), self._speed_limits, 1.0)
        # A non-finite input gives NaN bounds: the unicycle then stops.
        output.SetFromVector(heading_speed_bounds(
            x[:2], x[2], centers, velocities, self._speed_radii_sum, alpha,
            self._speed_limits.v_max, (lo[0], hi[0]), self._speed_limits.accel_max))

    def _calc_u_safe(self, context, output: BasicVector):
        output.SetFromVector(self._solution.Eval(context).get_value()[:2])

    def _calc_qp_status(self, context, output: BasicVector):
        output.SetAtIndex(0, self._solution.Eval(context).get_value()[2])
