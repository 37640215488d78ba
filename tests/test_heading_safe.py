"""The 'heading_safe' mode: the paper's heading conversion with v bounded so that the base's
own centre keeps every barrier row (the pure bound, the systems, and one rollout)."""

import math

import numpy as np
import pytest

from alphaadj_drake.params import CONTROL_DT, AlphaAdjParams, UnicycleParams
from alphaadj_drake.systems.cbf_qp_controller import (
    CbfQpController,
    WheelLimits,
    barrier_rows,
    heading_speed_bounds,
)
from alphaadj_drake.systems.obstacle_source import pack_obstacle_states
from alphaadj_drake.systems.unicycle_command import velocity_to_unicycle

V_MAX = 0.5
STILL = np.zeros((1, 2))


def _unit_rows(p, centers, velocities, radii_sum, alpha):
    rows = np.array(barrier_rows(p, centers, velocities, radii_sum, alpha))
    return rows / np.hypot(rows[:, 0], rows[:, 1])[:, None]


def _violation(v, psi, rows):
    e = np.array([math.cos(psi), math.sin(psi)])
    return float(np.max(rows[:, 2] - rows[:, :2] @ (v * e)))


@pytest.mark.parametrize("psi, sign", [(0.0, -1), (math.pi, 1)])
def test_inside_the_margin_the_base_must_back_away_along_its_heading(psi, sign):
    # The obstacle is 0.05 m inside the margin ahead (+x): facing it, only reverse keeps the
    # row; facing away, only forward motion does.
    centers, radii_sum = [[1.0, 0.0]], 1.05
    lo, hi = heading_speed_bounds([0.0, 0.0], psi, centers, STILL, radii_sum, 1.0, V_MAX)
    rows = _unit_rows([0.0, 0.0], centers, STILL, radii_sum, 1.0)
    if sign < 0:
        assert hi < 0.0 and lo == -V_MAX
        assert _violation(hi, psi, rows) <= 1e-12 < _violation(0.0, psi, rows)
    else:
        assert lo > 0.0 and hi == V_MAX
        assert _violation(lo, psi, rows) <= 1e-12 < _violation(0.0, psi, rows)


def test_a_row_across_the_heading_leaves_the_speed_free_within_reach():
    lo, hi = heading_speed_bounds([0.0, 0.0], math.pi / 2, [[1.0, 0.0]], STILL, 1.05, 1.0,
                                  V_MAX, reach=(0.1, 0.3))
    assert (lo, hi) == (0.1, 0.3)


def test_outside_the_margin_the_bound_is_alpha_h_over_the_approach():
    # Facing a static obstacle 2 m away, radii 1: 2 (p - c) . v e >= -alpha h gives
    # v <= alpha h / (2 d) = 1 * (4 - 1) / 4.
    lo, hi = heading_speed_bounds([0.0, 0.0], 0.0, [[2.0, 0.0]], STILL, 1.0, 1.0, 5.0)
    assert lo == -5.0 and hi == pytest.approx(0.75)
    # An obstacle coming at 0.2 m/s takes 0.2 off that bound.
    lo, hi = heading_speed_bounds([0.0, 0.0], 0.0, [[2.0, 0.0]], [[-0.2, 0.0]], 1.0, 1.0, 5.0)
    assert hi == pytest.approx(0.55)


def test_conflicting_rows_give_the_speed_of_least_worst_violation():
    # Pinched between two obstacles inside the margin, ahead and behind (unequal depths):
    # no speed keeps both, and the bound is the speed that misses both by least.
    p, centers, radii_sum = [0.0, 0.0], [[1.0, 0.0], [-1.2, 0.0]], 1.3
    lo, hi = heading_speed_bounds(p, 0.0, centers, np.zeros((2, 2)), radii_sum, 1.0, V_MAX)
    assert lo == hi
    rows = _unit_rows(p, centers, np.zeros((2, 2)), radii_sum, 1.0)
    grid = np.linspace(-V_MAX, V_MAX, 20001)
    best = min(_violation(v, 0.0, rows) for v in grid)
    assert _violation(lo, 0.0, rows) <= best + 1e-9
    assert 0.0 < _violation(lo, 0.0, rows)


def test_on_random_states_the_bounds_are_exactly_the_speeds_that_keep_every_row():
    # Against the rows evaluated on a grid of speeds: inside [lo, hi] every row holds, just
    # outside one fails; where no speed keeps them all, lo = hi is the grid's least violation.
    rng = np.random.default_rng(5)
    grid = np.linspace(-V_MAX, V_MAX, 4001)
    conflicts = 0
    for _ in range(300):
        p, psi = rng.uniform(-1, 1, 2), rng.uniform(-math.pi, math.pi)
        n = int(rng.integers(1, 4))
        centers, velocities = rng.uniform(-2.0, 2.0, (n, 2)), rng.uniform(-0.4, 0.4, (n, 2))
        alpha = rng.uniform(0.1, 5.0)
        lo, hi = heading_speed_bounds(p, psi, centers, velocities, 0.7, alpha, V_MAX)
        rows = _unit_rows(p, centers, velocities, 0.7, alpha)
        worst = np.array([_violation(v, psi, rows) for v in grid])
        if lo < hi:
            inside = grid[(grid >= lo) & (grid <= hi)]
            assert all(_violation(v, psi, rows) <= 1e-9 for v in inside)
            for edge in (lo - 1e-3, hi + 1e-3):
                if -V_MAX <= edge <= V_MAX:
                    assert _violation(edge, psi, rows) > 0.0
        else:
            conflicts += 1
            assert _violation(lo, psi, rows) <= worst.min() + 1e-6
            assert worst.min() > 0.0
    assert conflicts >= 10


def test_a_zero_distance_row_brakes_within_reach():
    lo, hi = heading_speed_bounds([1.0, 0.0], 0.0, [[1.0, 0.0]], STILL, 0.7, 1.0, V_MAX,
                                  reach=(0.2, 0.3))
    assert lo == hi == 0.2
    with pytest.raises(ValueError, match="reach"):
        heading_speed_bounds([0.0, 0.0], 0.0, [[2.0, 0.0]], STILL, 0.7, 1.0, V_MAX, (0.3, 0.2))


def test_the_unicycle_clips_the_heading_speed_and_stops_on_bad_bounds():
    params = UnicycleParams(mode="heading_safe")
    v_heading, w_heading = velocity_to_unicycle(np.array([0.4, 0.1]), 0.0,
                                                UnicycleParams(mode="heading"))
    v, w = velocity_to_unicycle(np.array([0.4, 0.1]), 0.0, params, (-0.5, 0.1))
    assert v == pytest.approx(0.1) and w == pytest.approx(w_heading)
    v, _ = velocity_to_unicycle(np.array([0.4, 0.1]), 0.0, params, (0.2, 0.5))
    assert v == pytest.approx(v_heading)
    v, _ = velocity_to_unicycle(np.array([0.0, 0.0]), 0.0, params, (0.05, 0.5))
    assert v == pytest.approx(0.05)    # the bound can demand motion (a mover from behind)
    v, w = velocity_to_unicycle(np.array([0.4, 0.1]), 0.0, params, (math.nan, 0.5))
    assert v == 0.0 and w == pytest.approx(w_heading)
    with pytest.raises(ValueError, match="v_bounds"):
        velocity_to_unicycle(np.array([0.4, 0.1]), 0.0, params)


def _heading_safe_controller(radii):
    params = AlphaAdjParams()
    params.unicycle.mode = "heading_safe"
    return CbfQpController.from_params(radii, params), params


def test_the_controller_outputs_the_centres_bounds_at_its_own_margin():
    sys, params = _heading_safe_controller([0.4])
    assert sys.HasInputPort("velocity") and sys.HasOutputPort("v_bounds")
    assert not CbfQpController.from_params([0.4], AlphaAdjParams()).HasOutputPort("v_bounds")
    ctx = sys.CreateDefaultContext()
    centre_sum = 0.4 + params.robot.radius + params.unicycle.safe_margin
    # Facing the obstacle, 0.02 m inside the padding but outside the speed margin: the QP's
    # rows are violated, the filter's are not, and its bound alpha h / (2 d) is below what one
    # step's acceleration reaches.
    d = 0.4 + params.robot.radius + params.cbf.padding - 0.02
    alpha = 0.1
    sys.GetInputPort("robot_state").FixValue(ctx, [0.0, 0.0, 0.0])
    sys.GetInputPort("velocity").FixValue(ctx, [0.0, 0.0])
    sys.GetInputPort("obstacle_states").FixValue(ctx, pack_obstacle_states([[d, 0.0]],
                                                                           [[0.0, 0.0]]))
    sys.GetInputPort("u_nom").FixValue(ctx, [0.3, 0.0])
    sys.GetInputPort("alpha_final").FixValue(ctx, [alpha])
    lo, hi = sys.GetOutputPort("v_bounds").Eval(ctx)
    dv = params.robot.accel_max * CONTROL_DT
    barrier = alpha * (d * d - centre_sum ** 2) / (2 * d)
    assert 0.0 < barrier < dv
    assert lo == pytest.approx(-dv) and hi == pytest.approx(barrier)
    assert sys.GetOutputPort("u_safe").Eval(ctx)[0] < 0.0   # the QP itself pushes back
    sys.GetInputPort("velocity").FixValue(ctx, [math.nan, 0.0])
    assert np.all(np.isnan(sys.GetOutputPort("v_bounds").Eval(ctx)))
    sys.GetInputPort("velocity").FixValue(ctx, [0.0, 0.0])
    sys.GetInputPort("alpha_final").FixValue(ctx, [math.nan])
    assert np.all(np.isnan(sys.GetOutputPort("v_bounds").Eval(ctx)))


def test_speed_limits_refuse_a_lookahead_and_a_margin_beyond_the_padding():
    limits = WheelLimits(0.5, 1.5, 0.6, 2.0)
    with pytest.raises(ValueError, match="without lookahead"):
        CbfQpController([0.4], 0.3, 0.15, V_MAX, lookahead=0.1, speed_limits=limits)
    with pytest.raises(ValueError, match="safe_margin"):
        CbfQpController([0.4], 0.3, 0.15, V_MAX, speed_limits=limits, safe_margin=0.2)
    params = AlphaAdjParams()
    params.cbf.padding = 0.02          # fine in the other modes, which keep no such margin
    params.validate()
    params.unicycle.mode = "heading_safe"
    with pytest.raises(ValueError, match="unicycle.safe_margin"):
        params.validate()


def test_a_close_start_that_the_heading_mode_drives_into_is_safe_in_heading_safe():
    # Monte-Carlo layout 57 (a doorway, an extra cylinder 0.05-0.2 m from the start): the
    # paper's heading conversion drives into it within a second; heading_safe reaches the goal.
    from alphaadj_drake.experiments.layouts import FAMILIES, STARTS
    from alphaadj_drake.experiments.monte_carlo import run_layout
    from alphaadj_drake.models.oracle import PredictiveOracleRiskModel

    outcomes = {}
    for mode in ("heading", "heading_safe"):
        params = AlphaAdjParams()
        params.unicycle.mode = mode
        r = run_layout(57, risk="oracle", params=params, model=PredictiveOracleRiskModel(),
                       families=FAMILIES, starts=STARTS, xcheck_states=None)
        outcomes[mode] = (r.outcome, r.min_clearance_m)
    assert outcomes["heading"][0] == "collision"
    assert outcomes["heading_safe"][0] == "goal" and outcomes["heading_safe"][1] > 0.0


@pytest.mark.parametrize("bad", [
    dict(alpha=math.nan), dict(psi=math.inf), dict(centers=[[math.nan, 0.0]]),
    dict(velocities=[[0.0, math.inf]]), dict(reach=(math.nan, 0.1))])
def test_a_non_finite_input_gives_nan_bounds(bad):
    args = dict(p=[0.0, 0.0], psi=0.0, centers=[[2.0, 0.0]], velocities=STILL,
                radii_sum=1.0, alpha=1.0, v_max=V_MAX)
    args.update(bad)
    assert all(math.isnan(x) for x in heading_speed_bounds(**args))


def test_the_braking_bound_keeps_the_approach_within_what_braking_stops_in_the_gap():
    # Facing an obstacle with a 1 m gap and a high alpha: the barrier alone allows 10.5 m/s;
    # braking at 0.6 m/s^2 stops within the gap only from sqrt(2 * 0.6 * 1) m/s.
    args = dict(p=[0.0, 0.0], psi=0.0, centers=[[2.0, 0.0]], radii_sum=1.0, alpha=10.0,
                v_max=20.0)
    _, free = heading_speed_bounds(velocities=STILL, **args)
    assert free == pytest.approx(10.0 * 3.0 / 4.0)
    _, hi = heading_speed_bounds(velocities=STILL, brake_accel=0.6, **args)
    assert hi == pytest.approx(math.sqrt(1.2))
    # A mover's own approach is the barrier row's (braking cannot undo it), not braking's.
    _, hi = heading_speed_bounds(velocities=[[-0.2, 0.0]], brake_accel=0.6, **args)
    assert hi == pytest.approx(math.sqrt(1.2))
    _, hi = heading_speed_bounds(velocities=[[-7.4, 0.0]], brake_accel=0.6, **args)
    assert hi == pytest.approx(7.5 - 7.4)
    # Reversing toward it (heading away) is bounded the same way, from below; across the
    # heading braking cannot help and the speed stays free.
    lo, _ = heading_speed_bounds(velocities=STILL, brake_accel=0.6, **{**args, "psi": math.pi})
    assert lo == pytest.approx(-math.sqrt(1.2))
    lo, hi = heading_speed_bounds(velocities=STILL, brake_accel=0.6,
                                  **{**args, "psi": math.pi / 2})
    assert (lo, hi) == (-20.0, 20.0)
