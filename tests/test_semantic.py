"""Semantic hazards: obstacle kinds, !Triggered motion, and the predictive oracle's label."""

import math
import textwrap

import numpy as np
import pytest
from pydrake.geometry import Cylinder, Role
from pydrake.systems.analysis import Simulator
from pydrake.systems.framework import DiagramBuilder
from pydrake.systems.primitives import LogVectorOutput, TrajectorySource
from pydrake.trajectories import PiecewisePolynomial

from alphaadj_drake.diagrams.obstacle_looks import footprint_extent, look_parts
from alphaadj_drake.diagrams.scene import FrameRenderer, add_scene
from alphaadj_drake.models.base import PrivilegedFuture, RiskQuery
from alphaadj_drake.models.oracle import (
    PredictiveOracleRiskModel,
    predicted_clearances,
    predictive_risk,
)
from alphaadj_drake.models.registry import make_risk_model
from alphaadj_drake.params import CONTROL_DT
from alphaadj_drake.scenarios.schema import (
    BUILTIN_SCENARIOS,
    ENVIRONMENTS,
    KINDS,
    Linear,
    Obstacle,
    ObstacleMotion,
    Scenario,
    Static,
    Triggered,
    load_scenario,
)
from alphaadj_drake.systems.obstacle_source import ObstacleSource

ROBOT_RADIUS = 0.3
LOOK_KINDS = [k for k in KINDS if k != "cylinder"]

SEMANTIC = """
name: step_out
goal: [10.0, 0.0]
env: warehouse
obstacles:
  - name: worker
    kind: person
    center: [5.0, 1.2]
    radius: 0.3
    motion: !Triggered {trigger_distance: 1.5, velocity: [0.0, -0.4], duration: 2.5}
  - {name: box, kind: crate, center: [3.0, -1.5], radius: 0.4, yaw: 0.3}
"""


def write(tmp_path, text):
    path = tmp_path / "s.yaml"
    path.write_text(textwrap.dedent(text))
    return path


# ---------------------------------------------------------------- schema


def test_kinds_and_triggered_load(tmp_path):
    s = load_scenario(write(tmp_path, SEMANTIC))
    worker, box = s.obstacles
    assert (worker.kind, box.kind) == ("person", "crate")
    assert worker.motion == Triggered(trigger_distance=1.5, velocity=[0.0, -0.4], duration=2.5)
    assert worker.motion.peak_speed() == pytest.approx(0.4) and worker.is_moving
    assert box.yaw == 0.3 and worker.yaw is None


@pytest.mark.parametrize("name", BUILTIN_SCENARIOS)
def test_existing_scenarios_are_cylinders(name):
    assert {ob.kind for ob in load_scenario(name).obstacles} == {"cylinder"}


WORKER_MOTION = "    motion: !Triggered {trigger_distance: 1.5, velocity: [0.0, -0.4], duration: 2.5}"


@pytest.mark.parametrize("old, new, message", [
    ("    kind: person", "    kind: crate", "is a crate, which never moves"),
    ("    kind: person", "    kind: robot", "kind must be one of"),
    ("    kind: person", "    kind: person\n    yaw: fast", "yaw must be of type float"),
    (WORKER_MOTION, WORKER_MOTION.replace("duration: 2.5", "duration: -1.0"), "duration"),
    (WORKER_MOTION, WORKER_MOTION.replace("trigger_distance: 1.5", "trigger_distance: -1"),
     "trigger_distance"),
])
def test_bad_kind_or_trigger_is_a_clear_error(tmp_path, old, new, message):
    assert old in SEMANTIC
    path = write(tmp_path, SEMANTIC.replace(old, new))
    with pytest.raises(ValueError, match=message) as e:
        load_scenario(path)
    assert "obstacles[0]" in str(e.value) and str(path) in str(e.value)


def test_triggered_faster_than_v_max_is_rejected_against_params(tmp_path):
    s = load_scenario(write(tmp_path, SEMANTIC))
    s.validate(robot_radius=ROBOT_RADIUS, v_max=0.5)
    with pytest.raises(ValueError, match=r"obstacles\[0\].motion .*faster than the robot's v_max"):
        s.validate(robot_radius=ROBOT_RADIUS, v_max=0.3)


def test_static_kinds_accept_a_motion_that_never_moves():
    Scenario(obstacles=[Obstacle(center=[4.0, 0.0], kind="column",
                                 motion=Linear(velocity=[0.0, 0.0]))]).validate()


# ------------------------------------------------------------ !Triggered


def person(trigger_distance=1.0, velocity=(0.0, -0.4), duration=2.0, center=(5.0, 1.0)):
    return Obstacle(name="p", center=list(center), radius=0.3, kind="person",
                    motion=Triggered(trigger_distance=trigger_distance, velocity=list(velocity),
                                     duration=duration))


def scripted_robot_diagram(obstacles, speed=0.5):
    """ObstacleSource fed a robot that drives along y = 0 at ``speed`` from x = 0."""
    b = DiagramBuilder()
    src = b.AddSystem(ObstacleSource(obstacles))
    path = PiecewisePolynomial.FirstOrderHold([0.0, 40.0], np.array(
        [[0.0, 40.0 * speed], [0.0, 0.0], [0.0, 0.0]]))
    robot = b.AddSystem(TrajectorySource(path))
    b.Connect(robot.get_output_port(), src.GetInputPort("robot_state"))
    log = LogVectorOutput(src.GetOutputPort("obstacle_states"), b, CONTROL_DT)
    return b.Build(), src, log


def simulate(diagram, log, t_end):
    sim = Simulator(diagram)
    sim.AdvanceTo(t_end)
    data = log.FindLog(sim.get_context())
    return sim, data.sample_times(), data.data()


def test_triggered_stands_then_moves_then_stops():
    ob = person()
    diagram, src, log = scripted_robot_diagram([ob, Obstacle(center=[2.0, 3.0])])
    sim, t, x = simulate(diagram, log, 14.0)
    (t_fire, other) = src.trigger_times(src.GetMyContextFromRoot(sim.get_context()))
    assert math.isinf(other)  # a Static obstacle never fires
    # It fired at the first control step where the robot came within 1 m of its footprint.
    def gap(tt):
        return math.hypot(5.0 - 0.5 * tt, 1.0) - 0.3
    assert gap(t_fire) <= 1.0 < gap(t_fire - CONTROL_DT)
    before, during, after = t < t_fire - 1e-9, (t > t_fire + 1e-9) & (t < t_fire + 2.0 - 1e-9), \
        t > t_fire + 2.0 + 1e-9
    assert before.sum() > 100 and during.sum() > 100 and after.sum() > 30
    np.testing.assert_allclose(x[:4, before].T, [[5.0, 1.0, 0.0, 0.0]] * before.sum())
    np.testing.assert_allclose(x[2:4, during].T, [[0.0, -0.4]] * during.sum())
    np.testing.assert_allclose(x[1, during], 1.0 - 0.4 * (t[during] - t_fire), atol=1e-12)
    np.testing.assert_allclose(x[:4, after].T, [[5.0, 0.2, 0.0, 0.0]] * after.sum(), atol=1e-12)


def test_triggered_resimulation_is_identical_and_the_trigger_lives_in_the_context():
    diagram, src, log = scripted_robot_diagram([person()])
    _, t1, x1 = simulate(diagram, log, 12.0)
    _, t2, x2 = simulate(diagram, log, 12.0)  # a fresh context of the same diagram
    np.testing.assert_array_equal(t1, t2)
    np.testing.assert_array_equal(x1, x2)
    assert math.isinf(src.trigger_times(src.CreateDefaultContext())[0])


def test_a_robot_that_stays_away_never_fires_it():
    diagram, src, log = scripted_robot_diagram([person(center=(5.0, 3.0))])
    sim, _, x = simulate(diagram, log, 20.0)
    assert math.isinf(src.trigger_times(src.GetMyContextFromRoot(sim.get_context()))[0])
    np.testing.assert_array_equal(x[:2].T, [[5.0, 3.0]] * x.shape[1])


def test_future_fires_where_the_system_fires():
    ob = person()
    diagram, src, log = scripted_robot_diagram([ob])
    sim, _, _ = simulate(diagram, log, 14.0)
    (t_fire,) = src.trigger_times(src.GetMyContextFromRoot(sim.get_context()))
    steps = int(round(14.0 / CONTROL_DT))
    ts = CONTROL_DT * np.arange(steps + 1)
    path = np.stack([0.5 * ts, 0.0 * ts], axis=1)
    _, _, times = ObstacleMotion([ob]).future(0.0, CONTROL_DT, steps, path, [np.inf])
    assert times[0] == pytest.approx(t_fire, abs=1e-9)


def test_without_a_triggered_obstacle_robot_state_may_stay_unconnected():
    src = ObstacleSource([Obstacle(center=[1.0, 2.0], motion=Linear(velocity=[0.1, 0.0]))])
    ctx = src.CreateDefaultContext()
    ctx.SetTime(2.0)
    np.testing.assert_allclose(src.GetOutputPort("obstacle_states").Eval(ctx),
                               [1.2, 2.0, 0.1, 0.0])
    sim = Simulator(src)
    sim.AdvanceTo(1.0)  # no update reads the unconnected input


def test_a_triggered_obstacle_needs_robot_state():
    sim = Simulator(ObstacleSource([person()]))
    with pytest.raises(RuntimeError, match="robot_state input must be connected"):
        sim.AdvanceTo(0.1)


# ------------------------------------------------------------------ looks


@pytest.mark.parametrize("env", ENVIRONMENTS)
@pytest.mark.parametrize("kind", LOOK_KINDS)
@pytest.mark.parametrize("radius", [0.2, 0.3, 0.6, 1.2])
def test_every_look_fits_inside_its_footprint(env, kind, radius):
    parts = look_parts(kind, radius, env)
    assert parts and max(footprint_extent(p) for p in parts) <= radius + 1e-9


HEIGHTS = {"person": 1.7, "crate": 0.6, "cylinder": 0.9}  # uniform hides the height too


def one_obstacle(kind, radius=0.4):
    return Scenario(name=kind, obstacles=[Obstacle(name=kind, center=[3.0, 0.0], radius=radius,
                                                   kind=kind, height=HEIGHTS.get(kind, 0.6))])


def colour_histogram(image, bins=8):
    q = (image // (256 // bins)).reshape(-1, 3).astype(int)
    h = np.bincount((q[:, 0] * bins + q[:, 1]) * bins + q[:, 2], minlength=bins ** 3)
    return h / h.sum()


@pytest.fixture(scope="module")
def frames():
    pose = [0.0, 0.0, 0.0]
    out = {}
    for env in ENVIRONMENTS:
        for appearance in ("kind", "uniform"):
            for kind in ("person", "crate", "cylinder"):
                out[(env, appearance, kind)] = FrameRenderer(
                    one_obstacle(kind), env, appearance=appearance).render(pose)
        out[(env, "empty")] = FrameRenderer(Scenario(name="empty"), env).render(pose)
    return out


@pytest.mark.parametrize("env", ENVIRONMENTS)
def test_a_person_and_a_crate_look_different(frames, env):
    person_img, crate_img = frames[(env, "kind", "person")], frames[(env, "kind", "crate")]
    empty = frames[(env, "empty")].astype(int)
    for img in (person_img, crate_img):
        assert (np.abs(img.astype(int) - empty).sum(axis=2) > 40).sum() > 500  # in view
    diff = np.abs(person_img.astype(int) - crate_img.astype(int)).sum(axis=2) > 40
    assert diff.sum() > 1500
    tv = 0.5 * np.abs(colour_histogram(person_img) - colour_histogram(crate_img)).sum()
    assert tv > 0.01


@pytest.mark.parametrize("env", ENVIRONMENTS)
def test_uniform_appearance_draws_every_kind_as_the_same_cylinder(frames, env):
    person_img, crate_img = frames[(env, "uniform", "person")], frames[(env, "uniform", "crate")]
    cylinder = frames[(env, "uniform", "cylinder")]
    np.testing.assert_array_equal(person_img, crate_img)
    np.testing.assert_array_equal(person_img, cylinder)
    assert not np.array_equal(person_img, frames[(env, "kind", "person")])


@pytest.mark.parametrize("appearance", ["kind", "uniform"])
@pytest.mark.parametrize("kind", LOOK_KINDS)
def test_proximity_keeps_the_footprint_circle(kind, appearance):
    scenario = Scenario(obstacles=[Obstacle(name="a", center=[3.0, 0.5], radius=0.45, kind=kind,
                                            height=1.1)])
    b = DiagramBuilder()
    handles = add_scene(b, scenario, "warehouse", robot_radius=ROBOT_RADIUS, camera=None,
                        appearance=appearance)
    (gid,) = handles.obstacle_geometry_ids
    inspector = handles.scene_graph.model_inspector()
    shape = inspector.GetShape(gid)
    assert isinstance(shape, Cylinder) and (shape.radius(), shape.length()) == (0.45, 1.1)
    assert inspector.GetProperties(gid, Role.kProximity) is not None
    assert inspector.GetProperties(gid, Role.kPerception) is None  # the look is drawn instead
    n_proximity = sum(inspector.GetProperties(g, Role.kProximity) is not None
                      for g in inspector.GetAllGeometryIds()
                      if "obstacle_a" in inspector.GetName(g))
    assert n_proximity == 1


def test_unknown_appearance_is_a_clear_error():
    with pytest.raises(ValueError, match="appearance must be one of"):
        add_scene(DiagramBuilder(), one_obstacle("crate"), "toy", robot_radius=0.3, camera=None,
                  appearance="plain")


# ------------------------------------------------------- predictive label


def future_of(obstacles, goal=(10.0, 0.0), plan_speed=0.5, trigger_times=None):
    n = len(obstacles)
    return PrivilegedFuture(motion=ObstacleMotion(obstacles),
                            trigger_times=np.full(n, np.inf) if trigger_times is None
                            else np.asarray(trigger_times, float),
                            goal=np.asarray(goal, float), plan_speed=plan_speed, dt=CONTROL_DT)


def label(obstacles, robot_xy=(3.0, 0.0), **kw):
    return predictive_risk(np.array([*robot_xy, 0.0]), 0.0, future_of(obstacles, **kw),
                           ROBOT_RADIUS)


def test_a_person_who_will_step_out_scores_higher_than_one_who_will_not():
    steps_out = person(trigger_distance=1.5, velocity=(0.0, -0.4), duration=2.5)
    stays = Obstacle(name="p", center=[5.0, 1.0], radius=0.3, kind="person")
    r_out, r_stay = label([steps_out]), label([stays])
    assert r_out > r_stay + 0.2
    assert r_out == pytest.approx(1.0)  # it walks into the plan's path
    # Both look the same now: the present geometry cannot tell them apart.
    now = [predicted_clearances(np.array([3.0, 0.0]), 0.0, future_of([o]), ROBOT_RADIUS)[0]
           for o in (steps_out, stays)]
    assert now[0] == now[1]


def test_a_crate_behind_the_robot_scores_zero():
    behind = Obstacle(center=[2.1, 0.0], radius=0.4, kind="crate")  # 0.2 m clearance, behind
    assert label([behind]) == 0.0
    ahead = Obstacle(center=[3.9, 0.0], radius=0.4, kind="crate")
    assert label([ahead]) == pytest.approx(1.0)


def test_the_label_grows_as_the_closest_approach_shrinks():
    # Clearance to the plan y - 0.6 m: 0.8 (beyond PREDICT_CLEAR_M, 0), then 0.4, 0.2, 0.1 m.
    risks = [label([Obstacle(center=[4.5, y], radius=0.3, kind="pallet")])
             for y in (1.4, 1.0, 0.8, 0.7)]
    assert risks[0] == 0.0 and np.all(np.diff(risks) > 0.0)
    assert risks[1:] == pytest.approx([1 - 0.4 / 0.6, 1 - 0.2 / 0.6, 1 - 0.1 / 0.6])


def test_an_obstacle_that_already_fired_keeps_moving_in_the_future():
    ob = person(trigger_distance=0.1, velocity=(0.0, -0.4), duration=4.0, center=(5.0, 1.5))
    assert label([ob]) < 0.2  # the plan never comes within 0.1 m of it before passing
    assert label([ob], trigger_times=[0.0]) == pytest.approx(1.0)


def test_predictive_oracle_reads_only_the_privileged_future():
    model = make_risk_model("oracle_predictive")
    assert isinstance(model, PredictiveOracleRiskModel) and not model.needs_image
    q = RiskQuery(image=None, h_min=1.0, speed=0.5, t_capture=0.0,
                  robot_pose=np.array([3.0, 0.0, 0.0]), robot_radius=ROBOT_RADIUS)
    bad = model.estimate(q)
    assert not bad.valid and "privileged" in bad.error
    import dataclasses as dc
    ok = model.estimate(dc.replace(q, privileged=future_of([person(trigger_distance=1.5)])))
    assert ok.valid and ok.risk == pytest.approx(1.0)
    assert make_risk_model("oracle_geometric").name == "oracle_geometric"
    assert model.needs_privileged
    assert make_risk_model("oracle").needs_privileged   # --risk oracle is the predictive label
    assert not make_risk_model("oracle_geometric").needs_privileged
    assert not make_risk_model("embedded").needs_privileged   # nor any vision backend


def test_a_rendered_person_moves_after_it_fires():
    scenario = Scenario(name="p", obstacles=[person(center=(3.0, 0.8))])
    renderer = FrameRenderer(scenario, "toy")
    standing = renderer.render([0.0, 0.0, 0.0], t=3.0)
    np.testing.assert_array_equal(standing, renderer.render([0.0, 0.0, 0.0], t=3.0,
                                                            trigger_times=[np.inf]))
    assert not np.array_equal(standing, renderer.render([0.0, 0.0, 0.0], t=3.0,
                                                        trigger_times=[1.0]))


def test_static_obstacles_need_no_trigger_state():
    motion = ObstacleMotion([Obstacle(center=[1.0, 0.0], motion=Static())])
    assert not motion.has_triggered
    np.testing.assert_array_equal(motion.fire(1.0, [1.0, 0.0], [np.inf]), [np.inf])


def test_in_the_navigation_diagram_a_clone_taken_before_the_trigger_fires_identically():
    from pydrake.systems.analysis import InitializeParams

    from alphaadj_drake.diagrams.navigation import build_navigation_diagram
    from alphaadj_drake.models.oracle import OracleRiskModel

    scenario = Scenario(name="step_out", goal=[10.0, 0.0], obstacles=[
        person(trigger_distance=1.6, velocity=(0.0, -0.45), duration=3.0, center=(5.0, 1.3))])
    handles = build_navigation_diagram(scenario, "alphaadj", OracleRiskModel(), seed=0)
    sim = Simulator(handles.diagram)
    sim.Initialize()
    sim.AdvanceTo(4.0)
    obstacles = handles.station.obstacles

    def trigger(s):
        return obstacles.trigger_times(obstacles.GetMyContextFromRoot(s.get_context()))[0]

    assert math.isinf(trigger(sim))
    other = Simulator(handles.diagram, sim.get_context().Clone())
    other.Initialize(InitializeParams(suppress_initialization_events=True))
    for s in (sim, other):
        s.AdvanceTo(14.0)
    assert 4.0 < trigger(sim) < 14.0 and trigger(sim) == trigger(other)
    states = [handles.diagram.GetOutputPort("obstacle_states").Eval(s.get_context())
              for s in (sim, other)]
    np.testing.assert_array_equal(states[0], states[1])
    np.testing.assert_allclose(states[0], [5.0, 1.3 - 0.45 * 3.0, 0.0, 0.0], atol=1e-12)
    handles.close()
