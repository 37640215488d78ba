"""The calibration's layouts, rules and output (alphaadj_drake/experiments/calibration.py)."""

import math

import pytest

from alphaadj_drake.cli import main as cli_main
from alphaadj_drake.cli.common import load_params
from alphaadj_drake.experiments import calibration as cal
from alphaadj_drake.params import CONTROL_DT, AlphaAdjParams
from alphaadj_drake.scenarios.schema import Linear, Obstacle, Scenario, Static, Triggered


def _scenario(*motions):
    obstacles = [Obstacle(name=f"o{j}", center=[3.0 + 2 * j, 1.5], radius=0.3, motion=m)
                 for j, m in enumerate(motions)]
    return Scenario(name="s", description="", start=[0.0, 0.0, 0.0], goal=[9.0, 0.0],
                    obstacles=obstacles)


def test_hidden_means_a_triggered_obstacle():
    trig = Triggered(trigger_distance=1.0, velocity=[0.0, -0.4], duration=2.0)
    assert cal.is_hidden(_scenario(Static(), trig))
    assert not cal.is_hidden(_scenario(Static(), Linear(velocity=[0.1, 0.0])))
    assert not cal.is_hidden(_scenario())


def test_layouts_are_split_counted_and_deterministic():
    visible, hidden = cal.calibration_layouts(3, 4, seed=5)
    assert (len(visible), len(hidden)) == (3, 4)
    assert not any(cal.is_hidden(s) for s in visible)
    assert all(cal.is_hidden(s) for s in hidden)
    assert all(s.obstacles for s in visible + hidden)
    again_v, again_h = cal.calibration_layouts(3, 4, seed=5)
    assert [s.name for s in visible + hidden] == [s.name for s in again_v + again_h]
    assert [[o.center for o in s.obstacles] for s in hidden] == \
        [[o.center for o in s.obstacles] for s in again_h]
    other_v, _ = cal.calibration_layouts(3, 4, seed=6)
    assert [s.name for s in other_v] != [s.name for s in visible]
    assert {s.env for s in visible + hidden} == {"toy", "warehouse"}
    v_max = AlphaAdjParams().robot.v_max
    for s in visible + hidden:
        assert all(o.motion.peak_speed() <= v_max for o in s.obstacles)
        straight_s = math.dist(s.start[:2], s.goal) / v_max
        assert s.max_steps * CONTROL_DT == pytest.approx(2 * straight_s + cal.SLACK_S, abs=0.02)



def test_faster_mover_layouts_are_the_ones_calibration_leaves_out():
    fast = cal.faster_mover_layouts(3, seed=5)
    v_max = AlphaAdjParams().robot.v_max
    assert len(fast) == 3
    assert all(cal.has_faster_mover(s) for s in fast)
    assert all(any(o.motion.peak_speed() > v_max for o in s.obstacles) for s in fast)
    assert [s.name for s in cal.faster_mover_layouts(3, seed=5)] == [s.name for s in fast]
    visible, hidden = cal.calibration_layouts(20, 20, seed=5)
    assert not any(cal.has_faster_mover(s) for s in visible + hidden)
    # One stream: the same k is the same layout, in one group or the other, never both.
    assert not {s.name for s in fast} & {s.name for s in visible + hidden}
    for s in fast:
        straight_s = math.dist(s.start[:2], s.goal) / v_max
        assert s.max_steps * CONTROL_DT == pytest.approx(2 * straight_s + cal.SLACK_S, abs=0.02)


def test_the_calibration_layouts_are_the_ones_the_shipped_figures_came_from():
    # docs/CALIBRATION.md's tables ran on these (seed 0, 40 visible + 60 hidden); a change to
    # the stream or the filter would change them.
    visible, hidden = cal.calibration_layouts(40, 60, seed=0)
    assert [s.name for s in visible[-3:]] == ["calib_s0_k149", "calib_s0_k150", "calib_s0_k154"]
    assert [s.name for s in hidden[-3:]] == ["calib_s0_k92", "calib_s0_k94", "calib_s0_k95"]
    fast = cal.faster_mover_layouts(30, seed=0)
    assert (fast[0].name, fast[-1].name) == ("calib_s0_k8", "calib_s0_k341")


def test_has_faster_mover_compares_the_peak_speed_with_v_max():
    from alphaadj_drake.scenarios.schema import Linear, Obstacle, Scenario

    def scene(speed):
        return Scenario(name="s", start=[0.0, 0.0, 0.0], goal=[5.0, 0.0], obstacles=[
            Obstacle(center=[2.0, 2.0], motion=Linear(velocity=[0.0, speed]))])

    assert not cal.has_faster_mover(scene(0.5), v_max=0.5)
    assert cal.has_faster_mover(scene(0.51), v_max=0.5)
    assert not cal.has_faster_mover(scene(0.51), v_max=0.6)
    assert cal.has_faster_mover(scene(0.51)) and not cal.has_faster_mover(scene(0.5))  # robot's
    assert scene(0.51).has_mover_faster_than(0.5) and not scene(0.5).has_mover_faster_than(0.5)
    assert not Scenario(obstacles=[]).has_mover_faster_than(0.0)


def _row(value, collisions=0, timeouts=0, time=20.0, errors=0):
    return cal.StageRow(cal.Candidate("gamma", (("risk_map.gamma", value),)), rollouts=10,
                        collisions=collisions, timeouts=timeouts, errors=errors,
                        mean_time_to_goal_s=time)


def test_pick_orders_collisions_then_timeouts_then_time():
    rows = [_row(1.0, collisions=1, time=10.0), _row(2.0, timeouts=2, time=11.0),
            _row(3.0, timeouts=1, time=30.0), _row(4.0, timeouts=1, time=25.0)]
    assert cal.pick(rows).candidate.values[0][1] == 4.0
    rows = [_row(1.0, errors=1, time=10.0), _row(2.0, time=15.0)]
    assert cal.pick(rows).candidate.values[0][1] == 2.0   # an error counts as a collision
    tie = [_row(1.0), _row(2.0)]
    assert cal.pick(tie, prefer=lambda r: -r.candidate.values[0][1]).candidate.values[0][1] == 2.0
    assert cal.pick(tie).candidate.values[0][1] == 1.0
    unfinished = [_row(1.0, time=None), _row(2.0, time=40.0)]
    assert cal.pick(unfinished).candidate.values[0][1] == 2.0


def test_pick_hard_takes_the_largest_floor_among_the_safest():
    rows = [_row(0.3), _row(0.45, timeouts=5), _row(0.6, collisions=1), _row(0.8, collisions=2)]
    assert cal.pick_hard(rows).candidate.values[0][1] == 0.45
    assert cal.pick_hard([_row(0.3, collisions=2), _row(0.6, collisions=1)]
                         ).candidate.values[0][1] == 0.6


def test_candidate_params_set_the_fields_and_validate():
    base = AlphaAdjParams()
    c = cal.Candidate("soft", (("cap.alpha_near_soft", 2.0), ("cap.m_safe", 1.5),
                               ("cap.alpha_near_hard", 0.45)))
    p = c.params(base)
    assert (p.cap.alpha_near_soft, p.cap.m_safe, p.cap.alpha_near_hard) == (2.0, 1.5, 0.45)
    assert base.cap.m_safe == AlphaAdjParams().cap.m_safe      # the base is not touched
    assert c.label() == "cap.alpha_near_soft 2, cap.m_safe 1.5"
    with pytest.raises(ValueError, match="alpha_near_hard must be < cap.alpha_near_soft"):
        cal.Candidate("soft", (("cap.alpha_near_soft", 0.3), ("cap.alpha_near_hard", 0.45))
                      ).params(base)


def test_chosen_values_load_back_as_a_params_file(tmp_path):
    chosen = {"cap.alpha_near_soft": 2.0, "cap.alpha_near_hard": 0.45,
              "risk_map.alpha_min": 0.45, "risk_map.gamma": 3.0}
    f = tmp_path / "params.yaml"
    f.write_text(cal.chosen_params_yaml(chosen))
    p = load_params(f)
    assert (p.cap.alpha_near_soft, p.cap.alpha_near_hard) == (2.0, 0.45)
    assert (p.risk_map.alpha_min, p.risk_map.gamma) == (0.45, 3.0)
    assert p.cap.m_safe == AlphaAdjParams().cap.m_safe


def test_run_stage_runs_every_candidate_on_every_layout():
    visible, _ = cal.calibration_layouts(1, 0, seed=1)
    candidates = [cal.Candidate("hard", (("cap.alpha_near_soft", f),
                                         ("cap.alpha_near_hard", f / 2))) for f in (0.45, 3.0)]
    rows = cal.run_stage(candidates, visible, method="cap_only", risk=cal.KEEP_FRESH,
                         base=AlphaAdjParams(), jobs=1)
    assert [r.rollouts for r in rows] == [1, 1]
    for r in rows:
        assert r.errors == 0 and r.min_margin_m is not None
        assert list(r.outcomes) == [0]
        assert r.outcomes[0] in ("goal", "timeout", "collision")
        assert (r.outcomes[0] == "collision") == (r.collisions == 1)
        assert (r.outcomes[0] == "timeout") == (r.timeouts == 1)
    finished = [r for r in rows if r.mean_time_to_goal_s is not None]
    if len(finished) == 2:   # the looser cap is not slower on the same layout
        assert rows[1].mean_time_to_goal_s <= rows[0].mean_time_to_goal_s + 1e-9
        assert rows[1].min_margin_m <= rows[0].min_margin_m + 1e-9


@pytest.mark.parametrize("flag, value", [("--gammas", "0,1"), ("--soft-floors", "a"),
                                         ("--visible", "0"), ("--gammas", "inf")])
def test_cli_rejects_bad_candidates(flag, value, tmp_path, capsys):
    with pytest.raises(SystemExit) as e:
        cli_main(["calibrate", flag, value, "--out", str(tmp_path)])
    assert e.value.code == 2
    assert flag in capsys.readouterr().err


def test_soft_ties_go_to_the_looser_cap():
    def soft(floor, m_safe, time=19.5):
        return cal.StageRow(cal.Candidate("soft", (("cap.alpha_near_soft", floor),
                                                   ("cap.m_safe", m_safe))),
                            rollouts=4, mean_time_to_goal_s=time)
    rows = [soft(1.0, 1.5), soft(2.0, 3.0), soft(2.0, 1.5), soft(3.0, 1.5, time=19.6)]
    assert cal.pick(rows, prefer=cal._looser) is rows[2]


@pytest.mark.parametrize("args, flag", [(["--soft-floors", "12"], "--soft-floors"),
                                        (["--hard-floors", "2", "--soft-floors", "1"],
                                         "--soft-floors"),
                                        (["--risk", "nonsense"], "--risk")])
def test_cli_checks_candidates_and_risk_before_running(args, flag, tmp_path, capsys):
    assert cli_main(["calibrate", *args, "--out", str(tmp_path)]) == 2
    assert flag in capsys.readouterr().err


def test_cli_refuses_a_file_as_out(tmp_path, capsys):
    f = tmp_path / "file"
    f.write_text("x")
    assert cli_main(["calibrate", "--out", str(f)]) == 2
    assert "--out" in capsys.readouterr().err


def test_stage_rows_print_their_counts_time_and_margin_with_a_dash_where_none_finished():
    row = _row(1.5, collisions=2, timeouts=3, time=21.456)
    row.min_margin_m = 0.12345
    assert row.cells() == "2 | 3 | 0 | 21.46 | 0.123"
    empty = cal.StageRow(cal.Candidate("gamma", (("risk_map.gamma", 2.0),)), errors=4)
    assert empty.cells() == "0 | 0 | 4 | - | -"
    row.outcomes = {k: "collision" if k < 2 else "goal" for k in range(10)}
    empty.outcomes = {k: "error" if k < 4 else "goal" for k in range(10)}
    table = cal._table([row, empty], chosen=row)
    assert table[2] == "| risk_map.gamma 1.5 | 10 | 2 | 3 | 0 | 21.46 | 0.123 | - | chosen |"
    # Layouts 2 and 3 are unsafe only with the errors, none only with the chosen: p = 0.5.
    assert table[3] == "| risk_map.gamma 2 | 0 | 0 | 0 | 4 | - | - | 2 / 0 (p 0.5) |  |"


def test_paired_collisions_counts_the_discordant_layouts_and_their_sign_test():
    def row(outcomes):
        r = _row(1.0)
        r.outcomes = dict(enumerate(outcomes))
        return r
    a = row(["collision", "collision", "goal", "timeout", "error"] + ["goal"] * 5)
    b = row(["collision", "goal", "collision", "goal", "goal"] + ["goal"] * 5)
    pc = cal.paired_collisions(a, b)
    # Layout 0 is unsafe with both, 1 and 4 only with a, 2 only with b; a timeout is safe.
    assert (pc.only_this, pc.only_other) == (2, 1)
    assert pc.p_value == pytest.approx(1.0)
    assert cal.paired_collisions(b, a).only_this == 1
    assert cal.paired_collisions(a, a) == cal.PairedCollisions(0, 0, 1.0)
    six = row(["collision"] * 6 + ["goal"] * 4)
    assert cal.paired_collisions(six, row(["goal"] * 10)).p_value == pytest.approx(2 / 64)
    with pytest.raises(ValueError, match="different layouts"):
        cal.paired_collisions(a, row(["goal"] * 3))
