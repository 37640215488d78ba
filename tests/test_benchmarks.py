"""The benchmarks' own plumbing: what they record from the package's code paths."""

import sys
from pathlib import Path

import numpy as np
import pytest

BENCHMARKS = Path(__file__).resolve().parents[1] / "benchmarks"


def _import_benchmark(name: str):
    sys.path.insert(0, str(BENCHMARKS))
    try:
        return __import__(name)
    finally:
        sys.path.remove(str(BENCHMARKS))


def test_bench_control_records_every_qp_input_of_a_heading_rollout():
    # bench_control wraps solve_cbf_qp to record a rollout's states; a signature change of
    # solve_cbf_qp must not break it (it did once: the slack_weights argument).
    bench_control = _import_benchmark("bench_control")
    states = bench_control.rollout_qp_states()
    assert len(states) > 1000
    p, u_nom, centers, velocities, radii, alpha = states[0]
    assert p.shape == (2,) and u_nom.shape == (2,) and centers.shape == velocities.shape
    assert np.isfinite(alpha)
    t_qp, t_exact, binding, _ = bench_control.time_qp(states[:50], len(radii), passes=1)
    assert t_qp.shape == (1, 50) and np.all(t_qp > 0) and binding.shape == (50,)


def test_semantic_sensitivity_varies_only_the_hazards_trigger_and_heading():
    import math

    from alphaadj_drake.scenarios.schema import Triggered, load_scenario

    sens = _import_benchmark("semantic_sensitivity")
    base = load_scenario("person_steps_out")
    variants = sens.hazard_variants(base)
    hazard = next(i for i, ob in enumerate(base.obstacles) if isinstance(ob.motion, Triggered))
    shipped = base.obstacles[hazard].motion
    triggers = sorted({v.obstacles[hazard].motion.trigger_distance for _, v in variants})
    assert triggers == sorted({shipped.trigger_distance, 1.8, 2.6})
    assert len(variants) == 2 * len(triggers)          # shipped and toward, per trigger
    for label, v in variants:
        m = v.obstacles[hazard].motion
        assert abs(math.hypot(*m.velocity) - math.hypot(*shipped.velocity)) < 1e-12
        assert m.duration == shipped.duration
        if "toward" in label:   # turned 27 degrees against the robot's +x travel
            assert m.velocity[0] < 0.0
            cos = (m.velocity[0] * shipped.velocity[0] + m.velocity[1] * shipped.velocity[1]) \
                / math.hypot(*shipped.velocity) ** 2
            assert abs(math.degrees(math.acos(cos)) - 27.0) < 1e-9
        else:
            assert m.velocity == shipped.velocity
        others = [ob for i, ob in enumerate(v.obstacles) if i != hazard]
        assert others == [ob for i, ob in enumerate(base.obstacles) if i != hazard]
    assert base.obstacles[hazard].motion == shipped     # the scene itself is not changed
    # The forklift already backs toward the robot: no "toward" variant, one per trigger.
    forklift = sens.hazard_variants(load_scenario("forklift_backing"))
    assert [label for label, _ in forklift] == ["trigger 2.6 m, shipped", "trigger 1.8 m, shipped"]
    assert sens.hazard_variants(load_scenario("benign_clutter")) == []


def test_motion_frames_steps_back_along_the_path_and_stacks_six_channels():
    import torch

    from alphaadj_drake.models import embedded as emb
    from alphaadj_drake.scenarios.schema import Scenario

    mf = _import_benchmark("motion_frames")
    scene = Scenario(name="s", start=[0.0, 0.0, 0.0], goal=[10.0, 0.0])
    # 4 m from the start in 10 s: a mean 0.4 m/s, so 0.5 s earlier it was 0.2 m back.
    prev = mf._previous_pose(scene, np.array([3.2, 2.4, 0.3]), t=10.0, dt=0.5)
    assert np.allclose(prev, [3.2 - 0.2 * 0.8, 2.4 - 0.2 * 0.6, 0.3])
    assert np.allclose(mf._previous_pose(scene, np.array([0.1, 0.0, 0.0]), t=0.25, dt=0.5),
                       [0.0, 0.0, 0.0])                    # never behind the start
    for frames in (1, 2):
        net = mf.make_net(frames).eval()
        x = torch.zeros(4, 3 * frames, emb.INPUT_H, emb.INPUT_W, dtype=torch.uint8)
        assert net.logits(x, emb.context_features(np.ones(4), np.zeros(4))).shape == (4, 2)


def test_calibration_fast_movers_counts_the_discordant_collisions():
    bench = _import_benchmark("calibration_fast_movers")
    first = {0: "collision", 1: "collision", 2: "goal", 3: "timeout", 4: "collision"}
    second = {0: "collision", 1: "goal", 2: "collision", 3: "collision", 5: "collision"}
    assert bench.discordant_collisions(first, second) == (1, 2)   # 4 and 5 are not in both
    assert bench.discordant_collisions(second, first) == (2, 1)
    assert bench.discordant_collisions({}, second) == (0, 0)


def test_monte_carlo_seeds_parse_strictly_and_name_themselves():
    mc = _import_benchmark("monte_carlo")
    assert mc.parse_seeds("103, 2,410") == [103, 2, 410]
    for bad in ("", "3,", "3,-1", "a", "2.5", "4,4"):
        with pytest.raises(ValueError, match="seed is listed twice|integers >= 0"):
            mc.parse_seeds(bad)
    assert mc._seeds_line([5, 6, 7]) == "3 layouts from seed 5"
    assert mc._seeds_line([103, 2]) == "2 layouts, seeds 103,2"


def test_fault_matrix_params_reach_every_cell(tmp_path, monkeypatch, capsys):
    from types import SimpleNamespace

    bench = _import_benchmark("fault_matrix")
    seen = []
    cell = SimpleNamespace(passed=True, outcome="goal", fault="killed", scenario="frontal",
                           wall_s=0.0)
    monkeypatch.setattr(bench, "load_vision_model",
                        lambda: (SimpleNamespace(close=lambda: None), "stand-in"))
    monkeypatch.setattr(bench, "run_fault_matrix",
                        lambda *a, params, **k: seen.append(("matrix", params)) or [cell])
    monkeypatch.setattr(bench, "run_fault_cell",
                        lambda *a, params, **k: seen.append(("wall", params)) or cell)
    monkeypatch.setattr(bench, "format_fault_table", lambda cells: "")
    file = tmp_path / "p.yaml"
    file.write_text("unicycle: {yield_straight: false}\nlatency: {timeout_s: 9.0}\n")
    assert bench.main(["--params", str(file), "--wall"]) == 0
    assert [where for where, _ in seen] == ["matrix", "wall"]
    for _, params in seen:
        assert params.unicycle.yield_straight is False and params.latency.timeout_s == 2.0
    assert "latency.timeout_s 9.0 in the file is replaced" in capsys.readouterr().out


def test_fault_matrix_refuses_a_bad_params_file_by_its_field(tmp_path, capsys):
    bench = _import_benchmark("fault_matrix")
    bad = tmp_path / "p.yaml"
    bad.write_text("unicycle: {yield_straight: maybe}\n")
    with pytest.raises(SystemExit):
        bench.main(["--params", str(bad)])
    assert "unicycle.yield_straight" in capsys.readouterr().err


def test_monte_carlo_refuses_seeds_with_a_layout_range(capsys):
    mc = _import_benchmark("monte_carlo")
    for argv, message in ((["--seeds", "3", "--layouts", "5"], "not both"),
                          (["--seeds", "3", "--first-seed", "0"], "not both"),
                          (["--first-seed", "-1"], "--first-seed >= 0"),
                          (["--seeds", "3,x"], "--seeds: give")):
        with pytest.raises(SystemExit) as exit_:
            mc.main(argv)
        assert exit_.value.code == 2 and message in capsys.readouterr().err


def test_dynamic_phase_draws_the_sweepers_over_the_cycle_it_is_given():
    from alphaadj_drake.scenarios.schema import load_scenario

    bench = _import_benchmark("dynamic_phase")
    shipped = [ob.motion.phase for ob in load_scenario("dynamic").obstacles]
    drawn = np.array([[ob.motion.phase - p0 for ob, p0 in
                       zip(bench.phase_scenario(np.pi, 0.3).randomized(seed).obstacles,
                           shipped, strict=True)] for seed in range(40)])
    assert np.all(np.abs(drawn) <= np.pi) and np.abs(drawn).max() > 2.0
    narrow = [ob.motion.phase - p0 for ob, p0 in
              zip(bench.phase_scenario(0.2, 0.3).randomized(3).obstacles, shipped, strict=True)]
    assert max(abs(d) for d in narrow) <= 0.2


@pytest.mark.parametrize("flags, named", [(["--envs", "moon"], "--envs"),
                                          (["--methods", "alphaadj,alphaadj"], "--methods"),
                                          (["--phase-rad", "4"], "--phase-rad"),
                                          (["--seeds", "0"], "--seeds")])
def test_dynamic_phase_refuses_bad_flags_by_name(flags, named, capsys, monkeypatch):
    import alphaadj_drake.experiments.pool as pool

    def no_rollouts(*args, **kwargs):
        raise AssertionError("a bad flag must stop the benchmark before any rollout")

    monkeypatch.setattr(pool, "map_unordered", no_rollouts)
    bench = _import_benchmark("dynamic_phase")
    with pytest.raises(SystemExit):
        bench.main(flags)
    assert named in capsys.readouterr().err.split("error:", 1)[1]


def test_bench_shield_prints_a_row_per_obstacle_group(capsys):
    bench = _import_benchmark("bench_shield")
    assert bench.main(["--layouts", "2", "--repeats", "1"]) == 0
    rows = [ln for ln in capsys.readouterr().out.splitlines() if ln.startswith("| 0-5 ")
            or ln.startswith("| 6-10 ") or ln.startswith("| 11+ ")]
    assert rows and all(ln.rstrip().endswith(("| met |", "| missed |")) for ln in rows)
    assert sum(int(ln.split("|")[2]) for ln in rows) == 2   # each layout in one group


def test_dynamic_phase_searches_each_collision_seed_once():
    bench = _import_benchmark("dynamic_phase")
    failed = {("toy", "alphaadj"): {4: "collision", 9: "timeout", 7: "collision"},
              ("warehouse", "alphaadj"): {4: "collision", 5: "collision"},
              ("toy", "cap_only"): {2: "collision"}}
    assert bench.collision_seeds(failed, "alphaadj") == [4, 5, 7]
    assert bench.collision_seeds(failed, "fixed_min") == []
