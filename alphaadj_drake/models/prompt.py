"""The paper's two-part instruction, word for word (Sec. Approach, "VLM prompt construction").

The server prepends BASE_INSTRUCTION; the controller appends its context with
h_min and v filled in. No few-shot examples, by design (no anchoring).
The paper's base instruction lacks the closing brace of the JSON example; it
is kept verbatim.
"""

from __future__ import annotations

import math

BASE_INSTRUCTION = (
    "You are a risk estimator for mobile robot navigation. Given this scene image, "
    'output ONLY a single-line JSON of the form {"risk": <number between 0 and 1>. '
    "No prose, no markdown\u2014just JSON."
)

CONTROLLER_INSTRUCTION = (
    "You are a safety estimator for a mobile robot. Given the current RGB view from a "
    "camera mounted on the robot, estimate current collision risk as a number in [0,1]. "
    "Lower values meaning lower imminent collision risk, and higher values meaning "
    "imminent collision risk. Return strict JSON only with keys: risk (0..1 float). "
    "Context: h_min={h_min} and current speed v={v} m/s."
)


def _fmt(x: float, digits: int) -> str:
    return f"{x:.{digits}f}" if math.isfinite(x) else "unknown"


def controller_context(h_min: float, v: float) -> str:
    """The controller-side instruction with h_min (m^2) and v (m/s) filled in."""
    return CONTROLLER_INSTRUCTION.format(h_min=_fmt(float(h_min), 3), v=_fmt(float(v), 2))


def full_instruction(context: str) -> str:
    """What the model reads: the server's base instruction, then the controller's context."""
    context = (context or "").strip()
    return f"{BASE_INSTRUCTION} {context}" if context else BASE_INSTRUCTION
