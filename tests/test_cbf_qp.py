"""The CBF-QP against an exact 2-D solver, its fallback, and its LeafSystem."""

import numpy as np
import pytest
from qp_reference import exact_cbf_qp

from alphaadj_drake.systems.cbf_qp_controller import (
    RELAXED_SLACK_WEIGHT,
    CbfQp,
    CbfQpController,
    QpStatus,
    cbf_constraints,
    solve_cbf_qp,
)
from alphaadj_drake.systems.obstacle_source import pack_obstacle_states

V_MAX = 0.5


def random_state(rng, n):
    p = rng.uniform(-1, 1, 2)
    radii_sum = rng.uniform(0.4, 1.0, n)
    centers = np.zeros((n, 2))
    for j in range(n):
        while True:  # outside the padded circle, at most 4 m away
            c = p + rng.uniform(-4, 4, 2)
            if np.linalg.norm(c - p) > radii_sum[j] + 0.01:
                centers[j] = c
                break
    moving = rng.random(n) < 0.5
    velocities = rng.uniform(-0.4, 0.4, (n, 2)) * moving[:, None]
    u_nom = rng.uniform(-1, 1, 2)
    u_nom *= min(1.0, V_MAX / np.linalg.norm(u_nom))
    alpha = rng.uniform(0.05, 2.0)
    return p, u_nom, centers, velocities, radii_sum, alpha


@pytest.mark.parametrize("n", [1, 4, 20])
def test_qp_matches_exact_solver_on_1000_random_states(n):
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
        assert status == QpStatus.SOLVED
        np.testing.assert_allclose(u, exact, atol=1e-4)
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
