"""NavigationMonitor: records every control step and detects the rollout's end."""

from __future__ import annotations

import math

import numpy as np
from pydrake.systems.framework import EventStatus, LeafSystem

from alphaadj_drake.params import CONTROL_DT

# (input port name, size, column names)
SIGNALS = (
    ("robot_state", 3, ("x", "y", "psi")),
    ("velocity", 2, ("v", "omega")),
    ("command", 2, ("v_cmd", "omega_cmd")),
    ("u_nom", 2, ("u_nom_x", "u_nom_y")),
    ("u_safe", 2, ("u_safe_x", "u_safe_y")),
    ("risk", 1, ("risk",)),
    ("alpha_vlm", 1, ("alpha_vlm",)),
    ("alpha_cap_soft", 1, ("alpha_cap_soft",)),
    ("alpha_cap_hard", 1, ("alpha_cap_hard",)),
    ("alpha_final", 1, ("alpha_final",)),
    ("stale", 1, ("stale",)),
    ("t_received", 1, ("t_vlm",)),
    ("t_captured", 1, ("t_frame",)),
    ("h_min", 1, ("h_min",)),
    ("margin", 1, ("margin_m",)),
    ("clearance", 1, ("clearance_m",)),
    ("qp_status", 1, ("qp_status",)),
)


class NavigationMonitor(LeafSystem):
    """Logs one row per control step (at t_k it sees the state after k steps).

    The outcome is 'goal' (within goal_tolerance), 'collision' (the robot's
    circle touches an obstacle's: clearance < 0) or 'timeout' (max_steps
    taken). ``outcome`` stays None while the rollout runs; the Simulator
    monitor from :meth:`simulator_monitor` ends the simulation on it.
    """

    def __init__(self, goal, goal_tolerance: float, max_steps: int, num_obstacles: int,
                 dt: float = CONTROL_DT):
        super().__init__()
        self._goal = np.asarray(goal, float)
        self._tol = float(goal_tolerance)
        self._max_steps = int(max_steps)
        self.columns = ["t"]
        for _, _, cols in SIGNALS:
            self.columns.extend(cols)
        self.columns.extend(f"ob{j}_{k}" for j in range(num_obstacles)
                            for k in ("x", "y", "vx", "vy"))
        # One vector, in SIGNALS order then obstacle_states: see signal_sizes().
        self._signals = self.DeclareVectorInputPort("signals", len(self.columns) - 1)
        self._clearance_col = self.columns.index("clearance_m")
        self.DeclarePeriodicPublishEvent(dt, 0.0, self._record)
        self.reset()

    @staticmethod
    def signal_sizes(num_obstacles: int) -> list:
        """Sizes of the named signals, in order, for a Multiplexer feeding ``signals``."""
        return [size for _, size, _ in SIGNALS] + [4 * num_obstacles]

    def reset(self) -> None:
        self._rows = np.full((self._max_steps + 1, len(self.columns)), np.nan)
        self._n = 0
        self.outcome = None
        self.outcome_step = None

    def _record(self, context):
        if self.outcome is not None or self._n >= len(self._rows):
            return EventStatus.DidNothing()
        row = self._rows[self._n]
        row[0] = context.get_time()
        row[1:] = self._signals.Eval(context)
        step = self._n
        self._n += 1
        if row[self._clearance_col] < 0.0:
            self.outcome = "collision"
        elif math.hypot(row[1] - self._goal[0], row[2] - self._goal[1]) <= self._tol:
            self.outcome = "goal"
        elif step >= self._max_steps:
            self.outcome = "timeout"
        if self.outcome is not None:
            self.outcome_step = step
        return EventStatus.Succeeded()

    def simulator_monitor(self):
        """For ``Simulator.set_monitor``: terminate once the outcome is known."""
        def monitor(root_context):
            if self.outcome is not None:
                return EventStatus.ReachedTermination(self, f"rollout ended: {self.outcome}")
            return EventStatus.Succeeded()
        return monitor

    def trajectory(self) -> dict:
        """Column name -> array over the recorded steps."""
        rows = self._rows[: self._n]
        return {c: rows[:, i].copy() for i, c in enumerate(self.columns)}
