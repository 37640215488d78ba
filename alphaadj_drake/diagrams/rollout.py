"""run_rollout: build, simulate and score one (scenario, env, method, risk, latency, seed)."""

from __future__ import annotations

import concurrent.futures as cf
import contextlib
import copy
import dataclasses as dc
import gc
import math
import time
from typing import Optional, Union

import numpy as np
from pydrake.systems.analysis import Simulator

from alphaadj_drake.diagrams.collision_attribution import attribute_collision
from alphaadj_drake.diagrams.metrics import RolloutMetrics
from alphaadj_drake.diagrams.navigation import (
    NavigationHandles,
    build_navigation_diagram,
    parse_method,
)
from alphaadj_drake.models.base import RiskModel, RiskResult
from alphaadj_drake.params import CONTROL_DT, CONTROL_RATE_HZ, AlphaAdjParams
from alphaadj_drake.scenarios.schema import ENVIRONMENTS, Scenario, load_scenario
from alphaadj_drake.systems.cbf_qp_controller import QpStatus

LATENCY_HELP = "modeled | modeled:<mean_s> | wall"


def apply_latency_spec(spec: str, params: AlphaAdjParams) -> AlphaAdjParams:
    """A copy of params with the latency mode (and mean) of ``spec``."""
    if not isinstance(spec, str):
        raise ValueError(f"latency must be one of {LATENCY_HELP}, got {spec!r}")
    params = copy.deepcopy(params)
    s = spec.strip()
    if s == "wall":
        params.latency.mode = "wall"
    elif s == "modeled" or s.startswith("modeled:"):
        params.latency.mode = "modeled"
        if ":" in s:
            try:
                params.latency.mean_s = float(s.split(":", 1)[1])
            except ValueError:
                raise ValueError(f"latency {s!r}: the mean after 'modeled:' must be seconds, "
                                 "e.g. modeled:0.695") from None
    else:
        raise ValueError(f"unknown latency {spec!r}: use one of {LATENCY_HELP}")
    params.latency.validate()
    return params


@contextlib.contextmanager
def gc_frozen():
    """Keeps the objects alive on entry out of the cyclic GC's scans until exit.

    A full collection scans every tracked object: about 25 ms with Drake and aiohttp
    loaded, about 100 ms with torch, which in wall mode is a run of missed control steps.
    Objects made inside are still collected; on exit the frozen ones return to the oldest
    generation. Where the caller froze the heap already, its freeze is left alone.
    The freeze is process-wide: not for rollouts run concurrently on threads of one process
    (the runner's workers are processes).
    """
    if gc.get_freeze_count():
        yield
        return
    gc.freeze()
    try:
        yield
    finally:
        gc.unfreeze()


def wall_lag_monitor(inner):
    """Wraps a Simulator monitor; ``lags_s`` collects each step's lag behind real time (s).

    The clock starts at the first call (Simulator.Initialize, t = 0), so a lag is how much
    later than its deadline (that call + t) the step to t ended; a step that keeps up ends
    early (compute time minus the period).
    """
    lags_s: list[float] = []
    origin = []

    def monitor(root_context):
        now, t = time.perf_counter(), root_context.get_time()
        if origin:
            lags_s.append(now - origin[0] - t)
        else:
            origin.append(now - t)
        return inner(root_context)
    return monitor, lags_s


class UnusedRiskModel(RiskModel):
    """Stands in for the risk backend of a fixed-alpha method, which never reads the risk."""

    name = "unused"
    needs_image = False

    def estimate(self, query) -> RiskResult:
        return RiskResult.invalid("unused: the method's alpha is fixed")


APPEARANCES = ("kind", "uniform")


def split_risk_appearance(risk: str) -> tuple[str, str]:
    """'embedded@uniform' -> ('embedded', 'uniform'): the appearance swap of an attribution run
    (every obstacle drawn as the same plain cylinder); without '@', the kinds' own looks."""
    spec, sep, appearance = str(risk).partition("@")
    if not sep:
        return spec, "kind"
    if appearance not in APPEARANCES:
        raise ValueError(f"risk {risk!r}: the appearance after '@' must be one of "
                         f"{', '.join(APPEARANCES)}, e.g. embedded@uniform")
    return spec, appearance


@dc.dataclass
class RolloutConfig:
    scenario: Union[str, Scenario] = "frontal"   # built-in name, YAML path or a Scenario
    env: str = "toy"
    method: str = "alphaadj"
    risk: str = "oracle"                         # a registry spec, optionally "<spec>@uniform"
    latency: str = "modeled"
    seed: int = 0
    params: AlphaAdjParams = dc.field(default_factory=AlphaAdjParams)
    record_frames: bool = False
    randomize: bool = True                       # apply the scenario's seeded randomisation
    # Fixed-alpha methods ignore the risk: skip its camera and model (same trajectory, faster).
    skip_unused_risk: bool = True

    @property
    def risk_spec(self) -> str:
        """The backend's spec: ``risk`` without an ``@appearance`` suffix."""
        return split_risk_appearance(self.risk)[0]

    @property
    def appearance(self) -> str:
        return split_risk_appearance(self.risk)[1]

    def validate(self) -> RolloutConfig:
        if self.env not in ENVIRONMENTS:
            raise ValueError(f"env must be one of {ENVIRONMENTS}, got {self.env!r}")
        if isinstance(self.seed, bool) or not isinstance(self.seed, (int, np.integer)) \
                or self.seed < 0:
            raise ValueError(f"seed must be an int >= 0, got {self.seed!r}")
        self.params.validate()
        split_risk_appearance(self.risk)
        return self

    @property
    def scenario_name(self) -> str:
        return self.scenario.name if isinstance(self.scenario, Scenario) else str(self.scenario)


@dc.dataclass
class RolloutResult:
    config: RolloutConfig
    scenario: Scenario
    metrics: dict
    trajectory: dict
    frames: list = dc.field(default_factory=list)


def _percentile(values, q) -> Optional[float]:
    return float(np.percentile(values, q)) if len(values) else None


# |u_safe - u_nom| above this counts as a step where the safety filter acts (m/s).
FILTER_ACTIVE_TOL = 1e-6


def vision_binding(traj: dict) -> dict:
    """How often the risk, not the cap, sets alpha: the fresh steps with alpha_vlm <
    alpha_cap_soft, over all fresh steps and over the fresh steps where the filter acts."""
    fresh = traj["stale"] < 0.5
    binds = fresh & (traj["alpha_vlm"] < traj["alpha_cap_soft"])
    active = fresh & (np.hypot(traj["u_safe_x"] - traj["u_nom_x"],
                               traj["u_safe_y"] - traj["u_nom_y"]) > FILTER_ACTIVE_TOL)
    return {
        "vision_bind_fraction": float(np.mean(binds[fresh])) if fresh.any() else None,
        "vision_bind_active_fraction": (float(np.mean(binds[active])) if active.any()
                                        else None),
    }


def compute_metrics(traj: dict, outcome: str, outcome_step: int) -> dict:
    """The RolloutMetrics fields that come from a monitor trajectory."""
    x, y = traj["x"], traj["y"]
    path = float(np.sum(np.hypot(np.diff(x), np.diff(y)))) if len(x) > 1 else 0.0
    status = traj["qp_status"]
    clearance = traj["clearance_m"]
    metrics = {
        "success": outcome == "goal",
        "outcome": outcome,
        "time_to_goal_s": float(traj["t"][outcome_step]) if outcome == "goal" else None,
        "min_margin_m": float(np.min(clearance)) if np.all(np.isfinite(clearance)) else None,
        "min_h": float(np.min(traj["h_min"])) if np.all(np.isfinite(traj["h_min"])) else None,
        "path_length_m": path,
        "steps": int(outcome_step),
        "sim_time_s": float(traj["t"][outcome_step]),
        "stale_fraction": float(np.mean(traj["stale"])),
        "mean_alpha_final": float(np.mean(traj["alpha_final"])),
        # Steps the QP did not solve as posed (a relaxed escape, a brake or a bad input).
        "qp_fallback_steps": int(np.sum(status != float(QpStatus.SOLVED))),
    }
    metrics.update(vision_binding(traj))
    return metrics


def run_rollout(config: RolloutConfig, *, risk_model: Optional[RiskModel] = None,
                meshcat=None) -> RolloutResult:
    """Simulate one rollout to the goal, a collision or max_steps, and score it.

    ``risk_model`` overrides ``config.risk`` (a backend object built by the
    caller, e.g. shared across rollouts); it is not closed here.
    """
    config.validate()
    params = apply_latency_spec(config.latency, config.params)
    base = (config.scenario if isinstance(config.scenario, Scenario)
            else load_scenario(config.scenario, robot_radius=params.robot.radius))
    scenario = base.randomized(config.seed) if config.randomize else copy.deepcopy(base)
    scenario.validate(robot_radius=params.robot.radius)
    own_model = risk_model is None
    spec = parse_method(config.method, params)
    if own_model and not spec.queries_risk and config.skip_unused_risk:
        risk_model = UnusedRiskModel()
    elif own_model:
        from alphaadj_drake.models.registry import make_risk_model
        risk_model = make_risk_model(config.risk_spec)
    # The rollout owns the backend's pool. It is shut down without waiting: a hung backend call
    # must not hold up the end of the run (closing the model releases it where it can).
    pool = cf.ThreadPoolExecutor(max_workers=params.latency.max_in_flight,
                                 thread_name_prefix="risk-backend")
    handles: Optional[NavigationHandles] = None
    try:
        handles = build_navigation_diagram(
            scenario, config.method, risk_model, params, env=config.env, seed=config.seed,
            record_frames=config.record_frames, meshcat=meshcat, executor=pool,
            appearance=config.appearance, environment_proximity=False)
        return _simulate(config, params, scenario, handles,
                         config.risk if own_model else risk_model.name)
    finally:
        if handles is not None:
            handles.close()   # cancels what is still queued
        pool.shutdown(wait=False, cancel_futures=True)
        if own_model:
            risk_model.close()


def _simulate(config: RolloutConfig, params: AlphaAdjParams, scenario: Scenario,
              handles: NavigationHandles, risk_name: str) -> RolloutResult:
    wall_start = time.perf_counter()
    simulator = Simulator(handles.diagram)
    lags_s: list[float] = []
    if params.latency.mode == "wall":
        step_monitor, lags_s = wall_lag_monitor(handles.monitor.simulator_monitor())
        simulator.set_monitor(step_monitor)
        simulator.set_target_realtime_rate(1.0)
        handles.warm_up(simulator.get_mutable_context())
    else:
        simulator.set_monitor(handles.monitor.simulator_monitor())
    with gc_frozen():
        simulator.Initialize()
        simulator.ResetStatistics()
        run_start = time.perf_counter()
        simulator.AdvanceTo(scenario.max_steps * CONTROL_DT + 0.5 * CONTROL_DT)
        run_wall = time.perf_counter() - run_start
    root = simulator.get_context()
    traj, outcome, step = handles.trajectory(root)
    figures = compute_metrics(traj, outcome, step)
    figures["staleness_clock"] = params.fusion.staleness_clock
    if not handles.method.uses_risk:
        figures.update(vision_bind_fraction=None, vision_bind_active_fraction=None)
    figures.update(collision_metrics(traj, outcome, step, scenario, params))
    est = handles.estimator
    est_context = est.GetMyContextFromRoot(root)
    counters = est.counters(est_context)
    lat = est.latencies_ms(est_context)
    record = RolloutMetrics(
        scenario=scenario.name, env=config.env, method=config.method, risk_backend=risk_name,
        latency=config.latency, seed=int(config.seed), **figures,
        control_rate_hz=(CONTROL_RATE_HZ if params.latency.mode == "modeled"
                         else (step / run_wall if run_wall > 0 else math.nan)),
        vlm_requests=counters.requests, vlm_valid=counters.valid,
        vlm_invalid=counters.invalid, vlm_skipped_busy=counters.skipped_busy,
        vlm_timeouts=counters.timeouts, vlm_errors=est.errors(est_context),
        latency_ms_p50=_percentile(lat, 50), latency_ms_p95=_percentile(lat, 95),
        wall_time_s=time.perf_counter() - wall_start,
        realtime_factor=(figures["sim_time_s"] / run_wall) if run_wall > 0 else None,
        wall_lag_max_ms=1e3 * max(lags_s) if lags_s else None,
        wall_lag_p99_ms=_percentile(np.array(lags_s) * 1e3, 99))
    metrics = record.as_dict()
    frames = est.recorded_frames(est_context) if config.record_frames else []
    return RolloutResult(config, scenario, metrics, traj, frames)


def collision_metrics(traj: dict, outcome: str, step: int, scenario: Scenario,
                      params: AlphaAdjParams) -> dict:
    """Who ran into whom (see diagrams/collision_attribution.py); all None without a collision."""
    return attribute_collision(traj, outcome, step, [ob.radius for ob in scenario.obstacles],
                               params.robot.radius, params.robot.v_max, CONTROL_DT)
