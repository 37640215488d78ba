"""Monte-Carlo safety on 50 random layouts (the 1000-layout run: benchmarks/monte_carlo.py).

The suite uses the oracle risk for speed (the benchmark uses the embedded model); the layouts,
the controller and the SceneGraph cross-check are the same.
"""

import numpy as np
import pytest

from alphaadj_drake.experiments.monte_carlo import (
    LayoutSpec,
    SceneGraphDistances,
    analytic_clearances,
    layout_problem,
    motion_kind,
    random_layout,
    run_monte_carlo,
    summarize,
)
from alphaadj_drake.scenarios.schema import load_scenario, obstacle_states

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
        if r.outcome == "collision":
            assert r.min_clearance_m < 0.0 and r.collision is not None
        fastest = max(ob.motion.peak_speed() for ob in random_layout(r.seed).obstacles)
        assert r.fast_mover == (fastest > 0.5)
    assert s["layouts_movers_within_v_max"] == sum(not r.fast_mover for r in results)


def test_peak_speed_of_each_motion():
    dyn = load_scenario("dynamic").obstacles        # paper: 1.2 m x 0.55 and 1.5 m x 0.85 rad/s
    assert [ob.motion.peak_speed() for ob in dyn] == pytest.approx([0.66, 1.275])
    frontal = load_scenario("dynamic_frontal").obstacles
    assert max(ob.motion.peak_speed() for ob in frontal) == pytest.approx(0.35)


@pytest.mark.xfail(strict=True, reason=(
    "finding: random layouts collide (10.5% of 1000 with AlphaAdj + embedded; 1.8% of the 603 "
    "whose movers never outpace v_max, 24% of the others): movers faster than v_max, and the "
    "heading-mode unicycle turning in place. Seeds and analysis: the issue notes, "
    "benchmarks/monte_carlo.py"))
def test_no_layout_collides(batch):
    _, s = batch
    assert s["collision_rate"] == 0.0, {k: s["collisions"][k] for k in s["collision_seeds"]}
