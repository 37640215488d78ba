"""The oracles: collision hazard from ground truth. NOT vision.

Two labels. The *predictive* oracle (:func:`predictive_risk`, backend
``oracle_predictive``, also the spec ``oracle``) knows the future: how every
obstacle will move over the next PREDICT_HORIZON_S seconds, !Triggered ones
included, if the robot kept its nominal plan. Nothing in the controller's state
holds that. The *geometric* oracle (:func:`geometric_risk`, backend
``oracle_geometric``; the classes OracleRiskModel and GeometricOracleRiskModel)
is a function of the present geometry only, which the controller already holds.

The predictive label, exactly. The plan: from its position p0 at capture time
t0 the robot drives straight toward the goal at ``plan_speed`` (the nominal
controller's v_max, not the current speed: the label is a property of the
scene, not of how much the filter has slowed the robot), stopping at the goal.
On that path, sampled every control step dt over [t0, t0 + PREDICT_HORIZON_S],
each obstacle moves as in the simulation: a !Triggered one fires at the first
step the planned robot reaches it (or has fired already, ObstacleSource's
trigger time). With clearance m_j(t) = ||p(t) - c_j(t)|| - R_R - R_j:
  m_now_j  = m_j(t0),  m_min_j = min_t m_j(t)
  near_j   = clip(1 - m_min_j / PREDICT_CLEAR_M, 0, 1)
  closer_j = clip((m_now_j - m_min_j) / APPROACH_M, 0, 1)
  r        = max_j near_j * closer_j          (0 without obstacles)
near_j rises as the closest predicted approach shrinks (1 at contact);
closer_j keeps only what is still ahead: an obstacle the plan only moves away
from (behind the robot, or already passed) scores 0 however close it is now.
Both factors are monotone in m_min_j, so r is a monotone, continuous function
of the predicted closest approaches.

The geometric label:

for each obstacle j, with clearance m_j = ||c_j - p|| - R_R - R_j (m) and
closing speed s_j = max(0, (v_robot - c_dot_j) . (c_j - p)/||c_j - p||),
  r_clear = clip(1 - m_j / D_CLEAR, 0, 1)^2
  r_ttc   = clip(1 - (m_j / s_j) / T_HORIZON, 0, 1)     (0 when s_j = 0)
  r_j     = 1 - (1 - r_clear) (1 - r_ttc)
weighted by how far ahead it is: w_j = 1 within +-HALF_FOV of the heading,
fading linearly to 0 at +-FADE. r = max_j w_j r_j (0 without obstacles).
"""

from __future__ import annotations

import math

import numpy as np

from alphaadj_drake.models.base import RiskModel, RiskQuery, RiskResult

# 5 s at the nominal 0.5 m/s covers 2.5 m: a person standing within the typical trigger reach
# (1-3 m) steps out inside the horizon, so the label rises before the motion starts.
PREDICT_HORIZON_S = 5.0  # s: how far ahead the predictive label looks
# A predicted pass wider than 0.6 m (twice the robot radius) scores 0: geometry and the soft
# cap handle a standing obstacle beside the path; the label is for what comes closer.
PREDICT_CLEAR_M = 0.6    # m: predicted closest clearance at which the label starts to rise
APPROACH_M = 0.5         # m: how much closer than now an obstacle must come to count in full

D_CLEAR = 2.0           # m: clearance below which proximity alone is risky
T_HORIZON = 4.0         # s: time-to-collision horizon
HALF_FOV = math.radians(35.0)
FADE = math.radians(65.0)


def geometric_risk(pose, robot_velocity, centers, velocities, radii, robot_radius) -> float:
    """Near-term collision hazard in [0, 1] from ground-truth geometry."""
    centers = np.asarray(centers, dtype=float).reshape(-1, 2)
    if centers.shape[0] == 0:
        return 0.0
    velocities = np.asarray(velocities, dtype=float).reshape(-1, 2)
    radii = np.asarray(radii, dtype=float).reshape(-1)
    p = np.asarray(pose[:2], dtype=float)
    heading = np.array([math.cos(pose[2]), math.sin(pose[2])])
    d = centers - p
    dist = np.maximum(np.linalg.norm(d, axis=1), 1e-9)
    n = d / dist[:, None]
    clearance = dist - robot_radius - radii
    closing = np.maximum(0.0, np.einsum("ij,ij->i", np.asarray(robot_velocity)[None, :] - velocities, n))
    r_clear = np.clip(1.0 - clearance / D_CLEAR, 0.0, 1.0) ** 2
    with np.errstate(divide="ignore", invalid="ignore"):
        ttc = np.where(closing > 1e-6, np.maximum(clearance, 0.0) / closing, np.inf)
    r_ttc = np.clip(1.0 - ttc / T_HORIZON, 0.0, 1.0)
    r = 1.0 - (1.0 - r_clear) * (1.0 - r_ttc)
    bearing = np.arccos(np.clip(n @ heading, -1.0, 1.0))
    # Inside the body's reach every direction counts: the camera may not see it, the robot can hit it.
    w = np.clip((FADE - bearing) / (FADE - HALF_FOV), 0.0, 1.0)
    w = np.where(clearance <= 0.0, 1.0, w)
    return float(np.clip(np.max(w * r), 0.0, 1.0))


class OracleRiskModel(RiskModel):
    """Ground-truth hazard; labelled 'oracle (not vision)' everywhere it is reported."""

    name = "oracle"
    needs_image = False
    needs_ground_truth = True
    runs_inline = True
    answers_every_query = True

    def estimate(self, query: RiskQuery) -> RiskResult:
        if query.robot_pose is None or query.obstacle_centers is None:
            return RiskResult.invalid("oracle needs the ground-truth fields of RiskQuery")
        r = geometric_risk(query.robot_pose, query.robot_velocity, query.obstacle_centers,
                           query.obstacle_velocities, query.obstacle_radii, query.robot_radius)
        return RiskResult.ok(r, raw=f'{{"risk": {r:.4f}}}')

    def describe(self) -> dict:
        return {"name": self.name, "needs_image": False, "note": "ground truth, not vision"}


class GeometricOracleRiskModel(OracleRiskModel):
    """The present-geometry hazard (:func:`geometric_risk`) under its own name."""

    name = "oracle_geometric"


def nominal_plan(p0, goal, plan_speed: float, dt: float, steps: int) -> np.ndarray:
    """(steps + 1, 2) positions: straight from p0 toward goal at plan_speed, halting there."""
    p0, goal = np.asarray(p0, dtype=float)[:2], np.asarray(goal, dtype=float)[:2]
    to_goal = goal - p0
    dist = float(np.linalg.norm(to_goal))
    if dist < 1e-9:
        return np.repeat(p0[None, :], steps + 1, axis=0)
    travelled = np.minimum(plan_speed * dt * np.arange(steps + 1), dist)
    return p0 + travelled[:, None] * (to_goal / dist)


def predicted_clearances(robot_xy, t0: float, future, robot_radius: float,
                         horizon_s: float = PREDICT_HORIZON_S):
    """(m_now (n,), m_min (n,)) in m along the nominal plan (see the module docstring).

    ``future`` is a :class:`~alphaadj_drake.models.base.PrivilegedFuture`.
    """
    motion = future.motion
    steps = max(1, int(round(horizon_s / future.dt)))
    path = nominal_plan(robot_xy, future.goal, future.plan_speed, future.dt, steps)
    _, centers, _ = motion.future(t0, future.dt, steps, path, future.trigger_times)
    m = np.linalg.norm(centers - path[:, None, :], axis=2) - robot_radius - motion.radii
    return m[0], m.min(axis=0)


def predictive_risk(robot_xy, t0: float, future, robot_radius: float,
                    horizon_s: float = PREDICT_HORIZON_S) -> float:
    """The predictive label in [0, 1] (defined in the module docstring)."""
    m_now, m_min = predicted_clearances(robot_xy, t0, future, robot_radius, horizon_s)
    if m_now.size == 0:
        return 0.0
    near = np.clip(1.0 - m_min / PREDICT_CLEAR_M, 0.0, 1.0)
    closer = np.clip((m_now - m_min) / APPROACH_M, 0.0, 1.0)
    return float(np.max(near * closer))


class PredictiveOracleRiskModel(RiskModel):
    """The predictive hazard; reads only ``query.robot_pose``, ``t_capture``, ``robot_radius``
    and ``query.privileged`` (a PrivilegedFuture). Ground truth, not vision."""

    name = "oracle_predictive"
    needs_image = False
    needs_privileged = True
    runs_inline = True
    answers_every_query = True

    def estimate(self, query: RiskQuery) -> RiskResult:
        if query.robot_pose is None or query.privileged is None:
            return RiskResult.invalid(
                "oracle_predictive needs RiskQuery.robot_pose and RiskQuery.privileged "
                "(a PrivilegedFuture: the obstacles' motions, trigger times, goal and plan "
                "speed); use oracle_geometric where the future is not available")
        r = predictive_risk(query.robot_pose, query.t_capture, query.privileged,
                            query.robot_radius)
        return RiskResult.ok(r, raw=f'{{"risk": {r:.4f}}}')

    def describe(self) -> dict:
        return {"name": self.name, "needs_image": False, "horizon_s": PREDICT_HORIZON_S,
                "note": "ground truth of the future, not vision"}
