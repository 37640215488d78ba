"""build_navigation_diagram: the whole AlphaAdj loop for one scenario, method and risk source."""

from __future__ import annotations

import dataclasses as dc
import math
from typing import Optional

from pydrake.systems.framework import Diagram, DiagramBuilder
from pydrake.systems.primitives import ConstantVectorSource, Multiplexer

from alphaadj_drake.models.base import RiskModel
from alphaadj_drake.params import AlphaAdjParams
from alphaadj_drake.scenarios.schema import Scenario
from alphaadj_drake.systems.alpha_cap import AlphaCap
from alphaadj_drake.systems.alpha_fusion import AlphaFusion
from alphaadj_drake.systems.async_risk_estimator import AsyncRiskEstimator
from alphaadj_drake.systems.cbf_qp_controller import CbfQpController
from alphaadj_drake.systems.differential_drive_robot import DifferentialDriveRobot
from alphaadj_drake.systems.navigation_monitor import SIGNALS, NavigationMonitor
from alphaadj_drake.systems.nominal_controller import NominalController
from alphaadj_drake.systems.obstacle_source import ObstacleSource
from alphaadj_drake.systems.risk_to_alpha import RiskToAlpha
from alphaadj_drake.systems.safety_geometry import SafetyGeometry
from alphaadj_drake.systems.unicycle_command import UnicycleCommand

METHODS_HELP = "alphaadj | no_cap | fixed_min | fixed_max | fixed:<alpha>"


@dc.dataclass(frozen=True)
class MethodSpec:
    name: str
    fusion: str                    # 'alphaadj' or 'no_cap'
    fixed_alpha: Optional[float]   # alpha_final for the fixed methods


def parse_method(method: str, params: AlphaAdjParams) -> MethodSpec:
    """The method by name; ValueError names the field and the allowed values."""
    if not isinstance(method, str):
        raise ValueError(f"method must be one of {METHODS_HELP}, got {method!r}")
    m = method.strip()
    if m in ("alphaadj", "no_cap"):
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
    robot: DifferentialDriveRobot
    obstacles: ObstacleSource
    geometry: SafetyGeometry
    nominal: NominalController
    estimator: AsyncRiskEstimator
    risk_to_alpha: RiskToAlpha
    cap: AlphaCap
    fusion: AlphaFusion
    cbf: CbfQpController
    unicycle: UnicycleCommand
    monitor: NavigationMonitor
    scene: object = None           # diagrams.scene.SceneHandles when a scene was built
    method: MethodSpec = None

    def output(self, name: str):
        """A named output port of the diagram (exported: see build_navigation_diagram)."""
        return self.diagram.GetOutputPort(name)

    def warm_up(self, root_context) -> None:
        """Render one frame now, so the renderer's first-use cost does not land in a timed step."""
        if self.scene is not None and self.scene.camera is not None:
            self.scene.camera.color_image_output_port().Eval(
                self.scene.camera.GetMyContextFromRoot(root_context))


def build_navigation_diagram(scenario: Scenario, method: str, risk_model: RiskModel,
                             params: Optional[AlphaAdjParams] = None, *, env: Optional[str] = None,
                             seed: int = 0, record_frames: bool = False,
                             with_scene: Optional[bool] = None, meshcat=None) -> NavigationHandles:
    """Assemble robot, obstacles, risk pipeline, caps, fusion, CBF-QP and monitor.

    The scene (SceneGraph geometry and the egocentric camera) is added when
    the risk backend needs images, when ``meshcat`` is given, or when
    ``with_scene`` is True. ``scenario`` is used as given (randomise it first
    with ``scenario.randomized(seed)`` if wanted).
    """
    params = (params or AlphaAdjParams()).validate()
    env = env or scenario.env
    scenario.validate(robot_radius=params.robot.radius)
    spec = parse_method(method, params)
    radii = [ob.radius for ob in scenario.obstacles]
    n = len(radii)
    lookahead = params.unicycle.lookahead if params.unicycle.mode == "lookahead" else 0.0

    b = DiagramBuilder()
    robot = b.AddNamedSystem("robot", DifferentialDriveRobot(params.robot, scenario.start))
    obstacles = b.AddNamedSystem("obstacles", ObstacleSource(scenario.obstacles))
    geometry = b.AddNamedSystem("safety_geometry", SafetyGeometry(
        radii, params.robot.radius, params.cbf.padding))
    nominal = b.AddNamedSystem("nominal", NominalController(
        params.nominal, scenario.goal, radii, params.robot.radius + params.cbf.padding))
    estimator = b.AddNamedSystem("risk_estimator", AsyncRiskEstimator(
        risk_model, query=params.query, latency=params.latency, obstacle_radii=radii,
        robot_radius=params.robot.radius, seed=seed,
        staleness_clock=params.fusion.staleness_clock, record_frames=record_frames))
    r2a = b.AddNamedSystem("risk_to_alpha", RiskToAlpha(params.risk_map))
    cap = b.AddNamedSystem("alpha_cap", AlphaCap(params.cap))
    fusion = b.AddNamedSystem("alpha_fusion", AlphaFusion(params.fusion.t_stale, spec.fusion))
    cbf = b.AddNamedSystem("cbf_qp", CbfQpController(
        radii, params.robot.radius, params.cbf.padding, params.cbf.v_max, lookahead=lookahead,
        use_obstacle_velocity=params.cbf.use_obstacle_velocity))
    unicycle = b.AddNamedSystem("unicycle", UnicycleCommand(params.unicycle))
    monitor = b.AddNamedSystem("monitor", NavigationMonitor(
        scenario.goal, scenario.goal_tolerance, scenario.max_steps, n))

    state, obs = robot.GetOutputPort("state"), obstacles.GetOutputPort("obstacle_states")
    b.Connect(state, geometry.GetInputPort("robot_state"))
    b.Connect(robot.GetOutputPort("velocity"), geometry.GetInputPort("velocity"))
    b.Connect(obs, geometry.GetInputPort("obstacle_states"))
    b.Connect(state, nominal.GetInputPort("robot_state"))
    b.Connect(obs, nominal.GetInputPort("obstacle_states"))

    b.Connect(state, estimator.GetInputPort("robot_state"))
    b.Connect(robot.GetOutputPort("planar_velocity"), estimator.GetInputPort("planar_velocity"))
    b.Connect(obs, estimator.GetInputPort("obstacle_states"))
    b.Connect(geometry.GetOutputPort("h_min"), estimator.GetInputPort("h_min"))
    b.Connect(unicycle.GetOutputPort("command"), estimator.GetInputPort("command"))
    b.Connect(estimator.GetOutputPort("risk"), r2a.GetInputPort("risk"))

    b.Connect(geometry.GetOutputPort("margin"), cap.GetInputPort("margin"))
    b.Connect(geometry.GetOutputPort("speed"), cap.GetInputPort("speed"))
    b.Connect(r2a.GetOutputPort("alpha_vlm"), fusion.GetInputPort("alpha_vlm"))
    b.Connect(cap.GetOutputPort("alpha_cap_soft"), fusion.GetInputPort("alpha_cap_soft"))
    b.Connect(cap.GetOutputPort("alpha_cap_hard"), fusion.GetInputPort("alpha_cap_hard"))
    b.Connect(estimator.GetOutputPort("t_vlm"), fusion.GetInputPort("t_vlm"))

    if spec.fixed_alpha is None:
        alpha_final = fusion.GetOutputPort("alpha_final")
    else:
        fixed = b.AddNamedSystem("fixed_alpha", ConstantVectorSource([spec.fixed_alpha]))
        alpha_final = fixed.get_output_port()
    b.Connect(state, cbf.GetInputPort("robot_state"))
    b.Connect(obs, cbf.GetInputPort("obstacle_states"))
    b.Connect(nominal.GetOutputPort("u_nom"), cbf.GetInputPort("u_nom"))
    b.Connect(alpha_final, cbf.GetInputPort("alpha_final"))
    b.Connect(state, unicycle.GetInputPort("robot_state"))
    b.Connect(cbf.GetOutputPort("u_safe"), unicycle.GetInputPort("u_safe"))
    b.Connect(unicycle.GetOutputPort("command"), robot.GetInputPort("command"))

    sources = {
        "robot_state": state, "velocity": robot.GetOutputPort("velocity"),
        "command": unicycle.GetOutputPort("command"), "u_nom": nominal.GetOutputPort("u_nom"),
        "u_safe": cbf.GetOutputPort("u_safe"), "risk": estimator.GetOutputPort("risk"),
        "alpha_vlm": r2a.GetOutputPort("alpha_vlm"),
        "alpha_cap_soft": cap.GetOutputPort("alpha_cap_soft"),
        "alpha_cap_hard": cap.GetOutputPort("alpha_cap_hard"), "alpha_final": alpha_final,
        "stale": fusion.GetOutputPort("stale"),
        "t_received": estimator.GetOutputPort("t_received"),
        "t_captured": estimator.GetOutputPort("t_captured"),
        "h_min": geometry.GetOutputPort("h_min"), "margin": geometry.GetOutputPort("margin"),
        "clearance": geometry.GetOutputPort("clearance"),
        "qp_status": cbf.GetOutputPort("qp_status"), "obstacle_states": obs,
    }
    mux = b.AddNamedSystem("monitor_signals", Multiplexer(NavigationMonitor.signal_sizes(n)))
    names = [name for name, _, _ in SIGNALS] + ["obstacle_states"]
    for i, name in enumerate(names):
        b.Connect(sources[name], mux.get_input_port(i))
        b.ExportOutput(sources[name], name)
    b.Connect(mux.get_output_port(), monitor.GetInputPort("signals"))

    scene = None
    if with_scene or (with_scene is None and (estimator.needs_image or meshcat is not None)):
        from alphaadj_drake.diagrams.scene import add_scene
        camera = params.camera.resolved(risk_model.image_size) if estimator.needs_image else None
        scene = add_scene(b, scenario, env, robot_radius=params.robot.radius, camera=camera,
                          meshcat=meshcat)
        b.Connect(state, scene.pose_source.GetInputPort("robot_state"))
        b.Connect(obs, scene.pose_source.GetInputPort("obstacle_states"))
        if estimator.needs_image:
            b.Connect(scene.camera.color_image_output_port(), estimator.GetInputPort("image"))
    elif estimator.needs_image:
        raise ValueError("the risk backend needs images, so the scene must be built "
                         "(with_scene=False conflicts with it)")

    diagram = b.Build()
    diagram.set_name(f"alphaadj_navigation[{scenario.name}/{env}/{spec.name}]")
    return NavigationHandles(diagram, robot, obstacles, geometry, nominal, estimator, r2a,
                             cap, fusion, cbf, unicycle, monitor, scene, spec)
