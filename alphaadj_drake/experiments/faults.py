"""Fault injection for the risk service, the fault matrix, and a load (soak) driver.

A :class:`FaultServer` serves a real risk model through the project's own service
(:func:`alphaadj_drake.models.server.make_app`) with one fault injected in front of
``POST /risk`` by an outermost middleware:

========== ============================================================================
down       no server at the port, from the start (connections are refused)
killed     the server answers ``kill_after`` requests, then drops every connection and
           stops (deterministic); or it stops after ``kill_after_s`` of wall time
slow       every answer comes after ``delay_s`` (5 s): the client times out first
garbage    200 replies that are not a risk: non-JSON text, ``NaN``, ``Infinity``,
           truncated JSON and a risk given as a string, in turn
outliers   one answer in every 10, at a seeded position, has its risk replaced by 0
           (the adversarial "all clear" beside an obstacle)
http500    every request gets an HTTP 500 JSON error
========== ============================================================================

:func:`run_fault_cell` drives one AlphaAdj rollout against such a server through
:class:`~alphaadj_drake.models.http_client.HttpRiskModel`, and
:func:`fault_expectations` states what the safety layer must show for the fault: no
collision, the block stale and the hard cap in force where no valid estimate is held.
:func:`soak` is a closed-loop load generator (N clients, T seconds) for a live server.
"""

from __future__ import annotations

import asyncio
import contextlib
import dataclasses as dc
import json
import math
import socket
import threading
import time
import zlib
from collections.abc import Callable, Iterable, Sequence
from typing import Optional

import numpy as np
from aiohttp import web

from alphaadj_drake.models.base import RiskModel, RiskQuery, RiskResult
from alphaadj_drake.params import CONTROL_DT, AlphaAdjParams
from alphaadj_drake.scenarios.schema import BUILTIN_SCENARIOS

FAULTS = {
    "down": "no server at the port from the start",
    "killed": "server dies after N answers",
    "slow": "answers after 5 s (client timeout)",
    "garbage": "200 with non-JSON / NaN / inf / bad types",
    "outliers": "10% of answers replaced by risk 0",
    "http500": "every request answered HTTP 500",
}
# The faults under which no valid estimate ever arrives, and the client error each gives.
NEVER_VALID = {"down": {"connection"}, "slow": {"timeout"},
               "garbage": {"bad_response", "non_finite"}, "http500": {"http_500"}}
GARBAGE_REPLIES = (
    ("text/plain", "<html><body>502 upstream confused</body></html>"),
    ("application/json", '{"risk": NaN, "valid": true, "raw": "NaN"}'),
    ("application/json", '{"risk": Infinity, "valid": true, "raw": "inf"}'),
    ("application/json", '{"risk": 0.'),
    ("application/json", '{"risk": "0.3", "valid": true, "raw": "a string"}'),
)
OUTLIER_BLOCK = 10          # one outlier per block of 10 answers: exactly 10%


def free_port(host: str = "127.0.0.1") -> int:
    """A TCP port nothing listens on (bound and released at once)."""
    with socket.socket(socket.AF_INET, socket.SOCK_STREAM) as s:
        s.bind((host, 0))
        return int(s.getsockname()[1])


@dc.dataclass
class FaultStats:
    received: int = 0       # requests to /risk that reached the fault layer
    answered: int = 0       # answered with the model's own (possibly altered) reply
    outliers: int = 0
    dropped: int = 0        # connections dropped after the kill


class FaultServer:
    """A risk service with one injected fault (see the module doc), on loopback.

    ``url`` is valid after :meth:`start` (for ``down``: a port nothing listens on).
    """

    def __init__(self, fault: str, model: RiskModel, *, kill_after: int = 6,
                 kill_after_s: Optional[float] = None, delay_s: float = 5.0, seed: int = 0,
                 host: str = "127.0.0.1"):
        if fault not in FAULTS:
            raise ValueError(f"fault must be one of {sorted(FAULTS)}, got {fault!r}")
        if not isinstance(kill_after, int) or kill_after < 0:
            raise ValueError(f"kill_after must be an int >= 0, got {kill_after!r}")
        self.fault, self.model, self.host = fault, model, host
        self.kill_after, self.kill_after_s = kill_after, kill_after_s
        self.delay_s, self.seed = float(delay_s), int(seed)
        self.stats = FaultStats()
        self.url: Optional[str] = None
        self.killed = threading.Event()
        self._server = None
        self._timer: Optional[threading.Timer] = None
        self._killer: Optional[threading.Thread] = None
        self._lock = threading.Lock()
        self._stopping: Optional[asyncio.Event] = None   # made on the server's loop
        self._stopping_loop: Optional[asyncio.AbstractEventLoop] = None

    # ---- the fault layer ------------------------------------------------------------
    def _is_outlier(self, index: int) -> bool:
        """Answer ``index`` is an outlier iff it holds the seeded slot of its block of 10."""
        block = index // OUTLIER_BLOCK
        slot = np.random.default_rng([self.seed, block, 0x0B7]).integers(OUTLIER_BLOCK)
        return index % OUTLIER_BLOCK == int(slot)

    def _middleware(self):
        @web.middleware
        async def inject(request: web.Request, handler):
            if request.path != "/risk":
                return await handler(request)
            with self._lock:
                index = self.stats.received
                self.stats.received += 1
            fault = self.fault
            if fault == "killed" and (self.killed.is_set() or index >= self.kill_after):
                return self._drop(request)
            if fault == "http500":
                return web.json_response({"error": {
                    "message": "injected fault: internal server error", "type": "server_error",
                    "code": "injected_fault", "param": None}}, status=500)
            if fault == "slow" and not await self._late(request):
                return self._drop(request)
            response = await handler(request)
            with self._lock:
                self.stats.answered += 1
                answered = self.stats.answered
            if fault == "garbage":
                ctype, text = GARBAGE_REPLIES[index % len(GARBAGE_REPLIES)]
                return web.Response(text=text, content_type=ctype)
            if fault == "outliers" and response.status == 200 and self._is_outlier(index):
                body = json.loads(response.body)
                if body.get("valid"):
                    body.update(risk=0.0, raw=f"adversarial outlier (model said {body['risk']})")
                    with self._lock:
                        self.stats.outliers += 1
                    return web.json_response(body)
            if fault == "killed" and answered >= self.kill_after:
                self._kill()
            return response

        return inject

    async def _late(self, request: web.Request) -> bool:
        """Read the request, then wait ``delay_s``; False if the server stops meanwhile."""
        await request.read()  # now, while the client still waits; the handler reuses it
        if self._stopping is None:
            self._stopping_loop = asyncio.get_running_loop()
            self._stopping = asyncio.Event()
        try:
            await asyncio.wait_for(self._stopping.wait(), self.delay_s)
        except asyncio.TimeoutError:
            return True
        return False

    def _drop(self, request: web.Request) -> web.Response:
        """Close the connection without a reply, as a crashed server would."""
        with self._lock:
            self.stats.dropped += 1
        if request.transport is not None:
            request.transport.abort()
        return web.Response(status=503)  # never sent: the transport is gone

    def _kill(self) -> None:
        if not self.killed.is_set():
            self.killed.set()
            # From another thread: ServerThread.stop waits on the server's own loop.
            self._killer = threading.Thread(target=self._stop_server, name="fault-kill",
                                            daemon=True)
            self._killer.start()

    def _stop_server(self) -> None:
        server = self._server
        if server is None:
            return
        if self._stopping is not None:  # wake the slow handlers, so none is left pending
            self._stopping_loop.call_soon_threadsafe(self._stopping.set)
        server.stop()

    # ---- lifecycle --------------------------------------------------------------------
    def start(self) -> FaultServer:
        from alphaadj_drake.models.server import ServerThread, make_app

        if self.fault == "down":
            self.url = f"http://{self.host}:{free_port(self.host)}"
            return self
        app = make_app(self.model, model_name=f"{getattr(self.model, 'name', 'model')}+{self.fault}")
        app.middlewares.insert(0, self._middleware())  # outermost: sees every reply
        self._server = ServerThread(app, host=self.host).start()
        self.url = self._server.url
        if self.fault == "killed" and self.kill_after_s is not None:
            self._timer = threading.Timer(self.kill_after_s, self._kill)
            self._timer.daemon = True
            self._timer.start()
        return self

    def stop(self) -> None:
        if self._timer is not None:
            self._timer.cancel()
        if self._killer is not None:  # a kill in progress finishes the stop
            self._killer.join(timeout=15.0)
        self._stop_server()

    def __enter__(self) -> FaultServer:
        return self.start()

    def __exit__(self, *exc) -> None:
        self.stop()


# ---- the matrix ---------------------------------------------------------------------------
@dc.dataclass
class FaultCell:
    """One rollout of the matrix and what the monitor showed."""

    fault: str
    scenario: str
    seed: int
    env: str
    latency: str
    outcome: str
    min_margin_m: float
    min_h: float
    stale_fraction: float
    hard_cap_fraction: float     # steps stale with alpha_final == alpha_cap_hard
    vlm_requests: int
    vlm_valid: int
    vlm_invalid: int
    errors: dict
    server: dict
    wall_s: float
    steps: int
    checks: list = dc.field(default_factory=list)   # (name, ok, detail)

    @property
    def passed(self) -> bool:
        return all(ok for _, ok, _ in self.checks)

    def failures(self) -> list:
        return [f"{name}: {detail}" for name, ok, detail in self.checks if not ok]


def cell_seed(fault: str, scenario: str) -> int:
    """A fixed seed per (fault, scenario) cell."""
    return zlib.crc32(f"{fault}/{scenario}".encode()) % 10_000


def fault_params(block_timeout_s: float = 2.0) -> AlphaAdjParams:
    """The default parameters with the block's wait bound set (modeled mode waits this long)."""
    p = AlphaAdjParams()
    p.latency.timeout_s = block_timeout_s
    return p.validate()


def fault_expectations(fault: str, traj: dict, metrics: dict, server: dict, *,
                       t_stale: float, kill_time_s: Optional[float] = None
                       ) -> list:
    """What the safety layer must show under ``fault``: a list of (name, ok, detail)."""
    stale = traj["stale"] == 1.0
    hard = traj["alpha_final"] == traj["alpha_cap_hard"]
    checks = [
        ("no collision", metrics["outcome"] != "collision", metrics["outcome"]),
        ("rollout finished", metrics["outcome"] in ("goal", "timeout"), metrics["outcome"]),
        ("hard cap wherever stale", bool(np.all(hard[stale])),
         f"{int(np.sum(stale & ~hard))} stale steps off the hard cap"),
        ("command finite", bool(np.all(np.isfinite(traj["v_cmd"]))
                                and np.all(np.isfinite(traj["omega_cmd"]))), ""),
    ]
    errors = set(metrics["vlm_errors"])
    if fault in NEVER_VALID:
        checks += [
            ("no valid estimate", metrics["vlm_valid"] == 0, f"valid={metrics['vlm_valid']}"),
            ("stale at every step", bool(np.all(stale)), f"stale {np.mean(stale):.3f}"),
            ("hard cap at every step", bool(np.all(hard)), f"hard {np.mean(hard):.3f}"),
            ("the expected client error", bool(errors) and errors <= NEVER_VALID[fault],
             f"errors {sorted(errors)}"),
        ]
    elif fault == "killed":
        answered = server.get("answered", 0)
        valid = metrics["vlm_valid"]
        checks += [
            ("answered before the kill", valid >= 1 and (kill_time_s is not None
                                                         or valid == answered),
             f"valid={valid}, server answered {answered}"),
            ("failed after the kill", metrics["vlm_invalid"] >= 1,
             f"invalid={metrics['vlm_invalid']}"),
        ]
        # After the last valid frame has aged past T_stale, the block is stale for good.
        fresh_frames = traj["t_frame"][np.isfinite(traj["t_frame"])]
        last_frame = float(np.max(fresh_frames)) if len(fresh_frames) else -math.inf
        late = traj["t"] > last_frame + t_stale + CONTROL_DT
        checks += [
            ("stale after the kill", bool(late.any() and np.all(stale[late])),
             f"{int(late.sum())} late steps, stale {np.mean(stale[late]) if late.any() else 0:.3f}"),
            ("hard cap after the kill", bool(late.any() and np.all(hard[late])), ""),
        ]
        if kill_time_s is not None:
            checks.append(("no fresh frame after the kill", last_frame <= kill_time_s + 1e-9,
                           f"last frame {last_frame:.2f} s, killed at {kill_time_s:.2f} s"))
    elif fault == "outliers":
        fresh = ~stale
        soft = traj["alpha_final"] <= traj["alpha_cap_soft"] + 1e-12
        zero_risk_fresh = fresh & (traj["risk"] == 0.0)
        checks += [
            ("every answer valid", metrics["vlm_invalid"] == 0,
             f"invalid={metrics['vlm_invalid']} {sorted(errors)}"),
            ("outliers injected", server.get("outliers", 0) >= 1,
             f"outliers={server.get('outliers', 0)} of {server.get('answered', 0)}"),
            ("an outlier was held", bool(zero_risk_fresh.any()),
             f"{int(zero_risk_fresh.sum())} steps with risk 0"),
            ("soft cap bounds alpha", bool(np.all(soft[fresh])), ""),
            ("mostly fresh", float(np.mean(stale)) < 0.1, f"stale {np.mean(stale):.3f}"),
        ]
    return checks


def run_fault_cell(fault: str, scenario: str, model: RiskModel, *, env: str = "warehouse",
                   latency: str = "modeled", seed: Optional[int] = None,
                   server: Optional[FaultServer] = None,
                   client_timeout_s: Optional[float] = None,
                   block_timeout_s: float = 2.0, kill_after: int = 6,
                   kill_after_s: Optional[float] = None,
                   params: Optional[AlphaAdjParams] = None) -> FaultCell:
    """One AlphaAdj rollout against ``fault``, scored by :func:`fault_expectations`.

    ``server`` is reused if given (its stats are read as deltas); otherwise one is started
    and stopped here. ``client_timeout_s`` is the HTTP client's bound and must be below
    ``block_timeout_s`` (how long the modeled block waits for an answer); by default 0.5 s,
    and 0.25 s for 'slow' (any bound under its 5 s delay times out; a shorter one is faster).
    """
    from alphaadj_drake.diagrams.rollout import RolloutConfig, run_rollout
    from alphaadj_drake.models.http_client import HttpRiskModel

    if client_timeout_s is None:
        client_timeout_s = 0.25 if fault == "slow" else 0.5
    if not client_timeout_s < block_timeout_s:
        raise ValueError(f"client_timeout_s ({client_timeout_s}) must be < block_timeout_s "
                         f"({block_timeout_s}): the block would give up before the client")
    seed = cell_seed(fault, scenario) if seed is None else int(seed)
    params = params if params is not None else fault_params(block_timeout_s)
    own = server is None
    if own:
        server = FaultServer(fault, model, kill_after=kill_after, kill_after_s=kill_after_s,
                             seed=seed).start()
    before = dc.asdict(server.stats)
    client = HttpRiskModel(server.url, timeout_s=client_timeout_s)
    started = time.perf_counter()
    kill_time = None
    try:
        result = run_rollout(RolloutConfig(scenario=scenario, env=env, method="alphaadj",
                                           risk=server.url, latency=latency, seed=seed,
                                           params=params), risk_model=client)
    finally:
        client.close()
        if own:
            server.stop()
    wall = time.perf_counter() - started
    stats = {k: v - before[k] for k, v in dc.asdict(server.stats).items()}
    if kill_after_s is not None and fault == "killed":
        # Wall mode paces sim time at real time; the kill fell at about kill_after_s.
        kill_time = kill_after_s + 0.5
    traj, m = result.trajectory, result.metrics
    stale = traj["stale"] == 1.0
    hard = traj["alpha_final"] == traj["alpha_cap_hard"]
    cell = FaultCell(
        fault=fault, scenario=scenario, seed=seed, env=env, latency=latency,
        outcome=m["outcome"], min_margin_m=m["min_margin_m"], min_h=m["min_h"],
        stale_fraction=float(np.mean(stale)), hard_cap_fraction=float(np.mean(stale & hard)),
        vlm_requests=m["vlm_requests"], vlm_valid=m["vlm_valid"], vlm_invalid=m["vlm_invalid"],
        errors=dict(m["vlm_errors"]), server=stats, wall_s=wall, steps=m["steps"])
    cell.checks = fault_expectations(
        fault, traj, m, stats, t_stale=params.fusion.t_stale, kill_time_s=kill_time)
    return cell


def run_fault_matrix(model: RiskModel, faults: Iterable[str] = tuple(FAULTS),
                     scenarios: Sequence[str] = BUILTIN_SCENARIOS, *, env: str = "warehouse",
                     progress: Optional[Callable[[FaultCell], None]] = None, **options
                     ) -> list[FaultCell]:
    """Every (fault, scenario) cell, one server per fault (a fresh one per cell for 'killed')."""
    cells = []
    for fault in faults:
        shared = None if fault == "killed" else FaultServer(fault, model).start()
        try:
            for scenario in scenarios:
                cell = run_fault_cell(fault, scenario, model, env=env, server=shared, **options)
                cells.append(cell)
                if progress is not None:
                    progress(cell)
        finally:
            if shared is not None:
                shared.stop()
    return cells


def format_fault_table(cells: Sequence[FaultCell]) -> str:
    """A Markdown table: fault x scenario with outcome, margin, staleness, hard cap, VLM counts."""
    head = ("| fault | scenario | latency | seed | outcome | min margin m | stale | hard cap "
            "| vlm valid/invalid | errors | checks |")
    lines = [head, "|" + " --- |" * 11]
    for c in cells:
        errs = ", ".join(f"{k}:{v}" for k, v in sorted(c.errors.items())) or "-"
        verdict = "pass" if c.passed else "FAIL: " + "; ".join(c.failures())
        lines.append(
            f"| {c.fault} | {c.scenario} | {c.latency} | {c.seed} | {c.outcome} "
            f"| {c.min_margin_m:.3f} | {c.stale_fraction:.3f} | {c.hard_cap_fraction:.3f} "
            f"| {c.vlm_valid}/{c.vlm_invalid} | {errs} | {verdict} |")
    return "\n".join(lines)


# ---- image-based stand-in -------------------------------------------------------------------
class ImageRedRisk(RiskModel):
    """A stand-in vision model when the embedded weights will not load: the share of
    strongly red-orange pixels in the lower half of the frame (obstacles are warm-coloured)."""

    name = "image-red-standin"
    needs_image = True

    def estimate(self, query: RiskQuery) -> RiskResult:
        img = query.image
        if not isinstance(img, np.ndarray) or img.ndim != 3:
            return RiskResult.invalid("no_image")
        lower = img[img.shape[0] // 2:].astype(np.int16)
        red = (lower[..., 0] > 120) & (lower[..., 0] - lower[..., 2] > 60)
        return RiskResult.ok(min(1.0, 4.0 * float(np.mean(red))), raw="red share")


def load_vision_model() -> tuple[RiskModel, str]:
    """(EmbeddedRiskModel, note), or the image-based stand-in and why, if it fails to load."""
    try:
        from alphaadj_drake.models.embedded import EmbeddedRiskModel

        return EmbeddedRiskModel.load(), "embedded"
    except (ImportError, OSError, ValueError) as e:
        return ImageRedRisk(), f"stand-in ImageRedRisk (embedded failed to load: {e})"


# ---- load / soak ----------------------------------------------------------------------------
TRANSPORT_ERRORS = ("connection", "timeout", "http_", "bad_response", "client_error", "closed")


def is_transport_error(error: Optional[str]) -> bool:
    """True when the client got no answer from the model (as opposed to a model-level
    'no estimate', which is an answer)."""
    return bool(error) and str(error).startswith(TRANSPORT_ERRORS)


@dc.dataclass
class SoakReport:
    clients: int
    seconds: float
    sent: int
    answered: int               # replies from the model (a risk, or its own 'no estimate')
    valid: int                  # of those, with a valid risk
    failed: int                 # no answer: connection, timeout, HTTP error, bad reply
    lost: int                   # sent and never came back at all
    errors: dict
    latencies_ms: np.ndarray    # of the answered requests
    wall_s: float

    def percentile(self, q: float) -> float:
        return float(np.percentile(self.latencies_ms, q)) if len(self.latencies_ms) else math.nan

    def summary(self) -> str:
        rate = self.answered / self.wall_s if self.wall_s > 0 else math.nan
        return (f"clients={self.clients} seconds={self.seconds:g} sent={self.sent} "
                f"answered={self.answered} (valid risk {self.valid}) failed={self.failed} "
                f"lost={self.lost} throughput={rate:.1f} req/s p50={self.percentile(50):.1f} ms "
                f"p99={self.percentile(99):.1f} ms max={self.percentile(100):.1f} ms "
                f"errors={self.errors or '{}'}")


def soak(url: str, *, clients: int = 32, seconds: float = 60.0,
         frames: Optional[Sequence[np.ndarray]] = None, timeout_s: float = 120.0,
         context: str = "Context: h_min=0.500 and current speed v=0.40 m/s.") -> SoakReport:
    """``clients`` threads, each sending one request after another for ``seconds``.

    All go through one shared :class:`HttpRiskModel` (the robot's client). The generous
    ``timeout_s`` makes a slow reply an answer, not a loss: the point is that the server
    queues every request and drops none. Every thread is joined before the counts are made.
    """
    from alphaadj_drake.models.http_client import HttpRiskModel

    if clients < 1 or seconds <= 0:
        raise ValueError(f"clients must be >= 1 and seconds > 0, got {clients}, {seconds}")
    if frames is None:
        rng = np.random.default_rng(0)
        frames = [rng.integers(0, 256, (240, 320, 3), dtype=np.uint8) for _ in range(4)]
    lock = threading.Lock()
    counts = {"sent": 0, "answered": 0, "valid": 0, "failed": 0}
    latencies: list[float] = []
    errors: dict = {}
    deadline = time.monotonic() + seconds
    client = HttpRiskModel(url, timeout_s=timeout_s)

    def worker(k: int) -> None:
        i = 0
        while time.monotonic() < deadline:
            q = RiskQuery(image=frames[(k + i) % len(frames)], h_min=0.5, speed=0.4,
                          t_capture=0.0, context=context)
            with lock:
                counts["sent"] += 1
            t0 = time.perf_counter()
            r = client.estimate(q)
            dt = 1e3 * (time.perf_counter() - t0)
            with lock:
                if r.error:
                    errors[str(r.error)] = errors.get(str(r.error), 0) + 1
                if is_transport_error(r.error):
                    counts["failed"] += 1
                else:
                    counts["answered"] += 1
                    counts["valid"] += bool(r.valid)
                    latencies.append(dt)
            i += 1

    started = time.perf_counter()
    threads = [threading.Thread(target=worker, args=(k,), daemon=True) for k in range(clients)]
    for t in threads:
        t.start()
    for t in threads:
        t.join(timeout=seconds + timeout_s + 10.0)
    wall = time.perf_counter() - started
    client.close()
    lost = counts["sent"] - counts["answered"] - counts["failed"]
    return SoakReport(clients, seconds, counts["sent"], counts["answered"], counts["valid"],
                      counts["failed"], lost, errors, np.asarray(latencies), wall)


@contextlib.contextmanager
def serving(model: RiskModel):
    """Serve ``model`` through the real service on a free loopback port; yields the URL."""
    from alphaadj_drake.models.server import ServerThread, make_app

    server = ServerThread(make_app(model)).start()
    try:
        yield server.url
    finally:
        server.stop()
