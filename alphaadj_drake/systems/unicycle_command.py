"""u_safe (world-frame velocity) -> differential-drive command (v, omega).

'heading' (the paper's): turn toward u and drive at the part of ||u|| along the
heading. 'reversible': the same, but a u behind the robot is tracked in reverse
(turn the back toward it, v < 0), so the heading error stays within 90 degrees and
the robot never turns in place while u points away. 'lookahead': steer the point
p_l = p + l h, so that v = h . u and omega = h_perp . u / l; the CBF then guards
p_l with its radius grown by l, which makes the point model exact for the unicycle.
'executable': the same map, with CbfQpController's wheel box (``wheel_limits``) keeping
[v, l omega] = R(psi)^T u within the speed limits and what one step's accelerations reach,
so the command reproduces u_safe exactly and the base executes it in one step (the
single-integrator-to-unicycle map of the Robotarium: Wilson et al., IEEE Control Systems
Magazine 40(1), 2020). 'heading_safe': the paper's heading conversion, with v then clipped
to CbfQpController's ``v_bounds``: the speeds along the heading for which the base's own
centre keeps every barrier row, within one step's reach (reverse allowed). The barrier then
holds for the velocity the wheels execute, while omega still turns toward u_safe.
"""

from __future__ import annotations

import math

import numpy as np
from pydrake.systems.framework import BasicVector, LeafSystem

from alphaadj_drake.params import UnicycleParams


def velocity_to_unicycle(u: np.ndarray, psi: float, params: UnicycleParams,
                         v_bounds=None) -> np.ndarray:
    """(v, omega) for u_safe ``u`` at heading ``psi``; ``v_bounds`` (lo, hi) clip v in the
    'heading_safe' mode (non-finite bounds stop the base: v = 0, omega kept)."""
    if params.mode == "heading_safe":
        if v_bounds is None:
            raise ValueError("velocity_to_unicycle: the heading_safe mode needs v_bounds "
                             "(CbfQpController's output of that name)")
        v, omega = _unbounded_command(u, psi, params)
        lo, hi = float(v_bounds[0]), float(v_bounds[1])
        if not (math.isfinite(lo) and math.isfinite(hi)):
            return np.array([0.0, omega])
        return np.array([min(hi, max(lo, v)), omega])
    return _unbounded_command(u, psi, params)


def _unbounded_command(u: np.ndarray, psi: float, params: UnicycleParams) -> np.ndarray:
    ux, uy = float(u[0]), float(u[1])
    if not (math.isfinite(ux) and math.isfinite(uy) and math.isfinite(psi)):
        return np.zeros(2)
    c, s = math.cos(psi), math.sin(psi)
    if params.mode in ("lookahead", "executable"):
        return np.array([c * ux + s * uy, (-s * ux + c * uy) / params.lookahead])
    speed = math.hypot(ux, uy)
    if speed < 1e-9:
        return np.zeros(2)
    err = math.atan2(uy, ux) - psi
    err = math.atan2(math.sin(err), math.cos(err))
    if params.mode == "reversible":
        # v = ||u|| cos(err) is negative behind; steer the back, err - pi, toward u there.
        back = abs(err) > 0.5 * math.pi
        steer = err - math.copysign(math.pi, err) if back else err
        return np.array([speed * math.cos(err), params.heading_gain * steer])
    return np.array([speed * max(0.0, math.cos(err)), params.heading_gain * err])


class UnicycleCommand(LeafSystem):
    """Inputs ``robot_state`` (x, y, psi) and ``u_safe`` -> output ``command`` (v, omega)."""

    def __init__(self, params: UnicycleParams):
        super().__init__()
        params.validate()
        self._p = params
        self._state = self.DeclareVectorInputPort("robot_state", 3)
        self._u_safe = self.DeclareVectorInputPort("u_safe", 2)
        self._v_bounds = (self.DeclareVectorInputPort("v_bounds", 2)
                          if params.mode == "heading_safe" else None)
        self.DeclareVectorOutputPort("command", 2, self._calc_command)

    def _calc_command(self, context, output: BasicVector):
        psi = self._state.Eval(context)[2]
        u = self._u_safe.Eval(context)
        bounds = self._v_bounds.Eval(context) if self._v_bounds is not None else None
        output.SetFromVector(velocity_to_unicycle(u, psi, self._p, bounds))
