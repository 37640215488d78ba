"""Typed scenario schema, loaded with pydrake's ``yaml_load_typed``.

A scenario file is a mapping with the fields of :class:`Scenario`. Moving
obstacles carry a tagged motion, e.g. ``motion: !SinusoidY {amplitude: 1.2,
omega: 0.55}``, ``motion: !Linear {velocity: [-0.35, 0.0]}`` or ``motion: !Triggered
{trigger_distance: 1.5, velocity: [0.0, -0.4], duration: 2.5}``. An obstacle's ``kind``
(:data:`KINDS`) only changes how it looks: the barrier, the caps and the monitor see the
footprint circle of ``radius`` whatever the kind.
"""



import copy
import dataclasses as dc
import math
import typing
from pathlib import Path

import numpy as np
import yaml
from pydrake.common.yaml import yaml_load_typed

from alphaadj_drake.params import require_finite

SCENARIO_DIR = Path(__file__).resolve().parent
BUILTIN_SCENARIOS = ("frontal", "cluttered", "dynamic", "dynamic_frontal")
# The semantic suite (scenarios/semantic/): hazards that only an obstacle's look announces.
SEMANTIC_SCENARIOS = ("person_steps_out", "cart_from_bay", "forklift_backing", "benign_clutter")
ENVIRONMENTS = ("toy", "warehouse")
# What an obstacle looks like. "cylinder" is the plain coloured cylinder of the paper's scenes.
STATIC_KINDS = ("pallet", "crate", "column")       # never move: validation rejects a motion
MOVING_KINDS = ("person", "cart", "forklift")      # may move
KINDS = ("cylinder",) + STATIC_KINDS + MOVING_KINDS


@dc.dataclass
class Static:
    """An obstacle that does not move."""

    def peak_speed(self) -> float:
        """The highest speed over time (m/s)."""
        return 0.0


@dc.dataclass
class SinusoidY:
    """y(t) = y0 + amplitude * sin(omega * t + phase)."""

    amplitude: float = 0.0
    omega: float = 0.0
    phase: float = 0.0

    def peak_speed(self) -> float:
        """The highest speed over time (m/s)."""
        return abs(self.amplitude * self.omega)


@dc.dataclass
class Linear:
    """c(t) = c0 + velocity * t."""

    velocity: typing.List[float] = dc.field(default_factory=lambda: [0.0, 0.0])

    def peak_speed(self) -> float:
        """The highest speed over time (m/s)."""
        return math.hypot(*self.velocity)


@dc.dataclass
class Triggered:
    """Stands at ``center`` until the robot's centre comes within ``trigger_distance`` (m) of
    the footprint circle (centre distance - radius <= trigger_distance, checked every control
    step), then moves at ``velocity`` (m/s) for ``duration`` s, then stands again. It fires
    once; the trigger time lives in ObstacleSource's Context."""

    trigger_distance: float = 1.0
    velocity: typing.List[float] = dc.field(default_factory=lambda: [0.0, 0.0])
    duration: float = 1.0

    def peak_speed(self) -> float:
        """The highest speed over time (m/s)."""
        return math.hypot(*self.velocity) if self.duration > 0.0 else 0.0


Motion = typing.Union[Static, SinusoidY, Linear, Triggered]


@dc.dataclass
class Obstacle:
    name: str = ""
    center: typing.List[float] = dc.field(default_factory=lambda: [0.0, 0.0])
    radius: float = 0.3
    height: float = 0.6
    color: typing.List[float] = dc.field(default_factory=lambda: [0.75, 0.2, 0.15])
    motion: Motion = dc.field(default_factory=Static)
    # The look (KINDS). "cylinder" uses height and color; the other kinds have their own shape,
    # size (fitted inside the radius circle) and colours.
    kind: str = "cylinder"
    # Heading of the kind's model (rad); None: along its motion's velocity, else +x.
    yaw: typing.Optional[float] = None

    @property
    def is_moving(self) -> bool:
        """Its pose follows its motion (a SinusoidY with omega 0 sits at y0 + A sin(phase),
        not at ``center``); whether it ever moves is ``motion.peak_speed() > 0``."""
        return not isinstance(self.motion, Static)


@dc.dataclass
class Randomization:
    """What a seed perturbs (uniform, +- the given half-widths)."""

    start_xy_m: float = 0.0
    start_yaw_rad: float = 0.0
    obstacle_xy_m: float = 0.0
    phase_rad: float = 0.0


@dc.dataclass
class Scenario:
    name: str = ""
    description: str = ""
    start: typing.List[float] = dc.field(default_factory=lambda: [0.0, 0.0, 0.0])  # x, y, psi
    goal: typing.List[float] = dc.field(default_factory=lambda: [9.0, 0.0])
    goal_tolerance: float = 0.3
    obstacles: typing.List[Obstacle] = dc.field(default_factory=list)
    env: str = "toy"
    max_steps: int = 1800
    randomize: Randomization = dc.field(default_factory=Randomization)

    def has_mover_faster_than(self, v_max: float) -> bool:
        """Whether an obstacle's peak speed ever exceeds ``v_max`` (m/s)."""
        return any(ob.motion.peak_speed() > v_max for ob in self.obstacles)

    def validate(self, *, robot_radius: float = 0.3, v_max: typing.Optional[float] = None,
                 where: str = "scenario") -> "Scenario":
        """Check every field; ``v_max`` (m/s, the robot's) bounds each !Triggered velocity."""
        _check_vector(where, "start", self.start, 3)
        _check_vector(where, "goal", self.goal, 2)
        require_finite(where, "goal_tolerance", self.goal_tolerance, low=0.0, low_open=True)
        if self.env not in ENVIRONMENTS:
            raise ValueError(f"{where}.env must be one of {ENVIRONMENTS}, got {self.env!r}")
        if not isinstance(self.max_steps, int) or not 1 <= self.max_steps <= 10**6:
            raise ValueError(f"{where}.max_steps must be an int in [1, 1e6], got {self.max_steps!r}")
        r = self.randomize
        for name in ("start_xy_m", "start_yaw_rad", "obstacle_xy_m", "phase_rad"):
            require_finite(f"{where}.randomize", name, getattr(r, name), low=0.0)
        start, goal = np.asarray(self.start[:2]), np.asarray(self.goal)
        for i, ob in enumerate(self.obstacles):
            w = f"{where}.obstacles[{i}]"
            _check_vector(w, "center", ob.center, 2)
            require_finite(w, "radius", ob.radius, low=0.0, low_open=True)
            require_finite(w, "height", ob.height, low=0.0, low_open=True)
            _check_vector(w, "color", ob.color, 3, low=0.0, high=1.0)
            if isinstance(ob.motion, SinusoidY):
                for name in ("amplitude", "omega", "phase"):
                    require_finite(f"{w}.motion", name, getattr(ob.motion, name))
            elif isinstance(ob.motion, Linear):
                _check_vector(f"{w}.motion", "velocity", ob.motion.velocity, 2)
            elif isinstance(ob.motion, Triggered):
                m = ob.motion
                require_finite(f"{w}.motion", "trigger_distance", m.trigger_distance, low=0.0)
                _check_vector(f"{w}.motion", "velocity", m.velocity, 2)
                require_finite(f"{w}.motion", "duration", m.duration, low=0.0)
                if v_max is not None and m.peak_speed() > v_max + 1e-12:
                    raise ValueError(
                        f"{w}.motion (!Triggered) moves at {m.peak_speed():.3f} m/s, faster than "
                        f"the robot's v_max {v_max}; lower its velocity to at most v_max")
            if ob.kind not in KINDS:
                raise ValueError(f"{w}.kind must be one of {KINDS}, got {ob.kind!r}")
            if ob.kind in STATIC_KINDS and ob.motion.peak_speed() > 0.0:
                raise ValueError(
                    f"{w} is a {ob.kind}, which never moves, but its motion "
                    f"!{type(ob.motion).__name__} does; give it motion !Static or a moving kind "
                    f"{MOVING_KINDS}")
            if ob.yaw is not None:
                require_finite(w, "yaw", ob.yaw)
            # Overlap at t=0 with the robot's circle at the start or the goal.
            c0 = obstacle_center(ob, 0.0)
            for label, p in (("start", start), ("goal", goal)):
                gap = float(np.linalg.norm(c0 - p)) - ob.radius - robot_radius
                if gap <= 0.0:
                    raise ValueError(
                        f"{w} overlaps the {label}: its centre {list(ob.center)} is "
                        f"{np.linalg.norm(c0 - p):.3f} m from {label} {p.tolist()}, less than "
                        f"radius {ob.radius} + robot radius {robot_radius}; move it or shrink it")
        return self

    def randomized(self, seed: int) -> "Scenario":
        """A copy perturbed as ``randomize`` says, reproducibly for ``seed``."""
        rng = np.random.default_rng([int(seed), 0x5CE7])
        s = copy.deepcopy(self)
        r = self.randomize
        s.start = [s.start[0] + rng.uniform(-1, 1) * r.start_xy_m,
                   s.start[1] + rng.uniform(-1, 1) * r.start_xy_m,
                   s.start[2] + rng.uniform(-1, 1) * r.start_yaw_rad]
        for ob in s.obstacles:
            dx, dy = rng.uniform(-1, 1, size=2) * r.obstacle_xy_m
            ob.center = [ob.center[0] + dx, ob.center[1] + dy]
            if isinstance(ob.motion, SinusoidY):
                ob.motion.phase += rng.uniform(-1, 1) * r.phase_rad
        return s


def obstacle_heading(ob: Obstacle) -> float:
    """``ob.yaw``, else the direction of a Linear or Triggered velocity, else 0 (rad)."""
    if ob.yaw is not None:
        return float(ob.yaw)
    v = getattr(ob.motion, "velocity", None)
    if v is not None and math.hypot(*v) > 0.0:
        return math.atan2(v[1], v[0])
    if isinstance(ob.motion, SinusoidY) and ob.motion.amplitude * ob.motion.omega != 0.0:
        return math.pi / 2
    return 0.0


def _check_vector(owner, name, value, n, *, low=None, high=None):
    if not isinstance(value, (list, tuple)) or len(value) != n:
        raise ValueError(f"{owner}.{name} must be a list of {n} numbers, got {value!r}")
    for i, x in enumerate(value):
        require_finite(owner, f"{name}[{i}]", x, low=low, high=high)


def obstacle_center(ob: Obstacle, t: float) -> np.ndarray:
    return ObstacleMotion([ob]).states(t)[0][0]


def obstacle_velocity(ob: Obstacle, t: float) -> np.ndarray:
    return ObstacleMotion([ob]).states(t)[1][0]


def obstacle_states(obstacles: typing.Sequence[Obstacle], t: float, trigger_times=None):
    """Centres (n, 2) and velocities (n, 2) at time t (no !Triggered one fired, unless
    ``trigger_times`` (n,) says when each did)."""
    return ObstacleMotion(obstacles).states(t, trigger_times)


class ObstacleMotion:
    """The motions of a list of obstacles, as arrays: states(t) without a Python loop.

    A !Triggered obstacle's pose depends on when it fired: ``trigger_times`` (n,), +inf for
    "not fired" (and ignored for the other motions). Without it, none has fired.
    """

    def __init__(self, obstacles: typing.Sequence[Obstacle]):
        n = len(obstacles)
        self.c0 = np.array([ob.center for ob in obstacles], dtype=float).reshape(n, 2)
        self.radii = np.array([ob.radius for ob in obstacles], dtype=float).reshape(n)
        self.linear_v = np.zeros((n, 2))
        self.amp, self.omega, self.phase = np.zeros(n), np.zeros(n), np.zeros(n)
        self.trigger_v = np.zeros((n, 2))
        self.trigger_distance = np.full(n, -np.inf)  # -inf: never fires
        self.trigger_duration = np.zeros(n)
        for j, ob in enumerate(obstacles):
            m = ob.motion
            if isinstance(m, SinusoidY):
                self.amp[j], self.omega[j], self.phase[j] = m.amplitude, m.omega, m.phase
            elif isinstance(m, Linear):
                self.linear_v[j] = m.velocity
            elif isinstance(m, Triggered):
                self.trigger_v[j] = m.velocity
                self.trigger_distance[j] = m.trigger_distance
                self.trigger_duration[j] = m.duration
        self.triggerable = np.isfinite(self.trigger_distance)
        self.has_triggered = bool(self.triggerable.any())

        self.static = not any(ob.motion.peak_speed() for ob in obstacles)
        self._static_packed = np.concatenate(self.states(0.0), axis=1).reshape(-1)

    def packed(self, t: float, trigger_times=None) -> np.ndarray:
        """[cx, cy, vx, vy] per obstacle at time t, as one 4n vector."""
        if self.static:
            return self._static_packed.copy()
        centers, velocities = self.states(t, trigger_times)
        return np.concatenate((centers, velocities), axis=1).reshape(-1)

    def states(self, t, trigger_times=None):
        """Centres and velocities (n, 2) at time t; for an array of times (K,), (K, n, 2)."""
        tn = np.asarray(t, dtype=float)[..., None]
        arg = self.omega * tn + self.phase
        centers = self.c0 + self.linear_v * tn[..., None]
        centers[..., 1] += self.amp * np.sin(arg)
        velocities = np.broadcast_to(self.linear_v, centers.shape).copy()
        velocities[..., 1] += self.amp * self.omega * np.cos(arg)
        if trigger_times is not None and self.has_triggered:
            since = tn - np.asarray(trigger_times, dtype=float)  # -inf before firing
            moving_s = np.clip(since, 0.0, self.trigger_duration)
            centers += self.trigger_v * moving_s[..., None]
            active = (since >= 0.0) & (since < self.trigger_duration)
            velocities += self.trigger_v * active[..., None]
        return centers, velocities

    def _reached(self, robot_xy) -> np.ndarray:
        """(..., n): the robot at ``robot_xy`` (..., 2) fires each unfired !Triggered obstacle,
        which stands at its centre until it fires."""
        gap = np.linalg.norm(np.asarray(robot_xy, dtype=float)[..., None, :2] - self.c0,
                             axis=-1) - self.radii
        return self.triggerable & (gap <= self.trigger_distance)

    def fire(self, t: float, robot_xy, trigger_times) -> np.ndarray:
        """``trigger_times`` with every unfired !Triggered obstacle that the robot at
        ``robot_xy`` reaches at time t set to t: centre distance - radius <= trigger_distance."""
        times = np.array(trigger_times, dtype=float).reshape(-1)
        if self.has_triggered:
            times[np.isinf(times) & self._reached(robot_xy)] = t
        return times

    def future(self, t0: float, dt: float, steps: int, robot_xy, trigger_times):
        """(times (K,), centres (K, n, 2), trigger times (n,)) at t0 + k dt, k = 0..steps
        (K = steps + 1), for a robot at ``robot_xy`` (K, 2) then: the triggers fire on that
        path as :meth:`fire` would every step."""
        ts = t0 + dt * np.arange(steps + 1)
        times = np.array(trigger_times, dtype=float).reshape(-1)
        if self.has_triggered:
            hit = self._reached(np.asarray(robot_xy, dtype=float).reshape(steps + 1, 2))
            hit &= np.isinf(times)
            fires = hit.any(axis=0)
            times[fires] = ts[np.argmax(hit, axis=0)[fires]]
        return ts, self.states(ts, times)[0], times


# ---------------------------------------------------------------- loading

_SCALARS = {float: (int, float), int: (int,), str: (str,), bool: (bool,)}


def _check_raw(schema, raw, path: str, filename: str) -> None:
    """Type-check raw YAML against the dataclass schema, naming the field."""
    origin = typing.get_origin(schema)
    if dc.is_dataclass(schema):
        if raw is None:
            return
        if not isinstance(raw, dict):
            raise ValueError(f"{filename}: {path or 'the file'} must be a mapping of "
                             f"{schema.__name__} fields, got {type(raw).__name__}")
        hints = typing.get_type_hints(schema)
        names = {f.name for f in dc.fields(schema)}
        for key, val in raw.items():
            if key not in names:
                raise ValueError(f"{filename}: unknown field {path + '.' if path else ''}{key!r}; "
                                 f"{schema.__name__} has {sorted(names)}")
            _check_raw(hints[key], val, f"{path}.{key}" if path else key, filename)
    elif origin in (list, typing.List):
        (item,) = typing.get_args(schema)
        if not isinstance(raw, list):
            raise ValueError(f"{filename}: {path} must be a list, got {raw!r}")
        for i, v in enumerate(raw):
            _check_raw(item, v, f"{path}[{i}]", filename)
    elif origin is typing.Union:
        options = [a for a in typing.get_args(schema) if a is not type(None)]
        if all(dc.is_dataclass(a) for a in options) and isinstance(raw, dict):
            # Tagged variants (``!Name {...}``); an untagged mapping means the first one.
            tags = {a.__name__: a for a in options}
            tag = getattr(raw, "tag", options[0].__name__)
            if tag not in tags:
                raise ValueError(f"{filename}: {path} has unknown tag !{tag}; use one of "
                                 + ", ".join(f"!{t}" for t in tags))
            _check_raw(tags[tag], dict(raw), f"{path} (!{tag})", filename)
        elif len(options) == 1 and raw is not None:  # Optional[X]
            _check_raw(options[0], raw, path, filename)
    elif schema in _SCALARS:
        ok = isinstance(raw, _SCALARS[schema]) and not (schema is not bool and isinstance(raw, bool))
        if not ok:
            hint = ""
            if schema is str and isinstance(raw, bool):
                hint = (" (YAML reads off, on, yes and no as booleans: quote the word, e.g. "
                        f"{path.rsplit('.', 1)[-1]}: \"{'on' if raw else 'off'}\")")
            raise ValueError(f"{filename}: {path} must be of type {schema.__name__}, got "
                             f"{raw!r}{hint}")


class _TagLoader(yaml.SafeLoader):
    pass


class _Tagged(dict):
    """A ``!Tag {...}`` mapping that remembers its tag."""

    def __init__(self, tag: str, items):
        super().__init__(items)
        self.tag = tag


_TagLoader.add_multi_constructor(
    "!", lambda loader, suffix, node: _Tagged(
        suffix, loader.construct_mapping(node, deep=True)
        if isinstance(node, yaml.MappingNode) else {}))


def load_scenario(name_or_path: typing.Union[str, Path], *, robot_radius: float = 0.3) -> Scenario:
    """Load a built-in scenario by name, or a user's YAML file by path."""
    path = Path(name_or_path)
    if str(name_or_path) in BUILTIN_SCENARIOS:
        path = SCENARIO_DIR / f"{name_or_path}.yaml"
    elif str(name_or_path) in SEMANTIC_SCENARIOS:
        path = SCENARIO_DIR / "semantic" / f"{name_or_path}.yaml"
    elif path.suffix not in (".yaml", ".yml"):
        raise ValueError(f"unknown scenario {str(name_or_path)!r}: use one of "
                         f"{BUILTIN_SCENARIOS + SEMANTIC_SCENARIOS} or a path to a .yaml file")
    if not path.is_file():
        raise ValueError(f"scenario file {str(path)!r} does not exist")
    text = path.read_text()
    try:
        raw = yaml.load(text, Loader=_TagLoader)
    except yaml.YAMLError as e:
        raise ValueError(f"{path}: not valid YAML: {e}") from None
    _check_raw(Scenario, raw, "", str(path))
    try:
        scenario = yaml_load_typed(schema=Scenario, data=text, defaults=Scenario())
    except Exception as e:  # pydrake raises RuntimeError / ValueError
        raise ValueError(f"{path}: {e}") from None
    if not scenario.name:
        scenario.name = path.stem
    try:
        return scenario.validate(robot_radius=robot_radius)
    except ValueError as e:
        raise ValueError(f"{path}: {e}") from None
