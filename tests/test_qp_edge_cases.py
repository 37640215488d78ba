"""CBF-QP edge cases through the built diagram (tests/test_cbf_qp.py covers the pure functions).

Start inside the padded radius, two obstacles closing from both sides, zero distance and
non-finite states: the command is never NaN, and every fallback is logged in the
trajectory's ``qp_status`` and counted in ``qp_fallback_steps``.
"""

import math

import numpy as np
import pytest

from alphaadj_drake.diagrams.navigation import build_navigation_diagram
from alphaadj_drake.diagrams.rollout import RolloutConfig, run_rollout
from alphaadj_drake.models.oracle import OracleRiskModel
from alphaadj_drake.params import AlphaAdjParams
from alphaadj_drake.scenarios.schema import Linear, Obstacle, Scenario
from alphaadj_drake.systems.cbf_qp_controller import QpStatus

R_ROBOT, PAD = 0.30, 0.10


def finite_commands(traj):
    return all(np.all(np.isfinite(traj[k])) for k in ("u_safe_x", "u_safe_y", "v_cmd",
                                                      "omega_cmd"))


HEADING_DRIVES_IN = (
    "finding: the paper's 'heading' unicycle conversion drives forward (v = |u| cos err > 0) "
    "while it turns toward a u_safe that points away, so from inside the padding the robot "
    "arcs into the obstacle; 'reversible', 'lookahead' (l = 0.15, full disc), 'executable' and "
    "'heading_safe' back out. See the report.")


LOOKAHEAD_IN_PADDING_GRAZES = (
    "finding: 'lookahead' (no wheel box in the QP) with the default l = 0.10 absorbed in the "
    "padding backs out too slowly for the base's acceleration limits and grazes (0.4 mm); "
    "with R + padding + l (l = 0.15) it backs out, and 'executable' does with the defaults.")


@pytest.mark.parametrize("mode", [
    pytest.param("heading", marks=pytest.mark.xfail(strict=True, reason=HEADING_DRIVES_IN)),
    "reversible", "lookahead", "executable", "heading_safe",
    pytest.param("lookahead-defaults",
                 marks=pytest.mark.xfail(strict=True, reason=LOOKAHEAD_IN_PADDING_GRAZES))])
def test_start_inside_the_padded_radius_backs_out_without_nan(mode):
    # Clearance 0.05 m at the start, inside the 0.10 m padding: h < 0 from step 0.
    ob = Obstacle(name="close", center=[0.65, 0.03], radius=0.30)
    # 1200 steps: 'executable' backs out and turns within its acceleration limits (~930).
    scenario = Scenario(name="inside-padding", start=[0.0, 0.0, 0.0], goal=[5.0, 0.0],
                        obstacles=[ob], max_steps=1200)
    params = AlphaAdjParams()
    params.unicycle.mode = mode.removesuffix("-defaults")
    if mode == "lookahead":
        params.unicycle.lookahead, params.unicycle.lookahead_in_padding = 0.15, False
    r = run_rollout(RolloutConfig(scenario=scenario, randomize=False, params=params),
                    risk_model=OracleRiskModel())
    t = r.trajectory
    assert t["h_min"][0] < 0.0 and t["margin_m"][0] < 0.0
    assert finite_commands(t)
    assert set(np.unique(t["qp_status"])) <= {float(s) for s in QpStatus}
    assert r.metrics["qp_fallback_steps"] == int(np.sum(t["qp_status"] != QpStatus.SOLVED))
    assert np.min(t["clearance_m"]) > 0.0, "drove into the obstacle"
    assert np.any(t["h_min"] >= 0.0), "never left the padded radius"
    assert r.metrics["outcome"] == "goal"


def squeeze(speed=0.8, x_offset=0.02):
    """Two cylinders closing on the robot from +y and -y, faster than it can leave."""
    obs = [Obstacle(name="left", center=[x_offset, 1.6], radius=0.4,
                    motion=Linear(velocity=[0.0, -speed])),
           Obstacle(name="right", center=[x_offset, -1.6], radius=0.4,
                    motion=Linear(velocity=[0.0, speed]))]
    return Scenario(name="squeeze", start=[0.0, 0.0, 0.0], goal=[6.0, 0.0], obstacles=obs,
                    max_steps=600)


@pytest.mark.parametrize("mode", ["heading", "executable"])
@pytest.mark.parametrize("method", ["alphaadj", "fixed_min"])
def test_obstacles_closing_from_both_sides_take_a_logged_fallback_never_nan(method, mode):
    params = AlphaAdjParams()
    params.unicycle.mode = mode
    r = run_rollout(RolloutConfig(scenario=squeeze(), method=method, randomize=False,
                                  params=params), risk_model=OracleRiskModel())
    t, m = r.trajectory, r.metrics
    assert finite_commands(t)
    status = t["qp_status"]
    fallback = np.isin(status, [QpStatus.FALLBACK_BRAKE, QpStatus.FALLBACK_ESCAPE])
    assert fallback.any(), "the squeeze makes the QP infeasible"
    assert m["qp_fallback_steps"] == int(np.sum(status != QpStatus.SOLVED)) >= int(fallback.sum())
    # In the paper's mode the escape drives at v_max (violation outweighs the deviation from
    # u_nom); with the wheel box, no faster than one step's acceleration reaches.
    escape = status == QpStatus.FALLBACK_ESCAPE
    assert escape.any()
    speed = np.hypot(t["u_safe_x"], t["u_safe_y"])[escape]
    if mode == "heading":
        np.testing.assert_allclose(speed, params.cbf.v_max, rtol=1e-6)
    else:
        dv, dw = params.robot.accel_max / 60, params.robot.yaw_accel_max / 60
        reach = np.hypot(np.abs(t["v"]) + dv,
                         params.unicycle.lookahead * (np.abs(t["omega"]) + dw))[escape]
        assert np.all(speed <= params.cbf.v_max + 1e-9)
        assert np.all(speed <= reach + 1e-9)
        assert np.all(np.abs(t["v_cmd"] - t["v"]) <= params.robot.accel_max / 60 + 1e-12)
    # The fallback starts before contact: it is what the robot did while being squeezed.
    first = int(np.argmax(fallback))
    assert t["clearance_m"][first] > 0.0


def built(scenario, params=None):
    handles = build_navigation_diagram(scenario, "alphaadj", OracleRiskModel(),
                                       params or AlphaAdjParams())
    context = handles.diagram.CreateDefaultContext()
    return handles, context


def read(handles, context):
    u = handles.output("u_safe").Eval(context)
    status = handles.output("qp_status").Eval(context)[0]
    command = handles.output("command").Eval(context)
    return np.array(u), QpStatus(int(status)), np.array(command)


def one_obstacle(center=(3.0, 0.0)):
    return Scenario(name="one", start=[0.0, 0.0, 0.0], goal=[6.0, 0.0],
                    obstacles=[Obstacle(name="o", center=list(center), radius=0.4)])


@pytest.mark.parametrize("mode", ["executable", "heading"])
def test_zero_distance_in_the_diagram_brakes(mode):
    params = AlphaAdjParams()
    params.unicycle.mode = mode
    handles, context = built(one_obstacle(), params)
    robot_context = handles.robot.GetMyMutableContextFromRoot(context)
    ahead = params.unicycle.lookahead if mode == "executable" else 0.0   # the barrier's point
    handles.robot.set_pose(robot_context, [3.0 - ahead, 0.0, 0.0])   # on the obstacle's centre
    u, status, command = read(handles, context)
    assert status == QpStatus.FALLBACK_BRAKE
    np.testing.assert_array_equal(u, [0.0, 0.0])
    assert np.all(np.isfinite(command))


@pytest.mark.parametrize("mode", ["executable", "heading"])
@pytest.mark.parametrize("pose", [[math.nan, 0.0, 0.0], [0.0, math.inf, 0.0],
                                  [1.0, 0.0, math.nan], [1.0, 0.0, math.inf],
                                  [-math.inf, math.nan, math.inf]])
def test_non_finite_robot_state_in_the_diagram_is_bad_input_and_a_stop(pose, mode):
    params = AlphaAdjParams()
    params.unicycle.mode = mode
    handles, context = built(one_obstacle(), params)
    handles.robot.set_pose(handles.robot.GetMyMutableContextFromRoot(context), pose)
    u, status, command = read(handles, context)
    assert np.all(np.isfinite(u))
    np.testing.assert_array_equal(command, [0.0, 0.0])   # the unicycle stops on NaN
    # heading's QP reads the position only; executable's look-ahead point needs the heading too.
    if not np.all(np.isfinite(pose[:2] if mode == "heading" else pose)):
        assert status == QpStatus.BAD_INPUT
        np.testing.assert_array_equal(u, [0.0, 0.0])


def test_executable_mode_commands_what_the_wheels_execute():
    # unicycle.mode 'executable': u_safe is the look-ahead point's velocity within the wheel
    # box, so each logged command maps back to u_safe, stays within one step's acceleration of
    # the measured velocity, and is the velocity the base has one step later.
    scenario = Scenario(name="crossing", start=[0.0, 0.0, 0.0], goal=[5.0, 0.0], obstacles=[
        Obstacle(name="still", center=[2.0, 0.1], radius=0.3),
        Obstacle(name="crosser", center=[3.5, -2.0], radius=0.3,
                 motion=Linear(velocity=[0.0, 0.35]))], max_steps=900)
    params = AlphaAdjParams()
    params.unicycle.mode = "executable"
    r = run_rollout(RolloutConfig(scenario=scenario, randomize=False, params=params),
                    risk_model=OracleRiskModel())
    t, robot, ahead = r.trajectory, params.robot, params.unicycle.lookahead
    c, s = np.cos(t["psi"]), np.sin(t["psi"])
    v, w = t["v_cmd"], t["omega_cmd"]
    np.testing.assert_allclose(c * v - s * ahead * w, t["u_safe_x"], atol=1e-9)
    np.testing.assert_allclose(s * v + c * ahead * w, t["u_safe_y"], atol=1e-9)
    assert np.all(np.abs(v) <= robot.v_max + 1e-12)
    assert np.all(np.abs(w) <= robot.omega_max + 1e-12)
    assert np.all(np.abs(v - t["v"]) <= robot.accel_max / 60 + 1e-12)
    assert np.all(np.abs(w - t["omega"]) <= robot.yaw_accel_max / 60 + 1e-12)
    np.testing.assert_allclose(t["v"][1:], v[:-1], atol=1e-12)
    np.testing.assert_allclose(t["omega"][1:], w[:-1], atol=1e-12)
    assert np.min(t["clearance_m"]) > 0.0 and r.metrics["outcome"] == "goal"
