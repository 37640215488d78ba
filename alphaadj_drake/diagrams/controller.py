"""AlphaAdjController: the whole safety stack as one Diagram, from sensed ports to ``command``.

It knows nothing of the simulator: wire its inputs to a NavigationStation, to a real base or
to any plant that provides them.

.. pydrake_system::

    name: AlphaAdjController
    input_ports:
    - robot_state
    - velocity
    - planar_velocity
    - obstacle_states
    - image (when the risk backend reads frames)
    output_ports:
    - command
    - u_nom
    - u_safe
    - risk
    - alpha_vlm
    - alpha_cap_soft
    - alpha_cap_hard
    - alpha_final
    - stale
    - t_received
    - t_captured
    - h_min
    - margin
    - clearance
    - qp_status
"""

from __future__ import annotations

import concurrent.futures as cf
from collections.abc import Sequence
from typing import Optional

from pydrake.systems.framework import Diagram, DiagramBuilder
from pydrake.systems.primitives import ConstantVectorSource

from alphaadj_drake.models.base import PrivilegedFuture, RiskModel
from alphaadj_drake.params import AlphaAdjParams
from alphaadj_drake.systems.alpha_cap import AlphaCap
from alphaadj_drake.systems.alpha_fusion import AlphaFusion
from alphaadj_drake.systems.async_risk_estimator import DEFAULT_LOG_CAPACITY, AsyncRiskEstimator
from alphaadj_drake.systems.cbf_qp_controller import CbfQpController
from alphaadj_drake.systems.nominal_controller import NominalController
from alphaadj_drake.systems.risk_memory import RiskMemory
from alphaadj_drake.systems.risk_to_alpha import RiskToAlpha
from alphaadj_drake.systems.safety_geometry import SafetyGeometry
from alphaadj_drake.systems.unicycle_command import UnicycleCommand

# The controller's signal outputs, by the subsystem attribute and port that produce them.
SIGNAL_SOURCES = {
    "u_nom": ("nominal", "u_nom"), "u_safe": ("cbf", "u_safe"),
    "risk": ("estimator", "risk"), "alpha_vlm": ("risk_to_alpha", "alpha_vlm"),
    "alpha_cap_soft": ("cap", "alpha_cap_soft"), "alpha_cap_hard": ("cap", "alpha_cap_hard"),
    "stale": ("fusion", "stale"), "t_received": ("estimator", "t_received"),
    "t_captured": ("estimator", "t_captured"), "h_min": ("geometry", "h_min"),
    "margin": ("geometry", "margin"), "clearance": ("geometry", "clearance"),
    "qp_status": ("cbf", "qp_status"),
}


class AlphaAdjController(Diagram):
    """Geometry, nominal, risk estimator, risk-to-alpha, caps, fusion, CBF-QP and unicycle.

    ``method`` is a MethodSpec (see navigation.parse_method); a fixed alpha replaces the
    fusion's output on ``alpha_final``. ``executor`` runs the risk backend's calls (owned by
    the caller); see AsyncRiskEstimator. ``privileged_future`` is for the predictive oracle
    only (it adds a ``trigger_times`` input).
    """

    def __init__(self, goal, obstacle_radii: Sequence[float], method, risk_model: RiskModel,
                 params: AlphaAdjParams, *, seed: int = 0, record_frames: bool = False,
                 executor: Optional[cf.Executor] = None,
                 log_capacity: int = DEFAULT_LOG_CAPACITY,
                 privileged_future: Optional[PrivilegedFuture] = None):
        super().__init__()
        radii = [float(r) for r in obstacle_radii]
        b = DiagramBuilder()
        self.geometry = b.AddNamedSystem("safety_geometry", SafetyGeometry(
            radii, params.robot.radius, params.cbf.padding))
        self.nominal = b.AddNamedSystem("nominal", NominalController(
            params.nominal, goal, radii, params.robot.radius + params.cbf.padding))
        self.estimator = b.AddNamedSystem("risk_estimator", AsyncRiskEstimator(
            risk_model, query=params.query, latency=params.latency, obstacle_radii=radii,
            robot_radius=params.robot.radius, seed=seed,
            staleness_clock=params.fusion.staleness_clock, record_frames=record_frames,
            executor=executor, log_capacity=log_capacity, privileged_future=privileged_future))
        self.risk_to_alpha = b.AddNamedSystem("risk_to_alpha", RiskToAlpha(params.risk_map))
        self.cap = b.AddNamedSystem("alpha_cap", AlphaCap(params.cap))
        self.fusion = b.AddNamedSystem("alpha_fusion", AlphaFusion(params.fusion.t_stale,
                                                                   method.fusion))
        self.cbf = b.AddNamedSystem("cbf_qp", CbfQpController.from_params(radii, params))
        self.unicycle = b.AddNamedSystem("unicycle", UnicycleCommand(params.unicycle))
        self.method = method

        # One input port of the controller feeds every subsystem input of that name.
        fan_out = {
            "robot_state": [self.geometry, self.nominal, self.estimator, self.cbf, self.unicycle],
            "velocity": [self.geometry, self.estimator, self.cbf, self.unicycle],
            "planar_velocity": [self.estimator],
            "obstacle_states": [self.geometry, self.nominal, self.estimator, self.cbf],
        }
        if self.estimator.needs_image:
            fan_out["image"] = [self.estimator]
        if self.estimator.HasInputPort("trigger_times"):   # a ground-truth oracle only
            fan_out["trigger_times"] = [self.estimator]
        for name, systems in fan_out.items():
            ports = [s.GetInputPort(name) for s in systems if s.HasInputPort(name)]
            b.ExportInput(ports[0], name)
            for port in ports[1:]:
                b.ConnectInput(name, port)

        geometry, est, cap, fusion = self.geometry, self.estimator, self.cap, self.fusion
        b.Connect(geometry.GetOutputPort("h_min"), est.GetInputPort("h_min"))
        risk = est.GetOutputPort("risk")
        self.risk_memory = None
        if params.risk_map.hold_s > 0.0:
            self.risk_memory = b.AddNamedSystem("risk_memory", RiskMemory(params.risk_map.hold_s))
            b.Connect(risk, self.risk_memory.GetInputPort("risk"))
            b.Connect(est.GetOutputPort("t_received"), self.risk_memory.GetInputPort("t_received"))
            risk = self.risk_memory.GetOutputPort("risk_held")
        b.Connect(risk, self.risk_to_alpha.GetInputPort("risk"))
        b.Connect(geometry.GetOutputPort("margin"), cap.GetInputPort("margin"))
        b.Connect(geometry.GetOutputPort("speed"), cap.GetInputPort("speed"))
        b.Connect(self.risk_to_alpha.GetOutputPort("alpha_vlm"), fusion.GetInputPort("alpha_vlm"))
        b.Connect(cap.GetOutputPort("alpha_cap_soft"), fusion.GetInputPort("alpha_cap_soft"))
        b.Connect(cap.GetOutputPort("alpha_cap_hard"), fusion.GetInputPort("alpha_cap_hard"))
        b.Connect(est.GetOutputPort("t_vlm"), fusion.GetInputPort("t_vlm"))
        if method.fixed_alpha is None:
            alpha_final = fusion.GetOutputPort("alpha_final")
        else:
            fixed = b.AddNamedSystem("fixed_alpha", ConstantVectorSource([method.fixed_alpha]))
            alpha_final = fixed.get_output_port()
        b.Connect(self.nominal.GetOutputPort("u_nom"), self.cbf.GetInputPort("u_nom"))
        b.Connect(alpha_final, self.cbf.GetInputPort("alpha_final"))
        b.Connect(self.cbf.GetOutputPort("u_safe"), self.unicycle.GetInputPort("u_safe"))
        if self.unicycle.HasInputPort("v_bounds"):   # the heading_safe mode
            b.Connect(self.cbf.GetOutputPort("v_bounds"), self.unicycle.GetInputPort("v_bounds"))

        b.ExportOutput(self.unicycle.GetOutputPort("command"), "command")
        b.ExportOutput(alpha_final, "alpha_final")
        for name, (attr, port) in SIGNAL_SOURCES.items():
            b.ExportOutput(getattr(self, attr).GetOutputPort(port), name)
        b.BuildInto(self)
        self.set_name("alphaadj_controller")

    def close(self) -> None:
        self.estimator.close()
