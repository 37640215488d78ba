"""Scenes: every scenario builds in both environments, and what the camera sees of them."""

import argparse

import numpy as np
import pytest
from pydrake.geometry import Box, Cylinder, Meshcat, Role
from pydrake.systems.framework import DiagramBuilder

from alphaadj_drake.cli import render as render_cli
from alphaadj_drake.diagrams.scene import FrameRenderer, add_scene, obstacle_state_vector
from alphaadj_drake.diagrams.scene_assets import COURSE_X, COURSE_Y, warehouse_parts
from alphaadj_drake.diagrams.scene_mesh import obj_text, part_polygons
from alphaadj_drake.params import CameraParams
from alphaadj_drake.scenarios.schema import (
    BUILTIN_SCENARIOS,
    ENVIRONMENTS,
    Obstacle,
    Scenario,
    load_scenario,
    obstacle_states,
)
from alphaadj_drake.systems.scene_pose_source import ScenePoseSource

ROBOT_RADIUS = 0.3


def build_scene(scenario, env, camera=None, meshcat=None):
    builder = DiagramBuilder()
    handles = add_scene(builder, scenario, env, robot_radius=ROBOT_RADIUS, camera=camera,
                        meshcat=meshcat)
    builder.ExportInput(handles.pose_source.GetInputPort("robot_state"), "robot_state")
    builder.ExportInput(handles.pose_source.GetInputPort("obstacle_states"), "obstacle_states")
    diagram = builder.Build()
    return diagram, handles


def set_state(diagram, context, scenario, pose, t):
    diagram.GetInputPort("robot_state").FixValue(context, np.asarray(pose, float))
    diagram.GetInputPort("obstacle_states").FixValue(context, obstacle_state_vector(scenario, t))


@pytest.mark.parametrize("env", ENVIRONMENTS)
@pytest.mark.parametrize("name", BUILTIN_SCENARIOS)
def test_builtin_scenario_builds_with_proximity_and_poses(name, env):
    scenario = load_scenario(name)
    diagram, handles = build_scene(scenario, env)
    context = diagram.CreateDefaultContext()
    t = 4.0
    set_state(diagram, context, scenario, scenario.start, t)
    sg = handles.scene_graph
    query = sg.get_query_output_port().Eval(sg.GetMyContextFromRoot(context))
    inspector = query.inspector()
    assert len(handles.obstacle_geometry_ids) == len(scenario.obstacles)
    for gid in handles.obstacle_geometry_ids:
        for role in (Role.kProximity, Role.kIllustration, Role.kPerception):
            assert inspector.GetProperties(gid, role) is not None
    # Robot-obstacle distances agree with the circles; floor contact is filtered out.
    centers, _ = obstacle_states(scenario.obstacles, t)
    robot_body = inspector.GetGeometries(handles.robot_frame_id, Role.kProximity)[0]
    pairs = {frozenset((p.id_A, p.id_B)): p.distance
             for p in query.ComputeSignedDistancePairwiseClosestPoints(max_distance=20.0)}
    for j, gid in enumerate(handles.obstacle_geometry_ids):
        expected = (np.linalg.norm(centers[j] - scenario.start[:2])
                    - scenario.obstacles[j].radius - ROBOT_RADIUS)
        assert pairs[frozenset((robot_body, gid))] == pytest.approx(expected, abs=1e-6)
    assert min(pairs.values()) > 0.0  # nothing touches at the start (floor pairs filtered)


def test_pose_source_places_robot_and_moving_obstacles():
    scenario = load_scenario("dynamic")
    diagram, handles = build_scene(scenario, "toy")
    context = diagram.CreateDefaultContext()
    set_state(diagram, context, scenario, [1.0, -0.5, 0.7], 2.5)
    src: ScenePoseSource = handles.pose_source
    poses = src.GetOutputPort("geometry_pose").Eval(src.GetMyContextFromRoot(context))
    X_robot = poses.value(handles.robot_frame_id)
    np.testing.assert_allclose(X_robot.translation(), [1.0, -0.5, 0.0])
    np.testing.assert_allclose(X_robot.rotation().ToRollPitchYaw().yaw_angle(), 0.7)
    sg = handles.scene_graph
    query = sg.get_query_output_port().Eval(sg.GetMyContextFromRoot(context))
    centers, _ = obstacle_states(scenario.obstacles, 2.5)
    for j, gid in enumerate(handles.obstacle_geometry_ids):
        X_WG = query.GetPoseInWorld(gid)
        np.testing.assert_allclose(X_WG.translation()[:2], centers[j], atol=1e-12)
        assert X_WG.translation()[2] == pytest.approx(scenario.obstacles[j].height / 2)


def _aabb(part):
    """World bounds (lo, hi) of a part."""
    if isinstance(part.shape, Box):
        half = 0.5 * np.array([part.shape.width(), part.shape.depth(), part.shape.height()])
    else:
        assert isinstance(part.shape, Cylinder)
        half = np.array([part.shape.radius(), part.shape.radius(), 0.5 * part.shape.length()])
    R = np.abs(part.X_WG.rotation().matrix())
    extent = R @ half
    c = part.X_WG.translation()
    return c - extent, c + extent


def test_warehouse_keeps_the_course_free():
    parts = warehouse_parts()
    assert len(parts) > 100  # visually cluttered
    standing = [p for p in parts if not p.on_floor and _aabb(p)[0][2] < 3.0]  # not overhead
    assert len(standing) > 100, "no racks or boxes"
    for part in standing:
        lo, hi = _aabb(part)
        inside = (lo[0] < COURSE_X[1] and hi[0] > COURSE_X[0]
                  and lo[1] < COURSE_Y[1] and hi[1] > COURSE_Y[0])
        assert not inside, f"{part.name} stands inside the course"
    for part in parts:  # floor paint is flat and on the floor
        if part.on_floor:
            lo_z = part.X_WG.translation()[2] - 0.5 * part.shape.height()
            assert part.X_WG.translation()[2] + 0.5 * part.shape.height() <= 0.0021
            assert lo_z >= -0.1 - 1e-9


def test_box_obj_has_outward_normals():
    part = warehouse_parts()[0]
    text = obj_text(part_polygons(part))
    v = np.array([[float(x) for x in line.split()[1:]] for line in text.splitlines()
                  if line.startswith("v ")])
    n = np.array([[float(x) for x in line.split()[1:]] for line in text.splitlines()
                  if line.startswith("vn ")])
    faces = [line.split()[1:] for line in text.splitlines() if line.startswith("f ")]
    assert len(v) == 24 and len(n) == 6 and len(faces) == 12
    center = part.X_WG.translation()
    for face in faces:
        idx = [int(f.split("//")[0]) - 1 for f in face]
        k = int(face[0].split("//")[1]) - 1
        a, b, c = v[idx]
        winding = np.cross(b - a, c - a)
        assert np.dot(winding, n[k]) > 0.0  # counter-clockwise seen from outside
        assert np.dot(a - center, n[k]) > 0.0  # the normal points away from the centre


# ----------------------------------------------------------- rendered views


def target_scenario(x=6.0):
    return Scenario(name="target", obstacles=[Obstacle(
        name="target", center=[x, 0.0], radius=0.4, height=0.6, color=[0.9, 0.1, 0.1])])


@pytest.fixture(scope="module")
def renderers():
    scenario, empty = target_scenario(), Scenario(name="empty")
    return {(env, kind): FrameRenderer(sc, env)
            for env in ENVIRONMENTS for kind, sc in (("target", scenario), ("empty", empty))}


def lower_centre(mask):
    h, w = mask.shape
    return mask[h // 2:, w // 4: 3 * w // 4]


def obstacle_mask(image, empty):
    return np.abs(image.astype(int) - empty.astype(int)).sum(axis=2) > 40


@pytest.mark.parametrize("env", ENVIRONMENTS)
def test_frame_is_not_blank_and_the_floor_is_lit(renderers, env):
    image = renderers[(env, "target")].render([0.0, 0.0, 0.0])
    assert image.shape == (240, 320, 3)
    assert image.std() > 10.0
    floor = image[-40:, :, :]
    assert floor.mean() > 80.0  # a lit floor, not black


def test_toy_and_warehouse_frames_differ(renderers):
    pose = [0.0, 0.0, 0.0]
    toy = renderers[("toy", "target")].render(pose).astype(int)
    warehouse = renderers[("warehouse", "target")].render(pose).astype(int)
    assert np.abs(toy - warehouse).mean() > 15.0
    # The warehouse is cluttered: many more distinct colours and edges.
    assert len(np.unique(warehouse.reshape(-1, 3), axis=0)) > 3 * len(
        np.unique(toy.reshape(-1, 3), axis=0))


@pytest.mark.parametrize("env", ENVIRONMENTS)
def test_near_obstacle_fills_lower_centre_much_more_than_far(renderers, env):
    target, empty = renderers[(env, "target")], renderers[(env, "empty")]
    fill, seen = {}, {}
    for distance in (1.0, 6.0):
        pose = [6.0 - distance, 0.0, 0.0]  # the target is at x = 6
        mask = obstacle_mask(target.render(pose), empty.render(pose))
        fill[distance], seen[distance] = lower_centre(mask).mean(), mask.sum()
    assert seen[6.0] > 100  # still in view far away
    assert fill[1.0] > 0.3
    assert fill[1.0] > 10.0 * fill[6.0]


def test_obstacle_colour_is_visible_in_the_warehouse(renderers):
    pose = [3.0, 0.0, 0.0]
    image = renderers[("warehouse", "target")].render(pose).astype(int)
    mask = obstacle_mask(image, renderers[("warehouse", "empty")].render(pose))
    r, g, b = (image[mask][:, k].mean() for k in range(3))
    assert r > 1.8 * g and r > 1.8 * b  # the red cylinder reads as red


def test_render_is_deterministic(renderers):
    renderer = renderers[("warehouse", "target")]
    a = renderer.render([1.0, 0.2, 0.1])
    renderer.render([4.0, -1.0, -0.5])
    b = renderer.render([1.0, 0.2, 0.1])
    assert np.array_equal(a, b)


def test_camera_frame_in_navigation_style_diagram_matches_frame_renderer():
    scenario = load_scenario("frontal")
    diagram, handles = build_scene(scenario, "toy", camera=CameraParams())
    context = diagram.CreateDefaultContext()
    set_state(diagram, context, scenario, scenario.start, 0.0)
    camera = handles.camera
    image = camera.color_image_output_port().Eval(camera.GetMyContextFromRoot(context))
    expected = FrameRenderer(scenario, "toy").render(scenario.start)
    assert np.array_equal(np.asarray(image.data[:, :, :3]), expected)


def test_meshcat_visualizer_is_added():
    meshcat = Meshcat()
    scenario = load_scenario("dynamic")
    diagram, handles = build_scene(scenario, "toy", meshcat=meshcat)
    assert handles.meshcat_visualizer is not None
    context = diagram.CreateDefaultContext()
    set_state(diagram, context, scenario, scenario.start, 0.0)
    diagram.ForcedPublish(context)
    assert meshcat.HasPath("/drake/scene")


def test_add_scene_rejects_unknown_env():
    with pytest.raises(ValueError, match="env must be one of"):
        build_scene(load_scenario("frontal"), "office")


def test_obstacle_state_vector_layout():
    scenario = load_scenario("dynamic")
    centers, velocities = obstacle_states(scenario.obstacles, 1.3)
    vec = obstacle_state_vector(scenario, 1.3).reshape(-1, 4)
    np.testing.assert_array_equal(vec[:, :2], centers)
    np.testing.assert_array_equal(vec[:, 2:], velocities)


# ----------------------------------------------------------- alphaadj render


def cli_args(argv):
    return render_cli.configure_parser(argparse.ArgumentParser()).parse_args(argv)


def test_render_cli_saves_png(tmp_path):
    from PIL import Image

    out = tmp_path / "view.png"
    rc = render_cli.run(cli_args(["--scenario", "dynamic_frontal", "--env", "warehouse",
                                  "--t", "3.0", "--out", str(out), "--width", "96",
                                  "--height", "72"]))
    assert rc == 0
    image = np.asarray(Image.open(out))
    assert image.shape == (72, 96, 3) and image.std() > 5.0


@pytest.mark.parametrize("argv, message", [
    (["--scenario", "nope"], "unknown scenario"),
    (["--scenario", "frontal", "--t", "-1"], "--t"),
    (["--scenario", "frontal", "--width", "4"], "width"),
])
def test_render_cli_bad_input_is_a_clear_error(tmp_path, capsys, argv, message):
    rc = render_cli.run(cli_args(argv + ["--out", str(tmp_path / "x.png")]))
    assert rc == 2
    assert message in capsys.readouterr().err
    assert not (tmp_path / "x.png").exists()


@pytest.mark.parametrize("pitch", [8.0, -20.0])
def test_culling_hidden_faces_keeps_the_warehouse_image(renderers, pitch):
    """The culled camera mesh renders what the full one does, anywhere in the building."""
    camera = CameraParams(pitch_down_deg=pitch)
    culled = FrameRenderer(target_scenario(), "warehouse", camera)
    full = FrameRenderer(target_scenario(), "warehouse", camera, cull_hidden_faces=False)
    # Course poses, the rack band, the corridor behind a rack, facing walls and racks.
    for pose in ([0.0, 0.0, 0.0], [8.0, 2.5, 1.6], [3.0, 4.5, -1.6], [15.0, -6.5, 2.0],
                 [-6.0, 0.0, 3.1], [20.0, 6.0, -2.4]):
        a, b = culled.render(pose).astype(int), full.render(pose).astype(int)
        differ = np.abs(a - b).max(axis=2) > 24
        assert differ.mean() < 0.01, (pose, differ.mean())


def test_environment_meshes_are_built_once_and_the_frame_is_unchanged(renderers):
    """The environment's meshes are cached per process: a second scene reuses them and renders
    the same frame as the first."""
    from alphaadj_drake.diagrams import scene

    pose = [1.0, 0.2, 0.1]
    first = renderers[("warehouse", "target")].render(pose)
    hits = scene._environment_visuals.cache_info().hits
    again = FrameRenderer(target_scenario(), "warehouse")
    assert scene._environment_visuals.cache_info().hits == hits + 1
    assert np.array_equal(again.render(pose), first)


def test_a_rollout_scene_leaves_the_environment_out_of_proximity(monkeypatch):
    """environment_proximity=False registers no proximity geometry for the environment's parts
    (the robot's and the obstacles' stay), and run_rollout asks for that when it builds a scene."""
    import alphaadj_drake.diagrams.rollout as rollout

    scenario = load_scenario("frontal")

    def proximity_count(**kw):
        builder = DiagramBuilder()
        handles = add_scene(builder, scenario, "warehouse", robot_radius=ROBOT_RADIUS,
                            camera=None, **kw)
        return handles.scene_graph.model_inspector().NumGeometriesWithRole(Role.kProximity)

    bodies = 1 + len(scenario.obstacles)
    assert proximity_count(environment_proximity=False) == bodies
    assert proximity_count() > bodies + 100   # the warehouse's shelves, walls and floor
    built = {}
    build = rollout.build_navigation_diagram

    def spy(*args, **kw):
        handles = build(*args, **kw)
        built["scene_graph"] = handles.station.scene.scene_graph
        handles.close()
        raise StopIteration   # the diagram is what this test reads: skip the simulation

    monkeypatch.setattr(rollout, "build_navigation_diagram", spy)
    with pytest.raises(StopIteration):   # the embedded model reads images: a scene is built
        rollout.run_rollout(rollout.RolloutConfig(scenario=scenario, env="warehouse",
                                                  method="alphaadj", risk="embedded", seed=0))
    assert built["scene_graph"].model_inspector().NumGeometriesWithRole(
        Role.kProximity) == bodies
