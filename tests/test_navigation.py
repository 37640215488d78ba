"""System-level tests of the built AlphaAdj diagram."""

import copy
import math

import numpy as np
import pytest
from fake_backends import ConstantRisk, ScriptedRisk

from alphaadj_drake.diagrams.navigation import build_navigation_diagram, parse_method
from alphaadj_drake.diagrams.rollout import RolloutConfig, run_rollout
from alphaadj_drake.models.oracle import OracleRiskModel
from alphaadj_drake.params import AlphaAdjParams
from alphaadj_drake.scenarios.schema import (
    BUILTIN_SCENARIOS,
    Linear,
    Obstacle,
    Scenario,
    load_scenario,
)


def free_space(goal=(6.0, 1.0), max_steps=1800):
    return Scenario(name="free", start=[0.0, 0.0, 0.0], goal=list(goal), obstacles=[],
                    max_steps=max_steps)


def test_reaches_goal_in_free_space():
    r = run_rollout(RolloutConfig(scenario=free_space(), risk="oracle"))
    m = r.metrics
    assert m["outcome"] == "goal" and m["success"]
    # 6.08 m less the 0.3 m tolerance at <= 0.5 m/s: at least 11.57 s, and not much more.
    assert 11.57 < m["time_to_goal_s"] < 14.0
    assert m["qp_fallback_steps"] == 0
    assert np.max(np.abs(r.trajectory["v"])) <= 0.5 + 1e-12
    assert np.max(np.abs(r.trajectory["omega"])) <= 0.9 + 1e-12


def test_robot_starts_at_rest_and_respects_acceleration_limit():
    r = run_rollout(RolloutConfig(scenario=free_space(), risk="oracle"))
    v = r.trajectory["v"]
    assert v[0] == 0.0
    accel = np.diff(v) * 60.0
    assert np.max(np.abs(accel)) <= AlphaAdjParams().robot.accel_max + 1e-9


@pytest.mark.parametrize("method", ["alphaadj", "fixed_min"])
def test_head_on_keeps_barrier_non_negative_with_oracle(method):
    r = run_rollout(RolloutConfig(scenario="frontal", method=method, risk="oracle", seed=3))
    assert r.metrics["outcome"] != "collision"
    assert np.min(r.trajectory["h_min"]) >= 0.0
    if method == "alphaadj":
        assert r.metrics["success"]


def test_stale_risk_forces_the_hard_cap():
    params = AlphaAdjParams()
    params.latency.cv = 0.0
    r = run_rollout(RolloutConfig(scenario="frontal", risk="oracle", latency="modeled:2.0",
                                  params=params))
    t = r.trajectory
    assert np.all(t["stale"] == 1.0), "2 s answers with T_stale = 1.5 s are always stale"
    np.testing.assert_array_equal(t["alpha_final"], t["alpha_cap_hard"])
    assert r.metrics["vlm_valid"] > 0, "answers did arrive, they were just too old"


def test_dead_backend_goes_stale_and_falls_back_to_hard_cap():
    scenario = load_scenario("frontal")
    model = ScriptedRisk([], default=None)  # never a valid estimate
    r = run_rollout(RolloutConfig(scenario=scenario, risk="scripted"), risk_model=model)
    t = r.trajectory
    assert r.metrics["vlm_valid"] == 0 and r.metrics["vlm_invalid"] > 10
    np.testing.assert_array_equal(t["alpha_final"], t["alpha_cap_hard"])
    assert r.metrics["outcome"] != "collision"


def test_same_seed_gives_bit_identical_trajectory():
    cfg = RolloutConfig(scenario="dynamic", risk="oracle", seed=7)
    a, b = run_rollout(cfg), run_rollout(copy.deepcopy(cfg))
    assert a.trajectory.keys() == b.trajectory.keys()
    for k in a.trajectory:
        assert np.array_equal(a.trajectory[k], b.trajectory[k], equal_nan=True), k
    c = run_rollout(RolloutConfig(scenario="dynamic", risk="oracle", seed=8))
    assert not np.array_equal(a.trajectory["x"][:600], c.trajectory["x"][:600])


@pytest.mark.parametrize("name", BUILTIN_SCENARIOS)
def test_every_builtin_scenario_builds_and_simulates(name):
    r = run_rollout(RolloutConfig(scenario=name, risk="oracle"))
    assert r.metrics["steps"] > 100
    assert r.metrics["outcome"] in ("goal", "collision", "timeout")


def test_exported_ports_carry_the_paper_names():
    h = build_navigation_diagram(load_scenario("frontal"), "alphaadj", OracleRiskModel())
    for name in ("u_nom", "u_safe", "alpha_vlm", "alpha_cap_soft", "alpha_cap_hard",
                 "alpha_final", "risk", "stale"):
        assert h.output(name) is not None
    ctx = h.diagram.CreateDefaultContext()
    assert h.output("alpha_final").Eval(ctx).shape == (1,)
    np.testing.assert_allclose(h.output("u_nom").Eval(ctx), [0.5, 0.0], atol=1e-3)


def test_no_cap_uses_alpha_vlm_and_fixed_methods_use_their_alpha():
    model = ConstantRisk(0.0)
    r = run_rollout(RolloutConfig(scenario="frontal", method="no_cap"), risk_model=model)
    t = r.trajectory
    np.testing.assert_array_equal(t["alpha_final"], t["alpha_vlm"])
    r = run_rollout(RolloutConfig(scenario="frontal", method="fixed:0.25"),
                    risk_model=ConstantRisk(0.0))
    assert np.all(r.trajectory["alpha_final"] == 0.25)


def test_fresh_estimates_pass_through_the_soft_cap():
    model = ConstantRisk(0.0)  # alpha_vlm = alpha_max: the soft cap must bind
    r = run_rollout(RolloutConfig(scenario="frontal", latency="modeled:0.05"), risk_model=model)
    t = r.trajectory
    fresh = t["stale"] == 0.0
    assert fresh.mean() > 0.95
    np.testing.assert_array_equal(t["alpha_final"][fresh],
                                  np.minimum(t["alpha_vlm"], t["alpha_cap_soft"])[fresh])
    assert np.all(t["alpha_final"][fresh] <= t["alpha_cap_soft"][fresh])


@pytest.mark.parametrize("field,value,message", [
    ("method", "bogus", "unknown method"),
    ("method", "fixed:-1", "fixed:"),
    ("method", "fixed:nan", "fixed:"),
    ("scenario", "nowhere", "unknown scenario"),
    ("scenario", "/tmp/does_not_exist.yaml", "does not exist"),
    ("env", "moon", "env must be one of"),
    ("risk", "crystal-ball", "unknown risk backend"),
    ("latency", "sometimes", "unknown latency"),
    ("seed", -1, "seed must be"),
])
def test_bad_input_names_the_field(field, value, message):
    cfg = RolloutConfig(scenario="frontal")
    setattr(cfg, field, value)
    with pytest.raises(ValueError, match=message):
        run_rollout(cfg)


@pytest.mark.parametrize("block,field,value", [
    ("robot", "v_max", -0.5), ("robot", "radius", math.nan), ("cap", "m_safe", 0.0),
    ("cap", "alpha_near_hard", 5.0), ("risk_map", "gamma", math.inf),
    ("fusion", "t_stale", -1.0), ("latency", "drop_prob", 1.5), ("cbf", "padding", math.nan),
])
def test_bad_parameter_names_the_field(block, field, value):
    params = AlphaAdjParams()
    setattr(getattr(params, block), field, value)
    with pytest.raises(ValueError, match=rf"{block}\.{field}"):
        run_rollout(RolloutConfig(scenario="frontal", params=params))


def test_method_parsing():
    p = AlphaAdjParams()
    assert parse_method("fixed_min", p).fixed_alpha == p.risk_map.alpha_min
    assert parse_method("fixed_max", p).fixed_alpha == p.risk_map.alpha_max
    assert parse_method("fixed:0.3", p).fixed_alpha == 0.3
    assert parse_method("no_cap", p).fusion == "no_cap"


def test_moving_obstacle_term_makes_the_robot_give_way():
    # An obstacle drives at a nearly parked robot: with the velocity term the CBF backs away early.
    def run(use_velocity):
        scenario = Scenario(name="ram", start=[0.0, 0.0, 0.0], goal=[-3.0, 0.0], goal_tolerance=0.1,
                            obstacles=[Obstacle(center=[2.0, 0.0], radius=0.3,
                                                motion=Linear(velocity=[-0.3, 0.0]))],
                            max_steps=240)
        p = AlphaAdjParams()
        p.cbf.use_obstacle_velocity = use_velocity
        p.nominal.gain = 0.01  # the nominal barely moves
        return run_rollout(RolloutConfig(scenario=scenario, randomize=False, params=p),
                           risk_model=ConstantRisk(0.5)).trajectory
    with_term, without = run(True), run(False)
    assert np.min(with_term["u_safe_x"]) < np.min(without["u_safe_x"]) - 0.1
    assert np.min(with_term["clearance_m"]) > np.min(without["clearance_m"])


def test_fixed_methods_skip_the_unused_risk_without_changing_the_motion():
    cfg = RolloutConfig(scenario="cluttered", method="fixed:1.5", risk="oracle", seed=2)
    skipped = run_rollout(cfg)
    cfg.skip_unused_risk = False
    full = run_rollout(cfg)
    assert skipped.metrics["vlm_valid"] == 0 and full.metrics["vlm_valid"] > 0
    for k in ("x", "y", "psi", "u_safe_x", "u_safe_y", "alpha_final"):
        assert np.array_equal(skipped.trajectory[k], full.trajectory[k]), k
