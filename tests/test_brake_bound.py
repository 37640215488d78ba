"""unicycle.brake_bound: the base's own speed toward each obstacle stays within what braking
stops in the gap (passive safety: at rest when something touches it)."""

import math

import numpy as np
import pytest

from alphaadj_drake.params import CONTROL_DT, AlphaAdjParams, RobotParams
from alphaadj_drake.systems.cbf_qp_controller import (
    CbfQpController,
    QpStatus,
    WheelLimits,
    brake_box,
    braking_speed_bounds,
    turn_reach,
)
from alphaadj_drake.systems.differential_drive_robot import step_differential_drive
from alphaadj_drake.systems.obstacle_source import pack_obstacle_states

A, DT = 0.6, CONTROL_DT


def _closed_form(gap, k=1.0, w=0.0):
    qa, qb, qc = k / (2 * A), k * DT + w / A, w * DT - gap
    return (-qb + math.sqrt(qb * qb - 4 * qa * qc)) / (2 * qa)


def test_a_static_obstacle_ahead_bounds_the_forward_speed_only():
    # Disc sum 0.5 m, centre 0.8 m ahead: a gap of 0.3 m.
    lo, hi = braking_speed_bounds([0.0, 0.0], 0.0, [[0.8, 0.0]], [[0.0, 0.0]], [0.5], A, DT)
    assert lo == -math.inf
    assert hi == pytest.approx(_closed_form(0.3))
    # At that speed one step and then braking at A cover exactly the gap.
    assert hi * DT + hi * hi / (2 * A) == pytest.approx(0.3)
    # Behind, the mirror bound on reversing.
    lo, hi = braking_speed_bounds([0.0, 0.0], math.pi, [[0.8, 0.0]], [[0.0, 0.0]], [0.5], A, DT)
    assert hi == math.inf and lo == pytest.approx(-_closed_form(0.3))


def test_the_bound_falls_to_zero_at_contact_and_grows_with_the_gap():
    his = [braking_speed_bounds([0, 0], 0.0, [[0.5 + g, 0]], [[0, 0]], [0.5], A, DT)[1]
           for g in (0.0, 0.01, 0.05, 0.2, 0.5)]
    assert his[0] == 0.0
    assert all(a < b for a, b in zip(his, his[1:], strict=False))


def test_an_obstacle_abeam_counts_once_the_heading_could_turn_toward_it():
    # 60 degrees off the heading: k = 0.5 without a turn, 1 once the heading may turn 60 degrees.
    c = [[0.8 * math.cos(math.pi / 3), 0.8 * math.sin(math.pi / 3)]]
    straight = braking_speed_bounds([0, 0], 0.0, c, [[0, 0]], [0.5], A, DT, turn=0.0)[1]
    turning = braking_speed_bounds([0, 0], 0.0, c, [[0, 0]], [0.5], A, DT, turn=math.pi / 3)[1]
    assert straight == pytest.approx(_closed_form(0.3, k=0.5))
    assert turning == pytest.approx(_closed_form(0.3))
    # Square abeam without a turn: no bound either way.
    assert braking_speed_bounds([0, 0], 0.0, [[0, 0.8]], [[0, 0]], [0.5], A, DT) \
        == (-math.inf, math.inf)


def test_a_closing_mover_leaves_less_and_one_that_closes_the_gap_in_a_step_leaves_nothing():
    static = braking_speed_bounds([0, 0], 0.0, [[0.8, 0]], [[0, 0]], [0.5], A, DT)[1]
    closing = braking_speed_bounds([0, 0], 0.0, [[0.8, 0]], [[-0.4, 0]], [0.5], A, DT)[1]
    receding = braking_speed_bounds([0, 0], 0.0, [[0.8, 0]], [[0.4, 0]], [0.5], A, DT)[1]
    assert closing == pytest.approx(_closed_form(0.3, w=0.4)) and closing < static
    assert receding == static
    # 0.01 m of gap, closing at 0.9 m/s: it covers 0.015 m in one step.
    assert braking_speed_bounds([0, 0], 0.0, [[0.51, 0]], [[-0.9, 0]], [0.5], A, DT)[1] == 0.0
    # At the same place the base may still back away from it.
    assert braking_speed_bounds([0, 0], 0.0, [[0.51, 0]], [[-0.9, 0]], [0.5], A, DT)[0] \
        == -math.inf


def test_the_bound_is_the_tightest_over_obstacles_and_zero_distance_stops():
    lo, hi = braking_speed_bounds([0, 0], 0.0, [[0.8, 0], [0.6, 0.05], [-0.7, 0]],
                                  np.zeros((3, 2)), [0.5, 0.5, 0.5], A, DT)
    assert hi == pytest.approx(braking_speed_bounds([0, 0], 0.0, [[0.6, 0.05]], [[0, 0]], [0.5],
                                                    A, DT)[1])
    assert lo == pytest.approx(-_closed_form(0.2))
    assert braking_speed_bounds([1, 1], 0.3, [[1, 1]], [[0, 0]], [0.5], A, DT) == (0.0, 0.0)
    assert braking_speed_bounds([0, 0], 0.0, np.zeros((0, 2)), np.zeros((0, 2)), [], A, DT) \
        == (-math.inf, math.inf)


def test_turn_reach_ramps_the_yaw_rate_toward_each_side_and_saturates():
    # From rest: 0.45 s of ramp at 2 rad/s^2 to 0.9 rad/s (0.2025 rad), then 0.9 rad/s.
    assert turn_reach(0.0, 0.9, 2.0, 0.85) == pytest.approx((0.5625, 0.5625))
    # Already turning left at omega_max: all of it to the left; to the right it first has to
    # undo 0.9 rad/s and ends 0.0425 rad short of where it started: 0.
    left, right = turn_reach(0.9, 0.9, 2.0, 0.85)
    assert left == pytest.approx(0.9 * 0.85) and right == 0.0
    assert turn_reach(-0.3, 0.9, 2.0, 0.5) == pytest.approx(turn_reach(0.3, 0.9, 2.0, 0.5)[::-1])
    # A short stop turns less; a measured rate beyond omega_max counts as omega_max.
    assert turn_reach(0.0, 0.9, 2.0, 0.1) == pytest.approx((0.01, 0.01))
    assert turn_reach(5.0, 0.9, 2.0, 0.85) == turn_reach(0.9, 0.9, 2.0, 0.85)


def test_an_obstacle_counts_more_on_the_side_the_heading_turns_toward():
    # 60 degrees to the left: turning left brings it ahead, turning right takes it away.
    c = [[0.8 * math.cos(math.pi / 3), 0.8 * math.sin(math.pi / 3)]]
    toward = braking_speed_bounds([0, 0], 0.0, c, [[0, 0]], [0.5], A, DT, turn=(1.2, 0.0))[1]
    away = braking_speed_bounds([0, 0], 0.0, c, [[0, 0]], [0.5], A, DT, turn=(0.0, 1.2))[1]
    assert toward == pytest.approx(_closed_form(0.3))
    assert away == pytest.approx(_closed_form(0.3, k=0.5))
    # Behind and to the left, reversing: the reverse direction turns left when the heading
    # turns right.
    b = [[-0.8 * math.cos(math.pi / 3), 0.8 * math.sin(math.pi / 3)]]
    lo_right = braking_speed_bounds([0, 0], 0.0, b, [[0, 0]], [0.5], A, DT, turn=(0.0, 1.2))[0]
    lo_left = braking_speed_bounds([0, 0], 0.0, b, [[0, 0]], [0.5], A, DT, turn=(1.2, 0.0))[0]
    assert lo_right == pytest.approx(-_closed_form(0.3))
    assert lo_left == pytest.approx(-_closed_form(0.3, k=0.5))


@pytest.mark.parametrize("seed", range(6))
def test_driven_at_the_bound_then_braked_the_plant_never_touches(seed):
    # The plant's own step: from any speed, yaw rate and obstacle place, drive one step at the
    # bound (where the step reaches it), then brake as hard as it can while turning toward the
    # obstacle as fast as the yaw limits allow.
    rng = np.random.default_rng(seed)
    robot = RobotParams()
    checked = 0
    for _ in range(80):
        theta, gap = rng.uniform(-1.8, 1.8), rng.uniform(0.0, 0.6)
        v0, w0 = rng.uniform(0.0, robot.v_max), rng.uniform(-robot.omega_max, robot.omega_max)
        r = 0.3 + rng.uniform(0.1, 0.6)
        c = np.array([math.cos(theta), math.sin(theta)]) * (r + gap)
        reach_lo, reach_hi = v0 - robot.accel_max * DT, min(robot.v_max, v0 + robot.accel_max * DT)
        turn = turn_reach(w0, robot.omega_max, robot.yaw_accel_max,
                          max(abs(reach_lo), abs(reach_hi)) / robot.accel_max + DT)
        hi = braking_speed_bounds([0, 0], 0.0, [c], [[0, 0]], [r], robot.accel_max, DT, turn)[1]
        if hi < reach_lo:
            continue   # the step cannot brake that hard: the box then brakes as hard as it can
        v = min(hi, reach_hi)
        x = np.array([0.0, 0.0, 0.0, v0, w0])
        toward = math.copysign(robot.omega_max, theta)
        x = step_differential_drive(x, [v, toward], robot)   # the step the bound allows
        while x[3] > 0.0:
            x = step_differential_drive(x, [0.0, toward], robot)
            assert math.hypot(*(c - x[:2])) - r > -1e-9
        checked += 1
    assert checked > 40


def test_brake_box_cuts_the_forward_row_within_what_the_step_reaches():
    Rt, lo, hi = np.eye(2), np.array([0.1, -0.05]), np.array([0.3, 0.05])
    _, lo2, hi2 = brake_box((Rt, lo, hi), -math.inf, 0.2)
    np.testing.assert_array_equal(lo2, [0.1, -0.05])
    np.testing.assert_array_equal(hi2, [0.2, 0.05])
    # Below what one step's braking reaches: the hardest braking.
    _, lo2, hi2 = brake_box((Rt, lo, hi), -math.inf, 0.0)
    assert lo2[0] == hi2[0] == 0.1
    # Behind as well, the reverse side.
    _, lo2, hi2 = brake_box((Rt, np.array([-0.3, 0]), np.array([-0.1, 0])), -0.05, math.inf)
    assert lo2[0] == hi2[0] == -0.1
    # Conflicting bounds: the reachable speed nearest to a stop.
    _, lo2, hi2 = brake_box((Rt, np.array([-0.05, 0]), np.array([0.05, 0])), 0.1, -0.1)
    assert lo2[0] == hi2[0] == 0.0
    np.testing.assert_array_equal(lo, [0.1, -0.05])   # the input is not written


def _controller(brake_bound):
    params = AlphaAdjParams()
    params.unicycle.brake_bound = brake_bound
    return CbfQpController.from_params([0.2, 0.2], params)


def _answer(sys, velocity=(0.5, 0.0)):
    # Driving at 0.5 m/s with a static obstacle 0.1 m ahead of the base's disc while a mover
    # closes fast from 0.05 m behind: the QP is infeasible and the escape gives up the
    # barrier of the obstacle further from contact, the static one.
    ctx = sys.CreateDefaultContext()
    sys.GetInputPort("robot_state").FixValue(ctx, [0.0, 0.0, 0.0])
    sys.GetInputPort("velocity").FixValue(ctx, list(velocity))
    sys.GetInputPort("obstacle_states").FixValue(ctx, pack_obstacle_states(
        np.array([[0.6, 0.0], [-0.55, 0.0]]), np.array([[0.0, 0.0], [0.9, 0.0]])))
    sys.GetInputPort("u_nom").FixValue(ctx, [0.5, 0.0])
    sys.GetInputPort("alpha_final").FixValue(ctx, [0.5])
    u = sys.GetOutputPort("u_safe").Eval(ctx).copy()
    return u, QpStatus(int(sys.GetOutputPort("qp_status").Eval(ctx)[0])), sys.program(ctx)


def test_the_escape_keeps_the_bound_where_it_would_drive_on():
    u_off, status_off, _ = _answer(_controller("off"))
    u_on, status_on, prog = _answer(_controller("escape"))
    assert status_off == status_on == QpStatus.FALLBACK_ESCAPE
    assert u_off[0] > 0.45                         # the escape flees on, into the static one
    hi = braking_speed_bounds([0, 0], 0.0, [[0.6, 0.0], [-0.55, 0.0]], [[0, 0], [0.9, 0]],
                              [0.5, 0.5], 0.6, DT, 0.9 * (0.5 / 0.6 + DT))[1]
    assert hi < 0.5 - 0.6 * DT                     # more than one step's braking is needed
    assert u_on[0] == pytest.approx(0.5 - 0.6 * DT)   # so it brakes as hard as it can
    assert prog.escape_box is not None and prog.box[2][0] == 0.5   # the QP's own box: v_max


def test_escape_leaves_the_solved_program_alone_and_always_cuts_both():
    # 0.06 m of gap ahead at 0.26 m/s: braking bounds v within what one step reaches.
    for setting in ("off", "escape", "always"):
        sys = _controller(setting)
        ctx = sys.CreateDefaultContext()
        sys.GetInputPort("robot_state").FixValue(ctx, [0.0, 0.0, 0.0])
        sys.GetInputPort("velocity").FixValue(ctx, [0.26, 0.0])
        sys.GetInputPort("obstacle_states").FixValue(ctx, pack_obstacle_states(
            np.array([[0.56, 0.0], [5.0, 5.0]]), np.zeros((2, 2))))
        sys.GetInputPort("u_nom").FixValue(ctx, [0.5, 0.0])
        sys.GetInputPort("alpha_final").FixValue(ctx, [10.0])
        prog = sys.program(ctx)
        hi = braking_speed_bounds([0, 0], 0.0, [[0.56, 0.0]], [[0, 0]], [0.5], 0.6, DT)[1]
        assert 0.26 - 0.6 * DT < hi < 0.26 + 0.6 * DT
        if setting == "always":
            assert prog.escape_box is None and prog.box[2][0] == pytest.approx(hi)
        else:
            assert prog.box[2][0] == pytest.approx(0.26 + 0.6 * DT)
            assert (prog.escape_box is None) == (setting == "off")


def test_brake_bound_is_validated_and_needs_the_wheel_box():
    assert AlphaAdjParams().unicycle.brake_bound == "escape"
    with pytest.raises(ValueError, match="brake_bound needs wheel_limits"):
        CbfQpController([0.3], 0.3, 0.15, 0.5, lookahead=0.1, brake_bound="escape")
    with pytest.raises(ValueError, match="brake_bound must be"):
        CbfQpController([0.3], 0.3, 0.15, 0.5, lookahead=0.1, brake_bound="on",
                        wheel_limits=WheelLimits(0.5, 0.9, 0.6, 2.0))
    params = AlphaAdjParams()
    params.unicycle.brake_bound = "escape"
    params.unicycle.mode = "heading"          # no box there: from_params leaves it off
    CbfQpController.from_params([0.3], params)
    params.unicycle.brake_bound = "sometimes"
    with pytest.raises(ValueError, match="unicycle.brake_bound must be one of"):
        params.validate()


@pytest.mark.parametrize("brake_bound", ["off", "escape"])
def test_monte_carlo_layout_2_the_escape_no_longer_drives_into_the_static_obstacle(brake_bound):
    # Doorway layout 2: fleeing a 0.92 m/s mover, the escape gives up the barrier of a static
    # obstacle and turns into it at 0.12 m/s. With the bound the base does not move toward
    # what it touches when the mover, which it cannot outrun, reaches it.
    from alphaadj_drake.experiments.layouts import STARTS
    from alphaadj_drake.experiments.monte_carlo import FAMILIES, run_layout

    params = AlphaAdjParams()
    params.unicycle.brake_bound = brake_bound
    r = run_layout(2, risk="oracle", params=params, families=FAMILIES, starts=STARTS,
                   xcheck_states=None, qp_audit=False)
    assert r.outcome == "collision"
    speed = r.attribution["collision_robot_speed_toward_mps"]
    if brake_bound == "off":
        assert r.attribution["collision_label"] == "robot_moving_in" and speed > 0.1
    else:
        assert r.attribution["collision_label"] == "unavoidable_faster_mover"
        assert speed <= 0.0


def test_a_yaml_off_read_as_false_gets_an_error_that_says_to_quote_it(tmp_path):
    from alphaadj_drake.cli.common import load_params

    bare, quoted = tmp_path / "bare.yaml", tmp_path / "quoted.yaml"
    bare.write_text("unicycle: {brake_bound: off}\n")
    quoted.write_text('unicycle: {brake_bound: "off"}\n')
    with pytest.raises(ValueError, match=r'unicycle.brake_bound must be of type str, got False '
                                         r'\(YAML reads off.*brake_bound: "off"'):
        load_params(str(bare))
    assert load_params(str(quoted)).unicycle.brake_bound == "off"
