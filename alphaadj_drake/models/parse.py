"""The paper's conservative risk parser (Sec. Approach, "VLM prompt construction").

Rules:
- take the *last valid* JSON-like ``risk`` value (``{"risk": 0.7}``, ``'risk': "0.7"``,
  ``risk = 0.7``), or a reply that is nothing but a number;
- a percentage is rescaled (``70%`` -> 0.7); a value outside [0, 1] is clipped;
- NaN / inf / null / empty output / prose without a risk value -> "no estimate"
  (``valid=False``, ``risk=None``): never 0, never an exception.

A number cut short by the token budget (``{"risk": 0.``) is not a value.
"""

from __future__ import annotations

import dataclasses as dc
import math
import re
from typing import Optional

# A number, optionally a percentage. An integer cut short at its point ("0.") or a
# decimal comma ("0,7") is malformed, rather than silently read as its integer part.
_NUMBER = r"[-+]?(?:\d+(?:\.\d+)?|\.\d+)(?:[eE][-+]?\d+)?"
_VALUE = (
    rf"""(?P<q>["']?)\s*(?P<num>{_NUMBER})(?P<dot>\.(?!\d))?(?P<comma>,\d)?"""
    r"""\s*(?P<pct>%)?\s*(?P=q)"""
)
_NON_FINITE = r"""(?P<nonfinite>["']?(?:nan|[-+]?inf(?:inity)?|null|none)["']?)"""
# The key "risk" (quoted or not, any case) but not "collision_risk" or "risky".
_KEY = r"""(?<![A-Za-z0-9_])["']?risk["']?\s*[:=]\s*"""
_PAIR_RE = re.compile(rf"{_KEY}(?:{_VALUE}|{_NON_FINITE})", re.IGNORECASE)
_BARE_RE = re.compile(rf"^\s*(?:```\w*\s*)?{_VALUE}\s*(?:```)?\s*$")


@dc.dataclass(frozen=True)
class ParsedRisk:
    """``risk`` in [0, 1] when ``valid``; otherwise None, and ``reason`` says why."""

    risk: Optional[float]
    valid: bool
    reason: str


def _no_estimate(reason: str) -> ParsedRisk:
    return ParsedRisk(None, False, f"no_estimate: {reason}")


def _value_from_match(m: re.Match) -> Optional[ParsedRisk]:
    """The risk in one matched value, or None if that value is not usable."""
    if m.groupdict().get("nonfinite") or m.group("comma"):
        return None
    num = m.group("num")
    if m.group("dot") and not re.search(r"[.eE]", num):
        return None  # "0." : cut short by the token budget
    x = float(num)
    notes = []
    if m.group("pct"):
        x /= 100.0
        notes.append("percent")
    if not math.isfinite(x):
        return None
    if x < 0.0 or x > 1.0:
        x = min(1.0, max(0.0, x))
        notes.append("clipped")
    return ParsedRisk(x, True, "+".join(notes) or "ok")


def parse_risk(text: object) -> ParsedRisk:
    """Parse a model reply into a risk; never raises (see the module rules)."""
    if not isinstance(text, str):
        return _no_estimate(f"not text ({type(text).__name__})")
    if not text.strip():
        return _no_estimate("empty output")
    try:
        found = None
        saw_key = False
        for m in _PAIR_RE.finditer(text):
            saw_key = True
            value = _value_from_match(m)
            if value is not None:
                found = value  # keep the last valid one
        if found is not None:
            return found
        if saw_key:
            return _no_estimate("risk value is NaN, null or malformed")
        bare = _BARE_RE.match(text)
        if bare:
            value = _value_from_match(bare)
            if value is not None:
                return value
        return _no_estimate("no risk value in output")
    except Exception as e:  # a parser bug must never reach the control loop
        return _no_estimate(f"parser error {type(e).__name__}")
