"""Ground-truth obstacle states as a function of time."""

from __future__ import annotations

from collections.abc import Sequence

import numpy as np
from pydrake.systems.framework import BasicVector, LeafSystem

from alphaadj_drake.scenarios.schema import Obstacle, ObstacleMotion


class ObstacleSource(LeafSystem):
    """Output ``obstacle_states`` (4n): [cx, cy, vx, vy] per obstacle, in scenario order."""

    def __init__(self, obstacles: Sequence[Obstacle]):
        super().__init__()
        self._motion = ObstacleMotion(list(obstacles))
        self.num_obstacles = len(obstacles)
        self.DeclareVectorOutputPort("obstacle_states", 4 * self.num_obstacles,
                                     self._calc_states, {self.time_ticket()})

    def _calc_states(self, context, output: BasicVector):
        output.SetFromVector(self._motion.packed(context.get_time()))


def pack_obstacle_states(centers, velocities):
    return np.hstack([np.asarray(centers).reshape(-1, 2),
                      np.asarray(velocities).reshape(-1, 2)]).reshape(-1)


def unpack_obstacle_states(vector):
    """(centers (n, 2), velocities (n, 2)) from the 4n port vector."""
    a = np.asarray(vector, dtype=float).reshape(-1, 4)
    return a[:, :2], a[:, 2:]


def per_obstacle(values, n: int) -> list:
    """``values`` (a scalar or n numbers) as a list of n floats, for per-obstacle loops."""
    a = np.asarray(values, dtype=float)
    return a.tolist() if a.ndim else [float(a)] * n
