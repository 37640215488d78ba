"""Holes that mutation testing found in the CBF-QP's tests (tools/mutation.py).

Each test pins a behaviour of systems/cbf_qp_controller.py that a surviving mutant changed:
the acceptance check on its own (cone, box, NaN), the statuses that ``CbfQp.solve`` and
``solve_relaxed`` return, ``last_solver`` on every path, the relaxed program's weights, the
fast path at its exact bounds, the braking point inside a wheel box, the finiteness check of
each box part, and the controller's defaults and its wheel-limit cap.
"""

import math
import re

import numpy as np
import pytest
from pydrake.solvers import ClarabelSolver
from system_ports import context_with, out

from alphaadj_drake.params import AlphaAdjParams
from alphaadj_drake.systems.cbf_qp_controller import (
    RELAXED_SLACK_WEIGHT,
    VERIFY_TOL_MPS,
    CbfQp,
    CbfQpController,
    QpSolver,
    QpStatus,
    WheelLimits,
    barrier_rows,
    cbf_constraints,
    solve_cbf_qp,
    wheel_box,
)
from alphaadj_drake.systems.obstacle_source import pack_obstacle_states

V_MAX = 0.5
FAR = np.array([[20.0, 20.0]])          # an obstacle whose row never binds
STILL = np.zeros((1, 2))
R = np.array([0.8])


def rot_t(psi):
    """R(psi)^T, the world-to-body rotation of a box."""
    c, s = math.cos(psi), math.sin(psi)
    return np.array([[c, s], [-s, c]])


# ---- pure functions ---------------------------------------------------------------------------
@pytest.mark.parametrize("field", ["v_max", "omega_max", "accel_max", "yaw_accel_max", "dt"])
def test_a_zero_wheel_limit_is_refused(field):
    values = dict(v_max=0.5, omega_max=0.9, accel_max=0.6, yaw_accel_max=2.0, dt=1 / 60)
    values[field] = 0.0
    with pytest.raises(ValueError, match=f"WheelLimits.{field} must be a finite number > 0"):
        WheelLimits(**values).validate()
    WheelLimits(**{**values, field: 1e-9}).validate()   # just above zero is a limit


def test_a_non_finite_measured_velocity_gives_a_nan_box_of_two_rows():
    limits = WheelLimits(0.5, 0.9, 0.6, 2.0)
    lo, hi = wheel_box([math.inf, 0.0], limits, 0.1)
    assert lo.shape == (2,) and hi.shape == (2,)
    assert np.all(np.isnan(lo)) and np.all(np.isnan(hi))


def test_barrier_rows_refuse_obstacle_arrays_of_different_lengths():
    centers = np.array([[1.0, 0.0], [2.0, 0.0]])
    with pytest.raises(ValueError):
        barrier_rows([0.0, 0.0], centers, np.zeros((1, 2)), 0.5, 1.0)   # a velocity missing
    with pytest.raises(ValueError):
        barrier_rows([0.0, 0.0], centers[:1], np.zeros((1, 2)), [0.5, 0.6], 1.0)  # a radius more
    assert len(barrier_rows([0.0, 0.0], centers, np.zeros((2, 2)), 0.5, 1.0)) == 2


# ---- the acceptance check: CbfQp.within_limits --------------------------------------------------
def test_within_limits_rejects_non_finite_and_beyond_the_cone_on_either_axis():
    qp = CbfQp(0, V_MAX)
    for bad in ([math.nan, 0.0], [0.0, math.nan], [math.inf, 0.0]):
        assert qp.within_limits(np.array(bad), None) is None
    assert qp.within_limits(np.array([0.6, 0.0]), None) is None
    assert qp.within_limits(np.array([0.0, -0.6]), None) is None
    np.testing.assert_array_equal(qp.within_limits(np.array([0.3, -0.4]), None), [0.3, -0.4])


def test_within_limits_moves_a_hair_over_the_cone_onto_it():
    qp = CbfQp(0, V_MAX)
    for u in ([V_MAX + 0.5 * VERIFY_TOL_MPS, 0.0], [0.0, -(V_MAX + 0.5 * VERIFY_TOL_MPS)]):
        w = qp.within_limits(np.array(u), None)
        assert w is not None
        assert math.hypot(*w) <= V_MAX
        np.testing.assert_allclose(w, np.array(u) * V_MAX / abs(sum(u)), atol=1e-15)


def test_within_limits_rejects_either_side_of_the_box_and_clips_a_hair_over_it():
    qp = CbfQp(0, 2.0, wheel_box=True)
    Rt, lo, hi = rot_t(0.7), np.array([-0.2, -0.1]), np.array([0.3, 0.4])
    world = Rt.T  # body -> world
    for body in ([-0.25, 0.0], [0.0, -0.15], [0.35, 0.0], [0.0, 0.45]):  # one side out each
        assert qp.within_limits(world @ body, (Rt, lo, hi)) is None
    for body in ([0.3 + 0.5 * VERIFY_TOL_MPS, 0.0], [0.1, -0.1 - 0.5 * VERIFY_TOL_MPS]):
        w = qp.within_limits(world @ np.array(body), (Rt, lo, hi))
        np.testing.assert_allclose(Rt @ w, np.clip(body, lo, hi), atol=1e-15)
        assert np.all(Rt @ w >= lo - 1e-15) and np.all(Rt @ w <= hi + 1e-15)


# ---- statuses and last_solver --------------------------------------------------------------------
TWO_SIDES_A = np.array([[1.0, 0.0], [-1.0, 0.0]])   # u_x >= 0.3 and u_x <= -0.3: infeasible
TWO_SIDES_B = np.array([0.3, 0.3])


def test_last_solver_is_none_when_no_solver_answered():
    qp = CbfQp(2, V_MAX)
    assert qp.last_solver is QpSolver.NONE                       # a fresh program
    u, status = qp.solve([0.5, 0.0], TWO_SIDES_A, np.array([0.1, -0.4]))   # feasible, binding
    assert status == QpStatus.SOLVED and qp.last_solver is QpSolver.CLARABEL
    np.testing.assert_allclose(u, [0.4, 0.0], atol=1e-6)
    u, status = qp.solve([0.5, 0.0], TWO_SIDES_A, TWO_SIDES_B)   # infeasible
    assert u is None and status == QpStatus.FALLBACK_BRAKE
    assert qp.last_solver is QpSolver.NONE
    qp.solve([0.5, 0.0], TWO_SIDES_A, np.array([0.1, -0.4]))
    u, status = solve_cbf_qp(qp, np.zeros(2), [0.1, 0.0], np.array([[9.0, 0.0], [-9.0, 0.0]]),
                             np.zeros((2, 2)), [0.8, 0.8], 1.0)   # u_nom feasible: no solve
    assert status == QpStatus.SOLVED and qp.last_solver is QpSolver.NONE


@pytest.mark.parametrize("rows", ["x", "y"])
def test_relaxed_program_weighs_deviation_by_one_and_violation_by_the_slack_weight(rows):
    # Rows u_k >= 0.3 and u_k <= -0.3 on one axis k: the optimum is u_k = u_nom_k / (1 + 2 W)
    # on it and the nominal on the free axis.
    qp = CbfQp(2, V_MAX)
    A = TWO_SIDES_A if rows == "x" else TWO_SIDES_A[:, ::-1].copy()
    u_nom = np.array([0.1, 0.3]) if rows == "x" else np.array([0.3, 0.1])
    expected = u_nom.copy()
    k = 0 if rows == "x" else 1
    expected[k] = u_nom[k] / (1.0 + 2.0 * RELAXED_SLACK_WEIGHT)
    u, status = qp.solve_relaxed(u_nom, A, TWO_SIDES_B)
    assert status == QpStatus.FALLBACK_ESCAPE
    np.testing.assert_allclose(u, expected, atol=1e-6)


def test_a_wheel_box_program_without_a_box_says_what_it_needs():
    qp = CbfQp(1, V_MAX, wheel_box=True)
    message = "^" + re.escape("CbfQp built with wheel_box=True needs box=(R^T, lo, hi)") + "$"
    with pytest.raises(ValueError, match=message):
        qp.solve([0.5, 0.0], np.array([[1.0, 0.0]]), np.array([0.1]))
    with pytest.raises(ValueError, match=message):
        qp.solve_relaxed([0.5, 0.0], np.array([[1.0, 0.0]]), np.array([0.1]))


# ---- solve_cbf_qp: the fast path at its bounds ----------------------------------------------------
def test_a_negative_alpha_is_read_as_zero():
    # A static obstacle ahead: alpha = 0 forbids any approach (u_x <= 0), a negative alpha
    # would demand backing away, a positive one allow some approach.
    qp = CbfQp(1, V_MAX)
    c = np.array([[1.5, 0.0]])
    u0, s0 = solve_cbf_qp(qp, np.zeros(2), [0.4, 0.2], c, STILL, R, 0.0)
    assert s0 == QpStatus.SOLVED
    np.testing.assert_allclose(u0, [0.0, 0.2], atol=1e-6)
    for alpha in (-1.0, -1e-3):
        u, status = solve_cbf_qp(qp, np.zeros(2), [0.4, 0.2], c, STILL, R, alpha)
        assert status == QpStatus.SOLVED
        np.testing.assert_allclose(u, u0, atol=1e-9)


def test_a_nominal_on_a_row_is_feasible_and_skips_the_solver():
    # alpha = 0 and a nominal tangent to a static obstacle: a . u_nom = b = 0 exactly.
    c = np.array([[1.0, 0.0]])
    qp = CbfQp(1, V_MAX)
    u, status = solve_cbf_qp(qp, np.zeros(2), [0.0, 0.3], c, STILL, [0.5], 0.0)
    assert status == QpStatus.SOLVED and qp.last_solver is QpSolver.NONE
    np.testing.assert_array_equal(u, [0.0, 0.3])
    qp = CbfQp(1, 1.0, wheel_box=True)
    box = (np.eye(2), np.array([-0.5, -0.5]), np.array([0.5, 0.5]))
    u, status = solve_cbf_qp(qp, np.zeros(2), [0.0, 0.3], c, STILL, [0.5], 0.0, box)
    assert status == QpStatus.SOLVED and qp.last_solver is QpSolver.NONE
    np.testing.assert_array_equal(u, [0.0, 0.3])


def test_a_feasible_nominal_over_the_speed_limit_is_projected_with_the_rows():
    # An obstacle closing from behind demands u_x >= 0.4. u_nom = (0.45, 0.6) meets it, but it
    # is over v_max, and scaled onto the disc (0.27, 0.36) it would not: the optimum is the
    # point of the disc on the row, (0.4, 0.3).
    qp = CbfQp(1, V_MAX)
    c, v = np.array([[-1.0, 0.0]]), np.array([[0.58, 0.0]])
    A, b = cbf_constraints(np.zeros(2), c, v, R, 1.0)
    assert b[0] / np.linalg.norm(A[0]) == pytest.approx(0.4)
    u, status = solve_cbf_qp(qp, np.zeros(2), [0.45, 0.6], c, v, R, 1.0)
    assert status == QpStatus.SOLVED
    np.testing.assert_allclose(u, [0.4, 0.3], atol=1e-5)


def test_with_a_box_the_clipped_nominal_still_has_to_be_in_the_cone():
    # The box's corner (0.4, 0.4) lies outside a cone of 0.5: the answer is on the cone.
    qp = CbfQp(1, V_MAX, wheel_box=True)
    box = (np.eye(2), np.array([-0.4, -0.4]), np.array([0.4, 0.4]))
    u, status = solve_cbf_qp(qp, np.zeros(2), [0.6, 0.6], FAR, STILL, R, 1.0, box)
    assert status == QpStatus.SOLVED
    np.testing.assert_allclose(u, [V_MAX / math.sqrt(2)] * 2, atol=1e-5)
    # Exactly on the cone (hypot(0.3, 0.4) == 0.5): the optimum, no solve.
    u, status = solve_cbf_qp(qp, np.zeros(2), [0.3, 0.4], FAR, STILL, R, 1.0, box)
    assert status == QpStatus.SOLVED and qp.last_solver is QpSolver.NONE
    np.testing.assert_array_equal(u, [0.3, 0.4])


@pytest.mark.parametrize("bad", ["u_nom", "Rt", "lo", "hi"])
def test_a_non_finite_box_part_or_nominal_with_a_box_is_bad_input(bad):
    qp = CbfQp(1, 1.0, wheel_box=True)
    parts = dict(u_nom=np.array([0.2, 0.0]), Rt=rot_t(0.3), lo=np.array([-0.3, -0.3]),
                 hi=np.array([0.3, 0.3]))
    parts[bad] = parts[bad].copy()
    parts[bad].flat[-1] = math.nan
    u, status = solve_cbf_qp(qp, np.zeros(2), parts["u_nom"], FAR, STILL, R, 1.0,
                             (parts["Rt"], parts["lo"], parts["hi"]))
    assert status == QpStatus.BAD_INPUT
    np.testing.assert_array_equal(u, [0.0, 0.0])


def test_at_zero_distance_with_alpha_zero_the_row_asks_nothing():
    # p on the centre: a = 0 and b = alpha r^2 = 0, a row 0 >= 0 that holds for any u.
    qp = CbfQp(1, V_MAX)
    c = np.array([[1.0, 1.0]])
    u, status = solve_cbf_qp(qp, [1.0, 1.0], [0.8, 0.0], c, STILL, R, 0.0)
    assert status == QpStatus.SOLVED
    np.testing.assert_allclose(u, [V_MAX, 0.0], atol=1e-6)


# ---- braking inside a wheel box -------------------------------------------------------------------
BOX_LO, BOX_HI = np.array([0.29, -0.2]), np.array([0.31, -0.1])   # moving forward, turning right
PSI = 0.7


def test_zero_distance_with_a_box_brakes_to_the_box_point_nearest_a_stop():
    qp = CbfQp(1, 1.0, wheel_box=True)
    box = (rot_t(PSI), BOX_LO, BOX_HI)
    u, status = solve_cbf_qp(qp, [1.0, 1.0], [0.5, 0.0], np.array([[1.0, 1.0]]), STILL, R, 1.0,
                             box)
    assert status == QpStatus.FALLBACK_BRAKE
    np.testing.assert_allclose(rot_t(PSI) @ u, [0.29, -0.1], atol=1e-15)


@pytest.mark.parametrize("n", [0, 1])
def test_when_both_programs_are_infeasible_it_brakes_within_the_box(n):
    # A box outside the cone: neither program has a point, the relaxed solve fails too.
    qp = CbfQp(n, V_MAX, wheel_box=True)
    lo, hi = np.array([0.6, -0.3]), np.array([0.7, -0.2])
    box = (rot_t(PSI), lo, hi)
    u, status = solve_cbf_qp(qp, np.zeros(2), [0.3, 0.1], FAR[:n], STILL[:n], R[:n], 1.0, box)
    assert status == QpStatus.FALLBACK_BRAKE and qp.last_solver is QpSolver.NONE
    np.testing.assert_allclose(rot_t(PSI) @ u, [0.6, -0.2], atol=1e-15)
    assert qp.solve_relaxed([0.3, 0.1], np.zeros((n, 2)), np.zeros(n), box) == (
        None, QpStatus.FALLBACK_BRAKE)


def test_a_relaxed_answer_off_the_box_is_rejected_and_solved_again():
    # With loose tolerances Clarabel's relaxed answers leave the wheel box on some infeasible
    # states: those go to SCS, and what comes back is in the box.
    from qp_reference import random_state, random_wheel_state

    params = AlphaAdjParams()
    limits = WheelLimits(params.robot.v_max, params.robot.omega_max, params.robot.accel_max,
                         params.robot.yaw_accel_max)
    lookahead = params.unicycle.lookahead
    cone = math.hypot(limits.v_max, lookahead * limits.omega_max)
    loose = {"tol_feas": 1e-1, "tol_gap_abs": 1e-1, "tol_gap_rel": 1e-1}
    qp = CbfQp(4, cone, wheel_box=True, clarabel_options=loose)
    rng = np.random.default_rng(77)
    rejected = escapes = 0
    for _ in range(400):
        p, u_nom, c, v, r, alpha = random_state(rng, 4)
        box = random_wheel_state(rng, limits, lookahead)[2]
        u, status = solve_cbf_qp(qp, p, u_nom, c, v, r, alpha, box)
        if status != QpStatus.FALLBACK_ESCAPE:
            continue
        escapes += 1
        Rt, lo, hi = box
        assert np.all(Rt @ u >= lo - 1e-12) and np.all(Rt @ u <= hi + 1e-12), "the box is hard"
        x = ClarabelSolver().Solve(qp.relaxed).get_x_val()[:2]   # as the solve left it
        off_box = max(np.max(lo - Rt @ x), np.max(Rt @ x - hi)) > VERIFY_TOL_MPS
        off_cone = math.hypot(*x) > cone + VERIFY_TOL_MPS
        assert qp.last_solver == (QpSolver.SCS if off_box or off_cone else QpSolver.CLARABEL)
        rejected += off_box and not off_cone
    assert escapes >= 20 and rejected >= 1, "no relaxed answer left the box: check not exercised"


# ---- the LeafSystem ---------------------------------------------------------------------------------
def controller_u(sys, pose=(0.0, 0.0, 0.0), centers=((1.5, 0.05),), velocities=((-0.4, 0.0),),
                 u_nom=(0.5, 0.0), alpha=1.0, velocity=None):
    inputs = dict(robot_state=list(pose), obstacle_states=pack_obstacle_states(
        np.array(centers), np.array(velocities)), u_nom=list(u_nom), alpha_final=alpha)
    if velocity is not None:
        inputs["velocity"] = list(velocity)
    ctx = context_with(sys, **inputs)
    return out(sys, ctx, "u_safe"), out(sys, ctx, "qp_status")[0]


def test_the_controller_uses_the_obstacle_velocity_by_default():
    default = controller_u(CbfQpController([0.4], 0.3, 0.1, V_MAX))[0]
    moving = controller_u(CbfQpController([0.4], 0.3, 0.1, V_MAX, use_obstacle_velocity=True))[0]
    static = controller_u(CbfQpController([0.4], 0.3, 0.1, V_MAX, use_obstacle_velocity=False))[0]
    np.testing.assert_array_equal(default, moving)
    still = controller_u(CbfQpController([0.4], 0.3, 0.1, V_MAX), velocities=((0.0, 0.0),))[0]
    np.testing.assert_allclose(static, still, atol=1e-9)
    assert moving[0] < static[0] - 0.1, "an approaching obstacle leaves less room"
    for mode in ("heading", "executable"):
        params = AlphaAdjParams()
        params.unicycle.mode = mode
        # The executable box: one step reaches the whole speed range, so only the rows bind.
        params.robot.accel_max = params.robot.yaw_accel_max = 1000.0
        velocity = (0.0, 0.0) if mode == "executable" else None

        def u(params=params, velocity=velocity, **kw):
            return controller_u(CbfQpController.from_params([0.4], params), velocity=velocity,
                                **kw)[0]
        still = u(velocities=((0, 0),))
        assert u()[0] < still[0] - 0.1, mode
        params.cbf.use_obstacle_velocity = False
        np.testing.assert_allclose(u(), still, atol=1e-9)


def test_wheel_limits_need_a_lookahead_and_say_so():
    message = "^" + re.escape("CbfQpController: wheel_limits need lookahead > 0 (the box is on "
                              "[v, lookahead * omega]), got lookahead=0.0") + "$"
    with pytest.raises(ValueError, match=message):
        CbfQpController([0.4], 0.3, 0.1, V_MAX, wheel_limits=WheelLimits(0.5, 0.9, 0.6, 2.0))


FAST = dict(accel_max=1000.0, yaw_accel_max=1000.0)   # one step reaches the whole speed range


def test_executable_speed_is_capped_by_the_cbf_v_max_too():
    sys = CbfQpController([0.4], 0.3, 0.1, 0.3, lookahead=0.1,
                          wheel_limits=WheelLimits(0.5, 0.9, **FAST))
    u, status = controller_u(sys, centers=((20.0, 20.0),), velocities=((0.0, 0.0),),
                             velocity=(0.3, 0.0))
    assert status == QpStatus.SOLVED
    np.testing.assert_allclose(u, [0.3, 0.0], atol=1e-12)


def test_executable_cone_encloses_the_whole_wheel_box():
    # omega_max = 2 rad/s, l = 0.1 m: the box corner (v, l omega) = (0.5, 0.2) is reachable.
    sys = CbfQpController([0.4], 0.3, 0.1, V_MAX, lookahead=0.1,
                          wheel_limits=WheelLimits(0.5, 2.0, **FAST))
    u, status = controller_u(sys, centers=((20.0, 20.0),), velocities=((0.0, 0.0),),
                             u_nom=(0.9, 0.9), velocity=(0.0, 0.0))
    assert status == QpStatus.SOLVED
    np.testing.assert_allclose(u, [0.5, 0.2], atol=1e-12)


# ---- heading_speed_bounds and its exact pinch: survivors of session 10's run ------------------
def test_a_row_across_the_heading_or_at_zero_distance_skips_only_itself():
    from alphaadj_drake.systems.cbf_qp_controller import heading_speed_bounds
    # Obstacle 0 abeam (its row is across the heading: k = 0), obstacle 1 ahead, closing: the
    # upper bound is obstacle 1's row. A break at obstacle 0 would leave v free.
    ahead = [[2.0, 0.0]]
    lo1, hi1 = heading_speed_bounds([0.0, 0.0], 0.0, ahead, [[-0.3, 0.0]], 0.8, 0.5, V_MAX)
    lo, hi = heading_speed_bounds([0.0, 0.0], 0.0, [[0.0, 2.0]] + ahead,
                                  [[0.0, 0.0], [-0.3, 0.0]], 0.8, 0.5, V_MAX)
    assert hi == pytest.approx(hi1) and hi < V_MAX - 0.05 and lo == -V_MAX
    # Obstacle 0 at zero distance with alpha = 0 (its row reads 0 >= 0): skipped, not a stop
    # of the loop.
    lo0, hi0 = heading_speed_bounds([0.0, 0.0], 0.0, ahead, [[-0.3, 0.0]], 0.8, 0.0, V_MAX)
    lo, hi = heading_speed_bounds([0.0, 0.0], 0.0, [[0.0, 0.0]] + ahead,
                                  [[0.0, 0.0], [-0.3, 0.0]], 0.8, 0.0, V_MAX)
    assert hi == pytest.approx(hi0) and hi < V_MAX - 0.05


def test_the_braking_bound_is_sqrt_of_2_a_gap_over_the_cosine():
    from alphaadj_drake.systems.cbf_qp_controller import heading_speed_bounds
    # A static obstacle 60 degrees off the heading, gap g: -k v <= sqrt(2 a |k| g) with
    # k = -cos 60 gives v <= sqrt(2 a g / cos 60) (alpha large, so the barrier row is looser).
    gap, radius, a = 0.3, 0.8, 0.6
    d = radius + gap
    c = [[d * math.cos(math.pi / 3), d * math.sin(math.pi / 3)]]
    _, hi = heading_speed_bounds([0.0, 0.0], 0.0, c, STILL, radius, 50.0, 5.0, brake_accel=a)
    assert hi == pytest.approx(math.sqrt(2 * a * gap / 0.5), rel=1e-9)


@pytest.mark.parametrize("lo, hi, expected", [(0.2, 0.5, 0.2), (-0.5, -0.2, -0.2),
                                              (-0.5, 0.5, 0.0)])
def test_least_worst_violation_stays_within_its_interval(lo, hi, expected):
    from alphaadj_drake.systems.cbf_qp_controller import _least_worst_violation
    # f(v) = max(1 - v, 1 + v) is least at v = 0; within [lo, hi] at the end nearer 0.
    v = _least_worst_violation(np.array([1.0, -1.0]), np.array([1.0, 1.0]), lo, hi)
    assert v == pytest.approx(expected, abs=1e-12)
