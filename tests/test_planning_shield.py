"""The planning shield: it passes the filter's command through while the QP solves, plans
when it falls back, replans on time, hands back, and replays from any fresh context."""

import dataclasses as dc
import math

import numpy as np
import pytest
from pydrake.systems.analysis import Simulator
from system_ports import context_with, out

from alphaadj_drake.diagrams.navigation import build_navigation_diagram
from alphaadj_drake.models.oracle import OracleRiskModel
from alphaadj_drake.params import CONTROL_DT, AlphaAdjParams, RobotParams, ShieldParams
from alphaadj_drake.scenarios.schema import Linear, Obstacle, Scenario
from alphaadj_drake.systems.cbf_qp_controller import QpStatus
from alphaadj_drake.systems.planning_shield import (
    CLEARANCE_WEIGHT,
    PlanningShield,
    best_plan,
    clearances,
    drive,
    extrapolated_centers,
    primitives,
    window_scores,
)

ROBOT = RobotParams()
QUICK = ShieldParams(mode="sampling", trigger="fallback", window_s=3.0, samples=32,
                     iterations=2, elites=4)
# A mover 1.3 m ahead coming straight at the robot at 0.3 m/s.
MOVER = np.array([1.3, 0.0, -0.3, 0.0])


def _shield(**fixed):
    shield = PlanningShield([6.0, 0.0], [0.3], ROBOT, QUICK, seed=0)
    inputs = dict(command=[0.4, 0.1], qp_status=[QpStatus.SOLVED], robot_state=[0, 0, 0],
                  velocity=[0, 0], obstacle_states=MOVER)
    inputs.update(fixed)
    return shield, context_with(shield, **inputs)


def _update(shield, ctx, t):
    ctx.SetTime(t)
    updated = shield.EvalUniquePeriodicDiscreteUpdate(ctx)
    ctx.SetDiscreteState(updated.get_vector(0).get_value().copy())


def test_while_the_qp_solves_the_command_passes_through():
    shield, ctx = _shield()
    _update(shield, ctx, 0.0)
    np.testing.assert_array_equal(out(shield, ctx, "command"), [0.4, 0.1])
    assert out(shield, ctx, "shield_active")[0] == 0.0


def test_a_fallback_starts_a_plan_that_drives_from_the_next_step():
    shield, ctx = _shield(qp_status=[QpStatus.FALLBACK_ESCAPE])
    _update(shield, ctx, 1.0)
    s = ctx.get_discrete_state_vector().get_value()
    assert s[0] == 1.0 and s[1] == pytest.approx(1.0 + CONTROL_DT)
    assert out(shield, ctx, "shield_active")[0] == 1.0
    ctx.SetTime(1.0 + CONTROL_DT)
    np.testing.assert_array_equal(out(shield, ctx, "command"), s[2:4])   # the first knot
    ctx.SetTime(1.0 + CONTROL_DT + QUICK.knot_s)
    np.testing.assert_array_equal(out(shield, ctx, "command"), s[4:6])   # the second
    # It does not hold the filter's command, which would drive into the mover.
    assert not np.allclose(s[2:4], [0.4, 0.1])


def test_the_plan_is_kept_until_the_replan_time_then_handed_back_once_solved():
    shield, ctx = _shield(qp_status=[QpStatus.FALLBACK_ESCAPE])
    _update(shield, ctx, 1.0)
    planned = ctx.get_discrete_state_vector().get_value().copy()
    shield.GetInputPort("qp_status").FixValue(ctx, [QpStatus.SOLVED])
    _update(shield, ctx, 1.0 + 10 * CONTROL_DT)             # before replan_s: no change
    np.testing.assert_array_equal(ctx.get_discrete_state_vector().get_value(), planned)
    _update(shield, ctx, planned[1] + QUICK.replan_s)       # due, and solved: hand back
    assert out(shield, ctx, "shield_active")[0] == 0.0
    np.testing.assert_array_equal(out(shield, ctx, "command"), [0.4, 0.1])


def test_a_persisting_fallback_replans_from_the_shifted_plan():
    shield, ctx = _shield(qp_status=[QpStatus.FALLBACK_ESCAPE])
    _update(shield, ctx, 1.0)
    first = ctx.get_discrete_state_vector().get_value().copy()
    _update(shield, ctx, first[1] + QUICK.replan_s)
    second = ctx.get_discrete_state_vector().get_value()
    assert second[0] == 1.0
    assert second[1] == pytest.approx(first[1] + QUICK.replan_s + CONTROL_DT)


def test_the_plan_depends_only_on_the_context():
    a_shield, a = _shield(qp_status=[QpStatus.FALLBACK_ESCAPE])
    b_shield, b = _shield(qp_status=[QpStatus.FALLBACK_ESCAPE])
    _update(a_shield, a, 2.0)
    _update(b_shield, b, 2.0)
    np.testing.assert_array_equal(a.get_discrete_state_vector().get_value(),
                                  b.get_discrete_state_vector().get_value())


def test_a_non_finite_input_leaves_the_command_to_the_filter():
    shield, ctx = _shield(qp_status=[QpStatus.BAD_INPUT], robot_state=[math.nan, 0, 0],
                          command=[0.0, 0.0])
    _update(shield, ctx, 1.0)
    assert out(shield, ctx, "shield_active")[0] == 0.0
    np.testing.assert_array_equal(out(shield, ctx, "command"), [0.0, 0.0])


def test_the_plan_keeps_clear_of_the_extrapolated_mover():
    planner = ShieldParams(mode="sampling")
    knots, m = planner.window_knots(), planner.knot_steps()
    centers = extrapolated_centers(MOVER[None, :2], MOVER[None, 2:], knots * m)
    plan = best_plan(np.zeros(5), np.zeros((knots, 2)), centers, np.array([0.3]),
                     np.array([6.0, 0.0]), ROBOT, np.random.default_rng(0), knot_steps=m,
                     samples=planner.samples, iterations=planner.iterations,
                     elites=planner.elites, clearance_m=planner.clearance_m)
    traj = drive(np.zeros(5), plan[None], ROBOT, m)
    assert clearances(traj[..., :2], centers, np.array([0.3]), 0.3).min() > 0.1
    # Standing still is hit (1.3 - 0.6 m at 0.3 m/s, within the window).
    still = drive(np.zeros(5), np.zeros((1, knots, 2)), ROBOT, m)
    assert clearances(still[..., :2], centers, np.array([0.3]), 0.3).min() < 0.0


@pytest.mark.parametrize("change, field", [
    ({"mode": "magic"}, "shield.mode"), ({"window_s": math.inf}, "shield.window_s"),
    ({"samples": 0}, "shield.samples"), ({"elites": 999}, "shield.elites"),
    ({"knot_s": 0.26}, "shield.knot_s"), ({"replan_s": 7.0}, "shield.replan_s"),
    ({"iterations": 1.5}, "shield.iterations"), ({"trigger": "always"}, "shield.trigger"),
    ({"prediction": "psychic"}, "shield.prediction"), ({"accel_s": -1.0}, "shield.accel_s"),
    ({"forecast_s": 0.0}, "shield.forecast_s")])
def test_bad_shield_params_name_their_field(change, field):
    with pytest.raises(ValueError, match=field):
        ShieldParams(**change).validate()


def test_a_lagged_plant_is_refused():
    with pytest.raises(ValueError, match="lag_tau"):
        PlanningShield([6.0, 0.0], [0.3], RobotParams(lag_tau=0.1), QUICK)


def _head_on():
    """One mover on the path, coming straight at the robot at 0.3 m/s (slower than v_max)."""
    return Scenario(name="head_on", goal=[6.0, 0.0], max_steps=600, obstacles=[
        Obstacle(name="a", center=[2.8, 0.0], radius=0.3, motion=Linear(velocity=[-0.3, 0.0]))])


def _run(shield: ShieldParams):
    params = AlphaAdjParams()
    params.shield = shield
    # fixed_max: the most aggressive barrier, which lets the mover come close.
    handles = build_navigation_diagram(_head_on(), "fixed_max", OracleRiskModel(),
                                       params=params, seed=0)
    simulator = Simulator(handles.diagram)
    simulator.set_monitor(handles.monitor.simulator_monitor())
    simulator.Initialize()
    simulator.AdvanceTo(_head_on().max_steps * CONTROL_DT)
    traj, outcome, _ = handles.trajectory(simulator.get_context())
    return handles, traj, outcome


def test_without_a_shield_the_aggressive_filter_is_caught_by_a_slow_mover():
    # The guard for the next test: the QP falls back half a second before contact, too late.
    _, traj, outcome = _run(ShieldParams())
    assert outcome == "collision"
    assert (traj["qp_status"] != QpStatus.SOLVED).sum() < 60


def test_the_forecast_shield_keeps_clear_in_the_diagram_and_replays_exactly():
    # ('both', the default trigger, waits for the QP's fallback here, half a second before
    # contact: too late for this head-on case; README, Results.)
    shield = ShieldParams(mode="sampling", trigger="forecast")
    handles, traj, outcome = _run(shield)
    assert handles.diagram.HasSubsystemNamed("shield")
    assert outcome != "collision" and np.min(traj["clearance_m"]) > 0.05
    _, again, outcome_again = _run(shield)       # a fresh context: the same run
    assert outcome_again == outcome
    for column in traj:
        np.testing.assert_array_equal(traj[column], again[column], err_msg=column)


NEAR = np.array([0.9, 0.0, -0.3, 0.0])     # braking now, the robot is hit within 1.5 s
FAR = np.array([4.0, 0.0, -0.3, 0.0])


@pytest.mark.parametrize("trigger, status, mover, planned", [
    ("forecast", QpStatus.SOLVED, NEAR, 1.0),           # before the QP fails
    ("forecast", QpStatus.SOLVED, FAR, 0.0),
    ("forecast", QpStatus.FALLBACK_ESCAPE, FAR, 1.0),
    ("both", QpStatus.SOLVED, NEAR, 0.0),    # both must hold
    ("both", QpStatus.FALLBACK_ESCAPE, FAR, 0.0),
    ("both", QpStatus.FALLBACK_ESCAPE, NEAR, 1.0),
    ("fallback", QpStatus.SOLVED, NEAR, 0.0),
    ("fallback", QpStatus.FALLBACK_ESCAPE, FAR, 1.0)])
def test_each_trigger_plans_when_it_says(trigger, status, mover, planned):
    shield = PlanningShield([6.0, 0.0], [0.3], ROBOT, dc.replace(QUICK, trigger=trigger))
    ctx = context_with(shield, command=[0.4, 0.0], qp_status=[status],
                       robot_state=[0, 0, 0], velocity=[0.3, 0], obstacle_states=mover)
    _update(shield, ctx, 1.0)
    assert out(shield, ctx, "shield_active")[0] == planned


def test_off_by_default_the_diagram_has_no_shield():
    handles = build_navigation_diagram(_head_on(), "fixed_max", OracleRiskModel(), seed=0)
    assert not handles.diagram.HasSubsystemNamed("shield")


def test_the_shield_is_refused_in_real_time():
    params = AlphaAdjParams()
    params.shield = ShieldParams(mode="sampling")
    params.latency.mode = "wall"
    with pytest.raises(ValueError, match="shield.mode.*latency.mode 'wall'"):
        params.validate()
    params.shield.mode = "off"
    params.validate()


def test_the_acceleration_prediction_holds_it_then_coasts():
    zero = np.zeros((1, 2))
    a = np.array([[1.0, 0.0]])
    c = extrapolated_centers(zero, zero, 120, accelerations=a, accel_s=1.0)   # 2 s at 60 Hz
    assert c[30, 0, 0] == pytest.approx(0.5 * 0.5 ** 2)      # 0.5 s: a t^2 / 2
    assert c[120, 0, 0] == pytest.approx(1.0 * 2.0 - 0.5)    # 2 s: 1 s of it, then 1 m/s
    np.testing.assert_array_equal(extrapolated_centers(zero, zero + 0.3, 5),
                                  extrapolated_centers(zero, zero + 0.3, 5,
                                                       accelerations=zero, accel_s=1.0))


def test_the_acceleration_memory_is_the_last_steps_velocities():
    params = dc.replace(QUICK, prediction="acceleration")
    shield = PlanningShield([6.0, 0.0], [0.3], ROBOT, params)
    ctx = context_with(shield, command=[0.4, 0.0], qp_status=[QpStatus.SOLVED],
                       robot_state=[0, 0, 0], velocity=[0, 0], obstacle_states=MOVER)
    _update(shield, ctx, 0.0)
    s = ctx.get_discrete_state_vector().get_value()
    assert s.size == 2 + 2 * params.window_knots() + 3
    np.testing.assert_array_equal(s[-3:], [-0.3, 0.0, 1.0])
    # A mover turning toward a robot that brakes: seen at constant velocity it passes by, but
    # its measured acceleration brings it onto the robot within forecast_s.
    forecast = dc.replace(params, trigger="forecast")
    verdicts = {}
    for prediction in ("constant_velocity", "acceleration"):
        shield = PlanningShield([6.0, 0.0], [0.3], ROBOT, dc.replace(forecast,
                                                                    prediction=prediction))
        ctx = context_with(shield, command=[0.0, 0.0], qp_status=[QpStatus.SOLVED],
                           robot_state=[0, 0, 0], velocity=[0, 0],
                           obstacle_states=[0.5, 1.2, 0.0, 0.0])
        _update(shield, ctx, 0.0)
        shield.GetInputPort("obstacle_states").FixValue(ctx, [0.5, 1.2, 0.0, -0.02])
        _update(shield, ctx, CONTROL_DT)          # -1.2 m/s^2 toward the robot's side
        verdicts[prediction] = out(shield, ctx, "shield_active")[0]
    assert verdicts == {"constant_velocity": 0.0, "acceleration": 1.0}


def test_a_velocity_jump_is_not_read_as_an_acceleration():
    # A !Triggered obstacle starting: 0 -> 0.4 m/s in one step (24 m/s^2 if differenced).
    # Held for a second that would carry it 12 m; left out, it moves on at 0.4 m/s and
    # misses a robot 3 m away within the 1.5 s forecast.
    params = dc.replace(QUICK, trigger="forecast", prediction="acceleration")
    shield = PlanningShield([6.0, 0.0], [0.3], ROBOT, params)
    ctx = context_with(shield, command=[0.0, 0.0], qp_status=[QpStatus.SOLVED],
                       robot_state=[0, 0, 0], velocity=[0, 0],
                       obstacle_states=[3.0, 0.0, 0.0, 0.0])
    _update(shield, ctx, 0.0)
    shield.GetInputPort("obstacle_states").FixValue(ctx, [3.0, 0.0, -0.4, 0.0])
    _update(shield, ctx, CONTROL_DT)
    assert out(shield, ctx, "shield_active")[0] == 0.0
    with pytest.raises(ValueError, match="shield.max_accel"):
        dc.replace(params, max_accel=0.0).validate()


def test_a_window_that_is_not_whole_knots_is_refused():
    with pytest.raises(ValueError, match="shield.window_s"):
        dc.replace(QUICK, window_s=0.1, replan_s=0.25).validate()


# ---- written against the mutants of systems/planning_shield.py (tools/mutation.py) --------
def test_a_command_held_beyond_the_limits_settles_at_them():
    m, knots = 15, 40                               # 10 s: long enough to reach every limit
    for sign in (1.0, -1.0):
        commands = np.full((1, knots, 2), sign * 5.0)
        states = drive(np.zeros(5), commands, ROBOT, m)
        assert states[0, -1, 3] == pytest.approx(sign * ROBOT.v_max)
        assert states[0, -1, 4] == pytest.approx(sign * ROBOT.omega_max)


def test_the_primitives_cover_stop_straight_turns_and_spins_at_the_limits():
    v, w = ROBOT.v_max, ROBOT.omega_max
    prims = primitives(ROBOT, knots=3)
    assert prims.shape[1:] == (3, 2)
    assert np.all(prims == prims[:, :1])            # one command held over the window
    pairs = {tuple(p) for p in prims[:, 0]}
    assert len(pairs) == len(prims)                 # no primitive twice
    expected = {(0, 0), (v, 0), (-v, 0), (0, w), (0, -w)}
    expected |= {(a, b) for a in (v, -v, v / 2, -v / 2) for b in (w, -w)}
    assert pairs == expected


def test_without_a_hold_time_an_acceleration_changes_nothing():
    c, v, a = np.array([[1.0, 2.0]]), np.array([[0.3, -0.1]]), np.array([[1.0, 1.0]])
    np.testing.assert_array_equal(extrapolated_centers(c, v, 30, accelerations=a),
                                  extrapolated_centers(c, v, 30))


def test_the_window_score_is_progress_toward_an_off_axis_goal():
    m = 15
    goal = np.array([1.0, 2.0])
    toward, away = [0.5, 0.0], [-0.5, 0.0]
    # Heading +y (psi = pi / 2): forward drives toward the goal's y, reverse away from it.
    x = np.array([1.0, 0.0, math.pi / 2, 0.0, 0.0])
    candidates = np.array([[toward] * 4, [away] * 4])
    scores = window_scores(x, candidates, np.zeros((4 * m + 1, 0, 2)), np.zeros(0), goal,
                           ROBOT, m, 0.15)
    xy = drive(x, candidates, ROBOT, m)[..., :2]
    nearest = np.linalg.norm(xy - goal, axis=-1).min(axis=1)
    np.testing.assert_allclose(scores, CLEARANCE_WEIGHT * 0.15 - nearest)
    assert scores[0] > scores[1]


def test_the_best_plan_scores_no_worse_than_any_primitive_or_its_warm_start():
    knots, m = 12, 15
    centers = extrapolated_centers(MOVER[None, :2], MOVER[None, 2:], knots * m)
    goal = np.array([6.0, 0.0])
    for seed in range(4):
        warm = np.random.default_rng(seed).uniform(-0.5, 0.5, (knots, 2))
        plan = best_plan(np.zeros(5), warm, centers, np.array([0.3]), goal, ROBOT,
                         np.random.default_rng(seed), knot_steps=m, samples=16,
                         iterations=3, elites=4, clearance_m=0.15)
        scores = window_scores(np.zeros(5), np.concatenate((plan[None], warm[None],
                                                            primitives(ROBOT, knots))),
                               centers, np.array([0.3]), goal, ROBOT, m, 0.15)
        assert scores[0] >= scores[1:].max()


def test_each_knot_of_a_plan_drives_for_its_knot_s():
    shield, ctx = _shield()
    knots = QUICK.window_knots()
    plan = np.column_stack((np.linspace(0.1, 0.4, knots), np.linspace(-0.5, 0.5, knots)))
    t_plan = 2.0
    state = ctx.get_discrete_state_vector().get_value().copy()
    state[:2 + 2 * knots] = np.concatenate(([1.0, t_plan], plan.reshape(-1)))
    ctx.SetDiscreteState(state)
    for k in range(knots):
        for within in (0.0, QUICK.knot_s - CONTROL_DT):
            ctx.SetTime(t_plan + k * QUICK.knot_s + within)
            np.testing.assert_array_equal(out(shield, ctx, "command"), plan[k])
    ctx.SetTime(t_plan + 10 * QUICK.window_s)          # past the window: the last knot
    np.testing.assert_array_equal(out(shield, ctx, "command"), plan[-1])
    assert out(shield, ctx, "shield_active").shape == (1,)


def test_the_shield_updates_every_step_from_t_zero():
    shield = PlanningShield([6.0, 0.0], [0.3], ROBOT, QUICK)
    timing = shield.GetUniquePeriodicDiscreteUpdateAttribute()
    assert timing.period_sec() == pytest.approx(CONTROL_DT) and timing.offset_sec() == 0.0


def test_only_the_acceleration_prediction_keeps_a_velocity_memory():
    for prediction, memory in (("constant_velocity", 0), ("acceleration", 2 * 2 + 1)):
        shield = PlanningShield([6.0, 0.0], [0.3, 0.2], ROBOT,
                                dc.replace(QUICK, prediction=prediction))
        size = shield.CreateDefaultContext().get_discrete_state_vector().size()
        assert size == 2 + 2 * QUICK.window_knots() + memory


def test_a_fallback_right_after_a_hand_back_plans_at_once():
    shield, ctx = _shield(qp_status=[QpStatus.FALLBACK_ESCAPE])
    _update(shield, ctx, 1.0)
    t_plan = ctx.get_discrete_state_vector().get_value()[1]
    shield.GetInputPort("qp_status").FixValue(ctx, [QpStatus.SOLVED])
    _update(shield, ctx, t_plan + QUICK.replan_s)          # handed back
    assert out(shield, ctx, "shield_active")[0] == 0.0
    shield.GetInputPort("qp_status").FixValue(ctx, [QpStatus.FALLBACK_ESCAPE])
    _update(shield, ctx, t_plan + QUICK.replan_s + CONTROL_DT)   # the very next step
    assert out(shield, ctx, "shield_active")[0] == 1.0


def _recording_planner(monkeypatch):
    """Replace best_plan by one that records its arguments and returns a ramp."""
    import alphaadj_drake.systems.planning_shield as module

    calls = []

    def record(x, plan, centers, radii, goal, robot, rng, **sizes):
        calls.append(dict(x=x, plan=plan.copy(), centers=centers, rng=rng, sizes=sizes))
        return np.column_stack((np.arange(plan.shape[0]) * 0.01, np.zeros(plan.shape[0])))

    monkeypatch.setattr(module, "best_plan", record)
    return calls


def test_a_replan_starts_from_the_previous_plan_shifted_by_what_it_drove(monkeypatch):
    calls = _recording_planner(monkeypatch)
    shield, ctx = _shield(qp_status=[QpStatus.FALLBACK_ESCAPE])
    _update(shield, ctx, 1.0)
    np.testing.assert_array_equal(calls[0]["plan"], np.zeros((QUICK.window_knots(), 2)))
    knots = QUICK.window_knots()
    first = ctx.get_discrete_state_vector().get_value()[2:2 + 2 * knots].reshape(-1, 2).copy()
    _update(shield, ctx, 1.0 + CONTROL_DT + QUICK.replan_s)
    shift = QUICK.replan_knots()
    np.testing.assert_array_equal(calls[1]["plan"][:-shift], first[shift:])
    np.testing.assert_array_equal(calls[1]["plan"][-shift:], np.repeat(first[-1:], shift, 0))
    assert calls[1]["sizes"] == dict(knot_steps=QUICK.knot_steps(), samples=QUICK.samples,
                                     iterations=QUICK.iterations, elites=QUICK.elites,
                                     clearance_m=QUICK.clearance_m)
    # Each plan's draws come from a generator seeded by (seed, step).
    step = round((1.0 + CONTROL_DT + QUICK.replan_s) / CONTROL_DT)
    assert calls[1]["rng"].integers(1 << 30) == \
        np.random.default_rng([0, step]).integers(1 << 30)


ACCELERATING = dc.replace(QUICK, prediction="acceleration")


def _centers_the_plan_sees(monkeypatch, *obstacle_states):
    """The obstacle centres the acceleration shield gives its planner when, having seen
    ``obstacle_states`` one step apart, it plans afresh at the last of them; and its context."""
    calls = _recording_planner(monkeypatch)
    radii = [0.3] * (len(obstacle_states[0]) // 4)
    shield = PlanningShield([6.0, 0.0], radii, ROBOT, ACCELERATING)
    ctx = context_with(shield, command=[0.0, 0.0], qp_status=[QpStatus.FALLBACK_ESCAPE],
                       robot_state=[0, 0, 0], velocity=[0, 0],
                       obstacle_states=obstacle_states[0])
    for k, states in enumerate(obstacle_states):
        shield.GetInputPort("obstacle_states").FixValue(ctx, states)
        ctx.get_mutable_discrete_state_vector().SetAtIndex(0, 0.0)   # plan afresh
        _update(shield, ctx, k * CONTROL_DT)
    return calls[-1]["centers"], ctx


def _extrapolated(centers, velocities, accelerations=None):
    """What the planner should see: the window's centres, one step on."""
    steps = ACCELERATING.window_knots() * ACCELERATING.knot_steps()
    return extrapolated_centers(
        np.array(centers), np.array(velocities), steps + 1,
        accelerations=None if accelerations is None else np.array(accelerations),
        accel_s=ACCELERATING.accel_s)[1:]


def test_the_plan_sees_the_measured_acceleration(monkeypatch):
    # Two movers, each with a velocity the step before: 0.5 m/s^2 along +y for the first,
    # 0.3 m/s^2 along -x for the second (both below max_accel).
    before = [2.0, 1.0, 0.1, -0.2, 3.0, -1.0, -0.2, 0.0]
    now = [2.0, 1.0, 0.1, -0.2 + 0.5 * CONTROL_DT, 3.0, -1.0, -0.2 - 0.3 * CONTROL_DT, 0.0]
    seen, ctx = _centers_the_plan_sees(monkeypatch, before, now)
    v = [[0.1, -0.2 + 0.5 * CONTROL_DT], [-0.2 - 0.3 * CONTROL_DT, 0.0]]
    expected = _extrapolated([[2.0, 1.0], [3.0, -1.0]], v, [[0.0, 0.5], [-0.3, 0.0]])
    np.testing.assert_allclose(seen, expected, atol=1e-9)
    # The memory holds both movers' velocities now.
    memory = ctx.get_discrete_state_vector().get_value()[-5:]
    np.testing.assert_allclose(memory, list(np.reshape(v, -1)) + [1.0])


def test_a_jump_is_left_out_for_that_mover_only(monkeypatch):
    before = [2.0, 1.0, 0.0, 0.0, 3.0, -1.0, 0.0, 0.0]
    now = [2.0, 1.0, 0.4, 0.0, 3.0, -1.0, 0.0, 0.5 * CONTROL_DT]   # 24 m/s^2, 0.5 m/s^2
    seen, _ = _centers_the_plan_sees(monkeypatch, before, now)
    expected = _extrapolated([[2.0, 1.0], [3.0, -1.0]], [[0.4, 0.0], [0.0, 0.5 * CONTROL_DT]],
                             [[0.0, 0.0], [0.0, 0.5]])
    np.testing.assert_allclose(seen, expected, atol=1e-9)


def test_the_first_step_has_no_acceleration(monkeypatch):
    # 0.01 m/s: differenced against an empty memory it would read as 0.6 m/s^2.
    seen, _ = _centers_the_plan_sees(monkeypatch, [2.0, 0.0, -0.01, 0.0])
    np.testing.assert_allclose(seen, _extrapolated([[2.0, 0.0]], [[-0.01, 0.0]]), atol=1e-12)


def test_a_negative_seed_is_refused():
    with pytest.raises(ValueError, match="seed must be >= 0"):
        PlanningShield([6.0, 0.0], [0.3], ROBOT, QUICK, seed=-1)


def test_after_a_hand_back_the_next_plan_starts_from_a_stop(monkeypatch):
    calls = _recording_planner(monkeypatch)
    shield, ctx = _shield(qp_status=[QpStatus.FALLBACK_ESCAPE])
    _update(shield, ctx, 1.0)
    shield.GetInputPort("qp_status").FixValue(ctx, [QpStatus.SOLVED])
    _update(shield, ctx, 1.0 + CONTROL_DT + QUICK.replan_s)      # handed back
    assert out(shield, ctx, "shield_active")[0] == 0.0
    shield.GetInputPort("qp_status").FixValue(ctx, [QpStatus.FALLBACK_ESCAPE])
    _update(shield, ctx, 1.0 + 2 * CONTROL_DT + QUICK.replan_s)
    assert len(calls) == 2   # the old plan is still in the state, but not its warm start
    np.testing.assert_array_equal(calls[1]["plan"], np.zeros((QUICK.window_knots(), 2)))


def test_the_best_plan_is_the_best_scored_of_all_iterations(monkeypatch):
    # Scripted scores: iteration 0's best scores 10 and its runner-up 5; iteration 1's best
    # scores 7. The plan kept must be iteration 0's best, whose score is not beaten.
    import alphaadj_drake.systems.planning_shield as module

    seen = []

    def scripted(x, candidates, *args):
        seen.append(candidates.copy())
        scores = np.zeros(len(candidates))
        scores[:2] = (10.0, 5.0) if len(seen) == 1 else (7.0, 1.0)
        return scores

    monkeypatch.setattr(module, "window_scores", scripted)
    plan = best_plan(np.zeros(5), np.zeros((4, 2)), np.zeros((61, 0, 2)), np.zeros(0),
                     np.array([6.0, 0.0]), ROBOT, np.random.default_rng(0), knot_steps=15,
                     samples=8, iterations=2, elites=2, clearance_m=0.15)
    np.testing.assert_array_equal(plan, seen[0][0])
    assert not np.array_equal(plan, seen[1][0])
