"""The asynchronous VLM risk block: capture, submit, zero-order hold, staleness.

Every N control steps it captures the RGB frame and the context (h_min, v) and
submits them to a risk backend on a worker thread; the 60 Hz loop never
waits for it in ``wall`` mode. The newest valid estimate is held. Invalid
answers (no estimate, errors, timeouts, drops) never refresh it; they are
counted.

Latency modes (``LatencyParams.mode``):
- ``modeled``: an answer arrives at t_capture + L in simulated time (the
  controller uses it from the next control step), L drawn from a lognormal
  seeded by (seed, request id). When it falls due the
  block waits (up to ``timeout_s`` of wall time) for the backend, so the run
  does not depend on the machine's speed: it is bit-identical for a seed.
  An L beyond ``timeout_s`` is a timeout. Fault injection (extra delay, drop,
  outlier) is drawn from the same seeded stream. A backend with
  ``runs_inline`` (cheap, in-process, CPU) is called at capture rather than
  on the worker thread, where it only contended for the GIL; the answer is
  held back until it falls due all the same (the call itself has no
  ``timeout_s`` bound: such backends must be fast).
- ``wall``: answers are used at the first control step after they actually
  arrive; pace the simulator at real time. A backend slower than
  ``timeout_s`` is abandoned and counted as a timeout.

At most ``max_in_flight`` requests are outstanding. A frame captured while
that many are in flight is skipped (counted as ``skipped_busy``), not
queued: a queued frame would only deliver older information later.

Staleness is dated by the capture time of the held estimate's frame by
default (``t_vlm`` = t_captured): an answer that arrives late about an old
frame is old. ``staleness_clock='receipt'`` gives the paper's definition
(t_vlm = t_received), which counts latency as freshness.
"""

from __future__ import annotations

import collections
import concurrent.futures as cf
import dataclasses as dc
import math
import time
from typing import Optional

import numpy as np
from pydrake.common.value import AbstractValue
from pydrake.systems.framework import BasicVector, LeafSystem

from alphaadj_drake.models.base import RiskModel, RiskQuery, RiskResult, safe_estimate
from alphaadj_drake.models.prompt import controller_context
from alphaadj_drake.params import CONTROL_DT, LatencyParams, QueryParams
from alphaadj_drake.systems.egocentric_camera import rgb_from_image
from alphaadj_drake.systems.obstacle_source import unpack_obstacle_states

NEVER = -math.inf


@dc.dataclass(frozen=True)
class PendingRequest:
    request_id: int
    t_capture: float
    t_due: float            # modeled: when the answer becomes visible; wall: nan
    wall_submit: float
    modeled_latency_s: float
    drop: bool
    outlier_risk: Optional[float]


@dc.dataclass(frozen=True)
class EstimatorCounters:
    requests: int = 0
    valid: int = 0
    invalid: int = 0
    skipped_busy: int = 0
    timeouts: int = 0
    dropped: int = 0
    outliers: int = 0


_STATE = ("risk", "t_received", "t_captured", "next_id") + tuple(
    f.name for f in dc.fields(EstimatorCounters))
_I = {name: i for i, name in enumerate(_STATE)}


def draw_modeled_latency(rng: np.random.Generator, mean_s: float, cv: float) -> float:
    """A lognormal round trip with the given mean and coefficient of variation (cv=0: fixed)."""
    if cv <= 0.0 or mean_s <= 0.0:
        return float(mean_s)
    sigma2 = math.log1p(cv * cv)
    return float(rng.lognormal(math.log(mean_s) - 0.5 * sigma2, math.sqrt(sigma2)))


class AsyncRiskEstimator(LeafSystem):
    """Inputs: ``image`` (ImageRgba8U, only when the backend needs one), ``robot_state``,
    ``planar_velocity``, ``obstacle_states``, ``h_min``, ``command`` (v, omega; v is the context's speed).

    Outputs: ``risk`` (held), ``t_vlm`` (the time staleness is measured from),
    ``t_received`` and ``t_captured`` of the held estimate (-inf before the first).
    """

    def __init__(self, backend: RiskModel, *, query: QueryParams, latency: LatencyParams,
                 obstacle_radii, robot_radius: float, seed: int = 0,
                 staleness_clock: str = "capture", initial_risk: float = 1.0,
                 record_frames: bool = False, dt: float = CONTROL_DT):
        super().__init__()
        query.validate()
        latency.validate()
        if staleness_clock not in ("capture", "receipt"):
            raise ValueError("fusion.staleness_clock must be 'capture' or 'receipt', "
                             f"got {staleness_clock!r}")
        self._backend = backend
        self._query = query
        self._lat = latency
        self._seed = int(seed)
        self._dt = dt
        self._clock = staleness_clock
        self._radii = np.asarray(obstacle_radii, float)
        self._robot_radius = float(robot_radius)
        self._record_frames = record_frames
        n = len(self._radii)

        self.needs_image = bool(backend.needs_image)
        if self.needs_image:
            from pydrake.systems.sensors import ImageRgba8U
            self.DeclareAbstractInputPort("image", AbstractValue.Make(ImageRgba8U()))
        self.DeclareVectorInputPort("robot_state", 3)
        self.DeclareVectorInputPort("planar_velocity", 2)
        self.DeclareVectorInputPort("obstacle_states", 4 * n)
        self.DeclareVectorInputPort("h_min", 1)
        self.DeclareVectorInputPort("command", 2)

        # The held estimate (risk, t_received, t_captured: one group each, so that they are
        # state output ports), then the next request id and the counters. A discrete (not
        # unrestricted) update: the rest of the diagram is computed once per step.
        x0 = np.zeros(len(_STATE))
        x0[:3] = (initial_risk, NEVER, NEVER)
        self._groups = [self.DeclareDiscreteState(BasicVector(x0[i:i + 1])) for i in range(3)]
        self._groups.append(self.DeclareDiscreteState(BasicVector(x0[3:])))
        self._bookkeeping = self._groups[3]
        self.DeclarePeriodicDiscreteUpdateEvent(dt, 0.0, self._update)
        risk, t_received, t_captured = self._groups[:3]
        self.DeclareStateOutputPort("risk", risk)
        self.DeclareStateOutputPort("t_vlm", t_captured if staleness_clock == "capture"
                                    else t_received)
        self.DeclareStateOutputPort("t_received", t_received)
        self.DeclareStateOutputPort("t_captured", t_captured)

        # Outside the context, like an LCM receive buffer: the requests and futures in
        # flight, and a log for the metrics. One estimator serves one simulation.
        self._executor = cf.ThreadPoolExecutor(max_workers=latency.max_in_flight,
                                               thread_name_prefix="risk-backend")
        self._futures: dict[int, cf.Future] = {}
        self._next_due = -math.inf
        self._inline = bool(backend.runs_inline) and latency.mode == "modeled"
        self._pending: dict[int, PendingRequest] = {}
        self._abandoned: list[cf.Future] = []
        self.latencies_ms: list[float] = []
        self.errors: collections.Counter = collections.Counter()
        self.frames: dict[int, list] = {}

    # ------------------------------------------------------------ update
    def counters(self, context) -> EstimatorCounters:
        x = self._full_state(context)
        return EstimatorCounters(*(int(v) for v in x[_STATE.index("requests"):]))

    def _full_state(self, context) -> np.ndarray:
        """The groups as one vector, in _STATE order."""
        return np.concatenate([context.get_discrete_state(g).get_value() for g in self._groups])

    def _update(self, context, discrete_state):
        t = context.get_time()
        step = int(round(t / self._dt))
        capture = step % self._query.every_n_steps == 0
        if not capture and (not self._pending or t + 1e-9 < self._next_due):
            return  # nothing due: the discrete state keeps its value
        x = self._full_state(context)
        for request_id in list(self._pending):
            req = self._pending[request_id]
            result = self._collect(req, t)
            if result is None:
                continue
            del self._pending[request_id]
            if result.valid:
                x[_I["valid"]] += 1
                if req.t_capture > x[2]:  # never replace a newer frame's estimate
                    x[:3] = (result.risk, t, req.t_capture)
                if req.outlier_risk is not None:
                    x[_I["outliers"]] += 1
            else:
                x[_I["invalid"]] += 1
                if result.error == "timeout":
                    x[_I["timeouts"]] += 1
                elif result.error == "dropped":
                    x[_I["dropped"]] += 1
                self.errors[str(result.error)] += 1
            if request_id in self.frames:
                self.frames[request_id][2] = result.risk
        if capture:
            if len(self._pending) + self._running_abandoned() < self._lat.max_in_flight:
                request_id = int(x[_I["next_id"]])
                self._pending[request_id] = self._submit(context, request_id, t)
                x[_I["next_id"]] += 1
                x[_I["requests"]] += 1
            else:
                x[_I["skipped_busy"]] += 1
        for i, group in enumerate(self._groups[:3]):
            discrete_state.set_value(group, x[i:i + 1])
        discrete_state.set_value(self._bookkeeping, x[3:])
        # Modeled answers land at known times; wall-mode futures are polled every step.
        self._next_due = (min((r.t_due for r in self._pending.values()), default=math.inf)
                          if self._lat.mode == "modeled" else -math.inf)

    def _running_abandoned(self) -> int:
        if self._lat.mode == "modeled":
            return 0
        self._abandoned = [f for f in self._abandoned if not f.done()]
        return len(self._abandoned)

    def _submit(self, context, request_id: int, t: float) -> PendingRequest:
        rng = np.random.default_rng([self._seed, request_id, 0xA5])
        lat = self._lat
        modeled = draw_modeled_latency(rng, lat.mean_s, lat.cv) + lat.extra_delay_s
        drop = bool(rng.random() < lat.drop_prob)
        outlier = float(rng.random()) if rng.random() < lat.outlier_prob else None
        query = self._make_query(context, t)
        if self._record_frames and query.image is not None:
            self.frames[request_id] = [t, query.image, None]
        if self._inline:  # the answer stays invisible until t_due all the same
            future = cf.Future()
            future.set_result(safe_estimate(self._backend, query))
        else:
            future = self._executor.submit(safe_estimate, self._backend, query)
        self._futures[request_id] = future
        t_due = t + modeled if lat.mode == "modeled" else math.nan
        return PendingRequest(request_id, t, t_due, time.monotonic(), modeled, drop, outlier)

    def _make_query(self, context, t: float) -> RiskQuery:
        image = None
        if self.needs_image:
            image = rgb_from_image(self.GetInputPort("image").Eval(context))
        x = self.GetInputPort("robot_state").Eval(context)
        centers, velocities = unpack_obstacle_states(
            self.GetInputPort("obstacle_states").Eval(context))
        h_min = float(self.GetInputPort("h_min").Eval(context)[0])
        v = abs(float(self.GetInputPort("command").Eval(context)[0]))  # reversing is speed
        return RiskQuery(
            image=image, h_min=h_min, speed=v, t_capture=t, context=controller_context(h_min, v),
            robot_pose=np.array(x), robot_velocity=np.array(
                self.GetInputPort("planar_velocity").Eval(context)),
            obstacle_centers=centers.copy(), obstacle_velocities=velocities.copy(),
            obstacle_radii=self._radii, robot_radius=self._robot_radius)

    def _collect(self, req: PendingRequest, t: float) -> Optional[RiskResult]:
        """The answer if it is visible at t, else None (still pending)."""
        future = self._futures[req.request_id]
        lat = self._lat
        if lat.mode == "modeled":
            if t + 1e-9 < req.t_due:
                return None
            del self._futures[req.request_id]
            if req.modeled_latency_s > lat.timeout_s:
                future.cancel()
                return RiskResult.invalid("timeout")
            try:
                result = future.result(timeout=lat.timeout_s)
            except cf.TimeoutError:
                return RiskResult.invalid("timeout")
            self.latencies_ms.append(1000.0 * req.modeled_latency_s)
            if req.drop:
                return RiskResult.invalid("dropped", result.raw)
            if req.outlier_risk is not None and result.valid:
                return RiskResult.ok(req.outlier_risk, raw=f"outlier (was {result.risk})")
            return result
        if future.done():
            del self._futures[req.request_id]
            self.latencies_ms.append(1000.0 * (time.monotonic() - req.wall_submit))
            return future.result()
        if time.monotonic() - req.wall_submit > lat.timeout_s:
            del self._futures[req.request_id]
            self._abandoned.append(future)
            return RiskResult.invalid("timeout")
        return None

    def recorded_frames(self) -> list:
        """[(t_capture, rgb (H, W, 3) uint8, risk or None)] in capture order."""
        return [tuple(v) for _, v in sorted(self.frames.items())]

    def close(self) -> None:
        for f in self._futures.values():
            f.cancel()
        self._executor.shutdown(wait=False, cancel_futures=True)
