"""The asynchronous risk block inside the built diagram: hold, staleness, latency modes, faults."""

import gc
import threading
import time

import numpy as np
import pytest
from fake_backends import ConstantRisk, HangingRisk, ScriptedRisk, SlowOracle

from alphaadj_drake.diagrams.rollout import (
    RolloutConfig,
    gc_frozen,
    run_rollout,
    wall_lag_monitor,
)
from alphaadj_drake.models.base import RiskModel, RiskResult
from alphaadj_drake.models.oracle import OracleRiskModel
from alphaadj_drake.params import AlphaAdjParams
from alphaadj_drake.scenarios.schema import Obstacle, Scenario
from alphaadj_drake.systems.async_risk_estimator import draw_modeled_latency


def far_goal(max_steps=1800, obstacles=()):
    """A run that can only end by timeout: the goal is out of reach in max_steps."""
    return Scenario(name="far", start=[0.0, 0.0, 0.0], goal=[60.0, 0.0],
                    obstacles=list(obstacles), max_steps=max_steps)


def params_with(**latency):
    p = AlphaAdjParams()
    for k, v in latency.items():
        setattr(p.latency, k, v)
    return p


def test_two_second_backend_stays_stale_and_uses_the_hard_cap():
    model = ConstantRisk(0.0)
    r = run_rollout(RolloutConfig(scenario="frontal", latency="modeled:2.0",
                                  params=params_with(cv=0.0)), risk_model=model)
    t = r.trajectory
    assert np.all(t["stale"] == 1.0)
    np.testing.assert_array_equal(t["alpha_final"], t["alpha_cap_hard"])


def test_fast_backend_is_fresh_and_bounded_by_the_soft_cap():
    r = run_rollout(RolloutConfig(scenario="cluttered", latency="modeled:0.05"),
                    risk_model=ConstantRisk(0.0))
    t = r.trajectory
    fresh = t["stale"] == 0.0
    assert fresh.mean() > 0.95
    assert np.all(t["alpha_final"][fresh] == np.minimum(t["alpha_vlm"], t["alpha_cap_soft"])[fresh])


def test_hold_keeps_last_valid_value_across_invalid_answers():
    script = [0.8, None, None, RuntimeError("backend bug"), None, 0.3]
    model = ScriptedRisk(script, default=None)
    r = run_rollout(RolloutConfig(scenario=far_goal(max_steps=400), latency="modeled:0.1",
                                  params=params_with(cv=0.0)), risk_model=model)
    t = r.trajectory
    # Request k is captured at 0.5 k s and lands 0.1 s later.
    def risk_at(time_s):
        return t["risk"][int(round(time_s * 60))]
    assert risk_at(0.3) == pytest.approx(0.8)
    for k in (1, 2, 3, 4):  # invalid answers land at 0.6, 1.1, 1.6, 2.1 s: the hold stays
        assert risk_at(0.5 * k + 0.2) == pytest.approx(0.8)
        assert t["t_received"][int(round((0.5 * k + 0.2) * 60))] == pytest.approx(0.1, abs=1e-9)
    assert risk_at(2.7) == pytest.approx(0.3)
    assert r.metrics["vlm_invalid"] >= 4
    assert r.metrics["vlm_errors"].get("no_estimate", 0) >= 3
    assert any(k.startswith("exception") for k in r.metrics["vlm_errors"])


def test_out_of_order_answers_never_replace_a_newer_frame():
    # Request 0 takes 1.2 s, request 1 0.1 s: request 0's answer is older and must be ignored.
    class Ordered(RiskModel):
        name, needs_image = "ordered", False

        def estimate(self, query):
            return RiskResult.ok(0.9 if query.t_capture == 0.0 else 0.1)

    p = params_with(cv=0.0, max_in_flight=3)
    cfg = RolloutConfig(scenario=far_goal(max_steps=120), params=p, latency="modeled:0.1")
    r = run_rollout(cfg, risk_model=Ordered())
    assert r.trajectory["risk"][int(0.2 * 60)] == pytest.approx(0.9)  # first answer
    assert r.trajectory["risk"][int(0.7 * 60)] == pytest.approx(0.1)


@pytest.mark.parametrize("model_factory", [HangingRisk, lambda: ScriptedRisk([], default=None)])
def test_loop_runs_all_1800_steps_whatever_the_backend_does(model_factory):
    model = model_factory()
    p = params_with(timeout_s=0.05)
    try:
        r = run_rollout(RolloutConfig(scenario=far_goal(), params=p), risk_model=model)
    finally:
        model.close()
    assert r.metrics["outcome"] == "timeout"
    assert r.metrics["steps"] == 1800
    assert len(r.trajectory["t"]) == 1801
    assert np.all(r.trajectory["stale"] == 1.0)


def test_modeled_mode_is_identical_on_slow_and_fast_backends():
    scenario = Scenario(name="tight", start=[0.0, 0.0, 0.0], goal=[5.0, 0.0],
                        obstacles=[Obstacle(center=[2.5, 0.1], radius=0.35)], max_steps=420)
    cfg = RolloutConfig(scenario=scenario, seed=4)
    fast = run_rollout(cfg, risk_model=OracleRiskModel())
    slow = run_rollout(cfg, risk_model=SlowOracle(0.03))
    for k in fast.trajectory:
        assert np.array_equal(fast.trajectory[k], slow.trajectory[k], equal_nan=True), k


def test_modeled_fault_injection_is_seeded_and_counted():
    p = params_with(drop_prob=0.3, outlier_prob=0.2)
    cfg = RolloutConfig(scenario="frontal", params=p, seed=11)
    a, b = run_rollout(cfg, risk_model=OracleRiskModel()), run_rollout(
        cfg, risk_model=OracleRiskModel())
    assert a.metrics["vlm_errors"] == b.metrics["vlm_errors"]
    assert a.metrics["vlm_errors"].get("dropped", 0) > 0
    assert np.array_equal(a.trajectory["risk"], b.trajectory["risk"])


def test_modeled_latency_distribution_has_the_requested_mean():
    rng = np.random.default_rng(0)
    draws = np.array([draw_modeled_latency(rng, 0.695, 0.15) for _ in range(20000)])
    assert draws.mean() == pytest.approx(0.695, rel=0.01)
    assert draws.std() / draws.mean() == pytest.approx(0.15, rel=0.05)
    assert draw_modeled_latency(rng, 0.4, 0.0) == 0.4


def test_receipt_clock_counts_a_late_answer_as_fresh():
    # 1.0 s latency, T_stale 0.8 s: by capture time always stale, by receipt time fresh.
    p = params_with(cv=0.0)
    p.fusion.t_stale = 0.8
    r_capture = run_rollout(RolloutConfig(scenario=far_goal(max_steps=300), params=p,
                                          latency="modeled:1.0"), risk_model=ConstantRisk(0.5))
    p.fusion.staleness_clock = "receipt"
    r_receipt = run_rollout(RolloutConfig(scenario=far_goal(max_steps=300), params=p,
                                          latency="modeled:1.0"), risk_model=ConstantRisk(0.5))
    assert np.all(r_capture.trajectory["stale"] == 1.0)
    assert np.all(r_receipt.trajectory["stale"][90:] == 0.0)


class ImageConstantRisk(RiskModel):
    name, needs_image = "image-constant", True

    def estimate(self, query):
        assert query.image is not None and query.image.ndim == 3
        return RiskResult.ok(0.1)


def test_wall_mode_survives_the_http_server_dying_mid_run():
    from alphaadj_drake.models.http_client import HttpRiskModel
    from alphaadj_drake.models.server import ServerThread, make_app

    server = ServerThread(make_app(ImageConstantRisk())).start()
    scenario = Scenario(name="wall", start=[0.0, 0.0, 0.0], goal=[4.0, 0.0],
                        obstacles=[Obstacle(center=[2.2, 0.15], radius=0.3)], max_steps=720)
    p = params_with(timeout_s=0.5)
    client = HttpRiskModel(server.url, timeout_s=0.5)
    killer = threading.Timer(2.0, server.stop)
    killer.start()
    started = time.monotonic()
    try:
        r = run_rollout(RolloutConfig(scenario=scenario, latency="wall", params=p),
                        risk_model=client)
    finally:
        killer.cancel()
        server.stop()
        client.close()
    wall = time.monotonic() - started
    m, t = r.metrics, r.trajectory
    assert m["outcome"] == "goal", m
    assert m["vlm_valid"] >= 1, "the server answered before it died"
    assert m["vlm_invalid"] >= 1, "and failed after"
    assert wall >= 0.9 * m["sim_time_s"], "wall mode runs at real time"
    # The lag is measured (a step that keeps up ends before its deadline) and bounded.
    assert m["wall_lag_p99_ms"] <= m["wall_lag_max_ms"] < 500.0
    # After the server died and T_stale passed, the block is stale and the hard cap rules.
    late = t["t"] > 2.0 + 0.5 + p.fusion.t_stale + 0.5
    assert late.any() and np.all(t["stale"][late] == 1.0)
    np.testing.assert_array_equal(t["alpha_final"][late], t["alpha_cap_hard"][late])


class _Clock:
    def __init__(self):
        self.t = 0.0

    def get_time(self):
        return self.t


def test_wall_lag_monitor_measures_lateness_against_real_time(monkeypatch):
    import alphaadj_drake.diagrams.rollout as rollout
    # perf_counter scripted (1 ms a step, an 80 ms stall in step 2): a loaded machine's
    # scheduler cannot make step 1 late.
    wall = [100.0]
    monkeypatch.setattr(rollout.time, "perf_counter", lambda: wall[0])
    calls = []
    monitor, lags_s = wall_lag_monitor(lambda ctx: calls.append(ctx.get_time()) or "status")
    clock = _Clock()
    assert monitor(clock) == "status"  # the first call starts the clock
    for step in range(1, 4):
        clock.t = step * 0.02
        wall[0] += 0.001 + (0.08 if step == 2 else 0.0)
        assert monitor(clock) == "status"
    assert calls == [0.0, 0.02, 0.04, 0.06]
    assert len(lags_s) == 3
    # Step 1 ends 20 ms early; step 2, after an 80 ms stall, 40 ms late; step 3 still 20 ms late.
    assert lags_s[0] < 0.0
    assert 0.038 < lags_s[1] < 0.2
    assert lags_s[2] == pytest.approx(lags_s[1] - 0.02, abs=0.01)


def test_gc_frozen_freezes_for_the_run_and_leaves_a_callers_freeze_alone():
    assert gc.get_freeze_count() == 0
    with gc_frozen():
        assert gc.get_freeze_count() > 0
    assert gc.get_freeze_count() == 0
    with pytest.raises(RuntimeError), gc_frozen():
        raise RuntimeError("a failing rollout")
    assert gc.get_freeze_count() == 0
    gc.freeze()
    try:
        frozen = gc.get_freeze_count()
        with gc_frozen():
            pass
        assert gc.get_freeze_count() == frozen
    finally:
        gc.unfreeze()


class _FreezeRecorder(OracleRiskModel):
    runs_inline = True  # called at capture, inside the simulation

    def __init__(self):
        self.freeze_counts = []

    def estimate(self, query):
        self.freeze_counts.append(gc.get_freeze_count())
        return super().estimate(query)


def test_rollout_freezes_the_gc_while_it_simulates_and_restores_it():
    scenario = Scenario(name="short", start=[0.0, 0.0, 0.0], goal=[3.0, 0.0], obstacles=[],
                        max_steps=60)
    backend = _FreezeRecorder()
    m = run_rollout(RolloutConfig(scenario=scenario), risk_model=backend).metrics
    assert backend.freeze_counts and min(backend.freeze_counts) > 0
    assert gc.get_freeze_count() == 0
    assert m["wall_lag_max_ms"] is None and m["wall_lag_p99_ms"] is None  # modeled latency


class _ThreadRecorder(OracleRiskModel):
    def __init__(self, inline):
        self.runs_inline, self.threads = inline, set()

    def estimate(self, query):
        self.threads.add(threading.current_thread() is threading.main_thread())
        return super().estimate(query)


@pytest.mark.parametrize("latency", ["modeled", "wall"])
def test_inline_backends_run_at_capture_only_with_modeled_latency(latency):
    scenario = Scenario(name="tight", start=[0.0, 0.0, 0.0], goal=[5.0, 0.0],
                        obstacles=[Obstacle(center=[2.5, 0.1], radius=0.35)], max_steps=240)
    runs = {}
    for inline in (True, False):
        backend = _ThreadRecorder(inline)
        runs[inline] = run_rollout(RolloutConfig(scenario=scenario, seed=4, latency=latency),
                                   risk_model=backend)
        # On the main thread exactly when inline and modeled; a worker thread otherwise.
        assert backend.threads == {inline and latency == "modeled"}
    if latency == "modeled":  # where the call runs never changes the result
        for k in runs[True].trajectory:
            assert np.array_equal(runs[True].trajectory[k], runs[False].trajectory[k],
                                  equal_nan=True), k
