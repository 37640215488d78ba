"""The geometric oracle: near-term collision hazard from ground truth.

NOT vision. It reads the true obstacle states. It is the reference the
embedded RGB model is trained to imitate, and the upper bound any VLM's risk
can reach. The definition (documented in the README):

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
    runs_inline = True

    def estimate(self, query: RiskQuery) -> RiskResult:
        if query.robot_pose is None or query.obstacle_centers is None:
            return RiskResult.invalid("oracle needs the ground-truth fields of RiskQuery")
        r = geometric_risk(query.robot_pose, query.robot_velocity, query.obstacle_centers,
                           query.obstacle_velocities, query.obstacle_radii, query.robot_radius)
        return RiskResult.ok(r, raw=f'{{"risk": {r:.4f}}}')

    def describe(self) -> dict:
        return {"name": self.name, "needs_image": False, "note": "ground truth, not vision"}
