"""unicycle.yield_straight: while the QP backs the base away from an obstacle that closes on
it, the nominal's sideways pull (a turn) is dropped."""

import math

import numpy as np
import pytest

from alphaadj_drake.params import AlphaAdjParams
from alphaadj_drake.systems.cbf_qp_controller import (
    YIELD_CLEARANCE_M,
    YIELD_CLOSING_MPS,
    CbfQpController,
    QpStatus,
    WheelLimits,
    along_heading,
    closing_on,
)
from alphaadj_drake.systems.obstacle_source import pack_obstacle_states


def test_closing_on_needs_an_obstacle_both_near_and_closing():
    p = np.array([0.0, 0.0])
    near = [[1.0, 0.0]]                 # disc 0.5 m: 0.5 m of clearance
    r = [0.5]
    assert closing_on(p, near, [[-0.2, 0.0]], r)                       # toward p
    assert not closing_on(p, near, [[0.2, 0.0]], r)                    # away
    assert not closing_on(p, near, [[0.0, 0.3]], r)                    # across
    assert not closing_on(p, near, [[-YIELD_CLOSING_MPS, 0.0]], r)     # at the threshold
    assert closing_on(p, near, [[-YIELD_CLOSING_MPS - 1e-6, 0.0]], r)
    far = [[0.5 + YIELD_CLEARANCE_M + 0.01, 0.0]]
    assert not closing_on(p, far, [[-0.4, 0.0]], r)
    assert closing_on(p, [[0.5 + YIELD_CLEARANCE_M - 0.01, 0.0]], [[-0.4, 0.0]], r)
    assert not closing_on(p, np.zeros((0, 2)), np.zeros((0, 2)), [])
    # Any one obstacle is enough.
    assert closing_on(p, [[5.0, 5.0], [0.0, 1.0]], [[0.0, 0.0], [0.0, -0.3]], [0.3, 0.5])


def test_along_heading_keeps_the_forward_part_only():
    np.testing.assert_allclose(along_heading([0.4, -0.2], 0.0), [0.4, 0.0])
    np.testing.assert_allclose(along_heading([0.4, -0.2], math.pi / 2), [0.0, -0.2], atol=1e-15)
    u = along_heading([0.3, 0.1], 0.7)
    h = np.array([math.cos(0.7), math.sin(0.7)])
    np.testing.assert_allclose(u, (np.dot([0.3, 0.1], h)) * h)
    assert abs(np.cross(h, u)) < 1e-15


def _controller(yield_straight: bool):
    params = AlphaAdjParams()
    params.unicycle.yield_straight = yield_straight
    return CbfQpController.from_params([0.26], params)


def _answer(sys, velocity, obstacle_velocity, u_nom=(0.48, -0.12), heading=0.13,
            obstacle_x=1.98):
    # Seed 410's squeeze: a mover comes head-on down the aisle while the nominal pulls the base
    # forward and to the side, and the base is already backing at 0.2 m/s.
    ctx = sys.CreateDefaultContext()
    x = np.array([0.76, 0.05, heading])
    sys.GetInputPort("robot_state").FixValue(ctx, x)
    sys.GetInputPort("velocity").FixValue(ctx, velocity)
    sys.GetInputPort("obstacle_states").FixValue(
        ctx, pack_obstacle_states(np.array([[obstacle_x, 0.02]]), np.array([obstacle_velocity])))
    sys.GetInputPort("u_nom").FixValue(ctx, list(u_nom))
    sys.GetInputPort("alpha_final").FixValue(ctx, [0.46])
    u = sys.GetOutputPort("u_safe").Eval(ctx).copy()
    status = QpStatus(int(sys.GetOutputPort("qp_status").Eval(ctx)[0]))
    c, s = math.cos(heading), math.sin(heading)
    return u, status, c * u[0] + s * u[1], -s * u[0] + c * u[1]   # u, status, forward, sideways


def test_a_base_that_backs_from_a_closing_mover_does_not_turn_for_the_nominal():
    off = _answer(_controller(False), [-0.2, -0.9], [-0.3, 0.0])
    on = _answer(_controller(True), [-0.2, -0.9], [-0.3, 0.0])
    assert off[1] == on[1] == QpStatus.SOLVED
    assert off[2] < 0.0 and on[2] < 0.0                          # both back away
    # Turning at -0.9 rad/s, one step reaches l * omega in [l (-0.9), l (-0.9 + 2 / 60)]. Without
    # it the base keeps turning as hard as it can, for the nominal; with it, it brakes the turn.
    look = AlphaAdjParams().unicycle.lookahead
    assert off[3] == pytest.approx(look * -0.9)
    assert on[3] == pytest.approx(look * (-0.9 + AlphaAdjParams().robot.yaw_accel_max / 60.0))
    assert on[2] <= off[2] + 1e-9                                # and backs no slower


@pytest.mark.parametrize("obstacle_velocity", [[0.0, 0.0], [0.3, 0.0]])
def test_nothing_changes_without_a_closing_obstacle(obstacle_velocity):
    off = _answer(_controller(False), [-0.2, -0.9], obstacle_velocity)
    on = _answer(_controller(True), [-0.2, -0.9], obstacle_velocity)
    np.testing.assert_array_equal(off[0], on[0])
    assert off[1] == on[1]


def test_where_the_barrier_makes_a_standing_base_back_it_turns_away_not_for_the_nominal():
    # Standing still, one step reaches |v| <= 0.01 m/s and |l omega| <= l * 2 / 60: the clipped
    # nominal (forward) breaks the mover's barrier, so the QP itself backs the base.
    off = _answer(_controller(False), [0.0, 0.0], [-0.3, 0.0], obstacle_x=2.45)
    on = _answer(_controller(True), [0.0, 0.0], [-0.3, 0.0], obstacle_x=2.45)
    assert off[1] == on[1] == QpStatus.SOLVED
    assert off[2] < 0.0 and on[2] < 0.0
    step = AlphaAdjParams().unicycle.lookahead * AlphaAdjParams().robot.yaw_accel_max / 60.0
    assert off[3] == pytest.approx(-step)     # the nominal's turn, toward the mover's side
    assert on[3] == pytest.approx(step)       # away from it, as the barrier asks


def test_nothing_changes_while_the_base_drives_forward():
    # The barrier only slows the base (it still drives forward): no second solve.
    off = _answer(_controller(False), [0.0, 0.0], [-0.3, 0.0], obstacle_x=2.5)
    on = _answer(_controller(True), [0.0, 0.0], [-0.3, 0.0], obstacle_x=2.5)
    assert off[1] == QpStatus.SOLVED and 0.0 < off[2] < 0.01
    np.testing.assert_array_equal(off[0], on[0])


def test_yield_straight_is_refused_without_the_wheel_box_and_on_by_default():
    assert AlphaAdjParams().unicycle.yield_straight is True
    with pytest.raises(ValueError, match="yield_straight needs wheel_limits"):
        CbfQpController([0.3], 0.3, 0.15, 0.5, lookahead=0.1, yield_straight=True)
    CbfQpController([0.3], 0.3, 0.15, 0.5, lookahead=0.1, yield_straight=True,
                    wheel_limits=WheelLimits(0.5, 0.9, 0.6, 2.0))
    params = AlphaAdjParams()
    params.unicycle.yield_straight = True
    params.unicycle.mode = "heading"          # no box there: from_params leaves it off
    CbfQpController.from_params([0.3], params)
    params.unicycle.yield_straight = "yes"
    with pytest.raises(ValueError, match="unicycle.yield_straight must be true or false"):
        params.validate()


def test_where_both_solves_fall_back_the_escape_weights_are_computed_once(monkeypatch):
    calls = []
    weights = CbfQpController._escape_weights
    monkeypatch.setattr(CbfQpController, "_escape_weights",
                        lambda self, x, c: calls.append(1) or weights(self, x, c))
    # Backing and turning while a mover closes fast from 0.14 m: infeasible, so both the
    # first solve and the yield re-solve run the relaxed fallback.
    u, status, forward, _ = _answer(_controller(True), [-0.1, 0.9], [-0.5, 0.0], heading=0.0,
                                    obstacle_x=1.46)
    assert status == QpStatus.FALLBACK_ESCAPE and forward < 0.0
    assert len(calls) == 1
