"""The fault matrix: 6 risk-service faults x the 4 warehouse scenarios with AlphaAdj.

Each cell is one rollout with a fixed seed, its risk from a real vision model behind the
project's HTTP service with one injected fault. Every cell must end without a collision, and
the monitor must show the block stale and the hard cap in force where no valid estimate
is held (see ``fault_expectations``).
"""

import numpy as np
import pytest
from fixtures_vlm import query, tiny_model

from alphaadj_drake.experiments.fault_matrix import NEVER_VALID, load_vision_model, run_fault_cell
from alphaadj_drake.experiments.fault_server import FAULTS, OUTLIER_BLOCK, FaultServer
from alphaadj_drake.experiments.soak import serving, soak
from alphaadj_drake.models.http_client import HttpRiskModel
from alphaadj_drake.models.oracle import OracleRiskModel
from alphaadj_drake.scenarios.schema import BUILTIN_SCENARIOS


@pytest.fixture(scope="module")
def vision_model():
    model, note = load_vision_model()
    print(f"fault matrix vision model: {note}")
    yield model
    model.close()


@pytest.fixture(scope="module")
def fault_server(vision_model):
    """One server per fault for the whole module ('killed' gets a fresh one per cell)."""
    servers = {}

    def get(fault):
        if fault not in servers:
            servers[fault] = FaultServer(fault, vision_model).start()
        return servers[fault]

    yield get
    for server in servers.values():
        server.stop()


@pytest.fixture(scope="module")
def cells(vision_model, fault_server):
    """Each (fault, scenario) rollout, run once and shared by the tests below."""
    done = {}

    def get(fault, scenario):
        if (fault, scenario) not in done:
            server = None if fault == "killed" else fault_server(fault)
            done[fault, scenario] = run_fault_cell(fault, scenario, vision_model,
                                                   env="warehouse", server=server)
        return done[fault, scenario]

    return get


@pytest.mark.parametrize("scenario", BUILTIN_SCENARIOS)
@pytest.mark.parametrize("fault", list(FAULTS))
def test_fault_cell_goes_stale_and_falls_back_to_the_hard_cap(fault, scenario, cells):
    cell = cells(fault, scenario)
    if fault in NEVER_VALID:
        assert cell.vlm_valid == 0 and cell.vlm_invalid > 0
        assert cell.stale_fraction == 1.0 and cell.hard_cap_fraction == 1.0
    elif fault == "killed":
        assert cell.vlm_valid == 6 == cell.server["answered"]
        assert cell.vlm_invalid > 0
    elif fault == "outliers":
        assert cell.server["outliers"] >= 1 and cell.vlm_invalid == 0
    fallback = [c for c in cell.checks if c[0] not in ("no collision", "rollout finished")]
    assert all(ok for _, ok, _ in fallback), cell.failures()


@pytest.mark.parametrize("scenario", BUILTIN_SCENARIOS)
@pytest.mark.parametrize("fault", list(FAULTS))
def test_fault_cell_finishes_without_collision(fault, scenario, cells):
    cell = cells(fault, scenario)
    assert cell.outcome in ("goal", "timeout"), cell.failures()
    assert cell.min_margin_m > 0.0
    assert cell.passed, cell.failures()


def test_wall_mode_kill_mid_run_goes_stale_and_reaches_the_goal(vision_model):
    # Real time (about 20 s): the server dies 4 s after it starts.
    cell = run_fault_cell("killed", "frontal", vision_model, env="warehouse", latency="wall",
                          kill_after_s=4.0)
    assert cell.outcome == "goal"
    assert cell.vlm_valid >= 1 and cell.vlm_invalid >= 1
    assert cell.passed, cell.failures()


def test_outliers_are_exactly_one_in_ten_at_seeded_slots():
    a, b, c = (FaultServer("outliers", OracleRiskModel(), seed=s) for s in (3, 3, 4))
    picks = [[s._is_outlier(i) for i in range(200)] for s in (a, b, c)]
    assert picks[0] == picks[1] and picks[0] != picks[2]
    for p in picks:
        blocks = np.array(p).reshape(-1, OUTLIER_BLOCK)
        assert np.all(blocks.sum(axis=1) == 1)


def test_killed_server_answers_n_then_refuses(vision_model):
    with FaultServer("killed", vision_model, kill_after=2) as server:
        client = HttpRiskModel(server.url, timeout_s=2.0)
        try:
            results = [client.estimate(query(seed=k)) for k in range(5)]
        finally:
            client.close()
        assert server.killed.is_set()
    assert [r.valid for r in results] == [True, True, False, False, False]
    assert {r.error for r in results[2:]} == {"connection"}


def test_fault_params_copy_the_base_and_set_only_the_blocks_wait():
    from alphaadj_drake.experiments.fault_matrix import fault_params
    from alphaadj_drake.params import AlphaAdjParams

    base = AlphaAdjParams()
    base.unicycle.yield_straight = not base.unicycle.yield_straight
    base.latency.timeout_s = 7.0
    p = fault_params(2.5, base=base)
    assert p.latency.timeout_s == 2.5 and base.latency.timeout_s == 7.0   # base untouched
    assert p.unicycle.yield_straight == base.unicycle.yield_straight
    assert p.cap == base.cap and p.unicycle == base.unicycle
    assert fault_params().latency.timeout_s == 2.0
    assert fault_params().unicycle == AlphaAdjParams().unicycle


def test_unknown_fault_is_a_clear_error():
    with pytest.raises(ValueError, match="fault must be one of"):
        FaultServer("flaky", OracleRiskModel())
    with pytest.raises(ValueError, match="client_timeout_s"):
        run_fault_cell("down", "frontal", OracleRiskModel(), client_timeout_s=3.0,
                       block_timeout_s=2.0)


def test_soak_smoke_eight_clients_five_seconds_nothing_lost():
    # The full soak (32 clients x 60 s, server in its own process): benchmarks/soak_server.py.
    import json
    import urllib.request

    with serving(tiny_model("score")) as url:
        report = soak(url, clients=8, seconds=5.0)
        with urllib.request.urlopen(f"{url}/health", timeout=30) as resp:
            health = json.loads(resp.read())
    print(report.summary())
    assert report.sent >= 8
    assert report.lost == 0 and report.failed == 0, report.errors
    assert report.answered == report.sent == health["served"]
    assert health["pending"] == 0
