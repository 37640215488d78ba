"""Eq. (risk_to_alpha): alpha_vlm = alpha_min + (alpha_max - alpha_min) (1 - r)^gamma."""

from __future__ import annotations

import math

from pydrake.systems.framework import BasicVector, LeafSystem

from alphaadj_drake.params import RiskMapParams


def risk_to_alpha(risk: float, alpha_min: float, alpha_max: float, gamma: float) -> float:
    """Monotone decreasing, bounded map from risk in [0, 1] to alpha; NaN risk -> alpha_min."""
    r = float(risk)
    if not math.isfinite(r):
        return alpha_min
    r = min(1.0, max(0.0, r))
    return alpha_min + (alpha_max - alpha_min) * (1.0 - r) ** gamma


class RiskToAlpha(LeafSystem):
    """Input ``risk`` (1) -> output ``alpha_vlm`` (1)."""

    def __init__(self, params: RiskMapParams):
        super().__init__()
        params.validate()
        self._p = params
        self._risk = self.DeclareVectorInputPort("risk", 1)
        self.DeclareVectorOutputPort("alpha_vlm", 1, self._calc_alpha_vlm)

    def _calc_alpha_vlm(self, context, output: BasicVector):
        r = self._risk.Eval(context)[0]
        p = self._p
        output.SetAtIndex(0, risk_to_alpha(r, p.alpha_min, p.alpha_max, p.gamma))
