"""The audit of non-SOLVED QP steps (experiments/qp_audit.py): the feasibility margin on
hand-made programs and against the exact 2-D solver, and the audit of recorded steps."""

import math

import numpy as np
import pytest
from qp_reference import exact_cbf_qp, exact_cbf_qp_in_box, random_state, random_wheel_state

from alphaadj_drake.experiments.monte_carlo import format_audit, summarize
from alphaadj_drake.experiments.qp_audit import (
    CONE_SIDES,
    FEASIBLE_MARGIN_MPS,
    QpAudit,
    audit_rollout,
    feasibility_margin,
)
from alphaadj_drake.params import AlphaAdjParams
from alphaadj_drake.systems.cbf_qp_controller import (
    CbfQpController,
    QpStatus,
    WheelLimits,
    cbf_constraints,
)

BOX = (np.eye(2), np.array([-0.1, -0.1]), np.array([0.1, 0.1]))


def _margin(*args):
    """t*'s upper bound, after checking the lower one is below it and within the polygon's
    error (0.5 m/s x (1 / cos(pi / 720) - 1) = 4.8e-6 m/s)."""
    m = feasibility_margin(*args)
    assert m.upper - 4.8e-6 <= m.lower <= m.upper, m
    return m.upper


def test_margin_of_hand_made_programs():
    # u_x >= 0.2 within the disc of 0.5: u = (0.5, 0) keeps it by 0.3
    assert _margin([[1.0, 0.0]], [0.2], 0.5) == pytest.approx(0.3, abs=1e-9)
    # rows are scaled to unit normals first: the same row written 4x longer
    assert _margin([[4.0, 0.0]], [0.8], 0.5) == pytest.approx(0.3, abs=1e-9)
    # u_x >= 0.1 and -u_x >= 0.1 conflict by 0.1 each way
    assert _margin([[1.0, 0.0], [-1.0, 0.0]], [0.1, 0.1], 0.5) == pytest.approx(-0.1, abs=1e-9)
    # the box caps u_x at 0.1: u_x >= 0.2 misses by 0.1, though the disc would allow it
    assert _margin([[1.0, 0.0]], [0.2], 0.5, BOX) == pytest.approx(-0.1, abs=1e-9)
    # a rotated box: R^T = rotation by 90 degrees, so the box bounds u_y by [-0.1, 0.1] too
    Rt = np.array([[0.0, 1.0], [-1.0, 0.0]])
    assert _margin([[0.0, 1.0]], [0.05], 0.5, (Rt, BOX[1], BOX[2])) == \
        pytest.approx(0.05, abs=1e-9)
    # a zero row (at an obstacle's centre) with b > 0: nothing helps; with b <= 0 it holds
    assert _margin([[0.0, 0.0], [1.0, 0.0]], [0.01, -0.2], 0.5) == pytest.approx(-0.01)
    assert _margin([[0.0, 0.0], [1.0, 0.0]], [0.0, -0.2], 0.5) == pytest.approx(0.7)
    # without rows, or with rows that hold on the whole disc, nothing binds
    assert _margin(np.zeros((0, 2)), [], 0.5) == math.inf
    assert _margin([[1.0, 0.0]], [-0.6], 0.5) == math.inf


def test_a_program_feasible_only_on_the_disc_edge_is_borderline_not_a_false_fallback():
    # u . n >= 0.5 with n half-way between two of the polygon's sides: only u = 0.5 n keeps it
    # (t* = 0), but the circumscribed polygon's vertex there is ~4.8e-6 m/s further out
    phi = math.pi / CONE_SIDES
    m = feasibility_margin([[math.cos(phi), math.sin(phi)]], [0.5], 0.5)
    assert m.upper > FEASIBLE_MARGIN_MPS > abs(m.lower)
    assert m.verdict() == "borderline"
    # 3e-6 m/s more: infeasible on the disc, not on the polygon, so not proven infeasible
    m = feasibility_margin([[math.cos(phi), math.sin(phi)]], [0.5 + 3e-6], 0.5)
    assert m.lower < -FEASIBLE_MARGIN_MPS < m.upper and m.verdict() == "borderline"
    assert feasibility_margin([[1.0, 0.0]], [0.49], 0.5).verdict() == "feasible"
    assert feasibility_margin([[1.0, 0.0]], [0.51], 0.5).verdict() == "infeasible"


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
        verdict = feasibility_margin(A, b, 0.5, box).verdict(tol=1e-5)
        if verdict == "borderline":
            continue   # within the exact solver's own tolerance
        exact = (exact_cbf_qp_in_box(u_nom, A, b, 0.5, box) if box is not None
                 else exact_cbf_qp(u_nom, A, b, 0.5))
        assert (exact is not None) == (verdict == "feasible"), (k, verdict)
        checked[verdict] += 1
    assert min(checked.values()) >= 50, checked


def _recorded_step(x, velocity, obstacles, u_nom, alpha, status=None, u_safe=None,
                   params=None):
    """One step's record, as the rollout logs it (obstacles: rows [cx, cy, vx, vy] of 0.3 m
    discs), with the controller's own answer unless ``status``/``u_safe`` replace it."""
    params = params or AlphaAdjParams()
    obstacles = np.asarray(obstacles, float).reshape(-1, 4)
    cbf = CbfQpController.from_params([0.3] * len(obstacles), params)
    ctx = cbf.CreateDefaultContext()
    cbf.GetInputPort("robot_state").FixValue(ctx, x)
    cbf.GetInputPort("obstacle_states").FixValue(ctx, obstacles.ravel())
    cbf.GetInputPort("u_nom").FixValue(ctx, u_nom)
    cbf.GetInputPort("alpha_final").FixValue(ctx, [alpha])
    if cbf.HasInputPort("velocity"):
        cbf.GetInputPort("velocity").FixValue(ctx, velocity)
    u = cbf.GetOutputPort("u_safe").Eval(ctx) if u_safe is None else u_safe
    s = cbf.GetOutputPort("qp_status").Eval(ctx)[0] if status is None else status
    traj = {"x": [x[0]], "y": [x[1]], "psi": [x[2]], "v": [velocity[0]], "omega": [velocity[1]],
            "u_nom_x": [u_nom[0]], "u_nom_y": [u_nom[1]], "alpha_final": [alpha],
            "u_safe_x": [u[0]], "u_safe_y": [u[1]], "qp_status": np.array([s])}
    for j, row in enumerate(obstacles):
        traj.update({f"ob{j}_{k}": [v] for k, v in zip(("x", "y", "vx", "vy"), row, strict=True)})
    return traj, params


@pytest.mark.parametrize("mode, use_velocity", [("executable", True), ("heading", True),
                                                ("lookahead", True), ("heading_safe", True),
                                                ("executable", False)])
def test_a_forced_escape_is_reproduced_and_found_infeasible_in_every_mode(mode, use_velocity):
    # standing between two obstacles 0.7 m away on either side, inside both padded discs:
    # each barrier asks to move away from its obstacle, which the other forbids
    params = AlphaAdjParams()
    params.unicycle.mode = mode
    params.cbf.use_obstacle_velocity = use_velocity
    traj, _ = _recorded_step([0.0, 0.0, 0.0], [0.0, 0.0],
                             [[0.7, 0.0, -0.1, 0.0], [-0.7, 0.0, 0.1, 0.0]], [0.5, 0.0], 1.0,
                             params=params)
    assert traj["qp_status"][0] == QpStatus.FALLBACK_ESCAPE
    audit = audit_rollout(traj, [0.3, 0.3], params)
    assert (audit.non_solved_steps, audit.audited_steps, audit.not_reproduced) == (1, 1, 0)
    assert audit.false_fallbacks == audit.borderline == audit.errors == 0
    assert audit.max_margin_mps < -FEASIBLE_MARGIN_MPS


def test_a_fallback_on_a_feasible_program_is_caught():
    # a static obstacle 1.2 m ahead lets the base keep 0.29-0.294 m/s: the program is
    # feasible (by 4 mm/s), so a recorded escape is a false one
    state = ([0.0, 0.0, 0.0], [0.3, 0.0], [[1.2, 0.0, 0.0, 0.0]], [0.5, 0.0], 1.0)
    solved, params = _recorded_step(*state)
    assert solved["qp_status"][0] == QpStatus.SOLVED
    assert audit_rollout(solved, [0.3], params) == QpAudit()   # SOLVED steps are not audited
    escape = float(QpStatus.FALLBACK_ESCAPE)
    # a brake recorded as an escape, and the controller's own u with an escape status: the
    # rebuilt controller answers SOLVED, so neither record is reproduced
    for u_safe in ([0.0, 0.0], [solved["u_safe_x"][0], solved["u_safe_y"][0]]):
        traj, _ = _recorded_step(*state, status=escape, u_safe=u_safe)
        audit = audit_rollout(traj, [0.3], params)
        assert (audit.false_fallbacks, audit.not_reproduced) == (1, 1)
        assert audit.max_margin_mps == pytest.approx(0.004, abs=5e-4)
        assert audit.false_fallback_steps == [(0, pytest.approx(audit.max_margin_mps, abs=1e-9))]


def test_a_bad_input_step_is_left_out_of_the_audit():
    traj, params = _recorded_step([0.0, 0.0, math.nan], [0.3, 0.0], [[1.2, 0.0, 0.0, 0.0]],
                                  [0.5, 0.0], 1.0)
    assert traj["qp_status"][0] == QpStatus.BAD_INPUT
    audit = audit_rollout(traj, [0.3], params)
    assert (audit.non_solved_steps, audit.audited_steps, audit.errors) == (1, 0, 0)
    assert audit.not_reproduced == 0


def test_a_step_the_audit_cannot_check_is_counted_not_raised(monkeypatch):
    import alphaadj_drake.experiments.qp_audit as qa
    traj, params = _recorded_step([0.0, 0.0, 0.0], [0.3, 0.0], [[1.2, 0.0, 0.0, 0.0]],
                                  [0.5, 0.0], 1.0, status=float(QpStatus.FALLBACK_ESCAPE))

    def failing(*_):
        raise RuntimeError("feasibility_margin: HiGHS did not solve")
    monkeypatch.setattr(qa, "feasibility_margin", failing)
    audit = audit_rollout(traj, [0.3], params)
    assert (audit.non_solved_steps, audit.audited_steps, audit.errors) == (1, 0, 1)


def test_the_summary_adds_up_the_audits_and_names_the_seeds():
    from test_monte_carlo import _result
    a = _result(1, "goal", status={2: 3})
    a.qp_audit = QpAudit(non_solved_steps=3, audited_steps=3, false_fallbacks=1,
                         max_margin_mps=0.02, false_fallback_steps=[(5, 0.02)])
    b = _result(2, "goal", status={2: 2})
    b.qp_audit = QpAudit(non_solved_steps=2, audited_steps=1, borderline=1, not_reproduced=1,
                         errors=1, max_margin_mps=-1e-7)
    s = summarize([a, b, _result(3, "goal")])
    assert s["qp_audit"]["non_solved_steps"] == 5 and s["qp_audit"]["false_fallbacks"] == 1
    assert s["qp_audit"]["max_margin_mps"] == 0.02 and s["qp_audit"]["errors"] == 1
    assert s["qp_false_fallback_seeds"] == [1] and s["qp_not_reproduced_seeds"] == [2]
    text = format_audit(s)
    assert "1 on feasible problems" in text and "seeds [1]" in text and "1 borderline" in text
    assert "1 not checkable" in text and "largest margin 0.02 m/s" in text
    assert "1 not reproduced" in text and "(seeds [2])" in text
    assert format_audit(summarize([_result(3, "goal")])) == "QP audit: no non-SOLVED step to audit"
    bad = _result(4, "goal", status={3: 2})
    bad.qp_audit = QpAudit(non_solved_steps=2)
    assert "largest margin none" in format_audit(summarize([bad]))
