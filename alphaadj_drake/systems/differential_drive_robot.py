"""A differential-drive base at 60 Hz with bounded, rate-limited actuation.

The CBF treats the robot as a point that follows u instantly; this plant does
not: speeds are clamped, accelerations are limited and an optional
first-order lag delays the response, as on a real base.
"""

from __future__ import annotations

import math

import numpy as np
from pydrake.systems.framework import BasicVector, LeafSystem

from alphaadj_drake.params import CONTROL_DT, RobotParams


def _approach(current: float, target: float, max_step: float) -> float:
    return current + min(max_step, max(-max_step, target - current))


def step_differential_drive(x: np.ndarray, command: np.ndarray, p: RobotParams,
                            dt: float = CONTROL_DT) -> np.ndarray:
    """One step of [x, y, psi, v, omega] under command (v_cmd, omega_cmd).

    NaN commands are treated as a stop. The pose integrates the new (v, omega)
    exactly along the arc.
    """
    v_cmd, w_cmd = float(command[0]), float(command[1])
    if not (math.isfinite(v_cmd) and math.isfinite(w_cmd)):
        v_cmd, w_cmd = 0.0, 0.0
    v_cmd = min(p.v_max, max(-p.v_max, v_cmd))
    w_cmd = min(p.omega_max, max(-p.omega_max, w_cmd))
    v, w = float(x[3]), float(x[4])
    if p.lag_tau > 0.0:
        k = 1.0 - math.exp(-dt / p.lag_tau)
        v_cmd, w_cmd = v + k * (v_cmd - v), w + k * (w_cmd - w)
    v = _approach(v, v_cmd, p.accel_max * dt)
    w = _approach(w, w_cmd, p.yaw_accel_max * dt)
    px, py, psi = float(x[0]), float(x[1]), float(x[2])
    if abs(w) < 1e-9:
        px += v * dt * math.cos(psi)
        py += v * dt * math.sin(psi)
    else:
        psi_next = psi + w * dt
        px += v / w * (math.sin(psi_next) - math.sin(psi))
        py -= v / w * (math.cos(psi_next) - math.cos(psi))
        psi = psi_next
    psi = math.atan2(math.sin(psi), math.cos(psi))
    return np.array([px, py, psi, v, w])


class DifferentialDriveRobot(LeafSystem):
    """Input ``command`` (v, omega); discrete state (x, y, psi) and (v, omega), updated at 60 Hz.

    Outputs ``state`` (x, y, psi), ``velocity`` (v, omega) and ``planar_velocity``
    (world-frame xdot, ydot). It starts at rest.
    """

    def __init__(self, params: RobotParams, start_pose, dt: float = CONTROL_DT):
        super().__init__()
        params.validate()
        self._p = params
        self._dt = dt
        self._command = self.DeclareVectorInputPort("command", 2)
        # Two groups, so that ``state`` and ``velocity`` are state output ports (no calc).
        self._pose = self.DeclareDiscreteState(BasicVector(np.asarray(start_pose[:3], float)))
        self._vel = self.DeclareDiscreteState(BasicVector(np.zeros(2)))
        self.DeclarePeriodicDiscreteUpdateEvent(dt, 0.0, self._update)
        self.DeclareStateOutputPort("state", self._pose)
        self.DeclareStateOutputPort("velocity", self._vel)
        self.DeclareVectorOutputPort("planar_velocity", 2, self._calc_planar_velocity,
                                     {self.all_state_ticket()})

    def set_pose(self, context, pose, velocity=(0.0, 0.0)) -> None:
        context.SetDiscreteState(self._pose, np.asarray(pose, float))
        context.SetDiscreteState(self._vel, np.asarray(velocity, float))

    def _update(self, context, discrete_state):
        x = np.concatenate((context.get_discrete_state(self._pose).get_value(),
                            context.get_discrete_state(self._vel).get_value()))
        x = step_differential_drive(x, self._command.Eval(context), self._p, self._dt)
        discrete_state.set_value(self._pose, x[:3])
        discrete_state.set_value(self._vel, x[3:])

    def _calc_planar_velocity(self, context, output: BasicVector):
        psi = context.get_discrete_state(self._pose).GetAtIndex(2)
        v = context.get_discrete_state(self._vel).GetAtIndex(0)
        output.SetFromVector([v * math.cos(psi), v * math.sin(psi)])
