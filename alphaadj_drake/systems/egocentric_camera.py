"""The robot's egocentric RGB camera: an RgbdSensor on the robot frame, rendered by VTK headless.

Only the colour port is meant to be read. RgbdSensor renders an image lazily, when its port is
evaluated, so the caller decides how often frames are made (e.g. once per risk query).
"""

from __future__ import annotations

import dataclasses as dc
import math

import numpy as np
from pydrake.geometry import (
    ClippingRange,
    ColorRenderCamera,
    DepthRange,
    DepthRenderCamera,
    FrameId,
    LightParameter,
    MakeRenderEngineVtk,
    RenderCameraCore,
    RenderEngineVtkParams,
    SceneGraph,
)
from pydrake.math import RigidTransform, RotationMatrix
from pydrake.systems.framework import DiagramBuilder
from pydrake.systems.sensors import CameraInfo, RgbdSensor

from alphaadj_drake.params import CameraParams

RENDERER_NAME = "alphaadj_vtk"

# Camera body B looks along +Z with +X right and +Y down; the robot frame P has x forward, z up.
R_PB_LEVEL = RotationMatrix(np.array([[0.0, 0.0, 1.0], [-1.0, 0.0, 0.0], [0.0, -1.0, 0.0]]))

CLIP_NEAR_M, CLIP_FAR_M = 0.03, 60.0


@dc.dataclass(frozen=True)
class Lighting:
    """Lights and background of one environment's renderer."""

    lights: tuple[LightParameter, ...]
    clear_color: tuple[float, float, float]


def camera_pose_in_robot(params: CameraParams) -> RigidTransform:
    """X_PB: the camera mounted mount_forward ahead, mount_height up, pitched down."""
    pitch = math.radians(params.pitch_down_deg)
    # Rotating about B's +X by -pitch tips the optical axis (+Z) toward +Y (down).
    R_PB = R_PB_LEVEL.multiply(RotationMatrix.MakeXRotation(-pitch))
    return RigidTransform(R_PB, [params.mount_forward, 0.0, params.mount_height])


def make_render_cameras(params: CameraParams, renderer_name: str = RENDERER_NAME):
    """The colour camera of ``params`` and a matching depth camera (never read)."""
    params = params.resolved()  # validates
    info = CameraInfo(width=params.width, height=params.height,
                      fov_y=math.radians(params.fov_y_deg))
    core = RenderCameraCore(renderer_name, info, ClippingRange(CLIP_NEAR_M, CLIP_FAR_M),
                            RigidTransform())
    color = ColorRenderCamera(core, show_window=False)
    depth = DepthRenderCamera(core, DepthRange(CLIP_NEAR_M + 0.01, CLIP_FAR_M - 1.0))
    return color, depth


def add_vtk_renderer(scene_graph: SceneGraph, lighting: Lighting,
                     name: str = RENDERER_NAME) -> str:
    """Add a headless VTK render engine to ``scene_graph`` unless one of that name exists."""
    if not scene_graph.HasRenderer(name):
        params = RenderEngineVtkParams(lights=list(lighting.lights),
                                       default_clear_color=list(lighting.clear_color))
        scene_graph.AddRenderer(name, MakeRenderEngineVtk(params))
    return name


def add_egocentric_camera(builder: DiagramBuilder, scene_graph: SceneGraph,
                          robot_frame_id: FrameId, params: CameraParams,
                          renderer_name: str = RENDERER_NAME, *,
                          name: str = "egocentric_camera") -> RgbdSensor:
    """Add an RgbdSensor fixed to the robot frame, fed by ``scene_graph``'s query port."""
    color, depth = make_render_cameras(params, renderer_name)
    sensor = builder.AddSystem(
        RgbdSensor(robot_frame_id, camera_pose_in_robot(params), color, depth))
    sensor.set_name(name)
    builder.Connect(scene_graph.get_query_output_port(), sensor.query_object_input_port())
    return sensor


def rgb_from_image(image) -> np.ndarray:
    """(H, W, 3) uint8 RGB copy of a Drake ImageRgba8U."""
    rgba = image.data
    rgb = np.empty(rgba.shape[:2] + (3,), np.uint8)
    for k in range(3):  # one plane at a time: ~4x faster than copying rgba[..., :3]
        rgb[..., k] = rgba[..., k]
    return rgb
