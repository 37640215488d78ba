"""Scenario YAML files: the built-ins load, a user's file loads, bad files give clear errors."""

import textwrap

import numpy as np
import pytest

from alphaadj_drake.scenarios.schema import (
    BUILTIN_SCENARIOS,
    Linear,
    SinusoidY,
    Static,
    load_scenario,
    obstacle_states,
)

GOOD = """
name: mine
start: [0.0, 0.0, 0.0]
goal: [8.0, 1.0]
env: warehouse
obstacles:
  - {name: a, center: [3.0, 0.5], radius: 0.3}
  - name: b
    center: [5.0, 0.0]
    motion: !SinusoidY {amplitude: 1.0, omega: 0.5}
  - name: c
    center: [7.0, -1.0]
    motion: !Linear {velocity: [0.0, 0.2]}
"""


def write(tmp_path, text, name="bad.yaml"):
    path = tmp_path / name
    path.write_text(textwrap.dedent(text))
    return path


@pytest.mark.parametrize("name", BUILTIN_SCENARIOS)
def test_builtin_scenarios_load(name):
    scenario = load_scenario(name)
    assert scenario.name == name and scenario.obstacles
    assert np.linalg.norm(np.subtract(scenario.goal, scenario.start[:2])) >= 9.0


def test_builtin_scenarios_match_the_paper():
    frontal = load_scenario("frontal")
    assert frontal.goal[0] - frontal.start[0] == 9.0
    (ob,) = frontal.obstacles
    assert (ob.radius, ob.height) == (0.4, 0.6) and abs(ob.center[0] - 5.0) < 1e-9
    radii = sorted(o.radius for o in load_scenario("cluttered").obstacles)
    assert radii == [0.28, 0.30, 0.35, 0.42]
    dynamic = load_scenario("dynamic").obstacles
    assert [o.center[0] for o in dynamic] == [5.0, 7.0]
    assert [(o.motion.amplitude, o.motion.omega) for o in dynamic] == [(1.2, 0.55), (1.5, 0.85)]
    (mover,) = load_scenario("dynamic_frontal").obstacles
    assert isinstance(mover.motion, Linear)
    assert np.linalg.norm(mover.motion.velocity) == pytest.approx(0.35)
    assert mover.motion.velocity[0] < 0.0  # toward the start


def test_user_file_loads(tmp_path):
    scenario = load_scenario(write(tmp_path, GOOD, "mine.yaml"))
    assert scenario.env == "warehouse" and scenario.goal == [8.0, 1.0]
    kinds = [type(o.motion) for o in scenario.obstacles]
    assert kinds == [Static, SinusoidY, Linear]
    centers, velocities = obstacle_states(scenario.obstacles, 2.0)
    np.testing.assert_allclose(centers[2], [7.0, -0.6])
    np.testing.assert_allclose(velocities[1], [0.0, 0.5 * np.cos(1.0)])


def test_user_file_without_name_is_named_after_the_file(tmp_path):
    scenario = load_scenario(write(tmp_path, "goal: [9.0, 0.0]\n", "corridor.yaml"))
    assert scenario.name == "corridor"


# Each bad file, and what its error must say besides the file's path.
BAD_FILES = {
    "wrong_type": ("obstacles:\n  - {center: [5.0, 0.0], radius: abc}\n",
                   ["obstacles[0].radius", "float", "'abc'"]),
    "negative_radius": ("obstacles:\n  - {center: [5.0, 0.0], radius: -0.2}\n",
                        ["obstacles[0].radius", "> 0"]),
    "zero_height": ("obstacles:\n  - {center: [5.0, 0.0], height: 0}\n",
                    ["obstacles[0].height", "> 0"]),
    "short_center": ("obstacles:\n  - {center: [5.0]}\n",
                     ["obstacles[0].center", "list of 2 numbers"]),
    "colour_range": ("obstacles:\n  - {center: [5.0, 0.0], color: [1.2, 0, 0]}\n",
                     ["obstacles[0].color[0]", "<= 1"]),
    "unknown_field": ("obstacels: []\n", ["'obstacels'", "obstacles"]),
    "unknown_obstacle_field": ("obstacles:\n  - {center: [5.0, 0.0], radus: 0.3}\n",
                               ["'radus'", "radius"]),
    "unknown_tag": ("obstacles:\n  - center: [5.0, 0.0]\n    motion: !Circle {radius: 1}\n",
                    ["obstacles[0].motion", "!Circle", "!SinusoidY", "!Linear"]),
    "motion_wrong_type": ("obstacles:\n  - center: [5.0, 0.0]\n"
                          "    motion: !SinusoidY {amplitude: big}\n",
                          ["obstacles[0].motion", "amplitude", "float"]),
    "motion_wrong_field": ("obstacles:\n  - center: [5.0, 0.0]\n"
                           "    motion: !SinusoidY {velocity: [1.0, 0.0]}\n",
                           ["'velocity'", "amplitude"]),
    "velocity_length": ("obstacles:\n  - center: [5.0, 0.0]\n"
                        "    motion: !Linear {velocity: [1.0]}\n",
                        ["motion.velocity", "list of 2 numbers"]),
    "bad_env": ("env: office\n", ["env", "toy", "warehouse", "'office'"]),
    "float_steps": ("max_steps: 1.5\n", ["max_steps", "int"]),
    "zero_steps": ("max_steps: 0\n", ["max_steps", "[1, 1e6]"]),
    "start_length": ("start: [0.0, 0.0]\n", ["start", "list of 3 numbers"]),
    "nan_tolerance": ("goal_tolerance: .nan\n", ["goal_tolerance", "finite"]),
    "negative_tolerance": ("goal_tolerance: -1\n", ["goal_tolerance", "> 0"]),
    "randomize_negative": ("randomize: {start_xy_m: -0.1}\n", ["randomize", "start_xy_m", ">= 0"]),
    "not_a_mapping": ("- 1\n- 2\n", ["mapping", "Scenario"]),
    "obstacle_not_mapping": ("obstacles: [3]\n", ["obstacles[0]", "mapping", "Obstacle"]),
    "not_yaml": ("obstacles: [\n", ["not valid YAML"]),
    "overlaps_start": ("obstacles:\n  - {center: [0.5, 0.1], radius: 0.3}\n",
                       ["obstacles[0]", "overlaps the start", "radius"]),
    "overlaps_goal": ("goal: [9.0, 0.0]\nobstacles:\n  - {center: [9.2, 0.3], radius: 0.2}\n",
                      ["obstacles[0]", "overlaps the goal"]),
    "moving_overlaps_start": ("obstacles:\n  - center: [0.4, -1.0]\n"
                              "    motion: !SinusoidY {amplitude: 1.0, omega: 1.0, "
                              "phase: 1.5708}\n",
                              ["obstacles[0]", "overlaps the start"]),
}


@pytest.mark.parametrize("case", sorted(BAD_FILES))
def test_bad_file_error_names_file_field_and_expectation(tmp_path, case):
    text, expected = BAD_FILES[case]
    path = write(tmp_path, text, f"{case}.yaml")
    with pytest.raises(ValueError) as info:
        load_scenario(path)
    message = str(info.value)
    assert str(path) in message
    for fragment in expected:
        assert fragment in message, f"{fragment!r} missing from: {message}"


def test_overlap_check_uses_the_robot_radius(tmp_path):
    # 0.75 m from the start: clear of a 0.3 m robot, not of a 0.5 m one.
    path = write(tmp_path, "obstacles:\n  - {center: [0.75, 0.0], radius: 0.3}\n", "near.yaml")
    assert load_scenario(path, robot_radius=0.3).obstacles
    with pytest.raises(ValueError, match="overlaps the start"):
        load_scenario(path, robot_radius=0.5)


def test_missing_and_unknown_scenarios_are_clear_errors(tmp_path):
    with pytest.raises(ValueError, match="does not exist"):
        load_scenario(tmp_path / "absent.yaml")
    with pytest.raises(ValueError, match="frontal"):
        load_scenario("frontl")
