"""The world the robot's camera sees: a scenario's obstacles in the toy or the warehouse environment.

Everything is plain SceneGraph geometry (no MultibodyPlant). The robot and each moving obstacle
own a frame, posed by :class:`ScenePoseSource`; static obstacles and the environment are anchored
in the world. The robot and the obstacles carry illustration, perception (phong diffuse + label)
and proximity properties. Each environment part has its own proximity primitive; for drawing,
the parts of one colour are merged into one mesh (illustration), and the camera gets the whole
environment as one textured mesh without the faces it can never see (perception): one draw call
instead of ~35, a third less render time. The warehouse leaves the course rectangle
(:data:`COURSE_X`, :data:`COURSE_Y`) free: its racks, pallets and boxes stand outside it, only
flat floor paint lies inside.

Render labels: obstacle j is ``OBSTACLE_LABEL_BASE + j``, the robot ``ROBOT_LABEL``, the
environment ``ENVIRONMENT_LABEL``.

Obstacle kinds: a "cylinder" obstacle is one cylinder (illustration, perception and proximity).
Any other kind keeps that cylinder for proximity only, and is drawn as its look
(:mod:`alphaadj_drake.diagrams.obstacle_looks`): a primitive per part for illustration and one
textured mesh for the camera. ``appearance="uniform"`` draws every obstacle as the same plain
cylinder (the attribution variant that hides the kind).
"""

from __future__ import annotations

import dataclasses as dc
import functools
import math

import numpy as np
from pydrake.common import MemoryFile
from pydrake.geometry import (
    CollisionFilterDeclaration,
    Cylinder,
    FrameId,
    GeometryFrame,
    GeometryId,
    GeometryInstance,
    GeometrySet,
    IllustrationProperties,
    InMemoryMesh,
    Mesh,
    MeshcatVisualizer,
    MeshcatVisualizerParams,
    PerceptionProperties,
    ProximityProperties,
    RenderLabel,
    Rgba,
    SceneGraph,
    SourceId,
)
from pydrake.math import RigidTransform, RotationMatrix
from pydrake.systems.framework import DiagramBuilder
from pydrake.systems.sensors import RgbdSensor

from alphaadj_drake.diagrams.obstacle_looks import (
    APPEARANCES,
    UNIFORM_HEIGHT,
    UNIFORM_RGBA,
    look_parts,
)
from alphaadj_drake.diagrams.scene_assets import (
    EYE_REGION,
    Part,
    environment_lighting,
    environment_parts,
)
from alphaadj_drake.diagrams.scene_mesh import camera_mesh, obj_text, part_polygons
from alphaadj_drake.params import CameraParams
from alphaadj_drake.scenarios.schema import (
    Obstacle,
    Scenario,
    obstacle_heading,
    obstacle_states,
)
from alphaadj_drake.systems.egocentric_camera import (
    add_egocentric_camera,
    add_vtk_renderer,
    rgb_from_image,
)
from alphaadj_drake.systems.scene_pose_source import ScenePoseSource

ROBOT_BODY_HEIGHT = 0.30        # m, kept below the camera
ROBOT_GROUND_CLEARANCE = 0.02   # m, so the body never touches the floor
ROBOT_RGBA = (0.25, 0.27, 0.30, 1.0)

# Render labels: obstacle j gets OBSTACLE_LABEL_BASE + j.
OBSTACLE_LABEL_BASE = 1
ROBOT_LABEL = 1000
ENVIRONMENT_LABEL = 2000

@dc.dataclass
class SceneHandles:
    scene_graph: SceneGraph
    source_id: SourceId
    robot_frame_id: FrameId
    obstacle_geometry_ids: list[GeometryId]
    pose_source: ScenePoseSource
    camera: RgbdSensor | None = None
    meshcat_visualizer: MeshcatVisualizer | None = None

# ------------------------------------------------------------ registration


def _visual_properties(rgba, label: int):
    color = Rgba(*rgba)
    illustration = IllustrationProperties()
    illustration.AddProperty("phong", "diffuse", color)
    perception = PerceptionProperties()
    perception.AddProperty("phong", "diffuse", color)
    perception.AddProperty("label", "id", RenderLabel(label))
    return illustration, perception


def _instance(name, shape, X_FG, rgba, label, *, visual=True, proximity=True):
    instance = GeometryInstance(X_FG, shape, name)
    if visual:
        illustration, perception = _visual_properties(rgba, label)
        instance.set_illustration_properties(illustration)
        instance.set_perception_properties(perception)
    if proximity:
        instance.set_proximity_properties(ProximityProperties())
    return instance


def _register(scene_graph, source_id, frame_id, instance) -> GeometryId:
    if frame_id is None:
        return scene_graph.RegisterAnchoredGeometry(source_id, instance)
    return scene_graph.RegisterGeometry(source_id, frame_id, instance)

@dc.dataclass(frozen=True)
class _EnvironmentVisuals:
    parts: tuple            # every Part, for proximity
    color_meshes: tuple     # (rgba, OBJ text) per colour, for illustration
    camera_mesh: object     # the drawn parts as one Mesh for perception, or None


@functools.lru_cache(maxsize=8)
def _environment_visuals(env: str, draw_all: bool, eye: tuple | None,
                         camera: bool) -> _EnvironmentVisuals:
    """The environment's parts and meshes, built once per process for each key: they depend
    only on the environment, the camera's box and whether every part is drawn."""
    parts = environment_parts(env)
    if draw_all:
        parts = [dc.replace(part, drawn=True) for part in parts]
    faces_of = {id(part): part_polygons(part) for part in parts}
    by_color: dict[tuple, list[Part]] = {}
    for part in parts:
        by_color.setdefault(part.rgba, []).append(part)
    color_meshes = tuple((rgba, obj_text([f for part in group for f in faces_of[id(part)]]))
                         for rgba, group in by_color.items())
    drawn = [part for part in parts if part.drawn]
    eye_box = None if eye is None else (np.array(eye[0]), np.array(eye[1]))
    mesh = camera_mesh(drawn, faces_of, eye_box) if drawn and camera else None
    return _EnvironmentVisuals(tuple(parts), color_meshes, mesh)


def _register_environment(scene_graph, source_id, visuals: _EnvironmentVisuals, *,
                          proximity: bool = True) -> list[GeometryId]:
    """Register the environment; returns the ids of the floor-level parts.

    With ``proximity``, each part gets its own primitive for proximity. For drawing, the parts
    of one colour form one mesh (illustration), and the camera gets them all as one mesh
    (perception), culled to what an eye in the camera's box can see when given: 1 draw call
    instead of ~35.
    """
    floor_ids = []
    for part in visuals.parts if proximity else ():
        instance = _instance(part.name, part.shape, part.X_WG, part.rgba, ENVIRONMENT_LABEL,
                             visual=False)
        gid = _register(scene_graph, source_id, None, instance)
        if part.on_floor:
            floor_ids.append(gid)
    for k, (rgba, obj) in enumerate(visuals.color_meshes):
        name = f"environment_visual{k}"
        instance = GeometryInstance(RigidTransform(), Mesh(InMemoryMesh(
            mesh_file=MemoryFile(obj, ".obj", name))), name)
        instance.set_illustration_properties(_visual_properties(rgba, ENVIRONMENT_LABEL)[0])
        _register(scene_graph, source_id, None, instance)
    if visuals.camera_mesh is not None:
        instance = GeometryInstance(RigidTransform(), visuals.camera_mesh, "environment_camera")
        perception = PerceptionProperties()
        perception.AddProperty("label", "id", RenderLabel(ENVIRONMENT_LABEL))
        instance.set_perception_properties(perception)
        _register(scene_graph, source_id, None, instance)
    return floor_ids


def _eye_box(env: str, camera: CameraParams | None):
    """(lo, hi) corners of where the camera can be: over the free floor, at its mount height
    (tuples: the key of _environment_visuals' cache)."""
    if camera is None:
        return None
    (x0, x1), (y0, y1) = EYE_REGION[env]
    h = float(camera.mount_height)
    return (float(x0), float(y0), h), (float(x1), float(y1), h)


def robot_body_height(camera: CameraParams | None) -> float:
    """The body's height, kept under the camera so that the camera never sees its inside."""
    if camera is None:
        return ROBOT_BODY_HEIGHT
    return max(0.02, min(ROBOT_BODY_HEIGHT, camera.mount_height - 0.05 - ROBOT_GROUND_CLEARANCE))


def _register_obstacle(scene_graph, source_id, frame, j: int, ob: Obstacle, env: str,
                       appearance: str) -> GeometryId:
    """Register obstacle j on ``frame`` (None: anchored at its centre); returns the id of its
    proximity cylinder (radius ``ob.radius``, height ``ob.height``), whatever it looks like."""
    name, label = f"obstacle_{ob.name or f'obstacle{j}'}", OBSTACLE_LABEL_BASE + j
    X_WO = RigidTransform() if frame is not None else RigidTransform([*ob.center, 0.0])
    X_cyl = X_WO @ RigidTransform([0.0, 0.0, ob.height / 2])
    cylinder = Cylinder(ob.radius, ob.height)
    if appearance == "kind" and ob.kind == "cylinder":
        return _register(scene_graph, source_id, frame,
                         _instance(name, cylinder, X_cyl, (*ob.color, 1.0), label))
    gid = _register(scene_graph, source_id, frame,
                    _instance(name, cylinder, X_cyl, UNIFORM_RGBA, label, visual=False))
    if appearance == "uniform":  # the same height and colour for all: nothing tells a kind
        X = X_WO @ RigidTransform([0.0, 0.0, UNIFORM_HEIGHT / 2])
        _register(scene_graph, source_id, frame, _instance(
            f"{name}_uniform", Cylinder(ob.radius, UNIFORM_HEIGHT), X, UNIFORM_RGBA, label,
            proximity=False))
        return gid
    X_heading = X_WO @ RigidTransform(RotationMatrix.MakeZRotation(obstacle_heading(ob)))
    parts = [Part(f"{name}_{look.name}", look.shape, X_heading @ look.X_OG, look.rgba)
             for look in look_parts(ob.kind, ob.radius, env)]
    for part in parts:
        instance = GeometryInstance(part.X_WG, part.shape, part.name)
        instance.set_illustration_properties(_visual_properties(part.rgba, label)[0])
        _register(scene_graph, source_id, frame, instance)
    # The camera draws the whole look as one textured mesh: one draw call.
    instance = GeometryInstance(RigidTransform(), camera_mesh(
        parts, {id(part): part_polygons(part) for part in parts}, name=name), f"{name}_camera")
    perception = PerceptionProperties()
    perception.AddProperty("label", "id", RenderLabel(label))
    instance.set_perception_properties(perception)
    _register(scene_graph, source_id, frame, instance)
    return gid


def add_scene(builder: DiagramBuilder, scenario: Scenario, env: str, *, robot_radius: float,
              camera: CameraParams | None, meshcat=None,
              scene_graph: SceneGraph | None = None,
              source_name: str = "alphaadj_scene",
              cull_hidden_faces: bool = True, appearance: str = "kind",
              environment_proximity: bool = True) -> SceneHandles:
    """Register the robot, the scenario's obstacles and ``env`` with SceneGraph.

    The caller connects ``handles.pose_source``'s ``robot_state`` and ``obstacle_states`` inputs.
    ``cull_hidden_faces`` drops the environment faces no camera inside the building can see
    (the same image, cheaper); False keeps them all. ``appearance`` (APPEARANCES): "kind" draws
    each obstacle as its kind; "uniform" draws every one as the same plain cylinder (the
    proximity geometry, ``obstacle_geometry_ids``, is the footprint cylinder either way).
    ``environment_proximity=False`` gives the environment's parts no proximity geometry (the
    robot and the obstacles keep theirs): a rollout queries none, and in the warehouse the
    ~490 primitives cost ~0.14 s of build and initialisation per diagram.
    """
    # Looking up, the camera's headlight lights the ceiling: draw every part.
    draw_all = camera is not None and camera.pitch_down_deg < 0.0
    if not (math.isfinite(robot_radius) and robot_radius > 0.0):
        raise ValueError(f"robot_radius must be a finite number > 0, got {robot_radius!r}")
    if scene_graph is None:
        scene_graph = builder.AddSystem(SceneGraph())
        scene_graph.set_name("scene_graph")
    source_id = scene_graph.RegisterSource(source_name)

    robot_frame = scene_graph.RegisterFrame(source_id, GeometryFrame("robot"))
    h = robot_body_height(camera)
    robot_ids = [_register(scene_graph, source_id, robot_frame, _instance(
        "robot_body", Cylinder(robot_radius, h),
        RigidTransform([0.0, 0.0, ROBOT_GROUND_CLEARANCE + h / 2]), ROBOT_RGBA, ROBOT_LABEL))]

    if appearance not in APPEARANCES:
        raise ValueError(f"appearance must be one of {APPEARANCES}, got {appearance!r}")
    obstacle_ids, moving_frames = [], []
    for j, ob in enumerate(scenario.obstacles):
        frame = None
        if ob.is_moving:
            name = ob.name or f"obstacle{j}"
            frame = scene_graph.RegisterFrame(source_id, GeometryFrame(f"obstacle_{name}"))
            moving_frames.append((j, frame))
        obstacle_ids.append(_register_obstacle(scene_graph, source_id, frame, j, ob, env,
                                               appearance))

    eye = _eye_box(env, camera) if cull_hidden_faces else None
    floor_ids = _register_environment(scene_graph, source_id, _environment_visuals(
        env, draw_all, eye, camera is not None), proximity=environment_proximity)
    # Bodies resting on the floor touch it: keep floor and paint out of collision queries.
    movers = robot_ids + [obstacle_ids[j] for j, _ in moving_frames]
    scene_graph.collision_filter_manager().Apply(
        CollisionFilterDeclaration().ExcludeBetween(GeometrySet(floor_ids), GeometrySet(movers)))

    pose_source = builder.AddSystem(ScenePoseSource(source_id, robot_frame,
                                                    len(scenario.obstacles), moving_frames))
    pose_source.set_name("scene_pose_source")
    builder.Connect(pose_source.get_output_port(),
                    scene_graph.get_source_pose_port(source_id))

    sensor = None
    if camera is not None:
        renderer = add_vtk_renderer(scene_graph, environment_lighting(env))
        sensor = add_egocentric_camera(builder, scene_graph, robot_frame, camera, renderer)

    visualizer = None
    if meshcat is not None:
        visualizer = MeshcatVisualizer.AddToBuilder(
            builder, scene_graph, meshcat, MeshcatVisualizerParams(prefix="scene"))

    return SceneHandles(scene_graph=scene_graph, source_id=source_id,
                        robot_frame_id=robot_frame, obstacle_geometry_ids=obstacle_ids,
                        pose_source=pose_source, camera=sensor, meshcat_visualizer=visualizer)


def obstacle_state_vector(scenario: Scenario, t: float, trigger_times=None) -> np.ndarray:
    """The ``obstacle_states`` port value at time t: [cx, cy, vx, vy] per obstacle (the
    !Triggered ones fired at ``trigger_times``, (n,) +inf: not; None: none fired)."""
    centers, velocities = obstacle_states(scenario.obstacles, t, trigger_times)
    return np.hstack([centers, velocities]).reshape(-1) if len(centers) else np.zeros(0)


class FrameRenderer:
    """Renders single egocentric frames of a scenario, reusing one diagram and context."""

    def __init__(self, scenario: Scenario, env: str, camera_params: CameraParams | None = None,
                 *, robot_radius: float = 0.30, cull_hidden_faces: bool = True,
                 appearance: str = "kind"):
        self.scenario = scenario
        self.env = env
        self.camera_params = (camera_params or CameraParams()).resolved()
        builder = DiagramBuilder()
        self._handles = add_scene(builder, scenario, env, robot_radius=robot_radius,
                                  camera=self.camera_params, cull_hidden_faces=cull_hidden_faces,
                                  appearance=appearance)
        self._diagram = builder.Build()
        self._context = self._diagram.CreateDefaultContext()
        src = self._handles.pose_source
        self._src_context = src.GetMyMutableContextFromRoot(self._context)
        self._robot_port = src.GetInputPort("robot_state")
        self._obstacle_port = src.GetInputPort("obstacle_states")
        camera = self._handles.camera
        self._camera_context = camera.GetMyContextFromRoot(self._context)
        self._color_port = camera.color_image_output_port()

    @property
    def shape(self) -> tuple[int, int, int]:
        return (self.camera_params.height, self.camera_params.width, 3)

    def render(self, pose, t: float = 0.0, trigger_times=None) -> np.ndarray:
        """(H, W, 3) uint8 RGB seen from robot pose (x, y, psi), obstacles as at time t (the
        !Triggered ones fired at ``trigger_times``; None: none has)."""
        pose = np.asarray(pose, dtype=float).reshape(-1)
        if pose.shape != (3,) or not np.all(np.isfinite(pose)):
            raise ValueError(f"pose must be 3 finite numbers (x, y, psi), got {pose.tolist()}")
        if not math.isfinite(t):
            raise ValueError(f"t must be finite, got {t!r}")
        self._robot_port.FixValue(self._src_context, pose)
        self._obstacle_port.FixValue(self._src_context,
                                     obstacle_state_vector(self.scenario, t, trigger_times))
        image = self._color_port.Eval(self._camera_context)
        return rgb_from_image(image)
