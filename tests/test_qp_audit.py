"""The audit of non-SOLVED QP steps (experiments/qp_audit.py): the feasibility margin on
hand-made programs and against the exact 2-D solver, and the audit of recorded steps."""

import math

import numpy as np
import pytest
from qp_reference import exact_cbf_qp, exact_cbf_qp_in_box, random_state, random_wheel_state

from alphaadj_drake.experiments.monte_carlo import format_audit, summarize
from alphaadj_drake.experiments.qp_audit import (
    FEASIBLE_MARGIN_MPS,
    QpAudit,
    audit_rollout,
    max_feasible_margin,
)
from alphaadj_drake.params import AlphaAdjParams
from alphaadj_drake.systems.cbf_qp_controller import (
    CbfQpController,
    QpStatus,
    WheelLimits,
    cbf_constraints,
)

BOX = (np.eye(2), np.array([-0.1, -0.1]), np.array([0.1, 0.1]))


def test_margin_of_hand_made_programs():
    # u_x >= 0.2 within the disc of 0.5: u = (0.5, 0) keeps it by 0.3
    assert max_feasible_margin([[1.0, 0.0]], [0.2], 0.5) == pytest.approx(0.3, abs=1e-9)
    # rows are scaled to unit normals first: the same row written 4x longer
    assert max_feasible_margin([[4.0, 0.0]], [0.8], 0.5) == pytest.approx(0.3, abs=1e-9)
    # u_x >= 0.1 and -u_x >= 0.1 conflict by 0.1 each way
    assert max_feasible_margin([[1.0, 0.0], [-1.0, 0.0]], [0.1, 0.1], 0.5) == \
        pytest.approx(-0.1, abs=1e-9)
    # the box caps u_x at 0.1: u_x >= 0.2 misses by 0.1, though the disc would allow it
    assert max_feasible_margin([[1.0, 0.0]], [0.2], 0.5, BOX) == pytest.approx(-0.1, abs=1e-9)
    # a rotated box: R^T = rotation by 90 degrees, so the box bounds u_y by [-0.1, 0.1] too
    Rt = np.array([[0.0, 1.0], [-1.0, 0.0]])
    assert max_feasible_margin([[0.0, 1.0]], [0.05], 0.5, (Rt, BOX[1], BOX[2])) == \
        pytest.approx(0.05, abs=1e-9)
    # a zero row (at an obstacle's centre) with b > 0: nothing helps
    assert max_feasible_margin([[0.0, 0.0], [1.0, 0.0]], [0.01, -0.2], 0.5) == \
        pytest.approx(-0.01)
    # without rows, or with rows that hold on the whole disc, nothing binds
    assert max_feasible_margin(np.zeros((0, 2)), [], 0.5) == math.inf
    assert max_feasible_margin([[1.0, 0.0]], [-0.6], 0.5) == math.inf


def test_margin_sign_matches_the_exact_solver_on_random_programs():
    rng = np.random.default_rng(7)
    limits = WheelLimits(0.5, 0.9, 0.6, 2.0)
    checked = {"feasible": 0, "infeasible": 0}
    for k in range(400):
        p, u_nom, centers, velocities, radii_sum, alpha = random_state(rng, 1 + k % 6)
        # pull the obstacles in, so that a third of the programs conflict
        centers = p + 0.35 * (centers - p)
        A, b = cbf_constraints(p, centers, velocities, radii_sum, alpha)
        box = random_wheel_state(rng, limits, 0.1)[2] if k % 2 else None
        margin = max_feasible_margin(A, b, 0.5, box)
        if abs(margin) < 1e-5:
            continue   # within the polygon's and the exact solver's tolerances
        exact = (exact_cbf_qp_in_box(u_nom, A, b, 0.5, box) if box is not None
                 else exact_cbf_qp(u_nom, A, b, 0.5))
        assert (exact is not None) == (margin > 0.0), (k, margin)
        checked["feasible" if margin > 0.0 else "infeasible"] += 1
    assert min(checked.values()) >= 50, checked


def _recorded_step(x, velocity, obstacle, u_nom, alpha, status=None, u_safe=None):
    """One step's record, as the rollout logs it, with the controller's own answer unless
    ``status``/``u_safe`` replace it."""
    params = AlphaAdjParams()
    cbf = CbfQpController.from_params([0.3], params)
    ctx = cbf.CreateDefaultContext()
    cbf.GetInputPort("robot_state").FixValue(ctx, x)
    cbf.GetInputPort("obstacle_states").FixValue(ctx, obstacle)
    cbf.GetInputPort("u_nom").FixValue(ctx, u_nom)
    cbf.GetInputPort("alpha_final").FixValue(ctx, [alpha])
    cbf.GetInputPort("velocity").FixValue(ctx, velocity)
    u = cbf.GetOutputPort("u_safe").Eval(ctx) if u_safe is None else u_safe
    s = cbf.GetOutputPort("qp_status").Eval(ctx)[0] if status is None else status
    traj = {"x": [x[0]], "y": [x[1]], "psi": [x[2]], "v": [velocity[0]], "omega": [velocity[1]],
            "u_nom_x": [u_nom[0]], "u_nom_y": [u_nom[1]], "alpha_final": [alpha],
            "u_safe_x": [u[0]], "u_safe_y": [u[1]], "qp_status": np.array([s])}
    traj.update({f"ob0_{k}": [v] for k, v in zip(("x", "y", "vx", "vy"), obstacle, strict=True)})
    return traj, params


def test_a_forced_escape_is_reproduced_and_found_infeasible():
    # driving forward at full speed onto a mover 0.62 m ahead that comes at 0.4 m/s: one
    # step's braking cannot keep the barrier
    traj, params = _recorded_step([0.0, 0.0, 0.0], [0.5, 0.0], [1.22, 0.0, -0.4, 0.0],
                                  [0.5, 0.0], 1.0)
    assert traj["qp_status"][0] == QpStatus.FALLBACK_ESCAPE
    audit = audit_rollout(traj, [0.3], params)
    assert (audit.non_solved_steps, audit.audited_steps, audit.not_reproduced) == (1, 1, 0)
    assert audit.false_fallbacks == audit.borderline == 0
    assert audit.max_margin_mps < -FEASIBLE_MARGIN_MPS


def test_a_fallback_on_a_feasible_program_is_caught():
    # a static obstacle 1.2 m ahead lets the base keep 0.29-0.294 m/s: the program is
    # feasible (by 4 mm/s), so a recorded escape is a false one
    state = ([0.0, 0.0, 0.0], [0.3, 0.0], [1.2, 0.0, 0.0, 0.0], [0.5, 0.0], 1.0)
    solved, params = _recorded_step(*state)
    assert solved["qp_status"][0] == QpStatus.SOLVED
    assert audit_rollout(solved, [0.3], params) == QpAudit()   # SOLVED steps are not audited
    escape = float(QpStatus.FALLBACK_ESCAPE)
    for u_safe, reproduced in (([0.0, 0.0], False),
                               ([solved["u_safe_x"][0], solved["u_safe_y"][0]], False)):
        traj, _ = _recorded_step(*state, status=escape, u_safe=u_safe)
        audit = audit_rollout(traj, [0.3], params)
        assert (audit.false_fallbacks, audit.not_reproduced) == (1, int(not reproduced))
        assert audit.max_margin_mps == pytest.approx(0.004, abs=5e-4)
        assert audit.false_fallback_steps == [(0, round(audit.max_margin_mps, 9))]


def test_the_summary_adds_up_the_audits_and_names_the_seeds():
    from test_monte_carlo import _result
    a = _result(1, "goal", status={2: 3})
    a.qp_audit = QpAudit(non_solved_steps=3, audited_steps=3, false_fallbacks=1,
                         max_margin_mps=0.02, false_fallback_steps=[(5, 0.02)])
    b = _result(2, "goal", status={2: 2})
    b.qp_audit = QpAudit(non_solved_steps=2, audited_steps=2, borderline=1, not_reproduced=1,
                         max_margin_mps=-1e-7)
    s = summarize([a, b, _result(3, "goal")])
    assert s["qp_audit"]["non_solved_steps"] == 5 and s["qp_audit"]["false_fallbacks"] == 1
    assert s["qp_audit"]["max_margin_mps"] == 0.02
    assert s["qp_false_fallback_seeds"] == [1] and s["qp_not_reproduced_seeds"] == [2]
    text = format_audit(s)
    assert "1 on feasible problems" in text and "seeds [1]" in text and "1 borderline" in text
    assert "1 not reproduced" in text and "(seeds [2])" in text
    assert format_audit(summarize([_result(3, "goal")])) == "QP audit: no non-SOLVED step to audit"
