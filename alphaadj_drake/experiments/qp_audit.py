"""Were a rollout's fallbacks forced? An independent feasibility check of the non-SOLVED steps.

The controller reports FALLBACK_ESCAPE or FALLBACK_BRAKE when Clarabel certifies that its
program is infeasible, or when neither solver's answer passes the check. Only the first is
allowed on a feasible-looking run (issue 15: no non-SOLVED status on a feasible problem). For
every recorded step whose status is not SOLVED, :func:`audit_rollout`

1. rebuilds the controller (``CbfQpController.from_params``), fixes the recorded inputs (pose,
   measured velocity, obstacle states, u_nom, alpha_final) and checks that it gives the
   recorded u_safe and status again, so the program audited is the one that ran;
2. asks a solver the controller does not use (HiGHS, through ``scipy.optimize.linprog``) for
   the largest margin t* by which every unit barrier row can hold at once, within the wheel
   box and the speed limit (:func:`feasibility_margin`, which bounds t* from both sides).

A step counts as a false fallback when a point of the program keeps every row by more than
FEASIBLE_MARGIN_MPS (the answer check's own tolerance, VERIFY_TOL_MPS), and as infeasible when
no point keeps them within it; otherwise it is "borderline". A step the audit cannot check (a
non-finite input, an LP failure) is counted as an error, and the rollout keeps its result.
"""

from __future__ import annotations

import dataclasses as dc
import math

import numpy as np

from alphaadj_drake.systems.cbf_qp_controller import (
    VERIFY_TOL_MPS,
    CbfProgram,
    CbfQpController,
    QpStatus,
    _finite_rows,
)
from alphaadj_drake.systems.navigation_monitor import obstacle_states_at

FEASIBLE_MARGIN_MPS = VERIFY_TOL_MPS
CONE_SIDES = 720   # the speed disc as a circumscribed polygon: at most 5e-6 m/s wider at 0.5 m/s


@dc.dataclass(frozen=True)
class Margin:
    """Bounds on t*, the largest margin by which every row of a program can hold at once."""

    lower: float   # reached by a point of the program (the LP's point pulled onto the disc)
    upper: float   # the LP's optimum over the circumscribed polygon

    def verdict(self, tol: float = FEASIBLE_MARGIN_MPS) -> str:
        """'feasible' (a point keeps every row by more than tol), 'infeasible' (none keeps them
        within tol) or 'borderline'."""
        if self.lower > tol:
            return "feasible"
        return "infeasible" if self.upper < -tol else "borderline"


def feasibility_margin(A, b, v_max: float, box=None, sides: int = CONE_SIDES) -> Margin:
    """Bounds on max t such that some u keeps every row a_j . u >= b_j + t (rows scaled to unit
    normals), lies in the body box lo <= R^T u <= hi (``box`` = (R^T, lo, hi)) and in the disc
    ||u|| <= v_max. As in solve_cbf_qp, rows that hold on the whole disc with room
    (b_j <= -v_max) and zero rows 0 . u >= b_j with b_j <= 0 are left out, and a zero row
    with b_j > 0 gives t <= -b_j. Without rows: +inf. HiGHS solves the LP with the disc
    replaced by a circumscribed polygon (left out where the box lies inside the disc, which
    is then exact), a superset: its optimum is the upper bound; its point pulled onto the
    disc gives the lower one. They differ by at most v_max (1 / cos(pi / sides) - 1)."""
    from scipy.optimize import linprog

    A = np.asarray(A, float).reshape(-1, 2)
    b = np.asarray(b, float).reshape(-1)
    norms = np.hypot(A[:, 0], A[:, 1])
    zero = norms < 1e-9
    bound = min((-bj for bj in b[zero] if bj > 0.0), default=math.inf)
    A_u, b_u = A[~zero] / norms[~zero, None], b[~zero] / norms[~zero]
    keep = b_u > -v_max
    A_u, b_u = A_u[keep], b_u[keep]
    if not len(b_u):
        return Margin(bound, bound)
    # variables (u_x, u_y, t); minimise -t
    rows, rhs = [np.column_stack([-A_u, np.ones(len(b_u))])], [-b_u]
    inside = False
    if box is not None:
        Rt, lo, hi = (np.asarray(x, float) for x in box)
        rows += [np.column_stack([Rt, np.zeros(2)]), np.column_stack([-Rt, np.zeros(2)])]
        rhs += [hi, -lo]
        # R^T is a rotation: a box whose farthest corner lies in the disc needs no cone
        inside = math.hypot(*np.maximum(np.abs(lo), np.abs(hi))) <= v_max
    if not inside:
        theta = 2.0 * math.pi * np.arange(sides) / sides
        rows.append(np.column_stack([np.cos(theta), np.sin(theta), np.zeros(sides)]))
        rhs.append(np.full(sides, v_max))
    result = linprog(np.array([0.0, 0.0, -1.0]), A_ub=np.vstack(rows), b_ub=np.concatenate(rhs),
                     bounds=[(None, None), (None, None), (None, 2.0 * v_max)], method="highs")
    if result.status != 0:
        raise RuntimeError(f"feasibility_margin: HiGHS did not solve ({result.message})")
    upper = min(bound, -float(result.fun))
    u = result.x[:2]
    lower = float(np.min(A_u @ u - b_u))
    if not inside:   # pull the point onto the disc along its radius
        u = u * min(1.0, v_max / max(float(np.hypot(*u)), 1e-300))
        lower = float(np.min(A_u @ u - b_u))
        if box is not None and np.any((Rt @ u < lo - 1e-12) | (Rt @ u > hi + 1e-12)):
            lower = -math.inf   # it left the box: no point to vouch for feasibility
    return Margin(min(bound, lower, upper), upper)


def program_margin(program: CbfProgram) -> Margin:
    """feasibility_margin of the program a CbfQpController solves at one step (its rows as
    the controller reads them); ValueError where they are not finite."""
    rows = _finite_rows(program.p, program.centers, program.velocities, program.radii_sum,
                        program.alpha, 0.0)
    if rows is None:
        raise ValueError("program_margin: a barrier row is not finite")
    rows = np.array(rows).reshape(-1, 3)
    return feasibility_margin(rows[:, :2], rows[:, 2], program.v_max, program.box)


@dc.dataclass
class QpAudit:
    non_solved_steps: int = 0     # recorded steps with a status other than SOLVED
    audited_steps: int = 0        # of those, with finite inputs (BAD_INPUT steps are not)
    false_fallbacks: int = 0      # a point keeps every row by more than FEASIBLE_MARGIN_MPS
    borderline: int = 0           # feasible or not only within FEASIBLE_MARGIN_MPS
    not_reproduced: int = 0       # the rebuilt controller gave another u_safe or status
    errors: int = 0               # steps the audit could not check (non-finite, LP failure)
    max_margin_mps: float = -math.inf   # the largest upper bound on t* among audited steps
    false_fallback_steps: list = dc.field(default_factory=list)   # the first few (step, t*)

    def merge(self, other: QpAudit) -> QpAudit:
        """The audit of both rollouts together."""
        return QpAudit(
            non_solved_steps=self.non_solved_steps + other.non_solved_steps,
            audited_steps=self.audited_steps + other.audited_steps,
            false_fallbacks=self.false_fallbacks + other.false_fallbacks,
            borderline=self.borderline + other.borderline,
            not_reproduced=self.not_reproduced + other.not_reproduced,
            errors=self.errors + other.errors,
            max_margin_mps=max(self.max_margin_mps, other.max_margin_mps),
            false_fallback_steps=self.false_fallback_steps + other.false_fallback_steps)


def audit_rollout(traj: dict, radii, params, last_step: int | None = None,
                  keep_steps: int = 5) -> QpAudit:
    """The audit of every non-SOLVED step of ``traj`` (a rollout's columns) up to
    ``last_step``, for obstacles of ``radii`` under ``params`` (the rollout's AlphaAdjParams)."""
    status = np.asarray(traj["qp_status"])
    end = len(status) if last_step is None else int(last_step) + 1
    steps = np.flatnonzero(status[:end] != float(QpStatus.SOLVED))
    audit = QpAudit(non_solved_steps=len(steps))
    if not len(steps):
        return audit
    n = len(radii)
    cbf = CbfQpController.from_params(list(radii), params)
    context = cbf.CreateDefaultContext()
    ports = {name: cbf.GetInputPort(name) for name in
             ("robot_state", "obstacle_states", "u_nom", "alpha_final")}
    velocity = cbf.GetInputPort("velocity") if cbf.HasInputPort("velocity") else None
    u_safe, qp_status = cbf.GetOutputPort("u_safe"), cbf.GetOutputPort("qp_status")
    for k in steps.tolist():
        ports["robot_state"].FixValue(context, [traj[c][k] for c in ("x", "y", "psi")])
        ports["obstacle_states"].FixValue(context, obstacle_states_at(traj, k, n))
        ports["u_nom"].FixValue(context, [traj["u_nom_x"][k], traj["u_nom_y"][k]])
        ports["alpha_final"].FixValue(context, [traj["alpha_final"][k]])
        if velocity is not None:
            velocity.FixValue(context, [traj["v"][k], traj["omega"][k]])
        u, s = u_safe.Eval(context), qp_status.Eval(context)[0]
        if s != status[k] or u[0] != traj["u_safe_x"][k] or u[1] != traj["u_safe_y"][k]:
            audit.not_reproduced += 1
        if status[k] == float(QpStatus.BAD_INPUT) or s == float(QpStatus.BAD_INPUT):
            continue
        try:
            margin = program_margin(cbf.program(context))
        except (RuntimeError, ValueError):   # an LP failure must not lose the rollout
            audit.errors += 1
            continue
        audit.audited_steps += 1
        audit.max_margin_mps = max(audit.max_margin_mps, margin.upper)
        verdict = margin.verdict()
        if verdict == "feasible":
            audit.false_fallbacks += 1
            if len(audit.false_fallback_steps) < keep_steps:
                audit.false_fallback_steps.append((int(k), round(margin.lower, 9)))
        elif verdict == "borderline":
            audit.borderline += 1
    return audit
