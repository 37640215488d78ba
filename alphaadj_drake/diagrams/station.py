"""NavigationStation: the simulated world as one Diagram (robot, obstacles, scene, camera).

In the manner of manipulation's HardwareStation: everything a controller talks to is behind
named ports, so a real base (behind LCM, another simulator) can take the station's place.

.. pydrake_system::

    name: NavigationStation
    input_ports:
    - command
    output_ports:
    - state
    - velocity
    - planar_velocity
    - obstacle_states
    - trigger_times
    - image (when built with a camera)
"""

from __future__ import annotations

from typing import Optional

from pydrake.systems.framework import Diagram, DiagramBuilder

from alphaadj_drake.params import AlphaAdjParams, CameraParams
from alphaadj_drake.scenarios.schema import Scenario
from alphaadj_drake.systems.differential_drive_robot import DifferentialDriveRobot
from alphaadj_drake.systems.obstacle_source import ObstacleSource


class NavigationStation(Diagram):
    """The robot, the scenario's obstacles and, when asked, the SceneGraph scene and camera.

    ``camera`` adds the egocentric RgbdSensor and the ``image`` port; ``with_scene`` (or a
    ``meshcat``) adds the scene without a camera. ``scene`` is then the SceneHandles.
    ``appearance='uniform'`` draws every obstacle as the same plain cylinder (an attribution
    variant: the kinds' looks are then no cue). ``environment_proximity=False`` leaves the
    environment's parts out of SceneGraph's proximity queries (see add_scene).
    """

    def __init__(self, scenario: Scenario, params: AlphaAdjParams, *, env: Optional[str] = None,
                 camera: Optional[CameraParams] = None, with_scene: bool = False, meshcat=None,
                 appearance: str = "kind", environment_proximity: bool = True):
        super().__init__()
        env = env or scenario.env
        b = DiagramBuilder()
        self.robot = b.AddNamedSystem("robot", DifferentialDriveRobot(params.robot,
                                                                      scenario.start))
        self.obstacles = b.AddNamedSystem("obstacles", ObstacleSource(scenario.obstacles))
        state = self.robot.GetOutputPort("state")
        obstacle_states = self.obstacles.GetOutputPort("obstacle_states")
        if self.obstacles.HasInputPort("robot_state"):   # obstacles that react to the robot
            b.Connect(state, self.obstacles.GetInputPort("robot_state"))
        b.ExportInput(self.robot.GetInputPort("command"), "command")
        b.ExportOutput(state, "state")
        b.ExportOutput(self.robot.GetOutputPort("velocity"), "velocity")
        b.ExportOutput(self.robot.GetOutputPort("planar_velocity"), "planar_velocity")
        b.ExportOutput(obstacle_states, "obstacle_states")
        b.ExportOutput(self.obstacles.GetOutputPort("trigger_times"), "trigger_times")

        self.scene = None
        if camera is not None or with_scene or meshcat is not None:
            from alphaadj_drake.diagrams.scene import add_scene
            self.scene = add_scene(b, scenario, env, robot_radius=params.robot.radius,
                                   camera=camera, meshcat=meshcat, appearance=appearance,
                                   environment_proximity=environment_proximity)
            b.Connect(state, self.scene.pose_source.GetInputPort("robot_state"))
            b.Connect(obstacle_states, self.scene.pose_source.GetInputPort("obstacle_states"))
            if self.scene.camera is not None:
                b.ExportOutput(self.scene.camera.color_image_output_port(), "image")
        b.BuildInto(self)
        self.set_name("station")

    @property
    def camera(self):
        return None if self.scene is None else self.scene.camera
