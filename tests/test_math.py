"""The pure functions: boundedness, monotonicity and the limits the paper states."""

import math

import numpy as np
import pytest

from alphaadj_drake.params import CapParams, RiskMapParams
from alphaadj_drake.systems.alpha_cap import alpha_cap, margin_norm, speed_scale
from alphaadj_drake.systems.alpha_fusion import fuse, is_stale
from alphaadj_drake.systems.risk_to_alpha import risk_to_alpha

RM = RiskMapParams()
CAP = CapParams()


def cap(m, v, near=CAP.alpha_near_soft):
    return alpha_cap(m, v, alpha_near=near, alpha_far=CAP.alpha_far, m_safe=CAP.m_safe,
                     gamma_c=CAP.gamma_c, g_v=CAP.g_v, v_ref=CAP.v_ref)


@pytest.mark.parametrize("gamma", [0.5, 1.0, 1.5, 3.0])
def test_risk_to_alpha_bounded_monotone_and_endpoints(gamma):
    r = np.linspace(0, 1, 201)
    a = np.array([risk_to_alpha(x, RM.alpha_min, RM.alpha_max, gamma) for x in r])
    assert np.all(a >= RM.alpha_min - 1e-12) and np.all(a <= RM.alpha_max + 1e-12)
    assert np.all(np.diff(a) < 0), "higher risk must give strictly lower alpha"
    assert a[0] == pytest.approx(RM.alpha_max) and a[-1] == pytest.approx(RM.alpha_min)


def test_risk_to_alpha_clips_out_of_range_and_nan_is_conservative():
    args = (RM.alpha_min, RM.alpha_max, RM.gamma)
    assert risk_to_alpha(-3.0, *args) == pytest.approx(RM.alpha_max)
    assert risk_to_alpha(7.0, *args) == pytest.approx(RM.alpha_min)
    assert risk_to_alpha(math.nan, *args) == RM.alpha_min


def test_risk_to_alpha_gamma_shapes_sensitivity():
    # Larger gamma: alpha drops faster for the same moderate risk.
    lo = risk_to_alpha(0.3, RM.alpha_min, RM.alpha_max, 0.5)
    hi = risk_to_alpha(0.3, RM.alpha_min, RM.alpha_max, 3.0)
    assert hi < lo


def test_margin_norm_zero_at_boundary_one_beyond_m_safe():
    assert margin_norm(0.0, 2.0) == 0.0
    assert margin_norm(-0.5, 2.0) == 0.0
    assert margin_norm(1.0, 2.0) == pytest.approx(0.5)
    assert margin_norm(2.0, 2.0) == 1.0 and margin_norm(50.0, 2.0) == 1.0
    assert margin_norm(math.inf, 2.0) == 1.0
    assert margin_norm(math.nan, 2.0) == 0.0


def test_speed_scale_eta():
    assert speed_scale(0.0, 1.0, 0.5) == 1.0
    assert speed_scale(-0.3, 1.0, 0.5) == 1.0, "negative speed must not loosen the cap"
    assert speed_scale(0.5, 1.0, 0.5) == pytest.approx(0.5)
    v = np.linspace(0, 0.5, 50)
    assert np.all(np.diff([speed_scale(x, 1.0, 0.5) for x in v]) < 0)


def test_cap_bounded_monotone_in_margin_and_speed():
    ms = np.linspace(0, 4, 81)
    for v in (0.0, 0.25, 0.5):
        caps = np.array([cap(m, v) for m in ms])
        assert np.all(caps >= CAP.alpha_near_soft - 1e-12) and np.all(caps <= CAP.alpha_far + 1e-12)
        assert np.all(np.diff(caps) >= -1e-12), "more clearance must never tighten the cap"
    for m in (0.3, 1.0, 3.0):
        caps = [cap(m, v) for v in np.linspace(0, 0.5, 11)]
        assert np.all(np.diff(caps) <= 1e-12), "more speed must never loosen the cap"
    assert cap(0.0, 0.0) == pytest.approx(CAP.alpha_near_soft)
    assert cap(10.0, 0.0) == pytest.approx(CAP.alpha_far)


def test_hard_cap_is_never_above_soft_cap():
    for m in np.linspace(0, 3, 31):
        for v in (0.0, 0.5):
            assert cap(m, v, CAP.alpha_near_hard) <= cap(m, v, CAP.alpha_near_soft) + 1e-12
    assert cap(0.0, 0.0, CAP.alpha_near_hard) < cap(0.0, 0.0, CAP.alpha_near_soft)


def test_fusion_fresh_is_min_with_soft_cap_and_stale_is_hard_cap():
    rng = np.random.default_rng(0)
    for _ in range(500):
        a_vlm, soft = rng.uniform(0.05, 1.0, 2)
        hard = soft * rng.uniform(0.2, 1.0)
        fresh = fuse(a_vlm, soft, hard, stale=False)
        assert fresh <= soft and fresh <= a_vlm and fresh == min(a_vlm, soft)
        assert fuse(a_vlm, soft, hard, stale=True) == hard
    assert fuse(math.nan, 0.3, 0.1, stale=False) == 0.1


def test_is_stale_threshold_and_no_estimate():
    assert not is_stale(10.0, 9.0, 1.5)
    assert not is_stale(10.5, 9.0, 1.5)
    assert is_stale(10.51, 9.0, 1.5)
    assert is_stale(0.0, -math.inf, 1.5)
    assert is_stale(3.0, math.nan, 1.5)


def test_obstacle_motion_follows_the_scenario_equations():
    from alphaadj_drake.scenarios.schema import (
        Linear,
        Obstacle,
        ObstacleMotion,
        SinusoidY,
        obstacle_center,
        obstacle_velocity,
    )
    obstacles = [Obstacle(center=[1.0, 2.0]),
                 Obstacle(center=[5.0, 0.0], motion=SinusoidY(amplitude=1.2, omega=0.55, phase=0.3)),
                 Obstacle(center=[7.0, 0.1], motion=Linear(velocity=[-0.35, 0.05]))]
    motion = ObstacleMotion(obstacles)
    for t in (0.0, 1.7, 12.25):
        expected_c = np.array([[1.0, 2.0],
                               [5.0, 1.2 * math.sin(0.55 * t + 0.3)],
                               [7.0 - 0.35 * t, 0.1 + 0.05 * t]])
        expected_v = np.array([[0.0, 0.0],
                               [0.0, 1.2 * 0.55 * math.cos(0.55 * t + 0.3)],
                               [-0.35, 0.05]])
        centers, velocities = motion.states(t)
        np.testing.assert_allclose(centers, expected_c, atol=1e-12)
        np.testing.assert_allclose(velocities, expected_v, atol=1e-12)
        for j, ob in enumerate(obstacles):
            np.testing.assert_allclose(obstacle_center(ob, t), expected_c[j], atol=1e-12)
            np.testing.assert_allclose(obstacle_velocity(ob, t), expected_v[j], atol=1e-12)


def test_obstacle_motion_packed_matches_states_also_when_static():
    from alphaadj_drake.scenarios.schema import Obstacle, ObstacleMotion, SinusoidY
    # omega = 0 with a phase: a static obstacle displaced by A sin(phase).
    still = [Obstacle(center=[3.0, 0.0], motion=SinusoidY(amplitude=1.0, omega=0.0, phase=1.0)),
             Obstacle(center=[1.0, 2.0])]
    moving = still + [Obstacle(center=[5.0, 0.0], motion=SinusoidY(amplitude=1.2, omega=0.55))]
    for obstacles, static in ((still, True), (moving, False)):
        motion = ObstacleMotion(obstacles)
        assert motion.static is static
        for t in (0.0, 2.0, 9.5):
            centers, velocities = motion.states(t)
            packed = motion.packed(t).reshape(-1, 4)
            np.testing.assert_allclose(packed[:, :2], centers, atol=1e-12)
            np.testing.assert_allclose(packed[:, 2:], velocities, atol=1e-12)
        assert motion.packed(0.0)[1] == pytest.approx(math.sin(1.0))


def _random_layouts(seed: int, count: int = 300):
    rng = np.random.default_rng(seed)
    for _ in range(count):
        n = int(rng.integers(0, 9))
        yield (rng.uniform(-2, 2, 2), rng.uniform(-0.6, 0.6, 2), rng.uniform(-4, 4, (n, 2)),
               rng.uniform(-1, 1, (n, 2)), rng.uniform(0.3, 1.5, n), float(rng.uniform(0, 5)))


def test_closest_geometry_loop_matches_the_vectorised_definition():
    from alphaadj_drake.systems.safety_geometry import barrier_values, closest_geometry
    for p, _, c, _, r_sum, _ in _random_layouts(0):
        r_body = r_sum - 0.2
        margin, h_min, clearance = closest_geometry(p, c, r_sum, r_body)
        if len(c) == 0:
            assert (margin, h_min, clearance) == (math.inf, math.inf, math.inf)
            continue
        dist = np.linalg.norm(c - p, axis=1)
        assert margin == pytest.approx(np.min(dist - r_sum), abs=1e-12)
        assert h_min == pytest.approx(np.min(barrier_values(p, c, r_sum)), abs=1e-12)
        assert clearance == pytest.approx(np.min(dist - r_body), abs=1e-12)
    c = np.array([[1.0, 0.0], [np.nan, 2.0]])
    assert all(math.isnan(x) for x in closest_geometry([0.0, 0.0], c, [0.5, 0.5], [0.3, 0.3]))


def test_barrier_rows_follow_the_cbf_condition():
    from alphaadj_drake.systems.cbf_qp_controller import barrier_rows, cbf_constraints
    for p, _, c, v, r, alpha in _random_layouts(1):
        d = p - c  # A_j = 2 (p - c_j), b_j = A_j . c_dot_j - alpha h_j
        h = np.sum(d * d, axis=1) - r ** 2
        rows = np.array(barrier_rows(p, c, v, r, alpha)).reshape(-1, 3)
        np.testing.assert_allclose(rows[:, :2], 2 * d, rtol=1e-15)
        np.testing.assert_allclose(rows[:, 2], np.sum(2 * d * v, axis=1) - alpha * h,
                                   rtol=1e-12, atol=1e-12)
        A, b = cbf_constraints(p, c, v, r, alpha)
        assert A.shape == (len(c), 2) and b.shape == (len(c),)
    rows = barrier_rows([0.0, 0.0], np.array([[2.0, 0.0], [0.0, -3.0]]), np.zeros((2, 2)), 0.5,
                        1.0)  # a scalar radius applies to every obstacle
    assert rows == [(-4.0, 0.0, -3.75), (0.0, 6.0, -8.75)]


def _circulate_reference(u, p, centers, radii_sum, gain, influence):
    """The vectorised statement of circulate's rule (closest obstacle ahead, bent side)."""
    speed = np.hypot(*u)
    d = np.asarray(centers, float).reshape(-1, 2) - p[:2]
    dist = np.hypot(d[:, 0], d[:, 1])
    clearance = dist - radii_sum
    ahead = (d @ u > 0) & (clearance < influence) & (dist > 1e-9)
    if gain <= 0 or speed < 1e-9 or not ahead.any():
        return np.asarray(u, float)
    j = int(np.argmin(np.where(ahead, clearance, np.inf)))
    n = d[j] / dist[j]
    side = 1.0 if u[0] * n[1] - u[1] * n[0] >= 0 else -1.0
    w = gain * (1.0 - max(0.0, clearance[j]) / influence)
    bent = u / speed + w * side * np.array([n[1], -n[0]])
    return speed * bent / np.hypot(*bent)


def test_circulate_loop_matches_the_vectorised_rule():
    from alphaadj_drake.systems.nominal_controller import circulate
    bent = 0
    for p, u, c, _, r, _ in _random_layouts(2):
        got = circulate(u, p, c, r, 0.8, 1.5)
        np.testing.assert_allclose(got, _circulate_reference(u, p, c, r, 0.8, 1.5), atol=1e-12)
        assert np.hypot(*got) == pytest.approx(np.hypot(*u))  # only the direction bends
        bent += not np.allclose(got, u)
    assert bent > 50
