"""The fault matrix: one AlphaAdj rollout per (fault, scenario) against a FaultServer.

:func:`run_fault_cell` drives the rollout through
:class:`~alphaadj_drake.models.http_client.HttpRiskModel`, and :func:`fault_expectations`
states what the safety layer must show for the fault: no collision, the block stale and the
hard cap in force where no valid estimate is held.
"""

from __future__ import annotations

import copy
import dataclasses as dc
import math
import time
import zlib
from collections.abc import Callable, Iterable, Sequence
from typing import Optional

import numpy as np

from alphaadj_drake.experiments.fault_server import FAULTS, FaultServer
from alphaadj_drake.models.base import RiskModel
from alphaadj_drake.models.image_red import ImageRedRisk
from alphaadj_drake.params import CONTROL_DT, AlphaAdjParams
from alphaadj_drake.scenarios.schema import BUILTIN_SCENARIOS

NEVER_VALID = {"down": {"connection"}, "slow": {"timeout"},
               "garbage": {"bad_response", "non_finite"}, "http500": {"http_500"}}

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


def fault_params(block_timeout_s: float = 2.0,
                 base: Optional[AlphaAdjParams] = None) -> AlphaAdjParams:
    """``base`` (default: the defaults), copied, with the block's wait bound set (modeled mode
    waits this long)."""
    p = copy.deepcopy(base) if base is not None else AlphaAdjParams()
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
        fresh_frames = traj["t_captured"][np.isfinite(traj["t_captured"])]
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



def load_vision_model() -> tuple[RiskModel, str]:
    """(EmbeddedRiskModel, note), or the image-based stand-in and why, if it fails to load."""
    try:
        from alphaadj_drake.models.embedded import EmbeddedRiskModel

        return EmbeddedRiskModel.load(), "embedded"
    except (ImportError, OSError, ValueError) as e:
        return ImageRedRisk(), f"stand-in ImageRedRisk (embedded failed to load: {e})"
