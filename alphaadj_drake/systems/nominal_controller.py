"""u_nom: a proportional velocity toward the goal, speed capped at v_max.

Optional circulation: a pure goal-seeking u_nom into a circular obstacle makes
the CBF-QP brake without turning (its solution is the projection of u_nom,
which has no tangential part when u_nom points at the centre) and creates a
spurious equilibrium at the barrier (Reis et al., IEEE L-CSS 2021). With
``circulation_gain`` > 0 the nominal bends around the closest obstacle ahead,
the more the closer it is; the same for every method. 0 gives the paper's
pure goal-seeking nominal.
"""

from __future__ import annotations

import numpy as np
from pydrake.systems.framework import BasicVector, LeafSystem

from alphaadj_drake.params import NominalParams
from alphaadj_drake.systems.obstacle_source import unpack_obstacle_states


def nominal_velocity(p: np.ndarray, goal: np.ndarray, gain: float, v_max: float) -> np.ndarray:
    u = gain * (np.asarray(goal, float) - np.asarray(p[:2], float))
    speed = float(np.hypot(u[0], u[1]))
    if not np.isfinite(speed):
        return np.zeros(2)
    return u * (v_max / speed) if speed > v_max else u


def circulate(u: np.ndarray, p, centers, radii_sum, circulation_gain: float,
              influence: float) -> np.ndarray:
    """Bend u around the closest obstacle ahead within ``influence`` metres of clearance."""
    speed = float(np.hypot(u[0], u[1]))
    if circulation_gain <= 0.0 or speed < 1e-9 or len(centers) == 0:
        return u
    d = np.asarray(centers, float) - np.asarray(p[:2], float)
    dist = np.hypot(d[:, 0], d[:, 1])
    clearance = dist - np.asarray(radii_sum, float)
    ahead = (d @ u > 0.0) & (clearance < influence) & (dist > 1e-9)
    if not np.any(ahead):
        return u
    j = int(np.argmin(np.where(ahead, clearance, np.inf)))
    n = d[j] / dist[j]
    # Pass on the side the obstacle leaves open: away from the side of u it stands on.
    cross = u[0] * n[1] - u[1] * n[0]
    tangent = np.array([n[1], -n[0]]) if cross >= 0.0 else np.array([-n[1], n[0]])
    weight = circulation_gain * (1.0 - max(0.0, clearance[j]) / influence)
    bent = u / speed + weight * tangent
    return bent * (speed / float(np.hypot(bent[0], bent[1])))


class NominalController(LeafSystem):
    """Inputs ``robot_state`` (x, y, psi) and ``obstacle_states`` -> output ``u_nom``."""

    def __init__(self, params: NominalParams, goal, obstacle_radii=(), radius_offset: float = 0.0):
        super().__init__()
        params.validate()
        self._p = params
        self._goal = np.asarray(goal, dtype=float)
        self._radii_sum = np.asarray(obstacle_radii, float) + radius_offset
        self._state = self.DeclareVectorInputPort("robot_state", 3)
        self._obstacles = self.DeclareVectorInputPort("obstacle_states", 4 * len(self._radii_sum))
        self.DeclareVectorOutputPort("u_nom", 2, self._calc_u_nom)

    def _calc_u_nom(self, context, output: BasicVector):
        x = self._state.Eval(context)
        u = nominal_velocity(x, self._goal, self._p.gain, self._p.v_max)
        if self._p.circulation_gain > 0.0 and len(self._radii_sum):
            centers, _ = unpack_obstacle_states(self._obstacles.Eval(context))
            u = circulate(u, x, centers, self._radii_sum, self._p.circulation_gain,
                          self._p.circulation_range)
        output.SetFromVector(u)
