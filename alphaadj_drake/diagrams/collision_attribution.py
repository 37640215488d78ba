"""Who moved into whom: a label for each collision, from the monitor's trajectory.

At the contact step k (the rollout's ``outcome_step``) the obstacle touched is the one
with the smallest circle clearance. The robot's speed toward it is v [cos psi, sin psi]
. n, with n the unit vector from the robot's centre to the obstacle's (v < 0 is reverse
driving). The label, first match wins:

- ``robot_moving_in``: that speed exceeds :data:`MOVING_IN_MPS`. The robot drove into
  the obstacle, whatever the obstacle did: a filter should never allow this.
- ``unavoidable_faster_mover``: the robot was stopped or moving away, and the obstacle's
  speed exceeded v_max (by more than :data:`SPEED_TOL_MPS`) at some recorded step of
  the last :data:`WINDOW_S` before contact; a robot capped at v_max cannot outrun it.
- ``struck_while_yielding``: the robot was stopped or moving away and the obstacle was
  never faster than v_max in that window: a slow mover caught a robot that should have
  been able to get out of its way.

The labels judge the last second, not the run: "unavoidable" means that no escape was left
at contact, not that none existed earlier. benchmarks/escape_search.py asks the second
question (experiments/escape_search.py).
"""

from __future__ import annotations

import math
from collections.abc import Mapping, Sequence

import numpy as np

from alphaadj_drake.params import CONTROL_DT

# Closing speeds below this read as "stopped": the base sheds it in two 60 Hz steps at
# its 0.6 m/s^2 limit, and it covers 0.3 mm per step.
MOVING_IN_MPS = 0.02
SPEED_TOL_MPS = 1e-6    # float noise in the recorded obstacle velocities
WINDOW_S = 1.0          # "the last second" before contact

LABELS = ("robot_moving_in", "struck_while_yielding", "unavoidable_faster_mover")
ATTRIBUTION_KEYS = ("collision_obstacle", "collision_robot_speed_toward_mps",
                    "collision_obstacle_max_speed_mps", "collision_obstacle_faster_than_vmax",
                    "collision_label")


def _column(trajectory: Mapping, name: str, step: int) -> np.ndarray:
    if name not in trajectory:
        raise KeyError(f"trajectory has no column {name!r}: pass the NavigationMonitor's "
                       "trajectory(), which records x, y, psi, v and ob{j}_x/y/vx/vy")
    col = np.asarray(trajectory[name], float)
    if col.ndim != 1 or len(col) <= step:
        raise ValueError(f"trajectory[{name!r}] must be 1-D with more than outcome_step = "
                         f"{step} rows, got shape {col.shape}")
    return col


def attribute_collision(trajectory: Mapping, outcome: str, outcome_step: int,
                        obstacle_radii: Sequence[float], robot_radius: float, v_max: float,
                        dt: float = CONTROL_DT) -> dict:
    """The :data:`ATTRIBUTION_KEYS` of one rollout (all None unless outcome == 'collision').

    ``trajectory`` maps the monitor's columns to arrays; ``obstacle_radii`` has one radius
    per obstacle j (columns ob{j}_*); ``v_max`` is the robot's speed cap (m/s); ``dt`` the
    step between rows (s). See the module doc for the labels and their thresholds.
    """
    result = dict.fromkeys(ATTRIBUTION_KEYS)
    if not isinstance(outcome, str):
        raise TypeError(f"outcome must be a str such as 'collision', got {outcome!r}")
    if outcome != "collision":
        return result
    for name, value in (("robot_radius", robot_radius), ("v_max", v_max), ("dt", dt)):
        if not (isinstance(value, (int, float)) and math.isfinite(value) and value > 0):
            raise ValueError(f"{name} must be a finite number > 0, got {value!r}")
    if isinstance(outcome_step, bool) or not isinstance(outcome_step, (int, np.integer)) \
            or outcome_step < 0:
        raise ValueError(f"outcome_step must be an int >= 0, got {outcome_step!r}")
    k = int(outcome_step)
    radii = np.asarray(obstacle_radii, float).reshape(-1)
    if not len(radii) or not np.all(np.isfinite(radii) & (radii > 0)):
        raise ValueError(f"obstacle_radii must be one finite radius > 0 per obstacle (a "
                         f"collision needs at least one), got {list(radii)}")

    x, y, psi, v = (float(_column(trajectory, c, k)[k]) for c in ("x", "y", "psi", "v"))
    centers = np.array([[_column(trajectory, f"ob{j}_{c}", k)[k] for c in ("x", "y")]
                        for j in range(len(radii))])
    if not np.all(np.isfinite([x, y, psi, v])) or not np.all(np.isfinite(centers)):
        raise ValueError(f"the trajectory's robot or obstacle state at outcome_step {k} is "
                         "not finite: pass the step the monitor reported the collision at")
    offsets = centers - [x, y]
    distances = np.hypot(offsets[:, 0], offsets[:, 1])
    j = int(np.argmin(distances - radii - robot_radius))
    toward = offsets[j] / distances[j] if distances[j] > 0 else np.zeros(2)
    speed_toward = v * (math.cos(psi) * toward[0] + math.sin(psi) * toward[1])

    first = max(0, k - int(round(WINDOW_S / dt)))
    vx = _column(trajectory, f"ob{j}_vx", k)[first:k + 1]
    vy = _column(trajectory, f"ob{j}_vy", k)[first:k + 1]
    max_speed = float(np.nanmax(np.hypot(vx, vy)))
    faster = bool(max_speed > v_max + SPEED_TOL_MPS)

    if speed_toward > MOVING_IN_MPS:
        label = "robot_moving_in"
    elif faster:
        label = "unavoidable_faster_mover"
    else:
        label = "struck_while_yielding"
    result.update(collision_obstacle=j, collision_robot_speed_toward_mps=float(speed_toward),
                  collision_obstacle_max_speed_mps=max_speed,
                  collision_obstacle_faster_than_vmax=faster, collision_label=label)
    return result
