"""The CBF-QP against an exact 2-D solver, its fallback, and its LeafSystem."""

import numpy as np
import pytest
from pydrake.solvers import ClarabelSolver
from qp_reference import exact_cbf_qp, exact_cbf_qp_in_box, random_state, random_wheel_state

from alphaadj_drake.params import AlphaAdjParams
from alphaadj_drake.systems.cbf_qp_controller import (
    RELAXED_SLACK_WEIGHT,
    VERIFY_TOL_MPS,
    CbfQp,
    CbfQpController,
    QpSolver,
    QpStatus,
    WheelLimits,
    cbf_constraints,
    solve_cbf_qp,
    wheel_box,
)
from alphaadj_drake.systems.differential_drive_robot import step_differential_drive
from alphaadj_drake.systems.obstacle_source import pack_obstacle_states
from alphaadj_drake.systems.unicycle_command import velocity_to_unicycle

V_MAX = 0.5


@pytest.mark.parametrize("n", [1, 4, 20])
def test_qp_matches_exact_solver_on_1000_random_states(n):
    # The deterministic subset of benchmarks/bench_qp_verify.py (10,000 states): no false
    # fallback, and within 1e-5 m/s of the exact optimum.
    rng = np.random.default_rng(1000 + n)
    qp = CbfQp(n, V_MAX)
    compared = 0
    for _ in range(1000):
        p, u_nom, c, v, r, alpha = random_state(rng, n)
        A, b = cbf_constraints(p, c, v, r, alpha)
        exact = exact_cbf_qp(u_nom, A, b, V_MAX)
        u, status = solve_cbf_qp(qp, p, u_nom, c, v, r, alpha)
        assert np.all(np.isfinite(u))
        if exact is None:
            assert status != QpStatus.SOLVED
            continue
        assert status == QpStatus.SOLVED, "a false fallback on a feasible state"
        np.testing.assert_allclose(u, exact, atol=1e-5)
        compared += 1
    assert compared >= 900, f"only {compared} feasible states compared"


def test_free_space_passes_u_nom_through():
    qp = CbfQp(1, V_MAX)
    u, status = solve_cbf_qp(qp, np.zeros(2), np.array([0.3, 0.1]), np.array([[20.0, 20.0]]),
                             np.zeros((1, 2)), np.array([0.8]), 0.3)
    assert status == QpStatus.SOLVED
    np.testing.assert_allclose(u, [0.3, 0.1], atol=1e-6)


def test_speed_is_capped_at_v_max():
    qp = CbfQp(0, V_MAX)
    u, status = solve_cbf_qp(qp, np.zeros(2), np.array([3.0, 4.0]), np.zeros((0, 2)),
                             np.zeros((0, 2)), np.zeros(0), 0.3)
    assert status == QpStatus.SOLVED
    assert np.linalg.norm(u) <= V_MAX + 1e-9
    np.testing.assert_allclose(u, [0.3, 0.4], atol=1e-5)


def test_start_inside_padded_radius_escapes_outward():
    qp = CbfQp(1, V_MAX)
    p, c = np.zeros(2), np.array([[0.5, 0.0]])
    u, status = solve_cbf_qp(qp, p, np.array([0.5, 0.0]), c, np.zeros((1, 2)), np.array([0.8]),
                             0.3)
    assert np.all(np.isfinite(u))
    assert u[0] < 0.0, "inside the padded circle the command must move away from the centre"


def test_obstacles_closing_from_both_sides_take_the_fallback_not_nan():
    qp = CbfQp(2, V_MAX)
    c = np.array([[-0.9, 0.0], [0.9, 0.0]])
    v = np.array([[0.6, 0.0], [-0.6, 0.0]])  # both close faster than v_max allows to escape
    u, status = solve_cbf_qp(qp, np.zeros(2), np.array([0.5, 0.0]), c, v, np.array([0.8, 0.8]),
                             0.3)
    assert np.all(np.isfinite(u))
    assert status in (QpStatus.FALLBACK_BRAKE, QpStatus.FALLBACK_ESCAPE)


def test_zero_distance_brakes():
    qp = CbfQp(1, V_MAX)
    u, status = solve_cbf_qp(qp, np.zeros(2), np.array([0.5, 0.0]), np.zeros((1, 2)),
                             np.zeros((1, 2)), np.array([0.8]), 0.3)
    assert status == QpStatus.FALLBACK_BRAKE
    np.testing.assert_array_equal(u, [0.0, 0.0])


@pytest.mark.parametrize("bad", ["p", "u_nom", "alpha", "center", "velocity", "radius"])
@pytest.mark.parametrize("value", [np.nan, np.inf, -np.inf])
@pytest.mark.parametrize("u_nom", [[0.5, 0.0], [-0.3, 0.0]], ids=["binding", "feasible"])
def test_non_finite_inputs_brake_and_report(bad, value, u_nom):
    # 'feasible': the nominal satisfies the barrier, so the fast path must catch it too.
    qp = CbfQp(1, V_MAX)
    args = dict(p=np.zeros(2), u_nom=np.array(u_nom), centers=np.array([[3.0, 0.0]]),
                velocities=np.zeros((1, 2)), radius=np.array([0.8]), alpha=0.3)
    key = {"center": "centers", "velocity": "velocities"}.get(bad, bad)
    if key == "alpha":
        args["alpha"] = value
    else:
        args[key] = args[key].copy()
        args[key].flat[0] = value
    u, status = solve_cbf_qp(qp, args["p"], args["u_nom"], args["centers"], args["velocities"],
                             args["radius"], args["alpha"])
    assert status == QpStatus.BAD_INPUT
    np.testing.assert_array_equal(u, [0.0, 0.0])


def test_leaf_system_ports_and_status():
    sys = CbfQpController([0.4], robot_radius=0.3, padding=0.1, v_max=V_MAX)
    ctx = sys.CreateDefaultContext()
    sys.GetInputPort("robot_state").FixValue(ctx, [0.0, 0.0, 0.0])
    sys.GetInputPort("obstacle_states").FixValue(
        ctx, pack_obstacle_states([[1.5, 0.05]], [[0.0, 0.0]]))
    sys.GetInputPort("u_nom").FixValue(ctx, [0.5, 0.0])
    sys.GetInputPort("alpha_final").FixValue(ctx, [0.3])
    u = sys.GetOutputPort("u_safe").Eval(ctx)
    assert sys.GetOutputPort("qp_status").Eval(ctx)[0] == QpStatus.SOLVED
    # The barrier condition 2 (p - c) . u >= -alpha h holds, and it is active.
    h = 1.5**2 + 0.05**2 - 0.8**2
    lhs = 2 * (-1.5 * u[0] - 0.05 * u[1])
    assert lhs >= -0.3 * h - 1e-6
    assert lhs == pytest.approx(-0.3 * h, abs=1e-5)
    sys.GetInputPort("alpha_final").FixValue(ctx, [float("nan")])
    assert sys.GetOutputPort("qp_status").Eval(ctx)[0] == QpStatus.BAD_INPUT
    assert np.all(np.isfinite(sys.GetOutputPort("u_safe").Eval(ctx)))


def test_infeasible_fallback_minimises_the_violation_of_all_barriers():
    # A fast obstacle (0.8 m/s > v_max) closes from behind; a static one stands ahead. Fleeing
    # straight ahead (the old heuristic) would drive into the static one; the relaxed QP weighs
    # both barriers, and its answer is the best point of the disk (checked on a fine grid).
    qp = CbfQp(2, V_MAX)
    p, u_nom = np.zeros(2), np.array([0.5, 0.0])
    c = np.array([[-0.95, 0.0], [1.0, 0.02]])
    v = np.array([[0.8, 0.0], [0.0, 0.0]])
    r = np.array([0.8, 0.8])
    u, status = solve_cbf_qp(qp, p, u_nom, c, v, r, 1.0)
    assert status == QpStatus.FALLBACK_ESCAPE
    A, b = cbf_constraints(p, c, v, r, 1.0)
    norms = np.linalg.norm(A, axis=1)

    def cost(w):
        slack = np.maximum(0.0, (b - A @ w) / norms)
        return 0.5 * np.sum((w - u_nom) ** 2) + 0.5 * RELAXED_SLACK_WEIGHT * np.sum(slack ** 2)

    grid = [np.array([x, y]) for x in np.linspace(-0.5, 0.5, 201)
            for y in np.linspace(-0.5, 0.5, 201) if x * x + y * y <= V_MAX ** 2]
    assert cost(u) <= min(cost(w) for w in grid) + 1e-6
    flee = np.array([V_MAX, 0.0])
    assert (b[1] - A[1] @ u) < (b[1] - A[1] @ flee), "it violates the static barrier less"
    assert np.linalg.norm(u) <= V_MAX + 1e-9


def test_feasible_nominal_is_returned_as_the_optimum_even_one_ulp_over_v_max():
    qp = CbfQp(1, V_MAX)
    center, vel, r = [[3.0, 0.0]], [[0.0, 0.0]], [0.8]
    u_nom = np.array([0.0, V_MAX * (1 + 4e-16)])   # the nominal's own cap, rounded up
    u, status = solve_cbf_qp(qp, [0.0, 0.0], u_nom, center, vel, r, 1.0)
    assert status == QpStatus.SOLVED and np.hypot(*u) <= V_MAX
    np.testing.assert_allclose(u, u_nom, rtol=1e-12)
    # A nominal that breaks the barrier is projected, not passed through.
    A, b = cbf_constraints([0.0, 0.0], center, vel, r, 0.05)
    u, status = solve_cbf_qp(qp, [0.0, 0.0], [V_MAX, 0.0], center, vel, r, 0.05)
    assert status == QpStatus.SOLVED and A[0] @ [V_MAX, 0.0] < b[0]
    assert A[0] @ u >= b[0] - 1e-6 and u[0] < V_MAX - 0.1


def test_rows_that_hold_on_the_whole_speed_disc_leave_the_answer_unchanged():
    # Far obstacles give unit rows with b <= -v_max: they cannot bind, and are left out.
    qp = CbfQp(3, V_MAX)
    centers = np.array([[6.0, 0.5], [-5.0, 4.0], [1.4, 0.0]])
    r = np.full(3, 0.8)
    for u_nom in ([0.9, 0.2], [0.4, 0.1], [-0.7, 0.6]):
        u, status = solve_cbf_qp(qp, np.zeros(2), np.array(u_nom), centers, np.zeros((3, 2)), r,
                                 0.5)
        A, b = cbf_constraints(np.zeros(2), centers, np.zeros((3, 2)), r, 0.5)
        assert status == QpStatus.SOLVED
        np.testing.assert_allclose(u, exact_cbf_qp(np.array(u_nom), A, b, V_MAX), atol=1e-4)


# ---- the verified QP: a second solver before any fallback ----------------------------------
def binding_states(rng, n, count):
    """Random feasible states whose u_nom breaks a row, so that the program is solved."""
    while count:
        state = random_state(rng, n)
        p, u_nom, c, v, r, alpha = state
        A, b = cbf_constraints(p, c, v, r, alpha)
        exact = exact_cbf_qp(u_nom, A, b, V_MAX)
        if exact is not None and np.any(A @ u_nom < b):
            count -= 1
            yield state, exact


@pytest.mark.parametrize("clarabel_options", [{"max_iter": 2}, {"max_iter": 4}],
                         ids=["iteration_limit", "almost_solved"])
def test_a_stalled_clarabel_is_rescued_by_the_second_solver(clarabel_options):
    # Issue 15's false fallback: Clarabel stopped at its iteration limit on a feasible state,
    # and the controller fell back. Here Clarabel is made to stall on every state: at its
    # iteration limit, or 'AlmostSolved' (which Drake reports as a success, 1e-4 m/s off).
    qp = CbfQp(4, V_MAX, clarabel_options=clarabel_options)
    for state, exact in binding_states(np.random.default_rng(15), 4, 40):
        u, status = solve_cbf_qp(qp, *state)
        clarabel = ClarabelSolver().Solve(qp.prog)   # the program as the solve left it
        assert clarabel.get_solver_details().status != "Solved"
        assert status == QpStatus.SOLVED and qp.last_solver == QpSolver.SCS
        np.testing.assert_allclose(u, exact, atol=1e-5)


def test_an_answer_that_misses_a_row_is_rejected_and_solved_again():
    # With loose tolerances Clarabel calls 'Solved' answers that miss a row by more than
    # the check allows: those go to SCS, the others stand.
    qp = CbfQp(4, V_MAX, clarabel_options={"tol_feas": 1e-2, "tol_gap_abs": 1e-2,
                                           "tol_gap_rel": 1e-2})
    rejected = 0
    for state, exact in binding_states(np.random.default_rng(5), 4, 150):
        u, status = solve_cbf_qp(qp, *state)
        p, _, c, v, r, alpha = state
        A, b = cbf_constraints(p, c, v, r, alpha)
        unit = A / np.linalg.norm(A, axis=1)[:, None]
        clarabel = ClarabelSolver().Solve(qp.prog).get_x_val()
        misses = np.max(b / np.linalg.norm(A, axis=1) - unit @ clarabel) > VERIFY_TOL_MPS
        assert status == QpStatus.SOLVED
        assert qp.last_solver == (QpSolver.SCS if misses else QpSolver.CLARABEL)
        assert np.all(A @ u >= b - VERIFY_TOL_MPS * np.linalg.norm(A, axis=1))
        if misses:
            np.testing.assert_allclose(u, exact, atol=1e-5)
            rejected += 1
    assert rejected >= 2, "no answer was rejected: the check was not exercised"


def test_an_infeasible_state_falls_back_after_the_certificate():
    qp = CbfQp(2, V_MAX)
    c = np.array([[-0.9, 0.0], [0.9, 0.0]])
    v = np.array([[0.6, 0.0], [-0.6, 0.0]])
    u, status = solve_cbf_qp(qp, np.zeros(2), np.array([0.5, 0.0]), c, v, np.array([0.8, 0.8]),
                             0.3)
    assert exact_cbf_qp([0.5, 0.0], *cbf_constraints(np.zeros(2), c, v, [0.8, 0.8], 0.3),
                        V_MAX) is None
    assert status == QpStatus.FALLBACK_ESCAPE and qp.last_solver == QpSolver.CLARABEL


# ---- the executable mode: the wheel box ------------------------------------------------------
PARAMS = AlphaAdjParams()
LOOKAHEAD = PARAMS.unicycle.lookahead
LIMITS = WheelLimits(PARAMS.robot.v_max, PARAMS.robot.omega_max, PARAMS.robot.accel_max,
                     PARAMS.robot.yaw_accel_max)
CONE = np.hypot(LIMITS.v_max, LOOKAHEAD * LIMITS.omega_max)


def test_wheel_box_is_what_one_step_reaches_within_the_limits():
    dv, dw = 0.6 / 60, 2.0 / 60
    lo, hi = wheel_box([0.2, -0.1], LIMITS, LOOKAHEAD)
    np.testing.assert_allclose(lo, [0.2 - dv, LOOKAHEAD * (-0.1 - dw)])
    np.testing.assert_allclose(hi, [0.2 + dv, LOOKAHEAD * (-0.1 + dw)])
    lo, hi = wheel_box([0.5, -0.9], LIMITS, LOOKAHEAD)       # at the limits: one side only
    np.testing.assert_allclose(lo, [0.5 - dv, -LOOKAHEAD * 0.9])
    np.testing.assert_allclose(hi, [0.5, LOOKAHEAD * (-0.9 + dw)])
    lo, hi = wheel_box([0.7, 2.0], LIMITS, LOOKAHEAD)        # beyond them: clamped, not empty
    assert np.all(lo <= hi) and hi[0] == 0.5 and hi[1] == pytest.approx(LOOKAHEAD * 0.9)
    lo, hi = wheel_box([np.nan, 0.0], LIMITS, LOOKAHEAD)
    assert np.all(np.isnan(lo)) and np.all(np.isnan(hi))


@pytest.mark.parametrize("lorentz_cone", [True, False])
def test_executable_qp_matches_the_exact_solver_with_the_box_rows(lorentz_cone):
    # The box lies inside CONE: with or without the cone in the programs, the same optimum.
    rng = np.random.default_rng(77)
    qp = CbfQp(4, CONE, wheel_box=True, lorentz_cone=lorentz_cone)
    compared = fallbacks = 0
    for _ in range(400):
        p, u_nom, c, v, r, alpha = random_state(rng, 4)
        box = random_wheel_state(rng, LIMITS, LOOKAHEAD)[2]
        u, status = solve_cbf_qp(qp, p, u_nom, c, v, r, alpha, box)
        Rt, lo, hi = box
        w = Rt @ u
        assert np.all(w >= lo - 1e-12) and np.all(w <= hi + 1e-12), "the box is hard"
        exact = exact_cbf_qp_in_box(u_nom, *cbf_constraints(p, c, v, r, alpha), CONE, box)
        if exact is None:
            assert status == QpStatus.FALLBACK_ESCAPE
            fallbacks += 1
            continue
        assert status == QpStatus.SOLVED
        np.testing.assert_allclose(u, exact, atol=1e-5)
        compared += 1
    assert compared >= 250 and fallbacks >= 15


def executable_controller(radii, lookahead=LOOKAHEAD):
    """The executable mode with the disc R + padding + l (the tests' numbers)."""
    params = AlphaAdjParams()
    params.unicycle.mode = "executable"
    params.unicycle.lookahead = lookahead
    params.unicycle.lookahead_in_padding = False
    return CbfQpController.from_params(radii, params), params


def test_the_default_is_executable_with_the_padding_absorbing_a_shorter_look_ahead():
    params = AlphaAdjParams()
    u = params.unicycle
    assert (u.mode, u.lookahead, u.lookahead_in_padding) == ("executable", 0.10, True)
    assert u.lookahead < params.cbf.padding       # the centre keeps padding - l of clearance
    assert CbfQpController.from_params([0.4], params).HasInputPort("velocity")


def test_only_the_executable_mode_reads_the_velocity():
    params = AlphaAdjParams()
    params.unicycle.mode = "heading"
    heading = CbfQpController.from_params([0.4], params)
    assert not heading.HasInputPort("velocity")
    assert executable_controller([0.4])[0].HasInputPort("velocity")
    with pytest.raises(ValueError, match="lookahead"):
        CbfQpController([0.4], 0.3, 0.1, V_MAX, wheel_limits=LIMITS)
    with pytest.raises(ValueError, match="WheelLimits.accel_max"):
        WheelLimits(0.5, 0.9, -1.0, 2.0).validate()


@pytest.mark.parametrize("velocity", [[np.nan, 0.0], [0.2, np.inf]])
def test_a_non_finite_measured_velocity_is_bad_input(velocity):
    sys, _ = executable_controller([0.4])
    ctx = sys.CreateDefaultContext()
    sys.GetInputPort("robot_state").FixValue(ctx, [0.0, 0.0, 0.0])
    sys.GetInputPort("velocity").FixValue(ctx, velocity)
    sys.GetInputPort("obstacle_states").FixValue(ctx, pack_obstacle_states([[3.0, 0.0]],
                                                                           [[0.0, 0.0]]))
    sys.GetInputPort("u_nom").FixValue(ctx, [0.5, 0.0])
    sys.GetInputPort("alpha_final").FixValue(ctx, [1.0])
    assert sys.GetOutputPort("qp_status").Eval(ctx)[0] == QpStatus.BAD_INPUT
    np.testing.assert_array_equal(sys.GetOutputPort("u_safe").Eval(ctx), [0.0, 0.0])


def test_executable_command_reproduces_u_safe_and_the_base_executes_it_in_one_step():
    # Drive toward a moving obstacle from random poses and speeds: whatever the status, the
    # command maps back to u_safe exactly, stays within the speed limits and within what one
    # step's accelerations reach on both sides, so the plant's next (v, omega) is the command.
    sys, params = executable_controller([0.4, 0.3])
    ctx = sys.CreateDefaultContext()
    rng = np.random.default_rng(3)
    statuses = set()
    dv, dw = params.robot.accel_max / 60, params.robot.yaw_accel_max / 60
    for _ in range(300):
        pose = np.r_[rng.uniform(-0.5, 0.5, 2), rng.uniform(-np.pi, np.pi)]
        v0 = rng.uniform(-0.1, 0.5)
        w0 = rng.uniform(-0.9, 0.9)
        centers = pose[:2] + rng.uniform(0.9, 2.0, 2) * rng.choice([-1, 1], (2, 2))
        sys.GetInputPort("robot_state").FixValue(ctx, pose)
        sys.GetInputPort("velocity").FixValue(ctx, [v0, w0])
        sys.GetInputPort("obstacle_states").FixValue(
            ctx, pack_obstacle_states(centers, rng.uniform(-0.4, 0.4, (2, 2))))
        sys.GetInputPort("u_nom").FixValue(ctx, 0.5 * np.array([np.cos(pose[2]),
                                                                 np.sin(pose[2])]))
        sys.GetInputPort("alpha_final").FixValue(ctx, [rng.uniform(0.3, 10.0)])
        u = sys.GetOutputPort("u_safe").Eval(ctx)
        statuses.add(QpStatus(int(sys.GetOutputPort("qp_status").Eval(ctx)[0])))
        v, w = velocity_to_unicycle(u, pose[2], params.unicycle)
        c, s = np.cos(pose[2]), np.sin(pose[2])
        np.testing.assert_allclose([c * v - s * LOOKAHEAD * w, s * v + c * LOOKAHEAD * w], u,
                                   atol=1e-12)
        assert max(-0.5, v0 - dv) - 1e-12 <= v <= min(0.5, v0 + dv) + 1e-12
        assert max(-0.9, w0 - dw) - 1e-12 <= w <= min(0.9, w0 + dw) + 1e-12
        x_next = step_differential_drive(np.r_[pose, v0, w0], [v, w], params.robot)
        np.testing.assert_allclose(x_next[3:], [v, w], atol=1e-12)
    assert {QpStatus.SOLVED, QpStatus.FALLBACK_ESCAPE} <= statuses


def test_executable_barrier_guards_the_look_ahead_point_and_brakes_within_the_box():
    # Facing an obstacle 1.2 m ahead at 0.3 m/s: the row is built at p_l = p + l h with the
    # radius grown by l, 2 (p_l - c) . u >= -alpha h, i.e. u_x <= alpha h / (2 d). With
    # alpha = 6 that bound is within one step's braking; with alpha = 1 it is not, and the
    # relaxed program brakes as hard as the box allows, the box kept hard.
    ahead = 0.15
    sys, params = executable_controller([0.4], ahead)
    ctx = sys.CreateDefaultContext()
    sys.GetInputPort("robot_state").FixValue(ctx, [0.0, 0.0, 0.0])
    sys.GetInputPort("velocity").FixValue(ctx, [0.3, 0.0])
    sys.GetInputPort("obstacle_states").FixValue(ctx, pack_obstacle_states([[1.2, 0.0]],
                                                                           [[0.0, 0.0]]))
    sys.GetInputPort("u_nom").FixValue(ctx, [0.5, 0.0])
    radius = 0.4 + params.robot.radius + params.cbf.padding + ahead
    d = 1.2 - ahead
    braked = 0.3 - params.robot.accel_max / 60
    for alpha, status, u_x in [(6.0, QpStatus.SOLVED, 6.0 * (d * d - radius**2) / (2 * d)),
                               (1.0, QpStatus.FALLBACK_ESCAPE, braked)]:
        sys.GetInputPort("alpha_final").FixValue(ctx, [alpha])
        u = sys.GetOutputPort("u_safe").Eval(ctx)
        assert sys.GetOutputPort("qp_status").Eval(ctx)[0] == status
        assert braked - 1e-12 <= u[0] < 0.3
        assert u[0] == pytest.approx(u_x, abs=1e-6)


def _pushes_back(params, point_gap, r=0.4):
    """Whether, facing a static obstacle whose surface is ``point_gap`` beyond the robot's
    radius from the look-ahead point, the executable controller moves off u_nom = 0."""
    sys = CbfQpController.from_params([r], params)
    ctx = sys.CreateDefaultContext()
    la = params.unicycle.lookahead
    sys.GetInputPort("robot_state").FixValue(ctx, [0.0, 0.0, 0.0])
    sys.GetInputPort("velocity").FixValue(ctx, [0.0, 0.0])
    sys.GetInputPort("obstacle_states").FixValue(ctx, pack_obstacle_states(
        [[la + params.robot.radius + r + point_gap, 0.0]], [[0.0, 0.0]]))
    sys.GetInputPort("u_nom").FixValue(ctx, [0.0, 0.0])
    sys.GetInputPort("alpha_final").FixValue(ctx, [1.0])
    u = sys.GetOutputPort("u_safe").Eval(ctx)
    if not np.allclose(u, 0.0, atol=1e-7):
        assert u[0] < -1e-4
        return True
    return False


@pytest.mark.parametrize("lookahead", [0.10, 0.15, 0.20])
def test_lookahead_in_padding_makes_the_disc_the_larger_of_padding_and_lookahead(lookahead):
    params = AlphaAdjParams()
    params.unicycle.mode = "executable"
    params.unicycle.lookahead = lookahead
    params.unicycle.lookahead_in_padding = False
    pad = params.cbf.padding
    assert _pushes_back(params, pad + lookahead - 0.01)          # R + padding + l
    assert not _pushes_back(params, pad + lookahead + 0.01)
    params.unicycle.lookahead_in_padding = True
    disc = max(pad, lookahead)
    assert _pushes_back(params, disc - 0.01) and not _pushes_back(params, disc + 0.01)
