"""NavigationMonitor: classifies each control step's outcome and ends the rollout on it.

It keeps no state: the outcome is a function of the step's signals and the time, and the
per-step record is a Drake ``VectorLogSink`` on the same signal vector (one log per
context, so two simulations of one diagram never share rows).
"""

from __future__ import annotations

import enum
import math

import numpy as np
from pydrake.systems.framework import BasicVector, EventStatus, LeafSystem

from alphaadj_drake.params import CONTROL_DT
from alphaadj_drake.systems.obstacle_source import OBSTACLE_STATE_SIZE

# (input signal name, size, column names)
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
    ("t_received", 1, ("t_received",)),
    ("t_captured", 1, ("t_captured",)),
    ("h_min", 1, ("h_min",)),
    ("margin", 1, ("margin_m",)),
    ("clearance", 1, ("clearance_m",)),
    ("qp_status", 1, ("qp_status",)),
)


class Outcome(enum.IntEnum):
    RUNNING = 0
    GOAL = 1
    COLLISION = 2
    TIMEOUT = 3


def classify_step(x: float, y: float, clearance_m: float, step: int, goal, goal_tolerance: float,
                  max_steps: int) -> Outcome:
    """A collision (the circles touch: clearance < 0) beats the goal, which beats the timeout."""
    if clearance_m < 0.0:
        return Outcome.COLLISION
    if math.hypot(x - goal[0], y - goal[1]) <= goal_tolerance:
        return Outcome.GOAL
    if step >= max_steps:
        return Outcome.TIMEOUT
    return Outcome.RUNNING


OBSTACLE_COLUMNS = ("x", "y", "vx", "vy")   # obstacle j's columns ob{j}_x, ..., in state order


def signal_columns(num_obstacles: int) -> list:
    """The trajectory's columns: t, then SIGNALS' columns, then each obstacle's state."""
    columns = ["t"]
    for _, _, cols in SIGNALS:
        columns.extend(cols)
    columns.extend(f"ob{j}_{k}" for j in range(num_obstacles) for k in OBSTACLE_COLUMNS)
    return columns


def obstacle_states_at(trajectory: dict, step: int, num_obstacles: int) -> np.ndarray:
    """The ``obstacle_states`` vector a trajectory recorded at ``step``."""
    return np.array([trajectory[f"ob{j}_{k}"][step] for j in range(num_obstacles)
                     for k in OBSTACLE_COLUMNS], float)


class NavigationMonitor(LeafSystem):
    """Input ``signals`` (SIGNALS then obstacle_states, one vector: see signal_sizes());
    output ``outcome`` (an :class:`Outcome` code) of the step the context is at.

    At t_k the context holds the state after k steps. The Simulator monitor from
    :meth:`simulator_monitor` ends the simulation at the first step whose outcome is not
    RUNNING; :meth:`trajectory` turns the signal log into columns and cuts it there.
    """

    def __init__(self, goal, goal_tolerance: float, max_steps: int, num_obstacles: int,
                 dt: float = CONTROL_DT):
        super().__init__()
        self._goal = (float(goal[0]), float(goal[1]))
        self._tol = float(goal_tolerance)
        self._max_steps = int(max_steps)
        self._dt = float(dt)
        self.columns = signal_columns(num_obstacles)
        self._col = {c: i - 1 for i, c in enumerate(self.columns)}   # index in ``signals``
        self._signals = self.DeclareVectorInputPort("signals", len(self.columns) - 1)
        self._outcome = self.DeclareVectorOutputPort("outcome", 1, self._calc_outcome)

    @staticmethod
    def signal_sizes(num_obstacles: int) -> list:
        """Sizes of the named signals, in order, for a Multiplexer feeding ``signals``."""
        return [size for _, size, _ in SIGNALS] + [OBSTACLE_STATE_SIZE * num_obstacles]

    def _classify(self, signals: np.ndarray, t: float) -> Outcome:
        c = self._col
        return classify_step(signals[c["x"]], signals[c["y"]], signals[c["clearance_m"]],
                             int(round(t / self._dt)), self._goal, self._tol, self._max_steps)

    def _calc_outcome(self, context, output: BasicVector):
        output.SetAtIndex(0, float(self._classify(self._signals.Eval(context),
                                                  context.get_time())))

    def outcome(self, context) -> Outcome:
        """The outcome at this monitor context's step."""
        return Outcome(int(self._outcome.Eval(context)[0]))

    def simulator_monitor(self):
        """For ``Simulator.set_monitor``: terminate once the outcome is known."""
        def monitor(root_context):
            steps = root_context.get_time() / self._dt
            if abs(steps - round(steps)) > 1e-6:
                # Between control steps (another system's publish, e.g. Meshcat at 64 Hz): the
                # state already holds the next step, which the log has not recorded yet.
                return EventStatus.Succeeded()
            outcome = self.outcome(self.GetMyContextFromRoot(root_context))
            if outcome != Outcome.RUNNING:
                return EventStatus.ReachedTermination(
                    self, f"rollout ended: {outcome.name.lower()}")
            return EventStatus.Succeeded()
        return monitor

    def trajectory(self, log) -> tuple:
        """(columns dict, outcome name, outcome step) from a VectorLog of ``signals``.

        The rows end at the first step whose outcome is not RUNNING; a log that never got
        there ends on 'timeout' at its last row.
        """
        times, data = np.asarray(log.sample_times()), np.asarray(log.data())
        # A context simulated again from t = 0 keeps the earlier run's rows before its own.
        restarts = np.flatnonzero(np.diff(times) < 0.0)
        if len(restarts):
            times, data = times[restarts[-1] + 1:], data[:, restarts[-1] + 1:]
        # A Simulator continued from a context publishes its start time a second time.
        first = np.r_[True, np.diff(times) > 0.0]
        times, data = times[first], data[:, first]
        n = len(times)
        end, outcome = n - 1, Outcome.TIMEOUT
        for k in range(n):
            step_outcome = self._classify(data[:, k], times[k])
            if step_outcome != Outcome.RUNNING:
                end, outcome = k, step_outcome
                break
        rows = {"t": times[: end + 1].copy()}
        for c, i in self._col.items():
            if c != "t":
                rows[c] = data[i, : end + 1].copy()
        return rows, outcome.name.lower(), end
