"""Holes that mutation testing found in the systems' tests (tools/mutation.py).

Each test pins a behaviour a surviving mutant changed: port sizes, both sides of each bound,
validation messages, and the kinematics on their own (not against the function they wrap).
"""

import math
import re
import threading

import numpy as np
import pytest
from system_ports import context_with, out

from alphaadj_drake.params import CONTROL_DT, CapParams, NominalParams, RiskMapParams, RobotParams
from alphaadj_drake.systems import obstacle_source as osrc
from alphaadj_drake.systems.alpha_cap import AlphaCap, alpha_cap, speed_scale
from alphaadj_drake.systems.alpha_fusion import AlphaFusion, fuse_cap_only
from alphaadj_drake.systems.differential_drive_robot import (
    DifferentialDriveRobot,
    step_differential_drive,
)
from alphaadj_drake.systems.nominal_controller import (
    NominalController,
    circulate,
    nominal_velocity,
)
from alphaadj_drake.systems.risk_to_alpha import RiskToAlpha
from alphaadj_drake.systems.safety_geometry import SafetyGeometry, barrier_values, closest_geometry

K = osrc.OBSTACLE_STATE_SIZE



def ports(system, kind):
    n = system.num_input_ports() if kind == "in" else system.num_output_ports()
    get = system.get_input_port if kind == "in" else system.get_output_port
    return {get(i).get_name(): get(i).size() for i in range(n)}


SYSTEMS = {
    "AlphaCap": (lambda: AlphaCap(CapParams()),
                 {"margin": 1, "speed": 1}, {"alpha_cap_soft": 1, "alpha_cap_hard": 1}),
    "RiskToAlpha": (lambda: RiskToAlpha(RiskMapParams()), {"risk": 1}, {"alpha_vlm": 1}),
    "AlphaFusion": (lambda: AlphaFusion(1.5),
                    {"alpha_vlm": 1, "alpha_cap_soft": 1, "alpha_cap_hard": 1, "t_vlm": 1},
                    {"alpha_final": 1, "stale": 1}),
    "SafetyGeometry": (lambda: SafetyGeometry([0.4, 0.2], 0.3, 0.15),
                       {"robot_state": 3, "velocity": 2, "obstacle_states": 2 * K},
                       {"margin": 1, "h_min": 1, "clearance": 1, "speed": 1}),
    "NominalController": (lambda: NominalController(NominalParams(), [5.0, 0.0], [0.4, 0.2, 1.0]),
                          {"robot_state": 3, "obstacle_states": 3 * K}, {"u_nom": 2}),
    "DifferentialDriveRobot": (lambda: DifferentialDriveRobot(RobotParams(), [0.0, 0.0, 0.0]),
                               {"command": 2},
                               {"state": 3, "velocity": 2, "planar_velocity": 2}),
}


@pytest.mark.parametrize("name", SYSTEMS)
def test_ports_have_the_documented_names_and_sizes(name):
    make, inputs, outputs = SYSTEMS[name]
    system = make()
    assert ports(system, "in") == inputs
    assert ports(system, "out") == outputs


# --- alpha_cap ---------------------------------------------------------------------------

def test_speed_scale_reads_a_nan_speed_as_v_ref():
    assert speed_scale(math.nan, 1.0, 0.5) == 0.5
    assert speed_scale(math.nan, 3.0, 0.4) == 0.25
    assert speed_scale(math.inf, 1.0, 0.5) == 0.5


def test_alpha_cap_system_outputs_soft_and_hard_floors_and_the_formula():
    p = CapParams()
    system = AlphaCap(p)
    kw = dict(alpha_far=p.alpha_far, m_safe=p.m_safe, gamma_c=p.gamma_c, g_v=p.g_v,
              v_ref=p.v_ref)
    for m, v in ((0.0, 0.3), (1.2, 0.2), (2.0, 0.0), (10.0, 0.5)):
        ctx = context_with(system, margin=m, speed=v)
        soft, hard = out(system, ctx, "alpha_cap_soft")[0], out(system, ctx, "alpha_cap_hard")[0]
        assert soft == alpha_cap(m, v, alpha_near=p.alpha_near_soft, **kw)
        assert hard == alpha_cap(m, v, alpha_near=p.alpha_near_hard, **kw)
    ctx = context_with(system, margin=0.0, speed=0.3)  # on the boundary: each its own floor
    assert out(system, ctx, "alpha_cap_soft")[0] == p.alpha_near_soft
    assert out(system, ctx, "alpha_cap_hard")[0] == p.alpha_near_hard


# --- alpha_fusion ------------------------------------------------------------------------

def test_fuse_cap_only_ignores_risk():
    assert fuse_cap_only(5.0, 1.0, stale=False) == 5.0
    assert fuse_cap_only(5.0, 1.0, stale=True) == 1.0


@pytest.mark.parametrize("t_vlm, expected", [(9.0, 1.2), (8.5, 1.2), (8.4, 0.3),
                                             (-np.inf, 0.3)])
def test_alpha_fusion_cap_only_uses_the_soft_cap_fresh_and_the_hard_cap_stale(t_vlm, expected):
    system = AlphaFusion(1.5, method="cap_only")
    ctx = context_with(system, alpha_vlm=0.1, alpha_cap_soft=1.2, alpha_cap_hard=0.3,
                       t_vlm=t_vlm)
    ctx.SetTime(10.0)
    assert out(system, ctx, "alpha_final")[0] == expected
    assert out(system, ctx, "stale")[0] == float(expected == 0.3)


@pytest.mark.parametrize("t_stale", [0.0, -1.0, math.nan, math.inf, -math.inf])
def test_alpha_fusion_rejects_a_t_stale_that_is_not_finite_and_positive(t_stale):
    with pytest.raises(ValueError, match=r"fusion\.t_stale must be a finite number > 0"):
        AlphaFusion(t_stale)


@pytest.mark.parametrize("t_stale", [1e-3, 0.5, 1.0])
def test_alpha_fusion_accepts_small_positive_t_stale(t_stale):
    system = AlphaFusion(t_stale)
    ctx = context_with(system, alpha_vlm=2.0, alpha_cap_soft=3.0, alpha_cap_hard=0.3,
                       t_vlm=1.0)
    ctx.SetTime(1.0 + t_stale)
    assert out(system, ctx, "stale")[0] == 0.0
    ctx.SetTime(1.0 + 1.01 * t_stale)
    assert out(system, ctx, "stale")[0] == 1.0


def test_alpha_fusion_rejects_an_unknown_method_by_name():
    with pytest.raises(ValueError, match=r"AlphaFusion method must be one of .*'cap_onyl'"):
        AlphaFusion(1.5, method="cap_onyl")


# --- differential_drive_robot: the kinematics on their own -------------------------------

FAST = RobotParams(accel_max=1e3, yaw_accel_max=1e3)  # the speed clamps bind, not the ramps


def step(x, command, p=FAST, dt=CONTROL_DT):
    return step_differential_drive(np.asarray(x, float), np.asarray(command, float), p, dt)


@pytest.mark.parametrize("v_cmd, v", [(9.0, 0.5), (-9.0, -0.5), (0.3, 0.3), (-0.2, -0.2)])
def test_forward_speed_is_clamped_on_both_sides(v_cmd, v):
    assert step([0, 0, 0, 0, 0], [v_cmd, 0.0])[3] == pytest.approx(v, abs=1e-12)


@pytest.mark.parametrize("w_cmd, w", [(9.0, 0.9), (-9.0, -0.9), (0.4, 0.4), (-0.7, -0.7)])
def test_yaw_rate_is_clamped_on_both_sides(w_cmd, w):
    assert step([0, 0, 0, 0, 0], [0.0, w_cmd])[4] == pytest.approx(w, abs=1e-12)


def test_acceleration_limits_bind_up_and_down():
    p = RobotParams()
    dv, dw = p.accel_max * CONTROL_DT, p.yaw_accel_max * CONTROL_DT
    x = step([0, 0, 0, 0, 0], [0.5, 0.9], p)
    assert x[3] == pytest.approx(dv) and x[4] == pytest.approx(dw)
    x = step([0, 0, 0, 0.4, 0.5], [-0.5, -0.9], p)
    assert x[3] == pytest.approx(0.4 - dv) and x[4] == pytest.approx(0.5 - dw)
    x = step([0, 0, 0, 0.4, 0.5], [0.4 + dv / 2, 0.5 - dw / 2], p)  # within reach: exact
    assert x[3] == pytest.approx(0.4 + dv / 2) and x[4] == pytest.approx(0.5 - dw / 2)


@pytest.mark.parametrize("bad", [math.nan, math.inf, -math.inf])
def test_a_non_finite_command_is_a_stop(bad):
    for command in ([bad, 0.3], [0.3, bad]):
        x = step([1.0, 2.0, 0.5, 0.4, -0.6], command)
        assert x[3] == 0.0 and x[4] == 0.0


def test_first_order_lag_moves_a_fraction_of_the_way():
    tau = 0.1
    k = 1.0 - math.exp(-CONTROL_DT / tau)
    p = RobotParams(accel_max=1e3, yaw_accel_max=1e3, lag_tau=tau)
    x = step([0, 0, 0, 0.1, 0.2], [0.5, -0.4], p)
    assert x[3] == pytest.approx(0.1 + k * 0.4) and x[4] == pytest.approx(0.2 - k * 0.6)


def test_straight_motion_follows_the_heading():
    psi = 0.7
    x = step([1.0, -1.0, psi, 0.5, 0.0], [0.5, 0.0])
    d = 0.5 * CONTROL_DT
    np.testing.assert_allclose(x[:3], [1.0 + d * math.cos(psi), -1.0 + d * math.sin(psi), psi],
                               atol=1e-15)


@pytest.mark.parametrize("psi", [0.0, 1.1, -2.5])
def test_arc_motion_stays_on_the_circle_of_radius_v_over_omega(psi):
    v, w = 0.5, 0.9
    x = step([0.3, 0.4, psi, v, w], [v, w])
    r = v / w
    center = np.array([0.3 - r * math.sin(psi), 0.4 + r * math.cos(psi)])
    assert np.linalg.norm(x[:2] - center) == pytest.approx(r, rel=1e-12)
    psi_next = psi + w * CONTROL_DT
    np.testing.assert_allclose(x[:2], center + r * np.array([math.sin(psi_next),
                                                             -math.cos(psi_next)]), atol=1e-14)
    assert x[2] == pytest.approx(psi_next)


@pytest.mark.parametrize("psi, w", [(math.pi - 1e-3, 0.9), (-math.pi + 1e-3, -0.9)])
def test_heading_is_wrapped_to_minus_pi_pi(psi, w):
    x = step([0, 0, psi, 0.2, w], [0.2, w])
    raw = psi + w * CONTROL_DT
    assert -math.pi <= x[2] <= math.pi
    assert x[2] == pytest.approx(raw - math.copysign(2 * math.pi, raw), abs=1e-12)
    assert abs(x[2] - raw) > math.pi  # it did wrap


def test_robot_rejects_bad_params_and_starts_at_rest_at_its_pose():
    with pytest.raises(ValueError, match=r"robot\.v_max"):
        DifferentialDriveRobot(RobotParams(v_max=0.0), [0.0, 0.0, 0.0])
    robot = DifferentialDriveRobot(RobotParams(), [1.0, 2.0, 0.5, 99.0])
    ctx = context_with(robot, command=[0.0, 0.0])
    np.testing.assert_array_equal(out(robot, ctx, "state"), [1.0, 2.0, 0.5])
    np.testing.assert_array_equal(out(robot, ctx, "velocity"), [0.0, 0.0])
    robot.set_pose(ctx, [0.0, 0.0, math.pi / 2], (0.4, 0.0))
    np.testing.assert_allclose(out(robot, ctx, "planar_velocity"), [0.0, 0.4], atol=1e-15)
    robot.set_pose(ctx, [0.0, 0.0, 0.0])
    np.testing.assert_array_equal(out(robot, ctx, "velocity"), [0.0, 0.0])


# --- nominal_controller --------------------------------------------------------------------

def test_nominal_velocity_is_the_gain_times_the_error_below_v_max():
    np.testing.assert_allclose(nominal_velocity(np.array([1.0, 0.5]), np.array([1.2, 0.4]),
                                                2.0, 0.5), [0.4, -0.2])
    np.testing.assert_allclose(nominal_velocity(np.array([0.0, 0.0]), np.array([0.3, 0.4]),
                                                1.0, 0.5), [0.3, 0.4])  # exactly v_max


def test_nominal_velocity_is_scaled_to_v_max_along_the_error():
    u = nominal_velocity(np.array([0.0, 0.0]), np.array([3.0, -4.0]), 1.0, 0.5)
    np.testing.assert_allclose(u, [0.3, -0.4], atol=1e-15)
    u = nominal_velocity(np.array([0.0, 0.0]), np.array([3.0, -4.0]), 0.2, 2.0)
    np.testing.assert_allclose(u, [0.6, -0.8], atol=1e-15)  # 1.0 m/s < v_max: not scaled
    for bad in (np.array([np.nan, 0.0]), np.array([np.inf, 0.0])):
        np.testing.assert_array_equal(nominal_velocity(np.zeros(2), bad, 1.0, 0.5), [0.0, 0.0])


def _bend(u, p, centers, radii, gain=0.4, influence=1.5):
    return circulate(np.asarray(u, float), np.asarray(p, float), np.asarray(centers, float),
                     np.asarray(radii, float), gain, influence)


def _expected_bend(u, n, clearance, gain=0.4, influence=1.5):
    """u / |u| + w side n_perp, scaled back to |u|: side = +1 with the obstacle on u's left."""
    u, n = np.asarray(u, float), np.asarray(n, float) / np.linalg.norm(n)
    side = 1.0 if u[0] * n[1] - u[1] * n[0] >= 0.0 else -1.0
    w = gain * (1.0 - max(0.0, clearance) / influence)
    b = u / np.linalg.norm(u) + w * side * np.array([n[1], -n[0]])
    return np.linalg.norm(u) * b / np.linalg.norm(b)


def test_circulate_bends_around_an_obstacle_ahead_keeping_the_speed():
    u = np.array([0.5, 0.0])
    got = _bend(u, [0, 0], [[1.0, 0.2]], [0.5])
    dist = math.hypot(1.0, 0.2)
    np.testing.assert_allclose(got, _expected_bend(u, [1.0, 0.2], dist - 0.5), atol=1e-12)
    assert got[1] < 0.0, "an obstacle on the left is passed on its right"
    assert np.linalg.norm(got) == pytest.approx(0.5)
    mirrored = _bend(u, [0, 0], [[1.0, -0.2]], [0.5])
    np.testing.assert_allclose(mirrored, [got[0], -got[1]], atol=1e-12)


def test_circulate_weight_is_full_inside_the_barrier_and_zero_at_the_influence_edge():
    u = np.array([0.5, 0.0])
    inside = _bend(u, [0, 0], [[1.0, 0.1]], [1.2])  # clearance < 0: weight = gain
    np.testing.assert_allclose(inside, _expected_bend(u, [1.0, 0.1], -1.0), atol=1e-12)
    assert not np.allclose(inside, _expected_bend(u, [1.0, 0.1], 0.2))
    edge = _bend(u, [0, 0], [[2.0, 0.0]], [0.5 + 1e-12], influence=1.5)  # clearance ~ range
    np.testing.assert_allclose(edge, u, atol=1e-9)


@pytest.mark.parametrize("case", ["behind", "far", "zero_gain", "stopped", "none", "at_center"])
def test_circulate_leaves_u_alone(case):
    u, p, c, r, gain = [0.5, 0.0], [0.0, 0.0], [[1.0, 0.2]], [0.5], 0.4
    if case == "behind":
        c = [[-1.0, 0.2]]
    elif case == "far":
        c = [[3.0, 0.2]]  # clearance 2.5 > 1.5
    elif case == "zero_gain":
        gain = 0.0
    elif case == "stopped":
        u = [0.0, 0.0]
    elif case == "none":
        c, r = np.zeros((0, 2)), []
    elif case == "at_center":
        c = [[0.0, 0.0]]
    got = _bend(u, p, c, r, gain=gain)
    np.testing.assert_array_equal(got, u)


def test_circulate_picks_the_obstacle_with_the_least_clearance():
    u = np.array([0.5, 0.0])
    near, far = [[1.0, 0.3]], [[1.4, -0.3]]
    both = _bend(u, [0, 0], near + far, [0.5, 0.5])
    np.testing.assert_allclose(both, _bend(u, [0, 0], near, [0.5]), atol=1e-12)
    both = _bend(u, [0, 0], far + near, [0.5, 0.5])
    np.testing.assert_allclose(both, _bend(u, [0, 0], near, [0.5]), atol=1e-12)


def test_nominal_controller_bends_only_with_obstacles_and_a_positive_gain():
    goal = [5.0, 0.0]
    x = [0.0, 0.0, 0.0]
    obstacles = np.array([1.0, 0.2, 0.0, 0.0])
    bent = NominalController(NominalParams(), goal, [0.2], 0.3)
    u = out(bent, context_with(bent, robot_state=x, obstacle_states=obstacles), "u_nom")
    np.testing.assert_allclose(u, _bend([0.5, 0.0], [0, 0], [[1.0, 0.2]], [0.5]), atol=1e-12)
    plain = NominalController(NominalParams(circulation_gain=0.0), goal, [0.2], 0.3)
    u = out(plain, context_with(plain, robot_state=x, obstacle_states=obstacles), "u_nom")
    np.testing.assert_array_equal(u, [0.5, 0.0])
    with pytest.raises(ValueError, match=r"nominal\.gain"):
        NominalController(NominalParams(gain=0.0), goal)


# --- safety_geometry -----------------------------------------------------------------------

def test_closest_geometry_exact_values_and_per_obstacle_radii():
    p = [0.0, 0.0]
    centers = [[3.0, 4.0], [0.0, -2.0]]  # distances 5 and 2
    m, h, c = closest_geometry(p, centers, [1.0, 0.5], [0.8, 0.25])
    assert (m, h, c) == (1.5, 3.75, 1.75)
    m, h, c = closest_geometry(p, centers, 1.0, 0.5)  # a scalar radius for all
    assert (m, h, c) == (1.0, 3.0, 1.5)
    m, h, c = closest_geometry(p, [[0.0, 0.0]], [1.0], [0.5])  # inside: negative
    assert (m, h, c) == (-1.0, -1.0, -0.5)
    assert closest_geometry(p, np.zeros((0, 2)), [], []) == (math.inf, math.inf, math.inf)
    assert all(math.isnan(x) for x in closest_geometry([math.nan, 0.0], centers, 1.0, 0.5))


def test_barrier_values_are_squared_distance_minus_squared_radius():
    np.testing.assert_allclose(barrier_values([1.0, 1.0, 0.3], [[4.0, 5.0], [1.0, 0.0]],
                                              [2.0, 0.5]), [21.0, 0.75])


def test_safety_geometry_outputs_exact_values_and_speed_magnitude():
    system = SafetyGeometry([0.4, 0.1], 0.3, 0.3)
    obstacles = np.zeros(2 * K)
    obstacles[0:2], obstacles[K:K + 2] = [3.0, 4.0], [0.0, -2.0]
    ctx = context_with(system, robot_state=[0.0, 0.0, 1.0], velocity=[-0.25, 0.7],
                       obstacle_states=obstacles)
    assert out(system, ctx, "margin")[0] == pytest.approx(1.3)
    assert out(system, ctx, "h_min")[0] == pytest.approx(4.0 - 0.49)
    assert out(system, ctx, "clearance")[0] == pytest.approx(1.6)
    assert out(system, ctx, "speed")[0] == 0.25


# --- async_risk_estimator: the in-flight bound -----------------------------------------------

def _estimator_run(max_in_flight: int, latency_s: float, steps: int):
    from fake_backends import ConstantRisk
    from pydrake.systems.analysis import Simulator

    from alphaadj_drake.params import LatencyParams, QueryParams
    from alphaadj_drake.systems.async_risk_estimator import AsyncRiskEstimator

    est = AsyncRiskEstimator(ConstantRisk(0.3), query=QueryParams(every_n_steps=30),
                             latency=LatencyParams(mode="modeled", mean_s=latency_s, cv=0.0,
                                                   max_in_flight=max_in_flight),
                             obstacle_radii=[], robot_radius=0.3)
    ctx = context_with(est, robot_state=[0, 0, 0], velocity=[0.2, 0], planar_velocity=[0.2, 0],
                       obstacle_states=np.zeros(0), h_min=[4.0])
    Simulator(est, ctx).AdvanceTo(steps * CONTROL_DT + 1e-9)
    return est.counters(ctx), est.request_log(ctx)[:, 0]


@pytest.mark.parametrize("k", [1, 2, 3])
def test_at_most_max_in_flight_requests_are_outstanding(k):
    counters, t_captured = _estimator_run(k, 1.2, 150)
    submitted = []
    for t in np.arange(6) * 0.5:  # frames at 0, 0.5, ..., 2.5 s
        if sum(t < s + 1.2 for s in submitted) < k:
            submitted.append(t)
    np.testing.assert_allclose(t_captured[:len(submitted)], submitted, atol=1e-9)
    assert counters.requests == len(submitted)
    assert counters.skipped_busy == 6 - len(submitted)


# --- obstacle_source: the packing helpers -------------------------------------------------

def test_pack_and_unpack_obstacle_states_round_trip():
    centers, vel = np.array([[1.0, 2.0], [3.0, 4.0]]), np.array([[0.1, 0.2], [0.3, 0.4]])
    packed = osrc.pack_obstacle_states(centers, vel)
    np.testing.assert_array_equal(packed, [1.0, 2.0, 0.1, 0.2, 3.0, 4.0, 0.3, 0.4])
    c, v = osrc.unpack_obstacle_states(packed)
    np.testing.assert_array_equal(c, centers)
    np.testing.assert_array_equal(v, vel)
    c, v = osrc.unpack_obstacle_states([])
    assert c.shape == (0, 2) and v.shape == (0, 2)


def test_per_obstacle_repeats_a_scalar_and_lists_an_array():
    assert osrc.per_obstacle(0.5, 3) == [0.5, 0.5, 0.5]
    assert osrc.per_obstacle(np.float64(2), 2) == [2.0, 2.0]
    assert osrc.per_obstacle([1, 2], 2) == [1.0, 2.0]
    assert all(type(x) is float for x in osrc.per_obstacle(np.array([1, 2]), 2))


def test_obstacle_source_says_which_input_a_triggered_obstacle_needs():
    from pydrake.systems.analysis import Simulator

    from alphaadj_drake.scenarios.schema import Obstacle, Triggered

    src = osrc.ObstacleSource([Obstacle(center=[5.0, 1.0], motion=Triggered(
        trigger_distance=1.0, velocity=[0.0, -0.4], duration=2.0))])
    with pytest.raises(RuntimeError) as info:
        Simulator(src).AdvanceTo(0.1)
    assert str(info.value) == ("ObstacleSource has a !Triggered obstacle, so its robot_state "
                               "input must be connected (to the robot's state output)")


# --- unicycle_command: the heading error is wrapped ----------------------------------------

def _unicycle(u, psi, mode="heading"):
    from alphaadj_drake.params import UnicycleParams
    from alphaadj_drake.systems.unicycle_command import velocity_to_unicycle

    return velocity_to_unicycle(np.asarray(u, float), psi, UnicycleParams(mode=mode))


@pytest.mark.parametrize("psi, angle", [(3.0, -3.0), (-3.0, 3.0), (0.2, 0.2 + 2 * math.pi - 0.1),
                                        (math.pi, -math.pi + 0.05)])
def test_heading_mode_turns_the_short_way_across_plus_minus_pi(psi, angle):
    u = 0.4 * np.array([math.cos(angle), math.sin(angle)])
    err = math.remainder(angle - psi, 2 * math.pi)
    assert abs(err) < 0.5
    v, omega = _unicycle(u, psi)
    assert omega == pytest.approx(2.5 * err, abs=1e-12)
    assert v == pytest.approx(0.4 * math.cos(err), abs=1e-12)


def test_heading_mode_drives_the_part_along_the_heading_and_never_reverses():
    v, omega = _unicycle([0.3, 0.3], 0.0)  # 45 degrees left
    assert v == pytest.approx(0.3) and omega == pytest.approx(2.5 * math.pi / 4)
    v, omega = _unicycle([-0.4, 1e-3], 0.0)  # behind: turn in place
    assert v == 0.0 and omega == pytest.approx(2.5 * math.atan2(1e-3, -0.4))
    np.testing.assert_array_equal(_unicycle([1e-10, 0.0], 0.3), [0.0, 0.0])
    for bad in ([math.nan, 0.1], [0.1, math.inf]):
        np.testing.assert_array_equal(_unicycle(bad, 0.3), [0.0, 0.0])
    np.testing.assert_array_equal(_unicycle([0.1, 0.1], math.nan), [0.0, 0.0])


def test_reversible_mode_backs_toward_a_u_behind():
    v, omega = _unicycle([-0.4, -0.1], 0.0, mode="reversible")
    err = math.atan2(-0.1, -0.4)
    assert v == pytest.approx(0.4123105625617661 * math.cos(err)) and v < 0.0
    assert omega == pytest.approx(2.5 * (err + math.pi))
    v, omega = _unicycle([0.0, 0.4], 0.0, mode="reversible")  # exactly abeam: the front turns
    assert abs(v) < 1e-12 and omega == pytest.approx(2.5 * math.pi / 2)
    v, omega = _unicycle([0.4, 0.1], 0.0, mode="reversible")  # ahead: as 'heading'
    np.testing.assert_allclose([v, omega], _unicycle([0.4, 0.1], 0.0), atol=1e-15)


# --- cbf_qp_controller: the speed bound on both sides --------------------------------------

@pytest.mark.parametrize("u_nom", [[0.9, 0.0], [-0.6, 0.6], [0.0, -2.0]])
def test_qp_never_returns_more_than_v_max_even_when_every_barrier_holds(u_nom):
    from alphaadj_drake.systems.cbf_qp_controller import CbfQp, solve_cbf_qp

    qp = CbfQp(1, 0.5)
    u, status = solve_cbf_qp(qp, np.zeros(2), np.asarray(u_nom, float), np.array([[20.0, 20.0]]),
                             np.zeros((1, 2)), np.array([0.5]), 1.0)
    assert np.linalg.norm(u) <= 0.5 * (1.0 + 1e-6)
    assert np.linalg.norm(u) == pytest.approx(0.5, rel=1e-4)
    direction = np.asarray(u_nom) / np.linalg.norm(u_nom)
    np.testing.assert_allclose(u / np.linalg.norm(u), direction, atol=1e-4)
    inside = 0.3 * direction  # below v_max and safe: returned as it is
    u, _ = solve_cbf_qp(qp, np.zeros(2), inside, np.array([[20.0, 20.0]]), np.zeros((1, 2)),
                        np.array([0.5]), 1.0)
    np.testing.assert_allclose(u, inside, atol=1e-9)


def test_closest_geometry_refuses_radii_that_do_not_match_the_obstacles():
    with pytest.raises(ValueError):
        closest_geometry([0.0, 0.0], [[1.0, 0.0], [2.0, 0.0]], [0.5, 0.5, 0.5], 0.3)
    with pytest.raises(ValueError):
        closest_geometry([0.0, 0.0], [[1.0, 0.0], [2.0, 0.0]], 0.5, [0.3])


class _Counting:
    """Wraps a cache entry or an input port and counts its Eval calls."""

    def __init__(self, inner):
        self.inner, self.calls = inner, 0

    def Eval(self, context):
        self.calls += 1
        return self.inner.Eval(context)

    def __getattr__(self, name):
        return getattr(self.inner, name)


def test_safety_geometry_recomputes_only_on_the_inputs_each_output_reads():
    system = SafetyGeometry([0.4], 0.3, 0.15)
    system._geometry = geometry = _Counting(system._geometry)
    system._velocity = velocity = _Counting(system._velocity)
    ctx = context_with(system, robot_state=[0.0, 0.0, 0.0], velocity=[0.2, 0.0],
                       obstacle_states=np.r_[2.0, 0.0, np.zeros(K - 2)])
    names = ("margin", "h_min", "clearance")
    first = [out(system, ctx, n)[0] for n in names]
    assert out(system, ctx, "speed")[0] == 0.2
    calls = geometry.calls, velocity.calls
    system.GetInputPort("velocity").FixValue(ctx, [0.3, 0.0])  # not an input of the geometry
    assert [out(system, ctx, n)[0] for n in names] == first
    assert geometry.calls == calls[0], "a new velocity recomputed margin, h_min or clearance"
    assert out(system, ctx, "speed")[0] == 0.3
    assert velocity.calls == calls[1] + 1
    system.GetInputPort("robot_state").FixValue(ctx, [0.0, 0.0, 1.0])  # psi: not of the speed
    assert out(system, ctx, "speed")[0] == 0.3
    assert velocity.calls == calls[1] + 1, "the speed was recomputed without a new velocity"
    system.GetInputPort("robot_state").FixValue(ctx, [0.5, 0.0, 1.0])
    assert out(system, ctx, "margin")[0] == pytest.approx(first[0] - 0.5)
    assert geometry.calls == calls[0] + 1  # a new position: the margin is read again


def test_circulate_edge_cases_of_the_rule():
    u = np.array([0.5, 0.0])
    # Dead ahead (no side to prefer): pass on the right.
    assert _bend(u, [0, 0], [[1.0, 0.0]], [0.5])[1] < 0.0
    # Exactly abeam is not ahead: no bend.
    np.testing.assert_array_equal(_bend(u, [0, 0], [[0.0, 1.0]], [0.5]), u)
    # Two equally close obstacles: the first one in scenario order decides.
    first = _bend(u, [0, 0], [[1.0, 0.3]], [0.5])
    np.testing.assert_allclose(_bend(u, [0, 0], [[1.0, 0.3], [1.0, -0.3]], [0.5, 0.5]), first,
                               atol=1e-15)
    # A scalar radius stands for every obstacle.
    np.testing.assert_allclose(_bend(u, [0, 0], [[1.0, 0.3], [3.0, 2.0]], 0.5), first,
                               atol=1e-15)
    # A barely moving u (above the 1e-9 m/s floor) is bent like a fast one, not skipped.
    slow = _bend([1e-6, 0.0], [0, 0], [[1.0, 0.3]], [0.5])
    np.testing.assert_allclose(slow, first * 2e-6, rtol=1e-9)
    np.testing.assert_array_equal(_bend([1e-10, 0.0], [0, 0], [[1.0, 0.3]], [0.5]),
                                  [1e-10, 0.0])


def test_circulate_refuses_radii_that_do_not_match_the_obstacles():
    with pytest.raises(ValueError):
        _bend([0.5, 0.0], [0, 0], [[1.0, 0.3], [2.0, 0.0]], [0.5, 0.5, 0.5])


def test_nominal_controller_radius_offset_defaults_to_zero():
    system = NominalController(NominalParams(), [5.0, 0.0], [0.5])
    u = out(system, context_with(system, robot_state=[0.0, 0.0, 0.0],
                                 obstacle_states=np.r_[1.0, 0.3, np.zeros(K - 2)]), "u_nom")
    np.testing.assert_allclose(u, _bend([0.5, 0.0], [0, 0], [[1.0, 0.3]], [0.5]), atol=1e-12)


def test_robot_integrates_with_its_own_period():
    from pydrake.systems.analysis import Simulator

    p = RobotParams()
    robot = DifferentialDriveRobot(p, [0.0, 0.0, 0.3], dt=0.1)
    sim = Simulator(robot)
    ctx = sim.get_mutable_context()
    robot.GetInputPort("command").FixValue(ctx, [0.5, 0.9])
    robot.set_pose(ctx, [0.0, 0.0, 0.3], (0.2, 0.1))
    sim.AdvanceTo(0.15)  # the updates at t = 0 and 0.1
    x = np.array([0.0, 0.0, 0.3, 0.2, 0.1])
    for _ in range(2):
        x = step_differential_drive(x, np.array([0.5, 0.9]), p, 0.1)
    np.testing.assert_allclose(out(robot, ctx, "state"), x[:3], atol=1e-12)
    np.testing.assert_allclose(out(robot, ctx, "velocity"), x[3:], atol=1e-12)


# --- navigation_monitor: the outcome rule at its boundaries --------------------------------

def test_classify_step_boundaries_and_priority():
    from alphaadj_drake.systems.navigation_monitor import Outcome, classify_step

    goal, tol, n = (3.0, 4.0), 0.25, 100
    assert classify_step(0.0, 0.0, 0.0, 5, goal, tol, n) == Outcome.RUNNING  # touching: not yet
    assert classify_step(0.0, 0.0, -1e-12, 5, goal, tol, n) == Outcome.COLLISION
    assert classify_step(3.0, 4.25, 0.1, 5, goal, tol, n) == Outcome.GOAL  # exactly at tolerance
    assert classify_step(3.0, 4.2501, 0.1, 5, goal, tol, n) == Outcome.RUNNING
    assert classify_step(2.8, 3.9, 0.1, 5, goal, tol, n) == Outcome.GOAL  # both axes count
    assert classify_step(3.3, 4.0, 0.1, 5, goal, tol, n) == Outcome.RUNNING
    assert classify_step(3.0, 3.7, 0.1, 5, goal, tol, n) == Outcome.RUNNING
    assert classify_step(0.0, 0.0, 0.1, 100, goal, tol, n) == Outcome.TIMEOUT
    assert classify_step(0.0, 0.0, 0.1, 99, goal, tol, n) == Outcome.RUNNING
    assert classify_step(3.0, 4.0, -0.1, 100, goal, tol, n) == Outcome.COLLISION  # beats all
    assert classify_step(3.0, 4.0, 0.1, 100, goal, tol, n) == Outcome.GOAL  # beats the timeout


class _Log:
    def __init__(self, times, data):
        self._t, self._d = np.asarray(times, float), np.asarray(data, float)

    def sample_times(self):
        return self._t

    def data(self):
        return self._d


def test_navigation_monitor_ports_outcome_and_trajectory():
    from pydrake.systems.analysis import Simulator
    from pydrake.systems.framework import DiagramBuilder
    from pydrake.systems.primitives import ConstantVectorSource

    from alphaadj_drake.systems.navigation_monitor import NavigationMonitor, Outcome

    mon = NavigationMonitor((3.0, 4.0), 0.25, 10, num_obstacles=1)
    cols = mon.columns
    assert cols[:4] == ["t", "x", "y", "psi"] and cols[-4:] == ["ob0_x", "ob0_y", "ob0_vx",
                                                                 "ob0_vy"]
    assert sum(NavigationMonitor.signal_sizes(1)) == len(cols) - 1
    assert NavigationMonitor.signal_sizes(2)[-1] == 2 * K
    assert ports(mon, "in") == {"signals": len(cols) - 1} and ports(mon, "out") == {"outcome": 1}
    i = {c: k - 1 for k, c in enumerate(cols)}
    sig = np.zeros(len(cols) - 1)
    sig[i["clearance_m"]] = 1.0
    ctx = context_with(mon, signals=sig)
    ctx.SetTime(9 * CONTROL_DT)
    assert mon.outcome(ctx) == Outcome.RUNNING
    ctx.SetTime(10 * CONTROL_DT)
    assert mon.outcome(ctx) == Outcome.TIMEOUT
    sig[i["x"]], sig[i["y"]] = 3.0, 4.1
    mon.GetInputPort("signals").FixValue(ctx, sig)
    assert mon.outcome(ctx) == Outcome.GOAL
    sig[i["clearance_m"]] = -0.1
    mon.GetInputPort("signals").FixValue(ctx, sig)
    assert mon.outcome(ctx) == Outcome.COLLISION

    # The log: a repeated start sample is dropped; rows end at the first decided step.
    data = np.zeros((len(cols) - 1, 5))
    data[i["clearance_m"]] = 1.0
    data[i["x"]] = [0.0, 0.0, 1.0, 3.0, 3.0]
    data[i["y"]] = [0.0, 0.0, 1.0, 4.0, 4.0]
    times = np.array([0.0, 0.0, 1.0, 2.0, 3.0]) * CONTROL_DT
    rows, outcome, end = mon.trajectory(_Log(times, data))
    assert (outcome, end) == ("goal", 2)
    np.testing.assert_array_equal(rows["t"], [0.0, CONTROL_DT, 2 * CONTROL_DT])
    np.testing.assert_array_equal(rows["x"], [0.0, 1.0, 3.0])
    assert set(rows) == set(cols)
    data[i["x"]] = data[i["y"]] = 0.0
    rows, outcome, end = mon.trajectory(_Log(times, data))
    assert (outcome, end) == ("timeout", 3) and len(rows["t"]) == 4

    # The Simulator monitor stops at the first decided step and names the outcome.
    b = DiagramBuilder()
    m = b.AddSystem(NavigationMonitor((3.0, 4.0), 0.25, 10, num_obstacles=1))
    sig[i["clearance_m"]] = 1.0
    src = b.AddSystem(ConstantVectorSource(sig))
    b.Connect(src.get_output_port(), m.GetInputPort("signals"))
    sim = Simulator(b.Build())
    sim.set_monitor(m.simulator_monitor())
    status = sim.AdvanceTo(1.0)
    assert status.reason() == status.ReturnReason.kReachedTerminationCondition
    assert "rollout ended: goal" in status.message()


def test_error_codes_round_trip_and_http_statuses():
    from alphaadj_drake.systems.async_risk_estimator import ERROR_KINDS, error_code, error_kind

    for kind in ERROR_KINDS[1:]:
        assert error_kind(error_code(f"{kind}: details: more")) == kind
    assert error_code("http_503: Service Unavailable: retry") == 1503
    assert error_kind(1503) == "http_503" and error_kind(1000) == "http_0"
    other = ERROR_KINDS.index("other")
    for odd in ("valid", "weird: x", None, "http_: x", "http_5x3", "HTTP_503", "xhttp_503"):
        assert error_code(odd) == other, odd
    assert error_code("  timeout  : slow") == ERROR_KINDS.index("timeout")
    assert error_code("http_x00: odd") == other     # the status starts right after 'http_'
    assert error_code("http_5: short") == 1005


# ---- the asynchronous estimator on its own: the request log, frames, the pool --------------------
def estimator_sim(backend, *, mode="modeled", log_capacity=16, record_frames=False, every=2,
                  max_in_flight=2, mean_s=0.0):
    """The estimator alone in a Simulator, its inputs fixed (a 2x3 white frame if it needs one)."""
    from pydrake.systems.analysis import Simulator
    from pydrake.systems.sensors import ImageRgba8U

    from alphaadj_drake.params import LatencyParams, QueryParams
    from alphaadj_drake.systems.async_risk_estimator import AsyncRiskEstimator

    est = AsyncRiskEstimator(
        backend, query=QueryParams(every_n_steps=every),
        latency=LatencyParams(mode=mode, mean_s=mean_s, cv=0.0, max_in_flight=max_in_flight),
        obstacle_radii=[0.4], robot_radius=0.3, log_capacity=log_capacity,
        record_frames=record_frames)
    sim = Simulator(est)
    ctx = sim.get_mutable_context()
    for name, value in (("robot_state", [0.0, 0.0, 0.0]), ("velocity", [0.2, 0.0]),
                        ("planar_velocity", [0.2, 0.0]), ("h_min", [1.0]),
                        ("obstacle_states", osrc.pack_obstacle_states([[2.0, 0.0]],
                                                                      [[0.0, 0.0]]))):
        est.GetInputPort(name).FixValue(ctx, np.asarray(value, float))
    if est.needs_image:
        image = ImageRgba8U(3, 2)
        image.mutable_data[:] = 255
        est.GetInputPort("image").FixValue(ctx, image)
    sim.Initialize()
    return est, sim, ctx


class _Scripted:
    """Answers in call order from a list (a float is valid, None is 'no estimate'); records
    the thread each call ran on."""

    def __init__(self, script, needs_image=False, runs_inline=True):
        from alphaadj_drake.models.base import RiskModel, RiskResult

        outer = self

        class Backend(RiskModel):
            name = "scripted-mut"

            def estimate(self, query):
                outer.threads.append(threading.current_thread())
                item = outer.script[len(outer.threads) - 1] if len(outer.threads) <= len(
                    outer.script) else 0.5
                return (RiskResult.invalid("no_estimate") if item is None
                        else RiskResult.ok(item))

        Backend.needs_image, Backend.runs_inline = needs_image, runs_inline
        self.script, self.threads, self.backend = list(script), [], Backend()


def test_log_overflow_counts_the_requests_past_the_logs_capacity():
    est, sim, ctx = estimator_sim(_Scripted([]).backend, log_capacity=3, every=1)
    sim.AdvanceTo(2.5 * CONTROL_DT)            # captures at steps 0, 1, 2: the log is full
    assert est.counters(ctx).requests == 3 and est.log_overflow(ctx) == 0
    sim.AdvanceTo(6.5 * CONTROL_DT)            # 7 captures, 3 logged
    assert est.counters(ctx).requests == 7 and est.log_overflow(ctx) == 4
    assert len(est.request_log(ctx)) == 3


def test_recorded_frames_are_the_captured_images_with_their_risk_or_none():
    scripted = _Scripted([0.25, None, 0.75], needs_image=True)
    est, sim, ctx = estimator_sim(scripted.backend, record_frames=True, mean_s=1.5 * CONTROL_DT)
    sim.AdvanceTo(6.5 * CONTROL_DT)   # captures at steps 0, 2, 4, 6; answers due 1.5 steps later
    frames = est.recorded_frames(ctx)
    assert [t for t, _, _ in frames] == pytest.approx([0.0, 2 * CONTROL_DT, 4 * CONTROL_DT,
                                                       6 * CONTROL_DT])
    assert [r for _, _, r in frames] == [0.25, None, 0.75, None]   # invalid, then pending
    for _, image, _ in frames:
        assert image.shape == (2, 3, 3) and image.dtype == np.uint8 and np.all(image == 255)
    est_off, sim3, ctx3 = estimator_sim(_Scripted([], needs_image=True).backend)
    sim3.AdvanceTo(2.5 * CONTROL_DT)
    assert est_off.recorded_frames(ctx3) == []


def test_a_block_without_an_executor_runs_calls_on_its_own_pool_and_closes_it():
    scripted = _Scripted([0.4, 0.6], runs_inline=False)
    est, sim, ctx = estimator_sim(scripted.backend, mean_s=CONTROL_DT)
    sim.AdvanceTo(3.5 * CONTROL_DT)
    assert est.counters(ctx).valid == 2 and len(scripted.threads) == 2
    for thread in scripted.threads:
        assert thread is not threading.main_thread()
        assert re.fullmatch(r"risk-backend_\d+", thread.name), thread.name
    est.close()
    for thread in scripted.threads:
        thread.join(timeout=5.0)
        assert not thread.is_alive(), "close() left the block's own pool running"


@pytest.mark.parametrize("mode", ["lookahead", "executable"])
def test_lookahead_modes_invert_the_point_map_exactly(mode):
    from alphaadj_drake.params import UnicycleParams

    ahead, psi, u = UnicycleParams().lookahead, 0.7, np.array([-0.3, 0.2])   # u points behind
    v, omega = _unicycle(u, psi, mode=mode)
    c, s = math.cos(psi), math.sin(psi)
    # The look-ahead point moves at R(psi) [v, l omega]: that is u again, backwards included.
    np.testing.assert_allclose([c * v - s * ahead * omega, s * v + c * ahead * omega], u,
                               atol=1e-12)
    assert v < 0.0


# --- scene_pose_source and egocentric_camera: the bounds and the cameras they build ----------

def test_scene_pose_source_checks_both_ends_of_the_obstacle_index():
    from pydrake.geometry import GeometryFrame, SceneGraph

    from alphaadj_drake.systems.scene_pose_source import ScenePoseSource

    sg = SceneGraph()
    sid = sg.RegisterSource("test")
    fid = sg.RegisterFrame(sid, GeometryFrame("f"))
    assert ScenePoseSource(sid, fid, 2, [(1, fid)]).source_id == sid
    for bad in (2, -1):
        with pytest.raises(ValueError) as e:
            ScenePoseSource(sid, fid, 2, [(bad, fid)])
        assert str(e.value) == f"moving obstacle index {bad} is outside [0, 2)"


def test_render_cameras_use_the_named_renderer_and_the_stated_depth_range():
    from alphaadj_drake.params import CameraParams
    from alphaadj_drake.systems.egocentric_camera import (
        CLIP_FAR_M,
        CLIP_NEAR_M,
        make_render_cameras,
    )

    params = CameraParams(width=64, height=48)
    color, depth = make_render_cameras(params, "some_renderer")
    assert color.core().renderer_name() == "some_renderer"
    assert depth.core().renderer_name() == "some_renderer"
    assert (color.core().intrinsics().width(), color.core().intrinsics().height()) == (64, 48)
    assert depth.depth_range().min_depth() == pytest.approx(CLIP_NEAR_M + 0.01)
    assert depth.depth_range().max_depth() == pytest.approx(CLIP_FAR_M - 1.0)


def test_the_toy_sky_is_the_clear_color_and_the_floor_is_lit():
    from alphaadj_drake.diagrams.scene import FrameRenderer
    from alphaadj_drake.diagrams.scene_assets import TOY_LIGHTING
    from alphaadj_drake.params import CameraParams
    from alphaadj_drake.scenarios.schema import Scenario

    image = np.asarray(FrameRenderer(Scenario(name="empty"), "toy",
                                     CameraParams(width=64, height=48)).render([0.0, 0.0, 0.0]))
    sky = image[0, 32, :3].astype(float)
    np.testing.assert_allclose(sky, 255 * np.array(TOY_LIGHTING.clear_color), atol=3)
    assert image[-4:, :, :3].mean() > 60     # the world light reaches the floor


def test_the_camera_system_is_named_and_renders_colour():
    from pydrake.systems.framework import DiagramBuilder

    from alphaadj_drake.diagrams.scene import add_scene
    from alphaadj_drake.params import CameraParams
    from alphaadj_drake.scenarios.schema import Scenario

    builder = DiagramBuilder()
    handles = add_scene(builder, Scenario(name="empty"), "toy", robot_radius=0.3,
                        camera=CameraParams(width=64, height=48))
    sensor = handles.camera
    assert sensor.get_name() == "egocentric_camera"
    color = sensor.default_color_render_camera().core()
    depth = sensor.default_depth_render_camera()
    assert (color.intrinsics().width(), color.intrinsics().height()) == (64, 48)
    assert color.renderer_name() == depth.core().renderer_name()
    # The depth camera is the depth one (not the colour camera passed twice).
    assert depth.depth_range().max_depth() < 60.0


def test_navigation_monitor_keeps_only_the_last_run_of_a_reused_log():
    from alphaadj_drake.systems.navigation_monitor import NavigationMonitor

    mon = NavigationMonitor((3.0, 4.0), 0.25, 100, num_obstacles=1)
    cols = mon.columns
    i = {c: k - 1 for k, c in enumerate(cols)}
    # Four runs in one log (0..2, 0..3, 0..1, 0..1 steps); the last one's x is 9, 10.
    steps = [0, 1, 2, 0, 1, 2, 3, 0, 1, 0, 1]
    times = np.array(steps, float) * CONTROL_DT
    data = np.zeros((len(cols) - 1, len(steps)))
    data[i["clearance_m"]] = 1.0
    data[i["x"]] = [1, 2, 3, 4, 5, 6, 7, 7, 8, 9, 10]
    rows, outcome, end = mon.trajectory(_Log(times, data))
    assert (outcome, end) == ("timeout", 1)
    np.testing.assert_array_equal(rows["t"], [0.0, CONTROL_DT])
    np.testing.assert_array_equal(rows["x"], [9.0, 10.0])
    # A repeated time that is not a restart (a continued Simulator) is dropped, not cut at.
    rows, _, _ = mon.trajectory(_Log(np.array([0, 1, 1, 2], float) * CONTROL_DT,
                                     data[:, :4]))
    np.testing.assert_array_equal(rows["x"], [1.0, 2.0, 4.0])
