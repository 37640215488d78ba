"""The risk memory: the largest risk of the answers received over the last hold_s seconds."""

import math

import numpy as np
import pytest
from pydrake.systems.analysis import Simulator

from alphaadj_drake.params import CONTROL_DT, AlphaAdjParams
from alphaadj_drake.systems.risk_memory import RiskMemory, held_risk


def test_held_risk_is_the_largest_recent_answer_and_never_below_the_latest():
    times, risks = [0.5, 1.0, 1.5], [0.9, 0.2, 0.1]
    assert held_risk(times, risks, 1.6, 2.0, 0.1) == 0.9
    assert held_risk(times, risks, 2.6, 2.0, 0.1) == 0.2       # 0.9 came 2.1 s ago
    assert held_risk(times, risks, 2.6, 2.0, 0.7) == 0.7       # the latest counts always
    assert held_risk([], [], 1.0, 2.0, 0.3) == 0.3
    assert held_risk([1.0], [0.9], 3.0, 2.0, 0.1) == 0.1       # exactly hold_s old: forgotten
    assert held_risk([0.5, 1.0], [math.nan, 0.4], 1.1, 2.0, 0.1) == 0.4   # NaN slots skipped
    assert math.isnan(held_risk(times, risks, 1.6, 2.0, math.nan))      # no answer yet


def _drive(memory: RiskMemory, answers, until_s: float):
    """Simulate ``memory`` with its inputs set to each (t, risk) answer from its time on;
    returns (t, risk_held) per control step."""
    context = memory.CreateDefaultContext()
    simulator = Simulator(memory, context)
    simulator.Initialize()
    t_received, risk, out = -math.inf, math.nan, []
    for k in range(1, int(round(until_s / CONTROL_DT)) + 1):
        t = k * CONTROL_DT
        for t_a, r_a in answers:
            if t_a <= t + 1e-9 and t_a > t_received:
                t_received, risk = t_a, r_a
        memory.GetInputPort("risk").FixValue(context, [risk])
        memory.GetInputPort("t_received").FixValue(context, [t_received])
        simulator.AdvanceTo(t)
        out.append((t, memory.GetOutputPort("risk_held").Eval(context)[0]))
    return out, context


def test_the_system_holds_a_high_answer_for_hold_s_then_lets_it_go():
    answers = [(0.5, 0.9), (1.0, 0.2), (1.5, 0.1), (2.6, 0.05)]
    out, _ = _drive(RiskMemory(1.0), answers, 3.0)
    held = dict((round(t, 4), r) for t, r in out)
    assert math.isnan(held[round(0.25, 4)])                  # before the first answer
    assert held[round(30 * CONTROL_DT, 4)] == 0.9            # t = 0.5, the answer itself
    assert held[round(89 * CONTROL_DT, 4)] == 0.9            # 1.48 s: 0.9 is 0.98 s old
    assert held[round(91 * CONTROL_DT, 4)] == 0.2            # 1.52 s: it is gone
    assert held[round(125 * CONTROL_DT, 4)] == 0.1           # 2.08 s: only 0.1 is recent
    assert held[round(170 * CONTROL_DT, 4)] == 0.05


def test_the_memory_lives_in_the_context():
    """Two fresh contexts of one system give the same run; the answers are discrete state."""
    memory = RiskMemory(2.0)
    answers = [(0.5, 0.8), (1.2, 0.1)]
    first, context = _drive(memory, answers, 2.0)
    again, _ = _drive(memory, answers, 2.0)
    np.testing.assert_array_equal(np.array(first), np.array(again))   # NaN equals NaN here
    state = context.get_discrete_state(0).get_value()
    assert 0.8 in state and 0.1 in state


@pytest.mark.parametrize("every_steps", [1, 3, 7])
def test_the_system_equals_the_pure_function_over_the_whole_history(every_steps):
    """Answers at random risks every few steps (one per step fills every slot) for several
    windows: the ring buffer forgets nothing the window still holds."""
    rng = np.random.default_rng(every_steps)
    hold_s = 0.25
    answers = [(k * CONTROL_DT, float(rng.uniform())) for k in range(3, 200, every_steps)]
    out, _ = _drive(RiskMemory(hold_s), answers, 200 * CONTROL_DT)
    times = np.array([a[0] for a in answers])
    risks = np.array([a[1] for a in answers])
    for t, got in out:
        known = times <= t + 1e-9
        if not known.any():
            assert math.isnan(got)
            continue
        expected = held_risk(times[known], risks[known], t, hold_s, risks[known][-1])
        assert got == pytest.approx(expected, abs=0), t


@pytest.mark.parametrize("hold_s", [0.0, -1.0, math.nan, math.inf])
def test_a_bad_hold_is_refused(hold_s):
    with pytest.raises(ValueError, match="hold_s"):
        RiskMemory(hold_s)


@pytest.mark.parametrize("hold_s", [-0.5, math.nan, 61.0, "2 s"])
def test_risk_map_hold_s_is_validated_with_its_name(hold_s):
    params = AlphaAdjParams()
    params.risk_map.hold_s = hold_s
    with pytest.raises(ValueError, match="risk_map.hold_s"):
        params.validate()


def test_the_controller_inserts_the_memory_only_when_asked():
    """hold_s = 0 (the default) wires the estimator's risk straight to risk_to_alpha, as the
    paper does; with hold_s > 0, alpha_vlm in a rollout is risk_to_alpha of the largest answer
    of the last hold_s seconds (a person who left the view keeps its risk)."""
    from alphaadj_drake.diagrams.controller import AlphaAdjController
    from alphaadj_drake.diagrams.navigation import parse_method
    from alphaadj_drake.diagrams.rollout import RolloutConfig, run_rollout
    from alphaadj_drake.models.oracle import OracleRiskModel
    from alphaadj_drake.systems.risk_to_alpha import risk_to_alpha

    def controller(hold_s):
        params = AlphaAdjParams()
        params.risk_map.hold_s = hold_s
        return AlphaAdjController((10.0, 0.0), [0.3], parse_method("alphaadj", params),
                                  OracleRiskModel(), params)

    assert controller(0.0).risk_memory is None
    assert controller(2.0).risk_memory is not None

    params = AlphaAdjParams()
    params.risk_map.hold_s = 3.0
    tr = run_rollout(RolloutConfig(scenario="person_steps_out", env="toy", method="alphaadj",
                                   risk="embedded", seed=0, params=params)).trajectory
    answers = {}
    for t_r, r in zip(tr["t_received"], tr["risk"], strict=True):
        if np.isfinite(t_r):
            answers[float(t_r)] = float(r)
    times, risks = np.array(list(answers)), np.array(list(answers.values()))
    m = params.risk_map
    # Each logged step knows the answers up to its own t_received (the log is one update behind).
    expected = np.array([risk_to_alpha(held_risk(times[times <= t_r], risks[times <= t_r], t,
                                                 3.0, r), m.alpha_min, m.alpha_max, m.gamma)
                         for t, t_r, r in zip(tr["t"], tr["t_received"], tr["risk"], strict=True)])
    np.testing.assert_allclose(tr["alpha_vlm"], expected, rtol=0, atol=1e-12)
    plain = np.array([risk_to_alpha(r, m.alpha_min, m.alpha_max, m.gamma) for r in tr["risk"]])
    assert np.mean(expected < plain - 1e-9) > 0.05   # the memory mattered on some steps
