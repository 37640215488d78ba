"""Geometric safety quantities shared by the cap, the risk context and the monitor."""

from __future__ import annotations

import numpy as np
from pydrake.common.value import AbstractValue
from pydrake.systems.framework import BasicVector, LeafSystem, ValueProducer


def barrier_values(p, centers, radii_sum) -> np.ndarray:
    """h_j = ||p - c_j||^2 - R_sum_j^2 (eq. hj)."""
    d = np.asarray(centers, float).reshape(-1, 2) - np.asarray(p[:2], float)
    return np.einsum("ij,ij->i", d, d) - np.asarray(radii_sum, float) ** 2


class SafetyGeometry(LeafSystem):
    """Inputs ``robot_state``, ``velocity`` (v, omega), ``obstacle_states``.

    Outputs ``margin`` m (m, to the padded safety boundary of the closest
    obstacle; s = 0 there), ``h_min`` (m^2), ``clearance`` (m, robot circle to
    obstacle surface; < 0 is a collision) and ``speed`` (forward speed, m/s).
    Without obstacles m, h_min and clearance are +inf.
    """

    def __init__(self, obstacle_radii, robot_radius: float, padding: float):
        super().__init__()
        self._radii_body = np.asarray(obstacle_radii, float) + robot_radius
        self._radii_sum = self._radii_body + padding
        self._radii_sum2 = self._radii_sum ** 2
        n = len(self._radii_sum)
        self._state = self.DeclareVectorInputPort("robot_state", 3)
        self._velocity = self.DeclareVectorInputPort("velocity", 2)
        self._obstacles = self.DeclareVectorInputPort("obstacle_states", 4 * n)
        # [margin, h_min, clearance], computed once per context change.
        self._geometry = self.DeclareCacheEntry(
            "safety_geometry",
            ValueProducer(allocate=lambda: AbstractValue.Make(BasicVector(3)),
                          calc=self._calc_geometry),
            {self._state.ticket(), self._obstacles.ticket()})
        cached = {self._geometry.ticket()}
        self.DeclareVectorOutputPort("margin", 1, self._output(0), cached)
        self.DeclareVectorOutputPort("h_min", 1, self._output(1), cached)
        self.DeclareVectorOutputPort("clearance", 1, self._output(2), cached)
        self.DeclareVectorOutputPort("speed", 1, self._calc_speed, {self._velocity.ticket()})

    def _calc_geometry(self, context, value):
        out = value.get_mutable_value()
        if len(self._radii_sum) == 0:
            out.SetFromVector([np.inf, np.inf, np.inf])
            return
        p = self._state.Eval(context)
        ob = self._obstacles.Eval(context).reshape(-1, 4)
        dx, dy = ob[:, 0] - p[0], ob[:, 1] - p[1]
        dist2 = dx * dx + dy * dy
        dist = np.sqrt(dist2)
        out.SetFromVector([(dist - self._radii_sum).min(), (dist2 - self._radii_sum2).min(),
                           (dist - self._radii_body).min()])

    def _output(self, index: int):
        def calc(context, output: BasicVector):
            output.SetAtIndex(0, self._geometry.Eval(context).GetAtIndex(index))
        return calc

    def _calc_speed(self, context, output: BasicVector):
        output.SetAtIndex(0, self._velocity.Eval(context)[0])
