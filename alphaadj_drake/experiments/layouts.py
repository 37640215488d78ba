"""Seeded Monte-Carlo layouts in families, from the start (0, 0) heading +x to the goal (9, 0).

- ``scatter`` (the original family): 1 to 6 cylinders of radius 0.2 to 0.5 m; each is
  static, a ``SinusoidY`` crossing or a ``Linear`` mover heading for the start.
- ``corridor``: two rows of pillars along the path (clear width 1.1 to 1.8 m), often with
  a gap across both rows; movers: one coming down the corridor, one oscillating through
  the gap, one oscillating across the exit.
- ``doorway``: one or two barriers across the path, a wall of pillars with a door (clear
  width 1.05 to 1.6 m) or a pair of large cylinders with a gap between them, each often
  with an oscillator across its exit.
- ``dense``: 7 to 12 smaller cylinders (0.15 to 0.35 m), half static, the rest slower
  movers than ``scatter``'s.
- ``crossing``: one or two flows of 2 to 4 ``Linear`` movers crossing the path, evenly
  spaced, at 0.2 to 0.75 m/s (so some outpace v_max), beside up to 3 static cylinders.

Every layout is valid for the robot: no obstacle within ``start_clearance`` of the start
or ``goal_clearance`` of the goal at t = 0 (movers keep the goal clearance over the whole
run and half the start clearance for ``start_window_s``), no two obstacles closer than
``obstacle_gap`` at t = 0, and in the new families no mover passes through a static
obstacle and the static obstacles leave a passage (:func:`static_path_length`) for the
robot's circle grown by the CBF padding. The new families scale the step budget to that
passage's length (``max_steps`` x length / 9 m, at most twice). A seed's layout depends
only on the seed and its family; ``scatter`` draws exactly as it always has.

A start variant (:data:`STARTS`) applies to any family on its own rng stream: 'plain' (at
the origin facing the goal, as always), 'away' (facing away from the goal) or 'close' (one
more static cylinder 0.05-0.2 m from the robot's circle, with a passage for the body).
"""

from __future__ import annotations

import dataclasses as dc
import math
from collections.abc import Sequence
from typing import Optional

import numpy as np
from scipy import ndimage
from scipy.sparse import coo_matrix
from scipy.sparse.csgraph import dijkstra

from alphaadj_drake.params import CONTROL_DT
from alphaadj_drake.scenarios.schema import (
    Linear,
    Obstacle,
    ObstacleMotion,
    Scenario,
    SinusoidY,
    Static,
    obstacle_center,
)

MOTIONS = ("static", "sinusoid", "linear")
FAMILIES = ("scatter", "corridor", "doorway", "dense", "crossing")
STARTS = ("plain", "away", "close")   # start variants, on any family
CLOSE_START_ATTEMPTS = 5000           # candidate spots for the close start's extra obstacle
_FAMILY_TAGS = {"corridor": 1, "doorway": 2, "dense": 3, "crossing": 4}  # rng stream per family


@dc.dataclass(frozen=True)
class LayoutSpec:
    """The ``scatter`` distribution, and the validity rules all families share."""

    goal: tuple = (9.0, 0.0)
    count: tuple = (1, 6)                 # inclusive
    radius: tuple = (0.2, 0.5)            # m
    x: tuple = (1.5, 8.0)                 # m, obstacle centres (start at x = 0)
    y: tuple = (-1.5, 1.5)                # m
    motion_probs: tuple = (0.4, 0.3, 0.3)  # static, SinusoidY, Linear
    amplitude: tuple = (0.3, 1.5)         # m, SinusoidY
    omega: tuple = (0.3, 0.9)             # rad/s, SinusoidY
    speed: tuple = (0.1, 0.4)             # m/s, Linear, toward -x
    drift: tuple = (-0.1, 0.1)            # m/s, Linear's y velocity
    start_clearance: float = 0.5          # m, robot circle to obstacle at t = 0
    goal_clearance: float = 0.2           # m, at t = 0 (movers: over the whole run)
    start_window_s: float = 3.0           # movers keep start_clearance/2 for this long
    obstacle_gap: float = 0.05            # m between obstacles at t = 0
    max_steps: int = 1800
    # New families only:
    passage_padding: float = 0.15         # m, the CBF padding the passage must leave
    grid_m: float = 0.05                  # m, cell of the passage check
    budget_scale_max: float = 2.0         # step budget at most this times max_steps
    attempts: int = 40                    # whole-layout redraws before giving up


DENSE = dict(count=(7, 12), radius=(0.15, 0.35), y=(-2.0, 2.0),
             motion_probs=(0.5, 0.25, 0.25), amplitude=(0.2, 0.8), speed=(0.05, 0.35))


def parse_families(text: str) -> tuple:
    """'all' or a comma-separated list of :data:`FAMILIES`."""
    names = FAMILIES if text.strip() == "all" else tuple(
        n.strip() for n in text.split(",") if n.strip())
    bad = [n for n in names if n not in FAMILIES]
    if bad or not names:
        raise ValueError(f"families must be 'all' or a comma-separated list of {FAMILIES}, "
                         f"got {text!r}")
    return names


def family_of(seed: int, families: Sequence[str]) -> str:
    """The family of ``seed`` when ``families`` share the seeds round-robin."""
    if not families or any(f not in FAMILIES for f in families):
        raise ValueError(f"families must be a non-empty list of {FAMILIES}, got {families!r}")
    return families[int(seed) % len(families)]


def start_of(seed: int, families: Sequence[str], starts: Sequence[str]) -> str:
    """The start variant of ``seed``: round-robin over ``starts`` once per round of families,
    so that every family meets every start."""
    if not starts or any(s not in STARTS for s in starts):
        raise ValueError(f"starts must be a non-empty list of {STARTS}, got {starts!r}")
    return starts[(int(seed) // len(families)) % len(starts)]


def parse_starts(text: str) -> tuple:
    """'all' or a comma-separated list of :data:`STARTS`."""
    names = STARTS if text.strip() == "all" else tuple(
        n.strip() for n in text.split(",") if n.strip())
    if not names or any(n not in STARTS for n in names):
        raise ValueError(f"starts must be 'all' or a comma-separated list of {STARTS}, "
                         f"got {text!r}")
    return names


_KINDS = {Static: "static", SinusoidY: "sinusoid", Linear: "linear"}


def motion_kind(ob: Obstacle) -> str:
    return _KINDS.get(type(ob.motion), type(ob.motion).__name__.lower())


def _color(rng):
    return [float(c) for c in rng.uniform(0.15, 0.9, 3)]


def _obstacle(rng, name: str, center, radius: float, motion=None) -> Obstacle:
    motion = motion if motion is not None else Static()
    return Obstacle(name=f"{name}_{_KINDS[type(motion)]}",
                    center=[float(center[0]), float(center[1])], radius=float(radius),
                    height=0.6, color=_color(rng), motion=motion)


# ---- scatter (the original family: do not change its draws) ------------------------------
def _draw_obstacle(rng: np.random.Generator, spec: LayoutSpec, j: int) -> Obstacle:
    motion_kind = MOTIONS[int(rng.choice(3, p=np.asarray(spec.motion_probs, float)))]
    center = [float(rng.uniform(*spec.x)), float(rng.uniform(*spec.y))]
    radius = float(rng.uniform(*spec.radius))
    if motion_kind == "sinusoid":
        motion = SinusoidY(amplitude=float(rng.uniform(*spec.amplitude)),
                           omega=float(rng.uniform(*spec.omega)),
                           phase=float(rng.uniform(0.0, 2.0 * math.pi)))
    elif motion_kind == "linear":
        motion = Linear(velocity=[-float(rng.uniform(*spec.speed)), float(rng.uniform(*spec.drift))])
    else:
        motion = Static()
    color = [float(c) for c in rng.uniform(0.15, 0.9, 3)]
    return Obstacle(name=f"o{j}_{motion_kind}", center=center, radius=radius, height=0.6,
                    color=color, motion=motion)


def layout_problem(ob: Obstacle, others: Sequence[Obstacle], spec: LayoutSpec,
                   robot_radius: float) -> Optional[str]:
    """Why ``ob`` may not join the layout ('start', 'goal', 'overlap'), or None."""
    start, goal = np.zeros(2), np.asarray(spec.goal, float)
    c0 = obstacle_center(ob, 0.0)
    if np.linalg.norm(c0 - start) - ob.radius - robot_radius < spec.start_clearance:
        return "start"
    horizon = np.arange(0.0, spec.max_steps * CONTROL_DT, 0.25) if ob.is_moving else [0.0]
    for t in horizon:
        c = obstacle_center(ob, t)
        if np.linalg.norm(c - goal) - ob.radius - robot_radius < spec.goal_clearance:
            return "goal"
        if t <= spec.start_window_s and (
                np.linalg.norm(c - start) - ob.radius - robot_radius < 0.5 * spec.start_clearance):
            return "start"
    for other in others:
        gap = np.linalg.norm(c0 - obstacle_center(other, 0.0)) - ob.radius - other.radius
        if gap < spec.obstacle_gap:
            return "overlap"
    return None


def _scatter(rng, spec: LayoutSpec, robot_radius: float) -> list:
    n = int(rng.integers(spec.count[0], spec.count[1] + 1))
    obstacles: list[Obstacle] = []
    for j in range(n):
        for _ in range(200):
            ob = _draw_obstacle(rng, spec, j)
            if layout_problem(ob, obstacles, spec, robot_radius) is None:
                obstacles.append(ob)
                break
    return obstacles


# ---- validity of the new families ---------------------------------------------------------
def _horizon_spec(spec: LayoutSpec) -> LayoutSpec:
    return dc.replace(spec, max_steps=int(math.ceil(spec.max_steps * spec.budget_scale_max)))


def _centers(ob: Obstacle, t: np.ndarray) -> np.ndarray:
    """(K, 2) centres of ``ob`` at the times ``t`` (K,)."""
    m = ObstacleMotion([ob])
    c = m.c0 + m.linear_v * t[:, None]
    c[:, 1] += m.amp * np.sin(m.omega * t + m.phase)
    return c


def _horizon_times(spec: LayoutSpec) -> np.ndarray:
    return np.arange(0.0, _horizon_spec(spec).max_steps * CONTROL_DT, 0.25)


def crosses_static(ob: Obstacle, others: Sequence[Obstacle], spec: LayoutSpec) -> bool:
    """Whether a mover and a static obstacle (either way round) come closer than
    ``obstacle_gap`` within the longest step budget."""
    t = _horizon_times(spec)
    for other in others:
        if ob.is_moving == other.is_moving:
            continue
        mover, fixed = (ob, other) if ob.is_moving else (other, ob)
        gap = np.linalg.norm(_centers(mover, t) - fixed.center, axis=1) - ob.radius \
            - other.radius
        if gap.min() < spec.obstacle_gap:
            return True
    return False


def _accept(ob: Obstacle, placed: list, spec: LayoutSpec, robot_radius: float) -> bool:
    """:func:`layout_problem` over the longest step budget (vectorized) and
    :func:`crosses_static`; appends ``ob`` to ``placed`` when it passes both."""
    start, goal = np.zeros(2), np.asarray(spec.goal, float)
    reach = ob.radius + robot_radius
    c0 = obstacle_center(ob, 0.0)
    if np.linalg.norm(c0 - start) - reach < spec.start_clearance:
        return False
    t = _horizon_times(spec) if ob.is_moving else np.zeros(1)
    c = _centers(ob, t)
    if np.any(np.linalg.norm(c - goal, axis=1) - reach < spec.goal_clearance):
        return False
    early = c[t <= spec.start_window_s]
    if np.any(np.linalg.norm(early - start, axis=1) - reach < 0.5 * spec.start_clearance):
        return False
    if placed:
        others = ObstacleMotion(placed)
        gaps = np.linalg.norm(others.states(0.0)[0] - c0, axis=1) - ob.radius \
            - np.array([o.radius for o in placed])
        if np.any(gaps < spec.obstacle_gap):
            return False
    if crosses_static(ob, placed, spec):
        return False
    placed.append(ob)
    return True


def static_path_length(obstacles: Sequence[Obstacle], goal, inflation: float,
                       grid_m: float = 0.05, margin_m: float = 3.0) -> float:
    """Length (m) of the shortest 8-connected grid path from (0, 0) to ``goal`` whose cells
    keep ``inflation`` from every static obstacle, in the box around start, goal and
    obstacles grown by ``margin_m``; inf where no such path exists."""
    goal = np.asarray(goal, float)
    statics = [ob for ob in obstacles if not ob.is_moving]
    pts = np.array([[0.0, 0.0], goal] + [ob.center for ob in statics])
    lo, hi = pts.min(axis=0) - margin_m, pts.max(axis=0) + margin_m
    xs, ys = np.arange(lo[0], hi[0], grid_m), np.arange(lo[1], hi[1], grid_m)
    gx, gy = np.meshgrid(xs, ys, indexing="ij")
    free = np.ones(gx.shape, bool)
    for ob in statics:   # only the cells within reach of ob can change
        reach = ob.radius + inflation
        (i0, j0), (i1, j1) = (np.clip(np.floor((np.asarray(ob.center) + k * reach - lo) / grid_m)
                                      .astype(int) + k, 0, free.shape) for k in (-1, 1))
        free[i0:i1 + 1, j0:j1 + 1] &= np.hypot(gx[i0:i1 + 1, j0:j1 + 1] - ob.center[0],
                                               gy[i0:i1 + 1, j0:j1 + 1] - ob.center[1]) >= reach
    cell = [tuple(np.rint((p - lo) / grid_m).astype(int)) for p in (np.zeros(2), goal)]
    if not (free[cell[0]] and free[cell[1]]):
        return math.inf
    labels, _ = ndimage.label(free, structure=np.ones((3, 3)))
    if labels[cell[0]] != labels[cell[1]]:
        return math.inf
    region = labels == labels[cell[0]]
    index = np.full(free.shape, -1)
    ii, jj = np.nonzero(region)
    index[ii, jj] = np.arange(len(ii))
    rows, cols, lengths = [], [], []
    for dx, dy in ((1, 0), (0, 1), (1, 1), (1, -1)):
        ni, nj = ii + dx, jj + dy
        ok = (ni >= 0) & (ni < free.shape[0]) & (nj >= 0) & (nj < free.shape[1])
        ok[ok] = region[ni[ok], nj[ok]]
        rows.append(index[ii[ok], jj[ok]])
        cols.append(index[ni[ok], nj[ok]])
        lengths.append(np.full(int(ok.sum()), grid_m * math.hypot(dx, dy)))
    graph = coo_matrix((np.concatenate(lengths), (np.concatenate(rows), np.concatenate(cols))),
                       shape=(len(ii), len(ii))).tocsr()
    dist = dijkstra(graph, directed=False, indices=int(index[cell[0]]))
    return float(dist[index[cell[1]]])


# ---- the new families ---------------------------------------------------------------------
def _oscillator(rng, name, x, y0, radius_range=(0.2, 0.35)):
    motion = SinusoidY(amplitude=float(rng.uniform(0.4, 1.2)), omega=float(rng.uniform(0.3, 0.8)),
                       phase=float(rng.uniform(0.0, 2.0 * math.pi)))
    return _obstacle(rng, name, (x, y0), rng.uniform(*radius_range), motion)


def _corridor(rng, spec: LayoutSpec, robot_radius: float) -> list:
    x0, x1 = rng.uniform(1.5, 2.5), rng.uniform(6.0, 7.5)
    yc, half = rng.uniform(-0.4, 0.4), rng.uniform(0.55, 0.9)   # clear half-width
    rp, gap = rng.uniform(0.15, 0.3), rng.uniform(0.15, 0.45)   # gap < the robot's body
    xs = np.arange(x0, x1 + 1e-9, 2.0 * rp + gap)
    opening = int(rng.integers(1, len(xs) - 2)) if rng.uniform() < 0.6 else None
    removed = int(rng.integers(1, 3))   # pillars left out of each row at the gap
    placed: list[Obstacle] = []
    for i, x in enumerate(xs):
        if opening is not None and opening <= i < opening + removed:
            continue   # a gap across both rows
        for side in (-1.0, 1.0):
            _accept(_obstacle(rng, f"p{len(placed)}", (x, yc + side * (half + rp)), rp),
                    placed, spec, robot_radius)
    for _ in range(int(rng.integers(0, 3))):
        kind = ("oncoming", "through_gap", "exit")[int(rng.integers(3))]
        for _ in range(50):
            if kind == "oncoming":
                r = rng.uniform(0.15, min(0.3, half - 0.05))
                off = rng.uniform(-1.0, 1.0) * (half - r - 0.05)
                ob = _obstacle(rng, f"m{len(placed)}", (rng.uniform(x1 - 1.0, x1 + 2.0), yc + off),
                               r, Linear(velocity=[-float(rng.uniform(0.1, 0.4)), 0.0]))
            elif kind == "through_gap" and opening is not None:
                ob = _obstacle(rng, f"m{len(placed)}", (xs[opening] + 0.5 * (removed - 1)
                                                        * (xs[1] - xs[0]), yc),
                               rng.uniform(0.15, 0.3), SinusoidY(
                                   amplitude=float(rng.uniform(half + 0.5, half + 1.5)),
                                   omega=float(rng.uniform(0.3, 0.8)),
                                   phase=float(rng.uniform(0.0, 2.0 * math.pi))))
            else:
                r = rng.uniform(0.2, 0.35)
                ob = _oscillator(rng, f"m{len(placed)}", xs[-1] + rp + r + rng.uniform(0.4, 1.2),
                                 yc, (r, r))
            if _accept(ob, placed, spec, robot_radius):
                break
    return placed


def _doorway(rng, spec: LayoutSpec, robot_radius: float) -> list:
    walls = [rng.uniform(3.0, 6.0)] if rng.uniform() < 0.5 else [rng.uniform(2.5, 4.0),
                                                                  rng.uniform(5.5, 7.0)]
    placed: list[Obstacle] = []
    for xw in walls:
        yd, width = rng.uniform(-0.8, 0.8), rng.uniform(1.05, 1.6)   # door centre, clear width
        if rng.uniform() < 0.6:    # a wall of pillars, out to |y| = 3.5
            rp, gap = rng.uniform(0.2, 0.3), rng.uniform(0.15, 0.45)
            thickness = rp
            for side in (-1.0, 1.0):
                y = yd + side * (0.5 * width + rp)
                while abs(y) <= 3.5:
                    _accept(_obstacle(rng, f"p{len(placed)}", (xw, y), rp), placed, spec,
                            robot_radius)
                    y += side * (2.0 * rp + gap)
        else:                      # a gap between two large cylinders
            rb = rng.uniform(0.5, 0.9)
            thickness = rb
            for side in (-1.0, 1.0):
                _accept(_obstacle(rng, f"g{len(placed)}", (xw, yd + side * (0.5 * width + rb)), rb),
                        placed, spec, robot_radius)
        if rng.uniform() < 0.6:    # an oscillator across the exit
            for _ in range(50):
                r = rng.uniform(0.2, 0.35)
                ob = _oscillator(rng, f"m{len(placed)}", xw + thickness + r + rng.uniform(0.3, 1.0),
                                 yd, (r, r))
                if _accept(ob, placed, spec, robot_radius):
                    break
    return placed


def _dense(rng, spec: LayoutSpec, robot_radius: float) -> list:
    dense = dc.replace(spec, **DENSE)
    placed: list[Obstacle] = []
    for j in range(int(rng.integers(dense.count[0], dense.count[1] + 1))):
        for _ in range(200):
            if _accept(_draw_obstacle(rng, dense, j), placed, spec, robot_radius):
                break
    return placed


def _crossing(rng, spec: LayoutSpec, robot_radius: float) -> list:
    placed: list[Obstacle] = []
    for _ in range(int(rng.integers(0, 4))):
        for _ in range(50):
            ob = _obstacle(rng, f"s{len(placed)}", (rng.uniform(*spec.x), rng.uniform(*spec.y)),
                           rng.uniform(*spec.radius))
            if _accept(ob, placed, spec, robot_radius):
                break
    for _ in range(int(rng.integers(1, 3))):
        xf, sign = rng.uniform(2.5, 7.0), float(rng.choice([-1.0, 1.0]))
        speed, period = rng.uniform(0.2, 0.75), rng.uniform(3.0, 6.0)
        for i in range(int(rng.integers(2, 5))):
            for _ in range(20):
                y = -sign * (rng.uniform(1.0, 2.0) + i * speed * period)
                ob = _obstacle(rng, f"f{len(placed)}", (xf + rng.uniform(-0.3, 0.3), y),
                               rng.uniform(0.2, 0.35), Linear(
                                   velocity=[float(rng.uniform(-0.05, 0.05)), sign * speed]))
                if _accept(ob, placed, spec, robot_radius):
                    break
    return placed


_BUILDERS = {"corridor": _corridor, "doorway": _doorway, "dense": _dense, "crossing": _crossing}


def _start_variant(scenario: Scenario, seed: int, family: str, start: str, spec: LayoutSpec,
                   robot_radius: float) -> Scenario:
    """``scenario`` with its start turned away from the goal ('away': psi = pi +- pi/4) or
    with one more static cylinder 0.05-0.2 m from the robot at the start ('close'; some
    starts are inside the CBF padding), on its own rng stream: the rest stays as drawn."""
    rng = np.random.default_rng([int(seed), 0x4D43, FAMILIES.index(family), 0x57A7,
                                 STARTS.index(start)])
    if start == "away":
        psi = math.pi + rng.uniform(-0.25, 0.25) * math.pi
        scenario.start = [0.0, 0.0, math.remainder(psi, 2.0 * math.pi)]
    elif start == "close":
        near = dc.replace(spec, start_clearance=0.0)
        # Movers that sweep the start area cross most spots: draw many (a rejected one is cheap).
        for _ in range(CLOSE_START_ATTEMPTS):
            r, gap, bearing = rng.uniform(0.2, 0.4), rng.uniform(0.05, 0.2), rng.uniform(-1, 1)
            d = robot_radius + r + gap
            ob = _obstacle(rng, f"c{len(scenario.obstacles)}",
                           (d * math.cos(bearing * math.pi), d * math.sin(bearing * math.pi)), r)
            placed = list(scenario.obstacles)
            if _accept(ob, placed, near, robot_radius) and math.isfinite(
                    static_path_length(placed, spec.goal, robot_radius + 0.01, spec.grid_m)):
                scenario.obstacles = placed
                break
        else:
            raise RuntimeError(f"no obstacle fits close to the start of seed {seed} ({family})")
    scenario.name += f"_{start}"
    scenario.description += f", start {start}"
    return scenario


def random_layout(seed: int, spec: LayoutSpec = LayoutSpec(), robot_radius: float = 0.30,
                  env: str = "toy", family: str = "scatter", start: str = "plain") -> Scenario:
    """The layout of ``seed`` in ``family`` with a ``start`` of :data:`STARTS`: deterministic
    and valid (see the module doc)."""
    if family not in FAMILIES:
        raise ValueError(f"family must be one of {FAMILIES}, got {family!r}")
    if start not in STARTS:
        raise ValueError(f"start must be one of {STARTS}, got {start!r}")
    scenario = _family_layout(seed, spec, robot_radius, env, family)
    if start != "plain":
        scenario = _start_variant(scenario, seed, family, start, spec, robot_radius)
    return scenario.validate(robot_radius=robot_radius)


def _family_layout(seed: int, spec: LayoutSpec, robot_radius: float, env: str,
                   family: str) -> Scenario:
    if family == "scatter":
        rng = np.random.default_rng([int(seed), 0x4D43])
        scenario = Scenario(name=f"mc{int(seed)}", description=f"Monte-Carlo layout {seed}",
                            start=[0.0, 0.0, 0.0], goal=list(spec.goal),
                            obstacles=_scatter(rng, spec, robot_radius), env=env,
                            max_steps=spec.max_steps)
        return scenario
    rng = np.random.default_rng([int(seed), 0x4D43, _FAMILY_TAGS[family]])
    straight = float(np.linalg.norm(spec.goal))
    for _ in range(spec.attempts):
        obstacles = _BUILDERS[family](rng, spec, robot_radius)
        if family == "dense" and len(obstacles) < DENSE["count"][0]:
            continue
        length = static_path_length(obstacles, spec.goal, robot_radius + spec.passage_padding,
                                    spec.grid_m)
        if math.isfinite(length):
            break
    else:
        raise RuntimeError(f"no valid {family} layout for seed {seed} in {spec.attempts} "
                           "attempts: loosen the LayoutSpec")
    scale = min(spec.budget_scale_max, max(1.0, length / straight))
    return Scenario(name=f"mc{int(seed)}_{family}",
                    description=f"Monte-Carlo layout {seed}, family {family}",
                    start=[0.0, 0.0, 0.0], goal=list(spec.goal), obstacles=obstacles,
                    env=env, max_steps=int(math.ceil(spec.max_steps * scale)))
