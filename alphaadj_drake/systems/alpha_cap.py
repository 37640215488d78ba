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
    """Inputs ``margin`` (m) and ``speed`` (m/s) -> output ``alpha_cap``.

    One class, two instances: ``AlphaCap(p, "soft")`` uses alpha_near_soft and
    ``AlphaCap(p, "hard")`` alpha_near_hard; all other constants are shared.
    """

    def __init__(self, params: CapParams, mode: str):
        super().__init__()
        params.validate()
        if mode not in ("soft", "hard"):
            raise ValueError(f"AlphaCap mode must be 'soft' or 'hard', got {mode!r}")
        self.mode = mode
        near = params.alpha_near_soft if mode == "soft" else params.alpha_near_hard
        self._kw = dict(alpha_near=near, alpha_far=params.alpha_far, m_safe=params.m_safe,
                        gamma_c=params.gamma_c, g_v=params.g_v, v_ref=params.v_ref)
        self._margin = self.DeclareVectorInputPort("margin", 1)
        self._speed = self.DeclareVectorInputPort("speed", 1)
        self.DeclareVectorOutputPort("alpha_cap", 1, self._calc_alpha_cap)

    def _calc_alpha_cap(self, context, output: BasicVector):
        m = self._margin.Eval(context)[0]
        v = self._speed.Eval(context)[0]
        output.SetAtIndex(0, alpha_cap(m, v, **self._kw))
