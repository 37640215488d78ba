"""Eqs. (margin_norm)-(cap_speed): the geometric, speed-aware alpha cap."""

from __future__ import annotations

import math

from pydrake.systems.framework import BasicVector, LeafSystem

from alphaadj_drake.params import CapParams


def margin_norm(m: float, m_safe: float) -> float:
    """s = min(1, m / M_safe), with m clipped at 0 (s = 0 on and inside the safety boundary)."""
    if not math.isfinite(m):
        return 0.0 if m != math.inf else 1.0
    return min(1.0, max(0.0, m) / m_safe)


def speed_scale(v: float, g_v: float, v_ref: float) -> float:
    """eta(v) = 1 / (1 + G_v max(0, v) / V_max); eta(0) = 1. NaN speed counts as v_ref."""
    v = float(v)
    if not math.isfinite(v):
        v = v_ref
    return 1.0 / (1.0 + g_v * max(0.0, v) / v_ref)


def alpha_cap(m: float, v: float, *, alpha_near: float, alpha_far: float, m_safe: float,
              gamma_c: float, g_v: float, v_ref: float) -> float:
    """alpha_cap = clip(alpha_dist(m) * eta(v), alpha_near, alpha_far)."""
    s = margin_norm(m, m_safe)
    alpha_dist = alpha_near + (alpha_far - alpha_near) * s ** gamma_c
    return min(alpha_far, max(alpha_near, alpha_dist * speed_scale(v, g_v, v_ref)))


class AlphaCap(LeafSystem):
    """Inputs ``margin`` (m) and ``speed`` (m/s) -> outputs ``alpha_cap_soft`` and
    ``alpha_cap_hard``: the same cap with the floors alpha_near_soft and alpha_near_hard.
    """

    def __init__(self, params: CapParams):
        super().__init__()
        params.validate()
        shared = dict(alpha_far=params.alpha_far, m_safe=params.m_safe,
                      gamma_c=params.gamma_c, g_v=params.g_v, v_ref=params.v_ref)
        self._soft = dict(shared, alpha_near=params.alpha_near_soft)
        self._hard = dict(shared, alpha_near=params.alpha_near_hard)
        self._margin = self.DeclareVectorInputPort("margin", 1)
        self._speed = self.DeclareVectorInputPort("speed", 1)
        self.DeclareVectorOutputPort("alpha_cap_soft", 1, self._calc(self._soft))
        self.DeclareVectorOutputPort("alpha_cap_hard", 1, self._calc(self._hard))

    def _calc(self, kw: dict):
        def calc(context, output: BasicVector):
            m = self._margin.Eval(context)[0]
            v = self._speed.Eval(context)[0]
            output.SetAtIndex(0, alpha_cap(m, v, **kw))
        return calc
