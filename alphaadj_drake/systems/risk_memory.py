"""A memory of recent risk: the largest risk of the answers received over the last hold_s s.

The egocentric camera loses a hazard beside the path before the robot passes it (a person
who steps out of the aisle's edge leaves the view about 1.5 s before it fires;
benchmarks/semantic_visibility.py). With the paper's zero-order hold, the next answer
forgets it; the memory keeps its risk for ``hold_s`` seconds. It only raises r, so it
only lowers alpha_vlm, and alpha_final stays under the cap either way.
"""

from __future__ import annotations

import math

import numpy as np
from pydrake.systems.framework import BasicVector, LeafSystem

from alphaadj_drake.params import CONTROL_DT


def held_risk(times, risks, t: float, hold_s: float, latest: float) -> float:
    """max(latest, the risks of answers received after t - hold_s); NaN where ``latest`` is
    (no answer yet: the staleness gate decides then)."""
    latest = float(latest)
    if not math.isfinite(latest):
        return math.nan
    times, risks = np.asarray(times, float), np.asarray(risks, float)
    recent = risks[(times > t - hold_s) & np.isfinite(risks)]
    return max(latest, float(recent.max())) if recent.size else latest


class RiskMemory(LeafSystem):
    """Inputs ``risk`` and ``t_received`` (the estimator's held answer and when it came) ->
    output ``risk_held``: held_risk over the answers of the last ``hold_s`` seconds.

    The answers live in discrete state: a periodic update every ``dt`` writes the inputs into
    a ring of one slot per control step of the window (an answer held over several steps takes
    several slots; the oldest is overwritten).
    """

    def __init__(self, hold_s: float, dt: float = CONTROL_DT):
        super().__init__()
        if not (math.isfinite(hold_s) and hold_s > 0.0):
            raise ValueError(f"RiskMemory: hold_s must be a finite number > 0, got {hold_s!r}")
        self._hold_s = float(hold_s)
        self._slots = n = int(math.ceil(self._hold_s / dt)) + 1
        self._risk = self.DeclareVectorInputPort("risk", 1)
        self._t_received = self.DeclareVectorInputPort("t_received", 1)
        # [times (n), risks (n), cursor]
        self._answers = self.DeclareDiscreteState(BasicVector(
            np.concatenate([np.full(n, -np.inf), np.full(n, np.nan), [0.0]])))
        self.DeclarePeriodicDiscreteUpdateEvent(dt, 0.0, self._remember)
        self.DeclareVectorOutputPort("risk_held", 1, self._calc_risk_held,
                                     {self.all_input_ports_ticket(), self.xd_ticket(),
                                      self.time_ticket()})

    def _remember(self, context, discrete_state):
        # Every step writes the held answer; n slots cover the window at one per step.
        x = context.get_discrete_state(self._answers).get_value()
        n, cursor = self._slots, int(x[-1])
        out = discrete_state.get_mutable_vector(self._answers)
        out.SetAtIndex(cursor, float(self._t_received.Eval(context)[0]))
        out.SetAtIndex(n + cursor, float(self._risk.Eval(context)[0]))
        out.SetAtIndex(2 * n, float((cursor + 1) % n))

    def _calc_risk_held(self, context, output: BasicVector):
        x = context.get_discrete_state(self._answers).get_value()
        n = self._slots
        output.SetAtIndex(0, held_risk(x[:n], x[n:2 * n], context.get_time(), self._hold_s,
                                       self._risk.Eval(context)[0]))
