"""The escape's priorities (slack weights from the base's clearance) and the executable
programs without the Lorentz cone."""

import numpy as np
import pytest
from qp_reference import random_state, random_wheel_state

from alphaadj_drake.params import AlphaAdjParams
from alphaadj_drake.systems.cbf_qp_controller import (
    ESCAPE_CLEARANCE_FLOOR,
    ESCAPE_CLEARANCE_REF,
    RELAXED_SLACK_WEIGHT,
    CbfQp,
    CbfQpController,
    QpStatus,
    cbf_constraints,
    escape_slack_weights,
    solve_cbf_qp,
)
from alphaadj_drake.systems.obstacle_source import pack_obstacle_states

V_MAX = 0.5
W = RELAXED_SLACK_WEIGHT


def test_slack_weights_grow_with_the_inverse_square_of_the_clearance_within_the_reference():
    ref, floor = ESCAPE_CLEARANCE_REF, ESCAPE_CLEARANCE_FLOOR
    c = [2.0, ref, ref / 2, ref / 3, floor, floor / 2, 0.0, -0.1, np.nan]
    np.testing.assert_allclose(escape_slack_weights(c), [
        W, W, 4 * W, 9 * W, W * (ref / floor) ** 2, W * (ref / floor) ** 2,
        W * (ref / floor) ** 2, W * (ref / floor) ** 2, W * (ref / floor) ** 2])
    np.testing.assert_allclose(escape_slack_weights([0.1], reference=0.2, floor=0.01), [4 * W])
    assert escape_slack_weights([]).shape == (0,)


def test_weighted_relaxed_program_is_the_exact_weighted_least_violation():
    # u_x >= 0.3 and u_x <= -0.3 with weights w1, w2: u_x minimises
    # (u_x - n_x)^2 + w1 (0.3 - u_x)^2 + w2 (0.3 + u_x)^2, n_y is free.
    qp = CbfQp(2, V_MAX)
    A, b = np.array([[1.0, 0.0], [-1.0, 0.0]]), np.array([0.3, 0.3])
    u_nom = np.array([0.1, 0.2])
    top = escape_slack_weights([0.0])[0]   # the largest weight, 900 W
    for (w1, w2), tol in [((W, W), 1e-5), ((9 * W, W), 1e-5), ((W, 4 * W), 1e-5),
                          ((top, W), 1e-4), ((top, 400 * W), 1e-4)]:
        u, status = qp.solve_relaxed(u_nom, A, b, slack_weights=[w1, w2])
        assert status == QpStatus.FALLBACK_ESCAPE
        expected = (u_nom[0] + 0.3 * w1 - 0.3 * w2) / (1 + w1 + w2)
        # The relaxed program keeps Clarabel's default gaps (see CbfQp): 1e-5 m/s, and about
        # 5e-5 at the largest weights.
        np.testing.assert_allclose(u, [expected, u_nom[1]], atol=tol)
    # Later solves without weights are the uniform program again.
    u, _ = qp.solve_relaxed(u_nom, A, b)
    np.testing.assert_allclose(u, [u_nom[0] / (1 + 2 * W), u_nom[1]], atol=1e-5)


@pytest.mark.parametrize("bad", [[W], [W, -1.0], [W, np.nan], [W, 0.0], [W, np.inf]])
def test_bad_slack_weights_are_refused_by_name(bad):
    qp = CbfQp(2, V_MAX)
    with pytest.raises(ValueError, match="^slack_weights must be 2 finite numbers > 0"):
        qp.solve_relaxed([0.0, 0.0], np.array([[1.0, 0.0], [-1.0, 0.0]]),
                         np.array([0.3, 0.3]), slack_weights=bad)


def test_any_positive_slack_weights_are_taken():
    # Below 1 the deviation from u_nom weighs more than the violation: still a valid program.
    qp = CbfQp(2, V_MAX)
    u, status = qp.solve_relaxed([0.1, 0.0], np.array([[1.0, 0.0], [-1.0, 0.0]]),
                                 np.array([0.3, 0.3]), slack_weights=[0.5, 0.25])
    assert status == QpStatus.FALLBACK_ESCAPE
    np.testing.assert_allclose(u, [(0.1 + 0.15 - 0.075) / 1.75, 0.0], atol=1e-5)


def test_weights_are_computed_only_when_the_fallback_runs():
    qp = CbfQp(2, V_MAX)
    calls = []

    def weights():
        calls.append(1)
        return [W, W]
    still = np.zeros((2, 2))
    # Obstacles far off: u_nom is feasible, no solve at all.
    centers = np.array([[5.0, 0.0], [-5.0, 0.0]])
    _, status = solve_cbf_qp(qp, np.zeros(2), [0.3, 0.0], centers, still, 0.8, 1.0,
                             slack_weights=weights)
    assert status == QpStatus.SOLVED and calls == []
    # A static obstacle ahead that binds: the QP solves, the fallback does not run.
    _, status = solve_cbf_qp(qp, np.zeros(2), [0.3, 0.0], np.array([[1.5, 0.0], [-5.0, 0.0]]),
                             still, 0.8, 0.1, slack_weights=weights)
    assert status == QpStatus.SOLVED and qp.last_solver != 0 and calls == []
    # Inside both padded discs, closing: infeasible, the relaxed program asks once.
    closing = np.array([[-0.6, 0.0], [0.6, 0.0]])
    _, status = solve_cbf_qp(qp, np.zeros(2), [0.3, 0.0], np.array([[0.9, 0.0], [-0.9, 0.0]]),
                             closing, 1.0, 1.0, slack_weights=weights)
    assert status == QpStatus.FALLBACK_ESCAPE and calls == [1]


def _squeezed(near_gap, far_gap, closing=0.3):
    """The controller in the paper's heading mode (no box), between two cylinders closing
    along y, their surfaces ``near_gap`` (at +y) and ``far_gap`` (at -y) from the base's
    disc: no velocity meets both barriers. Returns u_safe, the status and, per obstacle, the
    clearance and the unit row's demand b_j (rows -u_y >= b_near, u_y >= b_far)."""
    params = AlphaAdjParams()
    params.unicycle.mode = "heading"
    r, r_robot, alpha = 0.3, params.robot.radius, 1.0
    sys = CbfQpController.from_params([r, r], params)
    ctx = sys.CreateDefaultContext()
    centers = np.array([[0.0, r + r_robot + near_gap], [0.0, -(r + r_robot + far_gap)]])
    velocities = np.array([[0.0, -closing], [0.0, closing]])
    sys.GetInputPort("robot_state").FixValue(ctx, [0.0, 0.0, 0.0])
    sys.GetInputPort("obstacle_states").FixValue(ctx, pack_obstacle_states(centers, velocities))
    sys.GetInputPort("u_nom").FixValue(ctx, [0.1, 0.0])
    sys.GetInputPort("alpha_final").FixValue(ctx, [alpha])
    A, b = cbf_constraints(np.zeros(2), centers, velocities,
                           r + r_robot + params.cbf.padding, alpha)
    demand = b / np.linalg.norm(A, axis=1)
    clearance = np.array([near_gap, far_gap])
    return (sys.GetOutputPort("u_safe").Eval(ctx), sys.GetOutputPort("qp_status").Eval(ctx)[0],
            clearance, demand)


def _weighted_least_violation(w, demand):
    # min u_y^2 + w_near (b_near + u_y)^2 + w_far (b_far - u_y)^2, both rows violated.
    return (w[1] * demand[1] - w[0] * demand[0]) / (1.0 + w[0] + w[1])


@pytest.mark.parametrize("near_gap, far_gap", [(0.02, 0.08), (0.01, 0.14), (0.04, 0.3)])
def test_a_squeezed_escape_gives_up_the_barrier_of_the_obstacle_further_from_contact(
        near_gap, far_gap):
    # The controller weighs each slack by the base's own clearance: the escape keeps the
    # near barrier better than uniform weights would, exactly as the weighted program says.
    u, status, clearance, demand = _squeezed(near_gap, far_gap)
    assert status == QpStatus.FALLBACK_ESCAPE
    weighted = _weighted_least_violation(escape_slack_weights(clearance), demand)
    uniform = _weighted_least_violation([W, W], demand)
    assert u[0] == pytest.approx(0.1, abs=1e-5)
    assert u[1] == pytest.approx(weighted, abs=1e-5)
    assert weighted < uniform - 0.01       # further from the near obstacle than uniform
    violation = np.array([demand[0] + u[1], demand[1] - u[1]])
    assert violation[0] < violation[1]


def test_executable_programs_have_no_cone_and_the_same_answers():
    # The executable box lies inside the controller's cone, so the programs leave it out; on
    # random wheel states the answers are those of the programs with the cone.
    params = AlphaAdjParams()
    sys = CbfQpController.from_params([0.3] * 4, params)
    qp = sys._qp
    assert not qp.prog.lorentz_cone_constraints() and not qp.relaxed.lorentz_cone_constraints()
    with_cone = CbfQp(4, qp.v_max, wheel_box=True)
    assert len(with_cone.prog.lorentz_cone_constraints()) == 1
    rng = np.random.default_rng(7)
    solved = 0
    for _ in range(1000):
        p, u_nom, c, v, r, alpha = random_state(rng, 4)
        box = random_wheel_state(rng, sys._limits, params.unicycle.lookahead)[2]
        u1, s1 = solve_cbf_qp(qp, p, u_nom, c, v, r, alpha, box)
        u2, s2 = solve_cbf_qp(with_cone, p, u_nom, c, v, r, alpha, box)
        assert s1 == s2
        np.testing.assert_allclose(u1, u2, atol=1e-6)
        solved += qp.last_solver != 0
    assert solved >= 80


def test_a_program_without_cone_needs_the_box_and_a_box_inside_the_cone():
    with pytest.raises(ValueError, match="^CbfQp: without wheel_box the Lorentz cone is the "
                                         "only speed limit: lorentz_cone=False needs "
                                         "wheel_box=True$"):
        CbfQp(1, V_MAX, lorentz_cone=False)
    qp = CbfQp(1, V_MAX, wheel_box=True, lorentz_cone=False)
    psi = 0.7
    Rt = np.array([[np.cos(psi), np.sin(psi)], [-np.sin(psi), np.cos(psi)]])
    far, ahead = np.array([[5.0, 5.0]]), np.zeros((1, 2))
    inside = (Rt, np.array([-0.4, -0.2]), np.array([0.4, 0.2]))   # corner 0.447 <= 0.5
    u, status = solve_cbf_qp(qp, np.zeros(2), [0.6, 0.0], far, ahead, 0.8, 1.0, inside)
    assert status == QpStatus.SOLVED and np.hypot(*u) <= V_MAX
    rows = (np.array([[1.0, 0.0]]), np.array([-1.0]))
    for lo, hi in [([-0.4, -0.4], [0.4, 0.4]),      # corner 0.566 > 0.5
                   ([-0.45, -0.3], [0.1, 0.1]),     # the far corner is lo's: 0.54
                   ([-0.1, -0.1], [0.3, 0.45])]:    # hi's: 0.54
        with pytest.raises(ValueError, match="needs a box inside the cone"):
            qp.solve([0.6, 0.0], *rows, (Rt, np.array(lo), np.array(hi)))


@pytest.mark.parametrize("reference, floor", [(0.0, 0.005), (0.1, 0.2), (0.15, 0.0),
                                              (np.nan, 0.005), (0.15, -1.0)])
def test_bad_escape_references_are_refused(reference, floor):
    with pytest.raises(ValueError, match="escape_slack_weights needs 0 < floor <= reference"):
        escape_slack_weights([0.1], reference, floor)


def test_the_escape_reference_follows_the_padding():
    params = AlphaAdjParams()
    params.cbf.padding = 0.3
    assert CbfQpController.from_params([0.3], params)._escape_reference == 0.3
    params.cbf.padding = 0.0        # no zone of priority: the floor, every slack weighs W
    sys = CbfQpController.from_params([0.3], params)
    np.testing.assert_allclose(escape_slack_weights([0.001, 1.0], sys._escape_reference),
                               [W, W])
    with pytest.raises(ValueError, match="escape_slack_weights needs"):
        CbfQpController([0.3], 0.3, 0.15, 0.5, escape_reference=0.0)


def test_the_controller_weighs_by_the_clearance_of_the_base_not_of_the_look_ahead_point(
        monkeypatch):
    # The executable default guards p + l h; the weights must come from the base's centre.
    import alphaadj_drake.systems.cbf_qp_controller as cbf
    seen = []

    def recording(qp, p, u_nom, c, v, radii, alpha, box=None, slack_weights=None,
                  escape_box=None):
        seen.append(slack_weights)
        return solve_cbf_qp(qp, p, u_nom, c, v, radii, alpha, box, slack_weights, escape_box)
    monkeypatch.setattr(cbf, "solve_cbf_qp", recording)
    params = AlphaAdjParams()
    params.cbf.padding = 0.3          # the reference follows it (0.15 by default)
    r, r_robot = 0.3, params.robot.radius
    sys = CbfQpController.from_params([r, r], params)
    ctx = sys.CreateDefaultContext()
    x = np.array([0.4, -0.3, 0.5])
    heading = np.array([np.cos(x[2]), np.sin(x[2])])
    # One obstacle ahead (on the look-ahead side), one behind and to the left.
    centers = x[:2] + np.array([0.8 * heading, [-0.7, 0.5]])
    sys.GetInputPort("robot_state").FixValue(ctx, x)
    sys.GetInputPort("velocity").FixValue(ctx, [0.0, 0.0])
    sys.GetInputPort("obstacle_states").FixValue(
        ctx, pack_obstacle_states(centers, np.zeros((2, 2))))
    sys.GetInputPort("u_nom").FixValue(ctx, [0.3, 0.0])
    sys.GetInputPort("alpha_final").FixValue(ctx, [1.0])
    sys.GetOutputPort("u_safe").Eval(ctx)
    assert len(seen) == 1 and callable(seen[0])
    centre_clearance = np.linalg.norm(centers - x[:2], axis=1) - r - r_robot
    np.testing.assert_allclose(seen[0](), escape_slack_weights(centre_clearance, 0.3))
    assert not np.allclose(seen[0](), escape_slack_weights(centre_clearance))   # 0.15
    p_l = x[:2] + params.unicycle.lookahead * heading
    ahead = np.linalg.norm(centers - p_l, axis=1) - r - r_robot
    assert not np.allclose(escape_slack_weights(ahead, 0.3),
                           escape_slack_weights(centre_clearance, 0.3))
