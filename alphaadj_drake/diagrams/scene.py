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
"""

from __future__ import annotations

import dataclasses as dc
import math

import numpy as np
from pydrake.common import MemoryFile
from pydrake.geometry import (
    Box,
    CollisionFilterDeclaration,
    Cylinder,
    FrameId,
    GeometryFrame,
    GeometryId,
    GeometryInstance,
    GeometrySet,
    IllustrationProperties,
    InMemoryMesh,
    LightParameter,
    Mesh,
    MeshcatVisualizer,
    MeshcatVisualizerParams,
    PerceptionProperties,
    ProximityProperties,
    RenderLabel,
    Rgba,
    SceneGraph,
    Shape,
    SourceId,
)
from pydrake.math import RigidTransform, RotationMatrix
from pydrake.systems.framework import DiagramBuilder
from pydrake.systems.sensors import RgbdSensor

from alphaadj_drake.params import CameraParams
from alphaadj_drake.scenarios.schema import ENVIRONMENTS, Scenario, obstacle_states
from alphaadj_drake.systems.egocentric_camera import (
    Lighting,
    add_egocentric_camera,
    add_vtk_renderer,
    rgb_from_image,
)
from alphaadj_drake.systems.scene_pose_source import OBSTACLE_STATE_SIZE, ScenePoseSource

# The region the robot drives in; the warehouse puts nothing above the floor inside it.
COURSE_X = (-1.0, 12.0)
COURSE_Y = (-3.0, 3.0)

ROBOT_BODY_HEIGHT = 0.30        # m, kept below the camera
ROBOT_GROUND_CLEARANCE = 0.02   # m, so the body never touches the floor
ROBOT_RGBA = (0.25, 0.27, 0.30, 1.0)

# Render labels: obstacle j gets OBSTACLE_LABEL_BASE + j.
OBSTACLE_LABEL_BASE = 1
ROBOT_LABEL = 1000
ENVIRONMENT_LABEL = 2000


@dc.dataclass(frozen=True)
class Part:
    """One anchored box or cylinder of an environment."""

    name: str
    shape: Shape
    X_WG: RigidTransform
    rgba: tuple[float, float, float, float]
    on_floor: bool = False      # floor or paint: kept out of collision checks
    drawn: bool = True          # False: left out of the camera image


@dc.dataclass
class SceneHandles:
    scene_graph: SceneGraph
    source_id: SourceId
    robot_frame_id: FrameId
    obstacle_geometry_ids: list[GeometryId]
    pose_source: ScenePoseSource
    camera: RgbdSensor | None = None
    meshcat_visualizer: MeshcatVisualizer | None = None


# ------------------------------------------------------------ environments


def _box(name, size, center, rgba, *, on_floor=False, yaw=0.0) -> Part:
    return Part(name, Box(*size), RigidTransform(RotationMatrix.MakeZRotation(yaw), center),
                tuple(rgba), on_floor)


def _floor(name, x_range, y_range, rgba) -> Part:
    """A slab whose top face is the plane z = 0."""
    sx, sy = x_range[1] - x_range[0], y_range[1] - y_range[0]
    center = [0.5 * sum(x_range), 0.5 * sum(y_range), -0.05]
    return _box(name, (sx, sy, 0.1), center, rgba, on_floor=True)


def _paint(name, x_range, y_range, rgba, layer=1) -> Part:
    """A floor marking: a 1 mm film, layered to avoid z-fighting."""
    sx, sy = x_range[1] - x_range[0], y_range[1] - y_range[0]
    z = 0.0005 * (2 * layer - 1)
    return _box(name, (sx, sy, 0.001), [0.5 * sum(x_range), 0.5 * sum(y_range), z], rgba,
                on_floor=True)


def toy_parts() -> list[Part]:
    """A flat, plain ground plane."""
    return [_floor("ground", (-40.0, 50.0), (-40.0, 40.0), (0.58, 0.58, 0.56, 1.0))]


TOY_LIGHTING = Lighting(
    lights=(  # a key and a fill light from above and behind the start, and a headlight
        LightParameter(type="directional", frame="world", direction=[0.5, 0.3, -1.0],
                       intensity=0.7),
        LightParameter(type="directional", frame="world", direction=[0.4, -0.6, -1.0],
                       intensity=0.35),
        LightParameter(type="directional", frame="camera", intensity=0.3),
    ),
    clear_color=(0.80, 0.86, 0.92),
)

WAREHOUSE_LIGHTING = Lighting(
    lights=(
        LightParameter(type="directional", frame="world", direction=[0.3, 0.5, -1.0],
                       intensity=0.5),
        LightParameter(type="directional", frame="world", direction=[0.3, -0.5, -1.0],
                       intensity=0.5),
        LightParameter(type="directional", frame="camera", intensity=0.4),
    ),
    clear_color=(0.0, 0.0, 0.0),  # the ceiling (see _walls)
)

_CARDBOARD = ((0.70, 0.53, 0.33), (0.62, 0.46, 0.29), (0.78, 0.63, 0.43), (0.55, 0.42, 0.28))
_WRAP = (0.86, 0.88, 0.90)
_PALLET = (0.56, 0.41, 0.24, 1.0)
_UPRIGHT = (0.12, 0.28, 0.62, 1.0)
_BEAM = (0.93, 0.45, 0.08, 1.0)
_DECK = (0.55, 0.56, 0.58, 1.0)
_SAFETY_YELLOW = (0.95, 0.78, 0.08, 1.0)

WAREHOUSE_X = (-8.0, 22.0)      # inner faces of the end walls
WAREHOUSE_Y = (-7.5, 7.5)       # inner faces of the side walls
WAREHOUSE_HEIGHT = 7.5
RACK_Y = (3.9, 5.0)             # |y| of the rack rows' front and back faces
RACK_BAY = 2.8
RACK_X0, RACK_BAYS = -5.6, 9
RACK_LEVELS = (0.0, 1.6, 3.2)   # pallet levels, m
RACK_HEIGHT = 4.8


def _pallet_load(name, rng, x, y, z, depth) -> list[Part]:
    """A pallet at (x, y, z) with a random load of boxes (or nothing) on top."""
    parts = [_box(f"{name}_pallet", (1.2, depth, 0.14), [x, y, z + 0.07], _PALLET)]
    kind = rng.integers(0, 4)
    top = z + 0.14
    if kind == 0:  # shrink-wrapped block
        h = rng.uniform(0.6, 1.2)
        parts.append(_box(f"{name}_wrap", (1.1, depth - 0.1, h), [x, y, top + h / 2],
                          (*_WRAP, 1.0)))
    elif kind in (1, 2):  # a few cartons, stacked in columns
        for c, dx in enumerate((-0.3, 0.3)):
            h = rng.uniform(0.3, 1.1)
            color = _CARDBOARD[rng.integers(0, len(_CARDBOARD))]
            parts.append(_box(f"{name}_carton{c}", (0.55, depth - 0.15, h),
                              [x + dx, y + rng.uniform(-0.05, 0.05), top + h / 2],
                              (*color, 1.0), yaw=rng.uniform(-0.05, 0.05)))
    return parts


def _rack_row(side: int, rng) -> list[Part]:
    """A pallet rack along y = side * RACK_Y, facing the course."""
    parts = []
    y_front, y_back = side * RACK_Y[0], side * RACK_Y[1]
    y_mid, depth = 0.5 * (y_front + y_back), RACK_Y[1] - RACK_Y[0]
    x_end = RACK_X0 + RACK_BAY * RACK_BAYS
    tag = "left" if side > 0 else "right"
    for k in range(RACK_BAYS + 1):
        x = RACK_X0 + k * RACK_BAY
        for face, y in (("front", y_front), ("back", y_back)):
            parts.append(_box(f"rack_{tag}_upright{k}_{face}", (0.09, 0.09, RACK_HEIGHT),
                              [x, y - side * 0.045, RACK_HEIGHT / 2], _UPRIGHT))
    for lvl, z in enumerate(RACK_LEVELS[1:] + (RACK_HEIGHT - 0.2,)):
        for face, y in (("front", y_front), ("back", y_back)):
            parts.append(_box(f"rack_{tag}_beam{lvl}_{face}", (x_end - RACK_X0, 0.06, 0.12),
                              [0.5 * (RACK_X0 + x_end), y - side * 0.03, z - 0.06], _BEAM))
        parts.append(_box(f"rack_{tag}_deck{lvl}", (x_end - RACK_X0, depth - 0.1, 0.03),
                          [0.5 * (RACK_X0 + x_end), y_mid, z - 0.015], _DECK))
    for k in range(RACK_BAYS):
        for lvl, z in enumerate(RACK_LEVELS):
            for p, dx in enumerate((0.7, 2.1)):
                x = RACK_X0 + k * RACK_BAY + dx
                parts += _pallet_load(f"rack_{tag}_bay{k}_l{lvl}_p{p}", rng, x, y_mid, z,
                                      depth - 0.1)
    return parts


def _walls() -> list[Part]:
    (x0, x1), (y0, y1), h, t = WAREHOUSE_X, WAREHOUSE_Y, WAREHOUSE_HEIGHT, 0.3
    upper, lower = (0.78, 0.79, 0.77, 1.0), (0.33, 0.38, 0.46, 1.0)
    cx, cy, sx, sy = 0.5 * (x0 + x1), 0.5 * (y0 + y1), x1 - x0, y1 - y0
    parts = [
        _box("wall_left", (sx, t, h), [cx, y1 + t / 2, h / 2], upper),
        _box("wall_right", (sx, t, h), [cx, y0 - t / 2, h / 2], upper),
        _box("wall_far", (t, sy, h), [x1 + t / 2, cy, h / 2], upper),
        _box("wall_back", (t, sy, h), [x0 - t / 2, cy, h / 2], upper),
        # Unlit from below unless the camera looks up: the black clear colour draws it for free.
        dc.replace(_box("ceiling", (sx + 2 * t, sy + 2 * t, t), [cx, cy, h + t / 2],
                        (0.28, 0.28, 0.30, 1)), drawn=False),
        # Painted dado band along the walls' feet.
        _box("band_left", (sx, 0.02, 1.2), [cx, y1 - 0.01, 0.6], lower),
        _box("band_right", (sx, 0.02, 1.2), [cx, y0 + 0.01, 0.6], lower),
        _box("band_far", (0.02, sy, 1.2), [x1 - 0.01, cy, 0.6], lower),
        _box("band_back", (0.02, sy, 1.2), [x0 + 0.01, cy, 0.6], lower),
        # A roller door in the far wall, with its slats.
        _box("door_far", (0.04, 4.0, 4.2), [x1 - 0.02, 0.0, 2.1], (0.62, 0.64, 0.66, 1.0)),
    ]
    for i in range(10):
        parts.append(_box(f"door_slat{i}", (0.05, 4.0, 0.03), [x1 - 0.03, 0.0, 0.3 + 0.4 * i],
                          (0.45, 0.47, 0.50, 1.0)))
    for i, x in enumerate(np.arange(x0 + 3.0, x1, 5.0)):
        for j, y in enumerate((-4.5, 0.0, 4.5)):
            parts.append(_box(f"light_{i}_{j}", (3.0, 0.35, 0.10), [x, y, h - 0.4],
                              (1.0, 1.0, 0.95, 1.0)))
    return parts


def _floor_paint() -> list[Part]:
    (x0, x1), (y0, y1) = WAREHOUSE_X, WAREHOUSE_Y
    concrete_joint = (0.45, 0.45, 0.44, 1.0)
    parts = [_floor("floor", (x0 - 0.5, x1 + 0.5), (y0 - 0.5, y1 + 0.5), (0.63, 0.62, 0.59, 1))]
    for i, x in enumerate(np.arange(x0 + 5.0, x1, 5.0)):
        parts.append(_paint(f"joint_x{i}", (x - 0.015, x + 0.015), (y0, y1), concrete_joint))
    for i, y in enumerate((-6.0, -1.5, 1.5, 6.0)):
        parts.append(_paint(f"joint_y{i}", (x0, x1), (y - 0.015, y + 0.015), concrete_joint))
    # Yellow aisle lines just outside the course, hatching in front of the racks.
    for side in (-1, 1):
        tag = "left" if side > 0 else "right"
        y_line = side * 3.2
        parts.append(_paint(f"lane_{tag}", (x0 + 1.0, x1 - 1.0), sorted((y_line - side * 0.1,
                                                                          y_line)),
                            _SAFETY_YELLOW, layer=2))
        x_end = RACK_X0 + RACK_BAY * RACK_BAYS
        hatch_y = sorted((side * 3.35, side * 3.8))
        parts.append(_paint(f"hatch_{tag}", (RACK_X0, x_end), hatch_y, _SAFETY_YELLOW))
        for i, x in enumerate(np.arange(RACK_X0, x_end - 0.3, 0.6)):
            parts.append(_paint(f"hatch_{tag}_stripe{i}", (x, x + 0.3), hatch_y,
                                (0.12, 0.12, 0.12, 1.0), layer=2))
    # A white stop line and dashes across the aisle (floor paint only).
    parts.append(_paint("stop_line", (13.0, 13.25), (-3.0, 3.0), (0.92, 0.92, 0.90, 1), 2))
    for i, x in enumerate(np.arange(-6.0, 21.0, 2.0)):
        parts.append(_paint(f"dash{i}", (x, x + 0.9), (-0.05, 0.05), (0.92, 0.92, 0.90, 1), 2))
    return parts


def _staging_area(rng) -> list[Part]:
    """Pallets, a forklift and bollards beyond the goal and beside the course."""
    parts = []
    for i, (x, y) in enumerate(((15.5, -1.6), (16.8, -1.6), (16.0, 2.0), (19.5, -4.0))):
        parts += _pallet_load(f"stage{i}", rng, x, y, 0.0, 1.0)
    # A parked forklift made of boxes.
    fx, fy = 18.6, 1.0
    parts += [
        _box("forklift_body", (1.6, 1.0, 1.0), [fx, fy, 0.6], _SAFETY_YELLOW),
        _box("forklift_cab", (0.9, 0.9, 1.1), [fx + 0.2, fy, 1.65], (0.15, 0.15, 0.15, 1.0)),
        _box("forklift_mast", (0.1, 0.8, 2.4), [fx - 0.85, fy, 1.2], (0.2, 0.2, 0.22, 1.0)),
        _box("forklift_fork_l", (1.0, 0.1, 0.05), [fx - 1.4, fy - 0.3, 0.1], (0.2, 0.2, 0.2, 1)),
        _box("forklift_fork_r", (1.0, 0.1, 0.05), [fx - 1.4, fy + 0.3, 0.1], (0.2, 0.2, 0.2, 1)),
    ]
    for wheel, (dx, dy) in enumerate(((-0.5, -0.55), (-0.5, 0.55), (0.5, -0.55), (0.5, 0.55))):
        parts.append(Part(f"forklift_wheel{wheel}", Cylinder(0.22, 0.15),
                          RigidTransform(RotationMatrix.MakeXRotation(math.pi / 2),
                                         [fx + dx, fy + dy, 0.22]), (0.08, 0.08, 0.08, 1.0)))
    # Safety bollards at the rack ends and loose cartons by the aisle.
    x_end = RACK_X0 + RACK_BAY * RACK_BAYS
    for i, (x, y) in enumerate(((RACK_X0 - 0.4, 3.6), (RACK_X0 - 0.4, -3.6), (x_end + 0.4, 3.6),
                                (x_end + 0.4, -3.6), (13.5, 3.6), (13.5, -3.6))):
        parts.append(Part(f"bollard{i}", Cylinder(0.08, 1.0),
                          RigidTransform([x, y, 0.5]), _SAFETY_YELLOW))
    for i, x in enumerate((1.5, 7.2, 10.4)):
        for side in (-1, 1):
            color = _CARDBOARD[rng.integers(0, len(_CARDBOARD))]
            parts.append(_box(f"loose_carton{i}_{side}", (0.5, 0.4, 0.35),
                              [x + rng.uniform(-0.3, 0.3), side * 3.6, 0.175], (*color, 1.0),
                              yaw=rng.uniform(-0.5, 0.5)))
    return parts


def warehouse_parts(seed: int = 7) -> list[Part]:
    """The warehouse: floor with paint, walls, lights, racks, pallets, boxes. Deterministic."""
    rng = np.random.default_rng(seed)
    parts = _floor_paint() + _walls()
    parts += _rack_row(+1, rng) + _rack_row(-1, rng)
    parts += _staging_area(rng)
    return parts


# Where the camera can be (x range, y range): anywhere inside the building.
EYE_REGION = {"toy": ((-40.0, 50.0), (-40.0, 40.0)),
              "warehouse": (WAREHOUSE_X, WAREHOUSE_Y)}


def environment_parts(env: str) -> list[Part]:
    if env == "toy":
        return toy_parts()
    if env == "warehouse":
        return warehouse_parts()
    raise ValueError(f"env must be one of {ENVIRONMENTS}, got {env!r}")


def environment_lighting(env: str) -> Lighting:
    if env not in ENVIRONMENTS:
        raise ValueError(f"env must be one of {ENVIRONMENTS}, got {env!r}")
    return TOY_LIGHTING if env == "toy" else WAREHOUSE_LIGHTING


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


def _cube_faces():
    """Outward normals (6, 3) and corners (6, 4, 3) of the faces of the cube [-1, 1]^3."""
    normals, corners = [], []
    for axis in range(3):
        for sign in (-1.0, 1.0):
            n, u = sign * np.eye(3)[axis], np.eye(3)[(axis + 1) % 3]
            w = np.cross(n, u)
            normals.append(n)
            corners.append([n + u + w, n - u + w, n - u - w, n + u - w])
    return np.array(normals), np.array(corners)


_CUBE_NORMALS, _CUBE_CORNERS = _cube_faces()


def _polygons(part: Part, sides: int = 16) -> list[tuple[np.ndarray, np.ndarray, np.ndarray]]:
    """(vertices, normals, face normal) of each outer face of a box or cylinder part.

    Vertices run counter-clockwise seen from outside; normals has one row for a flat face, one
    per vertex for a cylinder's side facets (smooth shading). Cylinders get ``sides`` facets.
    """
    R, c = part.X_WG.rotation().matrix(), part.X_WG.translation()
    if isinstance(part.shape, Box):
        half = 0.5 * np.array([part.shape.width(), part.shape.depth(), part.shape.height()])
        vertices = c + (_CUBE_CORNERS * half) @ R.T
        normals = _CUBE_NORMALS @ R.T
        return [(vertices[i], normals[i:i + 1], normals[i]) for i in range(6)]
    if not isinstance(part.shape, Cylinder):
        raise TypeError(f"{part.name}: only boxes and cylinders can be merged")
    r, h = part.shape.radius(), 0.5 * part.shape.length()
    a = 2.0 * math.pi * np.arange(sides + 1) / sides
    radial = np.stack([np.cos(a), np.sin(a), np.zeros_like(a)], axis=1) @ R.T
    axis = R[:, 2] * h
    faces = []
    for i in range(sides):
        ring = radial[[i, i + 1, i + 1, i]]
        mid = radial[i] + radial[i + 1]
        faces.append((c + r * ring + axis * [[-1], [-1], [1], [1]], ring,
                      mid / np.linalg.norm(mid)))
    for sign in (1.0, -1.0):
        ring = c + r * radial[:sides][::int(sign)] + sign * axis
        faces.append((ring, sign * R[:, 2][None, :], sign * R[:, 2]))
    return faces


def _obj_text(faces, texcoords=None) -> str:
    """OBJ text of polygons (as from :func:`_polygons`), fanned into triangles.

    ``texcoords``: optional (u, v) per polygon.
    """
    v_lines, vn_lines, vt_lines, f_lines = [], [], [], []
    for k, (vertices, normals, _) in enumerate(faces):
        base, nbase = len(v_lines) + 1, len(vn_lines) + 1
        v_lines += [f"v {x:.5f} {y:.5f} {z:.5f}" for x, y, z in vertices]
        vn_lines += [f"vn {x:.5f} {y:.5f} {z:.5f}" for x, y, z in normals]
        t = ""
        if texcoords is not None:
            vt_lines.append(f"vt {texcoords[k][0]:.6f} {texcoords[k][1]:.6f}")
            t = str(len(vt_lines))
        step = 0 if len(normals) == 1 else 1
        ref = [f"{base + j}/{t}/{nbase + step * j}" for j in range(len(vertices))]
        f_lines += [f"f {ref[0]} {ref[j]} {ref[j + 1]}" for j in range(1, len(ref) - 1)]
    return "\n".join(v_lines + vn_lines + vt_lines + f_lines) + "\n"


def _camera_mesh(parts: list[Part], faces_of: dict, eye=None) -> Mesh:
    """``parts`` (faces in ``faces_of[id(part)]``) as one textured mesh: one draw call.

    Each colour is a texel block of a small palette texture. Floor-level parts keep only their
    top. With ``eye`` = (lo, hi), faces that no eye point in that box sees from the front are
    left out (hidden behind their own part), and the rest go nearest first, so that hidden
    pixels fail the depth test before they are shaded.
    """
    from io import BytesIO

    from PIL import Image

    colors = list(dict.fromkeys(part.rgba[:3] for part in parts))
    cols = math.ceil(math.sqrt(len(colors)))
    rows = math.ceil(len(colors) / cols)
    block = 4  # texels per colour and side; faces sample the block's centre
    palette = np.zeros((rows * block, cols * block, 3), np.uint8)
    uv = {}
    for i, color in enumerate(colors):
        r, q = divmod(i, cols)
        palette[r * block:(r + 1) * block, q * block:(q + 1) * block] = np.round(
            255 * np.asarray(color))
        uv[color] = ((q + 0.5) / cols, 1.0 - (r + 0.5) / rows)
    faces, texcoords = [], []
    for part in parts:
        polys = faces_of[id(part)]
        if part.on_floor:
            polys = [f for f in polys if f[2][2] > 0.5]
        faces += polys
        texcoords += [uv[part.rgba[:3]]] * len(polys)
    order = np.arange(len(faces))
    if eye is not None:
        lo, hi = eye
        n = np.array([f[2] for f in faces])
        seen = np.maximum(n * lo, n * hi).sum(axis=1) - np.einsum(
            "ij,ij->i", n, np.array([f[0][0] for f in faces])) > 1e-6
        centres = np.array([f[0].mean(axis=0) for f in faces])
        gap = np.linalg.norm(np.clip(centres, lo, hi) - centres, axis=1)
        order = order[seen][np.argsort(gap[seen], kind="stable")]
    obj = "mtllib env.mtl\nusemtl env\n" + _obj_text([faces[i] for i in order],
                                                     [texcoords[i] for i in order])
    png = BytesIO()
    Image.fromarray(palette).save(png, format="PNG")
    mtl = "newmtl env\nKa 0 0 0\nKd 1 1 1\nKs 0 0 0\nmap_Kd env.png\n"
    return Mesh(InMemoryMesh(mesh_file=MemoryFile(obj, ".obj", "environment.obj"),
                             supporting_files={"env.mtl": MemoryFile(mtl, ".mtl", "env.mtl"),
                                               "env.png": MemoryFile(png.getvalue(), ".png",
                                                                     "env.png")}))


def _register_environment(scene_graph, source_id, parts: list[Part], eye=None, *,
                          camera: bool = True) -> list[GeometryId]:
    """Register ``parts``; returns the ids of the floor-level ones.

    Each part gets its own primitive for proximity. For drawing, the parts of one colour form
    one mesh (illustration), and the camera gets them all as one mesh (perception), culled to
    what an eye in the box ``eye`` = (lo, hi) can see when given: 1 draw call instead of ~35.
    """
    floor_ids = []
    for part in parts:
        instance = _instance(part.name, part.shape, part.X_WG, part.rgba, ENVIRONMENT_LABEL,
                             visual=False)
        gid = _register(scene_graph, source_id, None, instance)
        if part.on_floor:
            floor_ids.append(gid)
    faces_of = {id(part): _polygons(part) for part in parts}
    by_color: dict[tuple, list[Part]] = {}
    for part in parts:
        by_color.setdefault(part.rgba, []).append(part)
    for k, (rgba, group) in enumerate(by_color.items()):
        name = f"environment_visual{k}"
        obj = _obj_text([f for part in group for f in faces_of[id(part)]])
        instance = GeometryInstance(RigidTransform(), Mesh(InMemoryMesh(
            mesh_file=MemoryFile(obj, ".obj", name))), name)
        instance.set_illustration_properties(_visual_properties(rgba, ENVIRONMENT_LABEL)[0])
        _register(scene_graph, source_id, None, instance)
    drawn = [part for part in parts if part.drawn]
    if drawn and camera:
        instance = GeometryInstance(RigidTransform(), _camera_mesh(drawn, faces_of, eye),
                                    "environment_camera")
        perception = PerceptionProperties()
        perception.AddProperty("label", "id", RenderLabel(ENVIRONMENT_LABEL))
        instance.set_perception_properties(perception)
        _register(scene_graph, source_id, None, instance)
    return floor_ids


def _eye_box(env: str, camera: CameraParams | None):
    """(lo, hi) corners of where the camera can be: over the free floor, at its mount height."""
    if camera is None:
        return None
    (x0, x1), (y0, y1) = EYE_REGION[env]
    return np.array([x0, y0, camera.mount_height]), np.array([x1, y1, camera.mount_height])


def robot_body_height(camera: CameraParams | None) -> float:
    """The body's height, kept under the camera so that the camera never sees its inside."""
    if camera is None:
        return ROBOT_BODY_HEIGHT
    return max(0.02, min(ROBOT_BODY_HEIGHT, camera.mount_height - 0.05 - ROBOT_GROUND_CLEARANCE))


def add_scene(builder: DiagramBuilder, scenario: Scenario, env: str, *, robot_radius: float,
              camera: CameraParams | None, meshcat=None,
              scene_graph: SceneGraph | None = None,
              source_name: str = "alphaadj_scene",
              cull_hidden_faces: bool = True) -> SceneHandles:
    """Register the robot, the scenario's obstacles and ``env`` with SceneGraph.

    The caller connects ``handles.pose_source``'s ``robot_state`` and ``obstacle_states`` inputs.
    ``cull_hidden_faces`` drops the environment faces no camera inside the building can see
    (the same image, cheaper); False keeps them all.
    """
    parts = environment_parts(env)
    if camera is not None and camera.pitch_down_deg < 0.0:
        # Looking up, the camera's headlight lights the ceiling: draw every part.
        parts = [dc.replace(part, drawn=True) for part in parts]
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

    obstacle_ids, moving_frames = [], []
    for j, ob in enumerate(scenario.obstacles):
        name = ob.name or f"obstacle{j}"
        shape, rgba = Cylinder(ob.radius, ob.height), (*ob.color, 1.0)
        if ob.is_moving:
            frame = scene_graph.RegisterFrame(source_id, GeometryFrame(f"obstacle_{name}"))
            moving_frames.append((j, frame))
            X = RigidTransform([0.0, 0.0, ob.height / 2])
        else:
            frame = None
            X = RigidTransform([ob.center[0], ob.center[1], ob.height / 2])
        obstacle_ids.append(_register(scene_graph, source_id, frame, _instance(
            f"obstacle_{name}", shape, X, rgba, OBSTACLE_LABEL_BASE + j)))

    eye = _eye_box(env, camera) if cull_hidden_faces else None
    floor_ids = _register_environment(scene_graph, source_id, parts, eye,
                                      camera=camera is not None)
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


def obstacle_state_vector(scenario: Scenario, t: float) -> np.ndarray:
    """The ``obstacle_states`` port value at time t: [cx, cy, vx, vy] per obstacle."""
    centers, velocities = obstacle_states(scenario.obstacles, t)
    return np.hstack([centers, velocities]).reshape(-1) if len(centers) else np.zeros(0)


class FrameRenderer:
    """Renders single egocentric frames of a scenario, reusing one diagram and context."""

    def __init__(self, scenario: Scenario, env: str, camera_params: CameraParams | None = None,
                 *, robot_radius: float = 0.30, cull_hidden_faces: bool = True):
        self.scenario = scenario
        self.env = env
        self.camera_params = (camera_params or CameraParams()).resolved()
        builder = DiagramBuilder()
        self._handles = add_scene(builder, scenario, env, robot_radius=robot_radius,
                                  camera=self.camera_params, cull_hidden_faces=cull_hidden_faces)
        self._diagram = builder.Build()
        self._context = self._diagram.CreateDefaultContext()
        src = self._handles.pose_source
        self._src_context = src.GetMyMutableContextFromRoot(self._context)
        self._robot_port = src.GetInputPort("robot_state")
        self._obstacle_port = src.GetInputPort("obstacle_states")
        camera = self._handles.camera
        self._camera_context = camera.GetMyContextFromRoot(self._context)
        self._color_port = camera.color_image_output_port()
        self._n = OBSTACLE_STATE_SIZE * len(scenario.obstacles)

    @property
    def shape(self) -> tuple[int, int, int]:
        return (self.camera_params.height, self.camera_params.width, 3)

    def render(self, pose, t: float = 0.0) -> np.ndarray:
        """(H, W, 3) uint8 RGB seen from robot pose (x, y, psi), obstacles as at time t."""
        pose = np.asarray(pose, dtype=float).reshape(-1)
        if pose.shape != (3,) or not np.all(np.isfinite(pose)):
            raise ValueError(f"pose must be 3 finite numbers (x, y, psi), got {pose.tolist()}")
        if not math.isfinite(t):
            raise ValueError(f"t must be finite, got {t!r}")
        self._robot_port.FixValue(self._src_context, pose)
        self._obstacle_port.FixValue(self._src_context, obstacle_state_vector(self.scenario, t))
        image = self._color_port.Eval(self._camera_context)
        return rgb_from_image(image)
