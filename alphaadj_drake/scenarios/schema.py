"""Typed scenario schema, loaded with pydrake's ``yaml_load_typed``.

A scenario file is a mapping with the fields of :class:`Scenario`. Moving
obstacles carry a tagged motion, e.g. ``motion: !SinusoidY {amplitude: 1.2,
omega: 0.55}`` or ``motion: !Linear {velocity: [-0.35, 0.0]}``.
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
ENVIRONMENTS = ("toy", "warehouse")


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


Motion = typing.Union[Static, SinusoidY, Linear]


@dc.dataclass
class Obstacle:
    name: str = ""
    center: typing.List[float] = dc.field(default_factory=lambda: [0.0, 0.0])
    radius: float = 0.3
    height: float = 0.6
    color: typing.List[float] = dc.field(default_factory=lambda: [0.75, 0.2, 0.15])
    motion: Motion = dc.field(default_factory=Static)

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

    def validate(self, *, robot_radius: float = 0.3, where: str = "scenario") -> "Scenario":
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


def _check_vector(owner, name, value, n, *, low=None, high=None):
    if not isinstance(value, (list, tuple)) or len(value) != n:
        raise ValueError(f"{owner}.{name} must be a list of {n} numbers, got {value!r}")
    for i, x in enumerate(value):
        require_finite(owner, f"{name}[{i}]", x, low=low, high=high)


def obstacle_center(ob: Obstacle, t: float) -> np.ndarray:
    return ObstacleMotion([ob]).states(t)[0][0]


def obstacle_velocity(ob: Obstacle, t: float) -> np.ndarray:
    return ObstacleMotion([ob]).states(t)[1][0]


def obstacle_states(obstacles: typing.Sequence[Obstacle], t: float):
    """Centres (n, 2) and velocities (n, 2) at time t."""
    return ObstacleMotion(obstacles).states(t)


class ObstacleMotion:
    """The motions of a list of obstacles, as arrays: states(t) without a Python loop."""

    def __init__(self, obstacles: typing.Sequence[Obstacle]):
        n = len(obstacles)
        self.c0 = np.array([ob.center for ob in obstacles], dtype=float).reshape(n, 2)
        self.linear_v = np.zeros((n, 2))
        self.amp, self.omega, self.phase = np.zeros(n), np.zeros(n), np.zeros(n)
        for j, ob in enumerate(obstacles):
            m = ob.motion
            if isinstance(m, SinusoidY):
                self.amp[j], self.omega[j], self.phase[j] = m.amplitude, m.omega, m.phase
            elif isinstance(m, Linear):
                self.linear_v[j] = m.velocity

        self.static = not any(ob.motion.peak_speed() for ob in obstacles)
        self._static_packed = np.concatenate(self.states(0.0), axis=1).reshape(-1)

    def packed(self, t: float) -> np.ndarray:
        """[cx, cy, vx, vy] per obstacle at time t, as one 4n vector."""
        if self.static:
            return self._static_packed.copy()
        centers, velocities = self.states(t)
        return np.concatenate((centers, velocities), axis=1).reshape(-1)

    def states(self, t: float):
        arg = self.omega * t + self.phase
        centers = self.c0 + self.linear_v * t
        centers[:, 1] += self.amp * np.sin(arg)
        velocities = self.linear_v.copy()
        velocities[:, 1] += self.amp * self.omega * np.cos(arg)
        return centers, velocities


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
    elif schema in _SCALARS:
        ok = isinstance(raw, _SCALARS[schema]) and not (schema is not bool and isinstance(raw, bool))
        if not ok:
            raise ValueError(f"{filename}: {path} must be of type {schema.__name__}, got {raw!r}")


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
    elif path.suffix not in (".yaml", ".yml"):
        raise ValueError(f"unknown scenario {str(name_or_path)!r}: use one of "
                         f"{BUILTIN_SCENARIOS} or a path to a .yaml file")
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
