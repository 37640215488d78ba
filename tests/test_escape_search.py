"""The privileged escape search: its plant model, its witnesses and its verdicts."""

import dataclasses
import math
import sys
from pathlib import Path

import numpy as np
import pytest

from alphaadj_drake.experiments.escape_search import (
    EscapeSearchConfig,
    clearances,
    drive,
    escape_leads,
    search_escape,
)
from alphaadj_drake.params import CONTROL_DT, PlannerParams, RobotParams
from alphaadj_drake.scenarios.schema import Linear, Obstacle, Scenario, SinusoidY, Triggered
from alphaadj_drake.systems.differential_drive_robot import step_differential_drive
from alphaadj_drake.systems.planning_shield import drive_positions

ROBOT = RobotParams()
QUICK_PLANNER = PlannerParams(window_s=4.0, samples=64, iterations=3, elites=8,
                              clearance_m=0.05)
QUICK = EscapeSearchConfig(planner=QUICK_PLANNER)
EXTRAPOLATED = EscapeSearchConfig(planner=QUICK_PLANNER, prediction="constant_velocity")


def _replay(x0, commands):
    """The plant's own step function under the search's commands."""
    states = [np.asarray(x0, float)]
    for c in commands:
        states.append(step_differential_drive(states[-1], c, ROBOT))
    return np.array(states)


def _wrapped(a):
    return np.arctan2(np.sin(a), np.cos(a))


def test_drive_is_the_plant_step_by_step():
    rng = np.random.default_rng(3)
    x0 = np.array([0.4, -0.3, 3.0, 0.2, -0.5])
    commands = rng.uniform(-1.2, 1.2, (4, 6, 2))   # beyond the limits: the clamps act
    states = drive(x0, commands, ROBOT, knot_steps=15)
    assert states.shape == (4, 91, 5)
    for i in range(4):
        replayed = _replay(x0, np.repeat(commands[i], 15, axis=0))
        diff = states[i] - replayed
        diff[:, 2] = _wrapped(diff[:, 2])
        assert np.abs(diff).max() < 1e-9


def test_drive_positions_are_drives_first_two_columns_exactly():
    rng = np.random.default_rng(5)
    x0 = np.array([1.0, 2.0, -2.5, -0.3, 0.4])
    commands = rng.uniform(-1.0, 1.0, (7, 5, 2))
    commands[:, 2, 1] = 0.0   # a straight knot: the other branch of the arc
    np.testing.assert_array_equal(drive_positions(x0, commands, ROBOT, 12),
                                  drive(x0, commands, ROBOT, 12)[..., :2])


def test_drive_refuses_a_lagged_plant():
    with pytest.raises(ValueError, match="lag_tau"):
        drive(np.zeros(5), np.zeros((1, 1, 2)), RobotParams(lag_tau=0.1), 15)


def test_clearances_are_circle_gaps_to_the_nearest_obstacle():
    xy = np.array([[[0.0, 0.0], [1.0, 0.0]]])                      # 1 sample, 2 steps
    centers = np.array([[[1.0, 0.0], [0.0, 3.0]], [[3.0, 0.0], [1.0, 1.0]]])
    radii = np.array([0.2, 0.5])
    got = clearances(xy, centers, radii, robot_radius=0.3)
    np.testing.assert_allclose(got, [[1.0 - 0.5, 1.0 - 0.8]])
    assert np.isinf(clearances(xy, np.zeros((2, 0, 2)), np.zeros(0), 0.3)).all()


def test_clearances_equal_the_norm_of_every_pair_on_random_scenes():
    rng = np.random.default_rng(8)
    xy, centers = rng.normal(0, 2, (5, 9, 2)), rng.normal(0, 2, (9, 4, 2))
    radii = rng.uniform(0.1, 0.5, 4)
    pairs = np.linalg.norm(xy[:, :, None, :] - centers[None], axis=-1) - radii - 0.3
    np.testing.assert_array_equal(clearances(xy, centers, radii, 0.3), pairs.min(axis=-1))


def _head_on(speed):
    """A mover on the robot's path, straight at it (the robot starts at rest)."""
    return Scenario(name="head_on", start=[0.0, 0.0, 0.0], goal=[6.0, 0.0], max_steps=480,
                    obstacles=[Obstacle(name="m", center=[2.5, 0.0], radius=0.3,
                                        motion=Linear(velocity=[-speed, 0.0]))])


def test_a_slow_head_on_mover_is_avoidable_and_the_witness_is_drivable():
    scenario = _head_on(0.3)
    result = search_escape(scenario, ROBOT, QUICK)
    assert result.witness and result.min_clearance_m > 0.0
    # The witness is what the plant does under its commands, and it stays clear.
    replayed = _replay(result.states[0], result.commands)
    diff = replayed - result.states
    diff[:, 2] = _wrapped(diff[:, 2])
    assert np.abs(diff).max() < 1e-9
    t = np.arange(len(replayed)) * CONTROL_DT
    mover = np.stack([2.5 - 0.3 * t, np.zeros_like(t)], axis=1)
    assert (np.linalg.norm(replayed[:, :2] - mover, axis=1) - 0.6).min() > 0.0
    assert np.abs(result.commands[:, 0]).max() <= ROBOT.v_max
    assert np.abs(result.commands[:, 1]).max() <= ROBOT.omega_max


def test_standing_still_would_collide_so_the_search_moves():
    # The check the witness must beat: a robot that stays at rest is hit (at t = 1.9/0.3 s).
    t = np.arange(481) * CONTROL_DT
    assert (np.abs(2.5 - 0.3 * t) - 0.6).min() < 0.0
    result = search_escape(_head_on(0.3), ROBOT, QUICK)
    assert result.witness and np.abs(result.states[:, :2]).max() > 0.3


def test_a_closing_ring_is_not_avoidable():
    # Eight movers on a 1.2 m circle, all heading for the centre at 0.3 m/s.
    angles = np.arange(8) * math.pi / 4
    ring = [Obstacle(name=f"r{j}", center=[1.2 * math.cos(a), 1.2 * math.sin(a)], radius=0.3,
                     motion=Linear(velocity=[-0.3 * math.cos(a), -0.3 * math.sin(a)]))
            for j, a in enumerate(angles)]
    scenario = Scenario(name="ring", goal=[6.0, 0.0], obstacles=ring, max_steps=300)
    result = search_escape(scenario, ROBOT, QUICK)
    assert result.outcome == "collision" and not result.witness
    assert result.first_contact_s == pytest.approx(1.0, abs=0.1)   # (1.2 - 0.9 m) / 0.3 m/s
    assert result.min_clearance_m < 0.0


def test_both_predictions_agree_on_constant_velocity_movers():
    # The extrapolation is the truth for a Linear mover: the same draws give the same run.
    exact = search_escape(_head_on(0.3), ROBOT, QUICK)
    extrapolated = search_escape(_head_on(0.3), ROBOT, EXTRAPOLATED)
    np.testing.assert_array_equal(exact.states, extrapolated.states)


def test_the_extrapolation_is_not_the_future_of_a_sinusoid():
    scenario = Scenario(name="sine", goal=[6.0, 0.0], max_steps=400, obstacles=[
        Obstacle(name="s", center=[2.0, 0.0], radius=0.3,
                 motion=SinusoidY(amplitude=1.2, omega=0.8, phase=0.0))])
    exact = search_escape(scenario, ROBOT, QUICK)
    extrapolated = search_escape(scenario, ROBOT, EXTRAPOLATED)
    assert not np.array_equal(exact.states, extrapolated.states)


def test_the_search_is_deterministic_given_its_seed():
    a = search_escape(_head_on(0.3), ROBOT, QUICK)
    b = search_escape(_head_on(0.3), ROBOT, QUICK)
    np.testing.assert_array_equal(a.states, b.states)


def test_reaching_the_goal_ends_the_search():
    scenario = Scenario(name="empty", goal=[1.5, 0.0], max_steps=600)
    result = search_escape(scenario, ROBOT, QUICK)
    assert result.outcome == "goal" and result.steps < 600
    assert np.hypot(*(result.states[-1, :2] - [1.5, 0.0])) <= scenario.goal_tolerance


def test_leads_start_from_the_rollouts_own_state():
    # A recorded run that stood still until the head-on mover reached it (contact at t = 19/3 s).
    scenario = _head_on(0.3)
    steps = 400
    trajectory = {c: np.zeros(steps + 1) for c in ("x", "y", "psi", "v", "omega")}
    contact = round((1.9 / 0.3) / CONTROL_DT)
    rows = escape_leads(scenario, trajectory, contact, [0.1, 3.0], ROBOT, QUICK)
    assert [r["start_step"] for r in rows] == [contact - 6, contact - 180]
    assert not rows[0]["witness"]      # 3 cm away at 0.3 m/s: nothing gets clear in time
    assert rows[1]["witness"]
    with pytest.raises(ValueError, match="lead"):
        escape_leads(scenario, trajectory, contact, [0.0], ROBOT, QUICK)


@pytest.mark.parametrize("change, field", [
    ({"window_s": 0.0}, "planner.window_s"), ({"samples": 0}, "planner.samples"),
    ({"elites": 500}, "planner.elites"), ({"knot_s": 0.26}, "planner.knot_s"),
    ({"replan_s": 0.3}, "planner.replan_s"), ({"samples": True}, "planner.samples")])
def test_a_bad_planner_names_its_field(change, field):
    planner = PlannerParams(**{**QUICK_PLANNER.__dict__, **change})
    with pytest.raises(ValueError, match=f"escape_search.{field}"):
        search_escape(_head_on(0.3), ROBOT, EscapeSearchConfig(planner=planner))


def test_a_bad_prediction_is_refused():
    with pytest.raises(ValueError, match="prediction"):
        search_escape(_head_on(0.3), ROBOT, EscapeSearchConfig(prediction="psychic"))


def test_triggered_obstacles_and_bad_starts_are_refused():
    triggered = Scenario(name="t", goal=[6.0, 0.0], obstacles=[Obstacle(
        name="p", center=[3.0, 1.0], motion=Triggered(trigger_distance=1.0,
                                                      velocity=[0.0, -0.4], duration=2.0))])
    with pytest.raises(ValueError, match="Triggered"):
        search_escape(triggered, ROBOT, QUICK)
    with pytest.raises(ValueError, match="start_state"):
        search_escape(_head_on(0.3), ROBOT, QUICK, start_state=[0, 0, math.nan, 0, 0])
    with pytest.raises(ValueError, match="start_step"):
        search_escape(_head_on(0.3), ROBOT, QUICK, start_step=480)


# ---- the benchmark's plumbing -------------------------------------------------------------
def _benchmark():
    sys.path.insert(0, str(Path(__file__).resolve().parents[1] / "benchmarks"))
    try:
        import escape_search
        return escape_search
    finally:
        sys.path.pop(0)


def _row(seed, outcome, fast=False, label=None, method="alphaadj"):
    return {"seed": seed, "family": "dense", "start": "close", "outcome": outcome,
            "method": method, "fast_mover": fast, "steps": 100,
            "attribution": {"collision_label": label}}


def test_the_benchmark_searches_the_collisions_of_the_main_method():
    bench = _benchmark()
    data = {"layouts": [_row(1, "goal"), _row(2, "collision", label="struck_while_yielding"),
                        _row(3, "collision", method="fixed_min"), _row(4, "timeout")]}
    assert [r["seed"] for r in bench.collision_rows(data)] == [2]
    assert [r["seed"] for r in bench.collision_rows(data, [4, 1])] == [4, 1]
    with pytest.raises(ValueError, match="5"):
        bench.collision_rows(data, [5])
    with pytest.raises(ValueError, match="layouts"):
        bench.collision_rows({"summary": {}})
    with pytest.raises(ValueError, match="family"):
        bench.collision_rows({"layouts": [{"seed": 1, "outcome": "goal"}]})
    with pytest.raises(ValueError, match="steps"):
        bench.collision_rows({"layouts": [{"seed": 1, "outcome": "goal", "family": "dense",
                                           "start": "plain"}]})
    with pytest.raises(ValueError, match="object"):
        bench.collision_rows({"layouts": [3]})
    with pytest.raises(ValueError, match="layouts"):
        bench.collision_rows([1, 2])
    with pytest.raises(ValueError, match="twice"):
        bench.collision_rows(data, [1, 1])


def test_the_benchmark_counts_witnesses_per_group():
    bench = _benchmark()
    rows = [_row(2, "collision", label="struck_while_yielding"),
            _row(7, "collision", fast=True, label="robot_moving_in")]
    searched = {(2, "exact"): {"witness": True}, (2, "constant_velocity"): {"witness": False},
                (7, "exact"): {"witness": True}, (7, "constant_velocity"): {"witness": True}}
    lines = bench.format_counts(rows, searched)
    assert "  movers never faster than v_max: 1 layouts; witness found: exact 1, " \
           "constant_velocity 0" in lines
    assert "  robot_moving_in: 1 layouts; witness found: exact 1, constant_velocity 1" in lines


@pytest.mark.parametrize("text", ["", "1,x", "0", "1,1", "-2", "nan"])
def test_the_benchmark_refuses_bad_leads(text):
    with pytest.raises(ValueError, match="--leads"):
        _benchmark().parse_leads(text)


def test_the_benchmark_reads_the_runs_params_and_defaults_a_missing_section():
    bench = _benchmark()
    from alphaadj_drake.params import AlphaAdjParams
    record = dataclasses.asdict(AlphaAdjParams())
    record["risk_map"]["gamma"] = 6.0
    del record["shield"]                          # a file from before the section existed
    params = bench.run_params(record)
    assert params.risk_map.gamma == 6.0 and params.shield == AlphaAdjParams().shield
    with pytest.raises(ValueError, match="params.warp"):
        bench.run_params({"warp": {}})
    with pytest.raises(ValueError, match="params.cbf"):
        bench.run_params({"cbf": {"padding": 0.15, "typo": 1}})
    with pytest.raises(ValueError, match="padding"):
        bench.run_params({"cbf": {"padding": -1.0}})
    with pytest.raises(ValueError, match="params.cbf.*object"):
        bench.run_params({"cbf": None})
    with pytest.raises(ValueError, match="'params' must be an object"):
        bench.run_params([1])
    with pytest.raises(ValueError, match="lag_tau"):
        bench.run_params({"robot": {"lag_tau": 0.05}})


def test_the_benchmark_marks_each_lead_and_flags_a_rerun_that_differs():
    bench = _benchmark()
    rows = [_row(2, "collision")]
    lead = [{"witness": False}, {"witness": True}]
    searched = {(2, p): {"rollout_outcome": "collision", "rollout_steps": 100, "leads": lead}
                for p in ("exact", "constant_velocity")}
    text = bench.format_leads(rows, searched, (0.5, 1.0))
    assert "0.5 1" in text and text.count("x ok") == 2 and "differs" not in text
    searched[(2, "exact")]["rollout_steps"] = 99
    assert "(the rerun differs from the file)" in bench.format_leads(rows, searched, (0.5, 1.0))
