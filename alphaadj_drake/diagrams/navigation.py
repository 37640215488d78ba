"""build_navigation_diagram: a NavigationStation and an AlphaAdjController, wired, with the
monitor and a signal log, for one scenario, method and risk source."""

from __future__ import annotations

import concurrent.futures as cf
import dataclasses as dc
import math
from typing import Optional

import numpy as np
from pydrake.systems.framework import Diagram, DiagramBuilder
from pydrake.systems.primitives import LogVectorOutput, Multiplexer, VectorLogSink

from alphaadj_drake.diagrams.controller import AlphaAdjController
from alphaadj_drake.diagrams.station import NavigationStation
from alphaadj_drake.models.base import PrivilegedFuture, RiskModel
from alphaadj_drake.params import CONTROL_DT, AlphaAdjParams
from alphaadj_drake.scenarios.schema import ObstacleMotion, Scenario
from alphaadj_drake.systems.alpha_cap import AlphaCap
from alphaadj_drake.systems.alpha_fusion import AlphaFusion
from alphaadj_drake.systems.async_risk_estimator import AsyncRiskEstimator
from alphaadj_drake.systems.cbf_qp_controller import CbfQpController
from alphaadj_drake.systems.differential_drive_robot import DifferentialDriveRobot
from alphaadj_drake.systems.navigation_monitor import SIGNALS, NavigationMonitor
from alphaadj_drake.systems.nominal_controller import NominalController
from alphaadj_drake.systems.obstacle_source import ObstacleSource
from alphaadj_drake.systems.planning_shield import PlanningShield
from alphaadj_drake.systems.risk_to_alpha import RiskToAlpha
from alphaadj_drake.systems.safety_geometry import SafetyGeometry
from alphaadj_drake.systems.unicycle_command import UnicycleCommand

METHODS_HELP = "alphaadj | cap_only | no_cap | fixed_min | fixed_max | fixed:<alpha>"


@dc.dataclass(frozen=True)
class MethodSpec:
    name: str
    fusion: str                    # 'alphaadj', 'cap_only' or 'no_cap'
    fixed_alpha: Optional[float]   # alpha_final for the fixed methods

    @property
    def uses_risk(self) -> bool:
        """Whether alpha_final depends on the risk estimate (fixed alphas and cap_only do not)."""
        return self.fixed_alpha is None and self.fusion != "cap_only"

    @property
    def queries_risk(self) -> bool:
        """Whether the staleness gate matters (it does for every method but the fixed alphas)."""
        return self.fixed_alpha is None


def parse_method(method: str, params: AlphaAdjParams) -> MethodSpec:
    """The method by name; ValueError names the field and the allowed values."""
    if not isinstance(method, str):
        raise ValueError(f"method must be one of {METHODS_HELP}, got {method!r}")
    m = method.strip()
    if m in ("alphaadj", "no_cap", "cap_only"):
        return MethodSpec(m, m, None)
    if m == "fixed_min":
        return MethodSpec(m, "alphaadj", params.risk_map.alpha_min)
    if m == "fixed_max":
        return MethodSpec(m, "alphaadj", params.risk_map.alpha_max)
    if m.startswith("fixed:"):
        try:
            a = float(m.split(":", 1)[1])
        except ValueError:
            a = math.nan
        if not (math.isfinite(a) and a > 0.0):
            raise ValueError(f"method {m!r}: the alpha after 'fixed:' must be a number > 0, "
                             "e.g. fixed:0.3")
        return MethodSpec(m, "alphaadj", a)
    raise ValueError(f"unknown method {method!r}: use one of {METHODS_HELP}")


@dc.dataclass
class NavigationHandles:
    """What a user needs to simulate the diagram and read its signals."""

    diagram: Diagram
    station: NavigationStation
    controller: AlphaAdjController
    monitor: NavigationMonitor
    logger: VectorLogSink           # one log of the monitor's signals per context
    method: MethodSpec = None

    robot: DifferentialDriveRobot = dc.field(init=False)
    obstacles: ObstacleSource = dc.field(init=False)
    geometry: SafetyGeometry = dc.field(init=False)
    nominal: NominalController = dc.field(init=False)
    estimator: AsyncRiskEstimator = dc.field(init=False)
    risk_to_alpha: RiskToAlpha = dc.field(init=False)
    cap: AlphaCap = dc.field(init=False)
    fusion: AlphaFusion = dc.field(init=False)
    cbf: CbfQpController = dc.field(init=False)
    unicycle: UnicycleCommand = dc.field(init=False)
    scene: object = dc.field(init=False)   # diagrams.scene.SceneHandles when a scene was built

    def __post_init__(self):
        self.robot, self.obstacles = self.station.robot, self.station.obstacles
        self.scene = self.station.scene
        c = self.controller
        self.geometry, self.nominal, self.estimator = c.geometry, c.nominal, c.estimator
        self.risk_to_alpha, self.cap, self.fusion = c.risk_to_alpha, c.cap, c.fusion
        self.cbf, self.unicycle = c.cbf, c.unicycle

    def output(self, name: str):
        """A named output port of the diagram (exported: see build_navigation_diagram)."""
        return self.diagram.GetOutputPort(name)

    def trajectory(self, root_context) -> tuple:
        """(columns, outcome, outcome step) of the simulation that ``root_context`` holds."""
        return self.monitor.trajectory(self.logger.FindLog(root_context))

    def warm_up(self, root_context) -> None:
        """Render one frame now, so the renderer's first-use cost does not land in a timed step."""
        camera = self.station.camera
        if camera is not None:
            camera.color_image_output_port().Eval(camera.GetMyContextFromRoot(root_context))

    def close(self) -> None:
        self.controller.close()


def build_navigation_diagram(scenario: Scenario, method: str, risk_model: RiskModel,
                             params: Optional[AlphaAdjParams] = None, *, env: Optional[str] = None,
                             seed: int = 0, record_frames: bool = False,
                             with_scene: Optional[bool] = None, meshcat=None,
                             executor: Optional[cf.Executor] = None,
                             appearance: str = "kind",
                             environment_proximity: bool = True) -> NavigationHandles:
    """The station (robot, obstacles, scene, camera) and the controller, wired, plus the
    monitor and a VectorLogSink of every signal.

    The scene (SceneGraph geometry and the egocentric camera) is added when
    the risk backend needs images, when ``meshcat`` is given, or when
    ``with_scene`` is True. ``scenario`` is used as given (randomise it first
    with ``scenario.randomized(seed)`` if wanted). ``executor`` runs the risk backend's
    calls; the caller owns it (see AsyncRiskEstimator). ``appearance`` is 'kind' (each
    obstacle kind its own look) or 'uniform' (every obstacle the same plain cylinder).
    ``environment_proximity=False`` registers no proximity geometry for the environment's
    parts (nothing in the diagram queries it; run_rollout passes False).
    """
    params = (params or AlphaAdjParams()).validate()
    env = env or scenario.env
    scenario.validate(robot_radius=params.robot.radius, v_max=params.robot.v_max)
    spec = parse_method(method, params)
    radii = [ob.radius for ob in scenario.obstacles]
    n = len(radii)
    needs_image = bool(risk_model.needs_image)
    if needs_image and with_scene is False:
        raise ValueError("the risk backend needs images, so the scene must be built "
                         "(with_scene=False conflicts with it)")

    b = DiagramBuilder()
    camera = params.camera.resolved(risk_model.image_size) if needs_image else None
    station = b.AddSystem(NavigationStation(scenario, params, env=env, camera=camera,
                                            with_scene=bool(with_scene), meshcat=meshcat,
                                            appearance=appearance,
                                            environment_proximity=environment_proximity))
    log_capacity = scenario.max_steps // params.query.every_n_steps + 2
    privileged = None
    if getattr(risk_model, "needs_privileged", False):
        privileged = PrivilegedFuture(ObstacleMotion(scenario.obstacles), np.full(n, np.inf),
                                      np.asarray(scenario.goal, float), params.nominal.v_max,
                                      CONTROL_DT)
    controller = b.AddSystem(AlphaAdjController(
        scenario.goal, radii, spec, risk_model, params, seed=seed, record_frames=record_frames,
        executor=executor, log_capacity=log_capacity, privileged_future=privileged))
    monitor = b.AddNamedSystem("monitor", NavigationMonitor(
        scenario.goal, scenario.goal_tolerance, scenario.max_steps, n))

    plant_ports = {"robot_state": "state", "velocity": "velocity",
                   "planar_velocity": "planar_velocity", "obstacle_states": "obstacle_states",
                   "image": "image", "trigger_times": "trigger_times"}
    for name, station_port in plant_ports.items():
        if controller.HasInputPort(name):
            b.Connect(station.GetOutputPort(station_port), controller.GetInputPort(name))
    command = controller.GetOutputPort("command")
    if params.shield.mode == "sampling":
        shield = b.AddNamedSystem("shield", PlanningShield(
            scenario.goal, radii, params.robot, params.shield, seed=seed))
        b.Connect(command, shield.GetInputPort("command"))
        b.Connect(controller.GetOutputPort("qp_status"), shield.GetInputPort("qp_status"))
        for name, station_port in (("robot_state", "state"), ("velocity", "velocity"),
                                   ("obstacle_states", "obstacle_states")):
            b.Connect(station.GetOutputPort(station_port), shield.GetInputPort(name))
        command = shield.GetOutputPort("command")
        b.ExportOutput(shield.GetOutputPort("shield_active"), "shield_active")
    b.Connect(command, station.GetInputPort("command"))

    sources = {name: controller.GetOutputPort(name) for name, _, _ in SIGNALS
               if controller.HasOutputPort(name)}
    sources.update({"robot_state": station.GetOutputPort("state"),
                    "velocity": station.GetOutputPort("velocity"),
                    "command": command,
                    "obstacle_states": station.GetOutputPort("obstacle_states")})
    mux = b.AddNamedSystem("monitor_signals", Multiplexer(NavigationMonitor.signal_sizes(n)))
    names = [name for name, _, _ in SIGNALS] + ["obstacle_states"]
    for i, name in enumerate(names):
        b.Connect(sources[name], mux.get_input_port(i))
        b.ExportOutput(sources[name], name)
    b.Connect(mux.get_output_port(), monitor.GetInputPort("signals"))
    b.ExportOutput(monitor.GetOutputPort("outcome"), "outcome")
    logger = LogVectorOutput(mux.get_output_port(), b, CONTROL_DT)
    logger.set_name("signal_log")

    diagram = b.Build()
    diagram.set_name(f"alphaadj_navigation[{scenario.name}/{env}/{spec.name}]")
    return NavigationHandles(diagram, station, controller, monitor, logger, spec)
