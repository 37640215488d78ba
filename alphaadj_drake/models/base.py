"""The one interface every risk backend implements.

A backend turns a :class:`RiskQuery` (an RGB frame and the controller's
context) into a :class:`RiskResult`. ``estimate`` may block (the async block
runs it off the control loop) but must not raise: failures are results with
``valid=False`` and an ``error`` string.
"""

from __future__ import annotations

import abc
import dataclasses as dc
import math
from typing import Optional

import numpy as np


@dc.dataclass(frozen=True)
class RiskQuery:
    """What the controller sends at a capture step.

    ``image`` is an (H, W, 3) uint8 RGB array, or None for backends that do not
    need one. The ground-truth fields are there for the oracle only; vision
    backends must not read them.
    """

    image: Optional[np.ndarray]
    h_min: float                    # m^2, min_j h_j at capture
    speed: float                    # m/s, commanded forward speed at capture
    t_capture: float                # s, simulated time of the frame
    context: str = ""               # the controller-side prompt, filled in
    robot_pose: Optional[np.ndarray] = None          # (3,) x, y, psi
    robot_velocity: Optional[np.ndarray] = None      # (2,) world-frame
    obstacle_centers: Optional[np.ndarray] = None    # (n, 2)
    obstacle_velocities: Optional[np.ndarray] = None  # (n, 2)
    obstacle_radii: Optional[np.ndarray] = None      # (n,)
    robot_radius: float = 0.3
    # The future, for the predictive oracle only (never sent to or read by a vision backend).
    privileged: Optional[PrivilegedFuture] = None


@dc.dataclass(frozen=True)
class PrivilegedFuture:
    """How the world will move after the capture: ground truth only the predictive oracle reads.

    ``motion`` is the scenario's :class:`~alphaadj_drake.scenarios.schema.ObstacleMotion`;
    ``trigger_times`` (n,) are ObstacleSource's at capture (+inf: not fired); ``goal`` (2,) and
    ``plan_speed`` (m/s) define the nominal plan the label assumes; ``dt`` (s) is the control
    step the triggers are checked on.
    """

    motion: object
    trigger_times: np.ndarray
    goal: np.ndarray
    plan_speed: float
    dt: float


@dc.dataclass(frozen=True)
class RiskResult:
    """A risk in [0, 1] when ``valid``; otherwise ``risk`` is None and ``error`` says why."""

    risk: Optional[float]
    valid: bool
    raw: str = ""
    error: Optional[str] = None
    latency_ms: dict = dc.field(default_factory=dict)

    @staticmethod
    def ok(risk: float, raw: str = "", latency_ms: Optional[dict] = None) -> RiskResult:
        r = float(risk)
        if not math.isfinite(r):
            return RiskResult.invalid("non_finite", raw, latency_ms)
        return RiskResult(min(1.0, max(0.0, r)), True, raw, None, dict(latency_ms or {}))

    @staticmethod
    def invalid(error: str, raw: str = "", latency_ms: Optional[dict] = None) -> RiskResult:
        return RiskResult(None, False, raw, error, dict(latency_ms or {}))


class RiskModel(abc.ABC):
    """A risk estimator. Subclasses set ``name`` and ``needs_image``."""

    name: str = "risk-model"
    needs_image: bool = True
    # (width, height) of the frames this backend reads best; the camera renders at it unless
    # camera.width/height are set. None: the camera's default size.
    image_size: Optional[tuple] = None
    # True for cheap in-process CPU backends: a worker thread only contends with the control
    # loop for the GIL, so with modeled latency the estimator calls them at capture instead
    # (no timeout_s bound on the call then: a slow subclass must set it back to False).
    runs_inline: bool = False
    # True only for the predictive oracle: the caller fills RiskQuery.privileged for it, and
    # for no other backend (ground truth of the future must never reach a vision model).
    needs_privileged: bool = False
    # True for ground-truth backends (the oracles): only they get the obstacles' true states
    # in RiskQuery (obstacle_centers, obstacle_velocities, obstacle_radii).
    needs_ground_truth: bool = False
    # True when estimate() gives a valid risk for every query the estimator builds (the oracles:
    # closed-form functions of the ground truth it always fills in). Under modeled latency a
    # method that reads only when answers arrive (cap_only) then runs the same with this
    # backend as with any other that answered every query. reproduce reads it through
    # registry.answers_every_query(spec), for the specs the registry maps to an oracle.
    answers_every_query: bool = False

    @abc.abstractmethod
    def estimate(self, query: RiskQuery) -> RiskResult:
        """Estimate the risk of ``query``; never raises."""

    def describe(self) -> dict:
        return {"name": self.name, "needs_image": self.needs_image}

    def close(self) -> None:  # noqa: B027  (optional hook, not abstract)
        """Release resources (threads, sessions, GPU memory)."""


def safe_estimate(model: RiskModel, query: RiskQuery) -> RiskResult:
    """Call ``model.estimate`` and turn any exception into an invalid result."""
    try:
        result = model.estimate(query)
    except Exception as e:  # a backend bug must never reach the control loop
        return RiskResult.invalid(f"exception: {type(e).__name__}: {e}")
    if not isinstance(result, RiskResult):
        return RiskResult.invalid(f"bad_result_type: {type(result).__name__}")
    if result.valid and (result.risk is None or not math.isfinite(result.risk)):
        return RiskResult.invalid("non_finite", result.raw, result.latency_ms)
    return result
