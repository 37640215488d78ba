"""Monte-Carlo safety on 50 random layouts (the 1000-layout run: benchmarks/monte_carlo.py),
and the layout families: seeded, valid, scatter unchanged, and summarized per family.

The suite uses the oracle risk for speed (the benchmark uses the embedded model); the layouts,
the controller and the SceneGraph cross-check are the same.
"""

import dataclasses as dc
import functools
import hashlib
import math

import numpy as np
import pytest

from alphaadj_drake.experiments.layouts import STARTS, _horizon_spec, crosses_static, parse_starts
from alphaadj_drake.experiments.monte_carlo import (
    FAMILIES,
    CrossCheck,
    LayoutResult,
    LayoutSpec,
    SceneGraphDistances,
    analytic_clearances,
    avoidable_collisions,
    family_of,
    format_summary,
    layout_problem,
    motion_kind,
    parse_families,
    random_layout,
    run_monte_carlo,
    start_of,
    static_path_length,
    summarize,
)
from alphaadj_drake.params import AlphaAdjParams
from alphaadj_drake.scenarios.schema import (
    Linear,
    Obstacle,
    SinusoidY,
    load_scenario,
    obstacle_states,
)

SPEC = LayoutSpec()
N_LAYOUTS = 50


@pytest.fixture(scope="module")
def batch():
    results = run_monte_carlo(range(N_LAYOUTS), risk="oracle", env="toy", jobs=2)
    summary = summarize(results)
    print(summary)
    return results, summary


def test_layouts_are_seeded_varied_and_valid():
    a, b = random_layout(7), random_layout(7)
    assert [ob.center for ob in a.obstacles] == [ob.center for ob in b.obstacles]
    assert [ob.center for ob in random_layout(8).obstacles] != [ob.center for ob in a.obstacles]
    layouts = [random_layout(s) for s in range(200)]
    counts = [len(s.obstacles) for s in layouts]
    assert min(counts) == SPEC.count[0] and max(counts) == SPEC.count[1]
    kinds = {motion_kind(ob) for s in layouts for ob in s.obstacles}
    assert kinds == {"static", "sinusoid", "linear"}
    for s in layouts:
        for j, ob in enumerate(s.obstacles):
            assert SPEC.radius[0] <= ob.radius <= SPEC.radius[1]
            assert SPEC.x[0] <= ob.center[0] <= SPEC.x[1]
            assert layout_problem(ob, s.obstacles[:j], SPEC, 0.30) is None
        centers, _ = obstacle_states(s.obstacles, 0.0)
        radii = np.array([ob.radius for ob in s.obstacles])
        assert np.all(np.linalg.norm(centers, axis=1) - radii - 0.30 >= SPEC.start_clearance)


def test_scenegraph_distances_match_the_circles_and_see_penetration():
    scenario = random_layout(3)
    sg = SceneGraphDistances(scenario, "toy", 0.30)
    rng = np.random.default_rng(0)
    radii = np.array([ob.radius for ob in scenario.obstacles])
    n = len(radii)
    for _ in range(20):
        t = rng.uniform(0.0, 20.0)
        centers, velocities = obstacle_states(scenario.obstacles, t)
        pose = [rng.uniform(0.0, 9.0), rng.uniform(-1.5, 1.5), rng.uniform(-3.0, 3.0)]
        traj = {"x": [pose[0]], "y": [pose[1]]}
        for j in range(n):
            traj[f"ob{j}_x"], traj[f"ob{j}_y"] = [centers[j, 0]], [centers[j, 1]]
        d_an = analytic_clearances(traj, 0, radii, 0.30)
        d_sg = sg.distances(pose, np.hstack([centers, velocities]).reshape(-1))
        np.testing.assert_allclose(d_sg[d_an > 0], d_an[d_an > 0], atol=1e-4)
        assert np.all((d_sg < 0) == (d_an < 0))
    # Robot centred 0.1 m inside obstacle 0's circle: SceneGraph reports penetration.
    centers, velocities = obstacle_states(scenario.obstacles, 0.0)
    inside = centers[0] + [radii[0] + 0.30 - 0.1, 0.0]
    d = sg.distances([*inside, 0.0], np.hstack([centers, velocities]).reshape(-1))
    assert d[0] < 0.0


def test_batch_runs_every_layout_and_cross_checks_agree(batch):
    results, s = batch
    assert s["layouts"] == N_LAYOUTS and not s["errors"]
    assert sum(s["outcomes"].values()) == N_LAYOUTS
    assert s["xcheck_pairs"] >= 2 * N_LAYOUTS
    assert s["xcheck_sign_agreement"] == 1.0
    assert s["xcheck_max_abs_diff_apart_m"] < 1e-4
    assert s["xcheck_monitor_max_diff_m"] < 1e-9
    assert np.isfinite(s["min_h"]) and np.isfinite(s["min_clearance_m"])
    assert set(s["qp_status_counts"]) <= {0, 1, 2}       # never a non-finite input
    for r in results:
        assert r.qp_fail_steps == sum(c for k, c in r.qp_status_counts.items() if k != 0)
        # every non-SOLVED step audited and reproduced by a rebuilt controller, none on a
        # program that a point keeps with room (a false fallback)
        assert r.qp_audit.non_solved_steps == r.qp_audit.audited_steps == r.qp_fail_steps
        assert r.qp_audit.not_reproduced == r.qp_audit.false_fallbacks == r.qp_audit.errors == 0
        if r.outcome == "collision":
            assert r.min_clearance_m < 0.0 and r.collision is not None
        fastest = max(ob.motion.peak_speed() for ob in random_layout(r.seed).obstacles)
        assert r.fast_mover == (fastest > 0.5)
    assert s["layouts_movers_within_v_max"] == sum(not r.fast_mover for r in results)
    assert s["qp_audit"]["audited_steps"] > 0   # the batch has escapes to audit


def test_peak_speed_of_each_motion():
    dyn = load_scenario("dynamic").obstacles        # paper: 1.2 m x 0.55 and 1.5 m x 0.85 rad/s
    assert [ob.motion.peak_speed() for ob in dyn] == pytest.approx([0.66, 1.275])
    frontal = load_scenario("dynamic_frontal").obstacles
    assert max(ob.motion.peak_speed() for ob in frontal) == pytest.approx(0.35)


def test_no_layout_collides(batch):
    """The 50 scatter layouts, oracle risk, default (executable) controller: 0 collisions. (The
    paper's heading conversion collided here; on the 1000 layouts of every family the default
    still collides on 52, 51 of them with a mover faster than v_max: README.)"""
    _, s = batch
    assert s["collision_rate"] == 0.0, {k: s["collisions"][k] for k in s["collision_seeds"]}


@pytest.mark.xfail(strict=True, raises=AssertionError, reason=(
    "finding: the paper's 'heading' conversion collides on the same 50 layouts (it drives in "
    "while it turns toward a u_safe that points away; on 1000 layouts of every family 128 "
    "collisions, 40 without a faster mover, against the default's 52 and 1: README)"))
def test_no_layout_collides_with_the_papers_heading_conversion():
    params = AlphaAdjParams()
    params.unicycle.mode = "heading"
    s = summarize(run_monte_carlo(range(N_LAYOUTS), risk="oracle", env="toy", jobs=2,
                                  xcheck_states=0, params=params))
    assert s["collision_rate"] == 0.0, s["collision_seeds"]


# ---- layout families ----------------------------------------------------------------------
NEW_FAMILIES = [f for f in FAMILIES if f != "scatter"]
N_FAMILY_SEEDS = 10


@functools.cache
def family_layout(seed, family):
    return random_layout(seed, family=family)


def _fingerprint(layouts) -> str:
    h = hashlib.sha256()
    for scenario in layouts:
        for ob in scenario.obstacles:
            h.update(repr((ob.name, ob.center, ob.radius, ob.color, type(ob.motion).__name__,
                           vars(ob.motion))).encode())
    return h.hexdigest()[:16]


def test_scatter_draws_exactly_the_original_layouts():
    # Digest of seeds 0-99 as the generator before the families drew them (commit af0e048).
    assert _fingerprint(random_layout(s) for s in range(100)) == "146e81c779f45234"
    assert _fingerprint(random_layout(s, family="scatter") for s in range(3)) == \
        _fingerprint(random_layout(s) for s in range(3))


@pytest.mark.parametrize("family", NEW_FAMILIES)
def test_family_layouts_are_seeded_and_valid(family):
    layouts = [family_layout(s, family) for s in range(N_FAMILY_SEEDS)]
    assert _fingerprint(layouts[:3]) == _fingerprint(random_layout(s, family=family)
                                                     for s in range(3))
    assert len({_fingerprint([s]) for s in layouts}) == len(layouts)      # seeds differ
    horizon = _horizon_spec(SPEC)
    for s in layouts:
        assert s.name.endswith(family)
        assert SPEC.max_steps <= s.max_steps <= SPEC.budget_scale_max * SPEC.max_steps
        for j, ob in enumerate(s.obstacles):
            assert layout_problem(ob, s.obstacles[:j], horizon, 0.30) is None, (s.name, j)
            assert not crosses_static(ob, s.obstacles[:j], SPEC), (s.name, j)
        length = static_path_length(s.obstacles, s.goal, 0.30 + SPEC.passage_padding)
        assert 9.0 - 1e-9 <= length < math.inf
        assert s.max_steps == math.ceil(SPEC.max_steps * min(2.0, length / 9.0)) or \
            length <= 9.0 and s.max_steps == SPEC.max_steps


def test_family_shapes():
    seeds = range(N_FAMILY_SEEDS)
    n = {f: [len(family_layout(s, f).obstacles) for s in seeds] for f in NEW_FAMILIES}
    assert min(n["dense"]) >= 7 and max(n["dense"]) <= 12
    assert min(n["corridor"]) >= 8 and min(n["doorway"]) >= 2
    flows = [ob for s in seeds for ob in family_layout(s, "crossing").obstacles
             if isinstance(ob.motion, Linear)]
    assert flows and all(0.2 <= abs(ob.motion.velocity[1]) <= 0.75 for ob in flows)
    kinds = {motion_kind(ob) for s in seeds for ob in family_layout(s, "doorway").obstacles}
    assert kinds == {"static", "sinusoid"}        # walls, gaps and exit oscillators
    fast = [any(ob.motion.peak_speed() > 0.5 for ob in family_layout(s, f).obstacles)
            for f in NEW_FAMILIES for s in seeds]
    assert 0 < sum(fast) < len(fast)              # both sides of the v_max split


def test_static_path_length_sees_walls_and_doors():
    assert static_path_length([], (9.0, 0.0), 0.45) == pytest.approx(9.0, abs=0.05)
    # A ring of pillars (0.2 m apart) 2 m around the goal; then a door in it facing the start.
    angles = np.arange(0.0, 2.0 * np.pi, 0.5 / 2.0)
    ring = [Obstacle(center=[9.0 + 2.0 * np.cos(a), 2.0 * np.sin(a)], radius=0.15)
            for a in angles]
    assert static_path_length(ring, (9.0, 0.0), 0.45) == math.inf
    door = [ob for ob in ring if ob.center[0] > 7.05]     # 1.16 m clear at x = 7.1
    assert 9.0 - 1e-9 <= static_path_length(door, (9.0, 0.0), 0.45) < 9.2
    assert static_path_length(door, (9.0, 0.0), 0.60) == math.inf  # too narrow for that


def test_crosses_static_catches_a_mover_through_a_pillar():
    pillar = Obstacle(center=[4.0, 0.0], radius=0.3)
    through = Obstacle(center=[4.0, 2.0], radius=0.2, motion=SinusoidY(amplitude=2.5, omega=0.5))
    beside = Obstacle(center=[5.0, 2.0], radius=0.2, motion=SinusoidY(amplitude=2.5, omega=0.5))
    assert crosses_static(through, [pillar], SPEC) and crosses_static(pillar, [through], SPEC)
    assert not crosses_static(beside, [pillar], SPEC)


@pytest.mark.parametrize("family", FAMILIES)
def test_start_variants_change_only_the_start(family):
    for seed in range(3):
        plain = family_layout(seed, family)
        away = random_layout(seed, family=family, start="away")
        close = random_layout(seed, family=family, start="close")
        assert _fingerprint([away]) == _fingerprint([plain]) and away.name.endswith("_away")
        assert math.cos(away.start[2]) <= -math.cos(math.pi / 4) + 1e-12   # facing away
        assert _fingerprint([dc.replace(close, obstacles=close.obstacles[:-1])]) == \
            _fingerprint([plain]) and close.start == plain.start
        extra = close.obstacles[-1]
        assert not extra.is_moving
        assert 0.05 <= np.hypot(*extra.center) - extra.radius - 0.30 <= 0.2 + 1e-12
        assert not crosses_static(extra, close.obstacles[:-1], SPEC)
        assert static_path_length(close.obstacles, close.goal, 0.31) < math.inf
        assert _fingerprint([close]) == _fingerprint([random_layout(seed, family=family,
                                                                    start="close")])


def test_starts_take_turns_per_round_of_families():
    assert [start_of(s, FAMILIES, STARTS) for s in (0, 4, 5, 9, 10, 15)] == \
        ["plain", "plain", "away", "away", "close", "plain"]
    assert start_of(7, ("scatter",), ("plain",)) == "plain"
    assert parse_starts("all") == STARTS
    with pytest.raises(ValueError, match="starts"):
        parse_starts("sideways")
    with pytest.raises(ValueError, match="start"):
        random_layout(0, start="sideways")


def test_families_share_seeds_round_robin_and_are_checked():
    assert [family_of(s, FAMILIES) for s in range(6)] == [*FAMILIES, "scatter"]
    assert family_of(12, ("scatter",)) == "scatter"
    assert parse_families("all") == FAMILIES
    assert parse_families("dense, corridor") == ("dense", "corridor")
    for bad in ("", "dense,hallway"):
        with pytest.raises(ValueError, match="families"):
            parse_families(bad)
    with pytest.raises(ValueError, match="family"):
        random_layout(0, family="hallway")
    with pytest.raises(ValueError, match="families"):
        run_monte_carlo([0], families=("hallway",), jobs=1)


def _result(seed, outcome, *, family="scatter", fast=False, label=None, method="alphaadj",
            status=None, goal_distance=0.0, start="plain"):
    return LayoutResult(seed=seed, n_obstacles=1, n_moving=0, outcome=outcome, steps=9,
                        min_clearance_m=-0.01 if outcome == "collision" else 0.1, min_h=0.0,
                        qp_fail_steps=sum((status or {}).values()),
                        qp_status_counts={0: 10 - sum((status or {}).values()), **(status or {})},
                        vlm_valid=0, stale_fraction=0.0, xcheck=CrossCheck(), wall_s=0.1,
                        fast_mover=fast, family=family, start=start, method=method,
                        goal_distance_m=goal_distance,
                        attribution={"collision_label": label} if label else {})


def test_summary_splits_families_labels_statuses_and_the_fixed_comparison():
    alphaadj = [_result(0, "collision", label="robot_moving_in"),
                _result(1, "collision", family="dense", fast=True,
                        label="unavoidable_faster_mover", status={2: 3}),
                _result(2, "timeout", family="dense", goal_distance=2.5, start="away"),
                _result(3, "collision", family="crossing", label="struck_while_yielding"),
                _result(4, "goal", family="crossing")]
    fixed_min = [_result(s, o, method="fixed_min")
                 for s, o in enumerate(["goal", "goal", "goal", "timeout", "goal"])]
    fixed_max = [_result(s, o, method="fixed_max")
                 for s, o in enumerate(["goal", "goal", "collision", "goal", "goal"])]
    compare = {"fixed_min": fixed_min, "fixed_max": fixed_max}
    s = summarize(alphaadj, compare)
    assert s["families"]["dense"]["outcomes"] == {"collision": 1, "timeout": 1}
    assert s["families"]["dense"]["with_faster_mover"]["outcomes"] == {"collision": 1}
    assert s["families"]["dense"]["movers_within_v_max"]["outcomes"] == {"timeout": 1}
    assert "corridor" not in s["families"]
    assert s["starts"]["away"]["outcomes"] == {"timeout": 1}
    assert s["starts"]["plain"]["layouts"] == 4
    assert s["collision_labels"] == {"robot_moving_in": 1, "struck_while_yielding": 1,
                                     "unavoidable_faster_mover": 1}
    assert s["collision_labels_movers_within_v_max"] == {"robot_moving_in": 1,
                                                         "struck_while_yielding": 1}
    assert s["collision_seeds_movers_within_v_max"] == [0, 3]
    assert s["robot_moving_in_seeds"] == [0]
    assert s["qp_non_solved"] == {2: [(1, 3)]}
    assert s["timeouts"] == {2: 2.5}
    # Seed 3: fixed_min times out; seeds 0 and 1: both fixed alphas reach the goal.
    assert s["collides_where_fixed_reach_goal"] == avoidable_collisions(alphaadj, compare) == [0, 1]
    text = format_summary(s)
    assert "collides where fixed_min and fixed_max both reach the goal: 2 [0, 1]" in text
    assert "dense" in text and "2: 2.5" in text and "start away" in text


def _fake_rollouts(monkeypatch, outcomes):
    """run_monte_carlo's rollouts replaced: ``outcomes[method][seed]``; returns the calls."""
    import alphaadj_drake.experiments.monte_carlo as mc
    ran = []

    def fake_run_one(seed, options):
        ran.append((options["method"], seed))
        return _result(seed, outcomes[options["method"]][seed], method=options["method"])
    monkeypatch.setattr(mc, "_run_one", fake_run_one)
    monkeypatch.setattr(mc, "_worker_init", lambda risk: None)
    return ran


def _compared(results):
    return {m: [r for r in results if r.method == m] for m in ("fixed_min", "fixed_max")}


def test_compare_on_collisions_runs_the_fixed_alphas_only_where_alphaadj_collided(monkeypatch):
    """The compared methods run on the main method's collision seeds only, the results come
    back sorted, the summary says how many layouts were compared, and the count of collisions
    where both fixed alphas reach the goal is the full comparison's."""
    outcomes = {"alphaadj": {0: "goal", 1: "collision", 2: "timeout", 3: "collision", 4: "goal"},
                "fixed_min": {0: "goal", 1: "goal", 2: "goal", 3: "timeout", 4: "collision"},
                "fixed_max": {0: "goal", 1: "goal", 2: "collision", 3: "goal", 4: "goal"}}
    ran = _fake_rollouts(monkeypatch, outcomes)
    seeds = [4, 3, 1, 0, 2]
    both = ("fixed_min", "fixed_max")
    results = run_monte_carlo(seeds, risk="oracle", jobs=1, compare=both,
                              compare_on="collisions")
    assert ran == [("alphaadj", s) for s in seeds] + [("fixed_min", 1), ("fixed_min", 3),
                                                       ("fixed_max", 1), ("fixed_max", 3)]
    assert [(r.method, r.seed) for r in results] == sorted(
        ran, key=lambda x: (("alphaadj", *both).index(x[0]), x[1]))
    s = summarize([r for r in results if r.method == "alphaadj"], _compared(results),
                  compare_on="collisions")
    assert s["collides_where_fixed_reach_goal"] == [1]
    assert (s["compare_on"], s["compare_layouts"]) == ("collisions", 2)
    text = format_summary(s)
    assert "compared on the 2 layouts where it collides" in text
    assert "both reach the goal: 1 [1]" in text
    ran.clear()
    full = run_monte_carlo(seeds, risk="oracle", jobs=1, compare=both)
    assert len(ran) == 15
    s_full = summarize([r for r in full if r.method == "alphaadj"], _compared(full))
    assert s_full["collides_where_fixed_reach_goal"] == s["collides_where_fixed_reach_goal"]
    assert "compared on the same 5 layouts" in format_summary(s_full)


def test_compare_on_collisions_without_a_collision_compares_nothing(monkeypatch):
    ran = _fake_rollouts(monkeypatch, {"alphaadj": {0: "goal", 1: "timeout"}})
    results = run_monte_carlo(range(2), risk="oracle", jobs=1, compare=("fixed_min",),
                              compare_on="collisions")
    assert ran == [("alphaadj", 0), ("alphaadj", 1)]
    s = summarize(results, {"fixed_min": []}, compare_on="collisions")
    assert s["collides_where_fixed_reach_goal"] == [] and s["compare_layouts"] == 0
    assert "compared on the 0 layouts where it collides" in format_summary(s)
    for bad in (lambda: run_monte_carlo(range(2), risk="oracle", jobs=1, compare=("fixed_min",),
                                        compare_on="timeouts"),
                lambda: summarize(results, {"fixed_min": []}, compare_on="timeouts")):
        with pytest.raises(ValueError, match="compare_on"):
            bad()


@pytest.fixture(scope="module")
def family_batch():
    return run_monte_carlo(range(5), risk="oracle", env="toy", jobs=1, families=FAMILIES,
                           compare=("fixed_max",))


def test_a_batch_over_the_families_records_family_budget_and_attribution(family_batch):
    alphaadj = [r for r in family_batch if r.method == "alphaadj"]
    fixed = [r for r in family_batch if r.method == "fixed_max"]
    assert [r.seed for r in alphaadj] == [r.seed for r in fixed] == list(range(5))
    assert [r.family for r in alphaadj] == list(FAMILIES)
    for r in family_batch:
        assert r.error is None, r.error
        scenario = random_layout(r.seed, family=r.family)
        assert r.max_steps == scenario.max_steps and r.n_obstacles == len(scenario.obstacles)
        assert r.steps <= r.max_steps
        assert (r.goal_distance_m <= 0.3) == (r.outcome == "goal")
        assert (r.attribution["collision_label"] is not None) == (r.outcome == "collision")
    assert all(r.xcheck.pairs > 0 for r in alphaadj) and all(r.xcheck.pairs == 0 for r in fixed)


@pytest.mark.parametrize("seed, family", [(370, "scatter"), (478, "dense"), (553, "dense"),
                                          (643, "dense")])
def test_a_close_start_is_found_where_movers_sweep_the_start_area(seed, family):
    # These four of the 1000-layout run found no spot in 100 draws (an error row each): most
    # spots near their start lie on a mover's path. The extra obstacle is still valid.
    close = random_layout(seed, family=family, start="close")
    extra = close.obstacles[-1]
    assert not extra.is_moving
    assert 0.05 <= np.hypot(*extra.center) - extra.radius - 0.30 <= 0.2 + 1e-12
    assert not crosses_static(extra, close.obstacles[:-1], SPEC)


def test_batch_workers_share_one_risk_model_per_spec():
    from alphaadj_drake.models.registry import shared_risk_model

    assert shared_risk_model("oracle") is shared_risk_model("oracle")
    assert shared_risk_model("oracle_geometric") is not shared_risk_model("oracle")
    with pytest.raises(ValueError, match="unknown risk backend"):
        shared_risk_model("nonsense")
