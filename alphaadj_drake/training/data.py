"""Training and evaluation frames for the embedded risk model.

``make_risk_data`` renders egocentric frames of procedurally generated training
layouts (never the evaluation scenes of scenarios/ or scenarios/semantic/): a
start-goal aisle in toy or warehouse with 0-6 obstacles that mix kinds and
behaviours (:func:`random_layout`): static kinds and plain cylinders, persons /
carts / forklifts that stand forever, that are !Triggered to step across the
aisle, or that move Linear, and sinusoidal cylinders. The robot is seen at poses
along the start-goal corridor; it drove there straight from the start, and every
!Triggered obstacle has fired exactly where that path reached it (the trigger
rule of ObstacleSource, checked each control step). Each frame is labelled with
:func:`~alphaadj_drake.models.oracle.predictive_risk` at the capture pose and
carries the controller's context (h_min, v) plus the geometry a baseline may use.

On disk: ``shard_NNNNN.npz`` (compressed; ``images`` (N, H, W, 3) uint8, per-frame
``risk``, ``h_min``, ``speed``, ``pose``, ``t``, ``env``, ``scene``, ``geo``
(N, len(GEO_FEATURES)), ``m_min_ahead``, ``top_kind``, ``top_motion`` (KINDS / MOTIONS
index of the obstacle that sets r, -1: none), ``near_kind``, ``near_motion`` (the same of the
nearest obstacle)) plus
``metadata.json``. Scene k of seed s draws from ``default_rng([s, k, DATA_TAG])``,
so different seeds never share a layout.
"""

from __future__ import annotations

import dataclasses as dc
import json
import math
import multiprocessing
from collections.abc import Callable, Sequence
from concurrent.futures import ProcessPoolExecutor
from pathlib import Path
from typing import Optional

import numpy as np

from alphaadj_drake.models.base import PrivilegedFuture
from alphaadj_drake.models.oracle import (
    APPROACH_M,
    PREDICT_CLEAR_M,
    PREDICT_HORIZON_S,
    geometric_risk,
    predicted_clearances,
    predictive_risk,
)
from alphaadj_drake.params import CONTROL_DT, CameraParams, CbfParams, NominalParams, RobotParams
from alphaadj_drake.scenarios.schema import (
    BUILTIN_SCENARIOS,
    ENVIRONMENTS,
    KINDS,
    MOVING_KINDS,
    STATIC_KINDS,
    Linear,
    Obstacle,
    ObstacleMotion,
    Scenario,
    SinusoidY,
    Static,
    Triggered,
    load_scenario,
)
from alphaadj_drake.systems.safety_geometry import barrier_values

DATA_VERSION = 3
DATA_TAG = 0x8155
SCENES_PER_SHARD = 20       # one shard per worker process
POSES_PER_SCENE = 20
MIN_CLEARANCE = 0.02        # m: poses closer than this (camera inside a body) are redrawn
PATH_SPEED = 0.4            # m/s: assumed travel speed along the paper-pair paths
FRAME_SIZE = (96, 72)       # (width, height): the embedded model's input, no resize
COURSE_CLEARANCE_M = 0.1    # m: "on a collision course" = predicted clearance below this
MOTIONS = ("static", "sinusoid", "linear", "triggered")
# The world's prior, in the training mix: of the persons / carts / forklifts that stand beside an
# aisle, 5 in 6 step across it when a robot comes near (triggered 0.40 against stand 0.08); the
# static kinds never move. This makes the look predictive within the label's horizon.
ROLE_PROBABILITIES = (0.25, 0.15, 0.08, 0.40, 0.12)   # static_kind, cylinder, stand, triggered, linear
# What the geometry-only baseline may read, per frame (the controller holds all of it).
GEO_FEATURES = ("margin", "bearing", "robot_speed", "obstacle_speed", "closing_speed",
                "cone_margin", "geometric_risk")
LABEL_DEFINITION = (
    "r = predictive_risk (alphaadj_drake.models.oracle): the robot's nominal plan goes straight "
    f"from the capture position to the goal at the nominal v_max, sampled every control step "
    f"over {PREDICT_HORIZON_S} s, every obstacle moving as in the simulation (!Triggered ones "
    "fire where the plan reaches them, or have fired already where the robot's own path from "
    "the start reached them); m_now_j, m_min_j = clearance now and its minimum on the plan, "
    f"near_j = clip(1 - m_min_j / {PREDICT_CLEAR_M}, 0, 1), "
    f"closer_j = clip((m_now_j - m_min_j) / {APPROACH_M}, 0, 1), r = max_j near_j closer_j "
    "(0 without obstacles)")

# (scenario, env) -> a renderer with .render(pose, t, trigger_times) -> (H, W, 3) uint8
RendererFactory = Callable[[Scenario, str], object]


def default_renderer_factory(camera: Optional[CameraParams] = None) -> RendererFactory:
    from alphaadj_drake.diagrams.scene import FrameRenderer

    return lambda scenario, env: FrameRenderer(scenario, env, camera_params=camera)


@dc.dataclass
class FrameLabel:
    """What a frame is labelled with: the predictive risk, the controller's context and the
    geometry the baseline reads."""

    risk: float
    h_min: float
    speed: float
    geo: np.ndarray            # GEO_FEATURES
    m_min_ahead: float         # m: least predicted clearance of an obstacle the plan nears
    top_obstacle: int          # index of the obstacle that sets r (-1: r = 0)
    nearest: int = -1          # index of the obstacle with the least clearance now (-1: none)


def label_frame(pose, speed: float, scenario: Scenario, t: float, trigger_times,
                robot: RobotParams, padding: float, plan_speed: float) -> FrameLabel:
    """The label and context of the robot at ``pose`` moving forward at ``speed`` at time t,
    with the !Triggered obstacles fired at ``trigger_times`` (+inf: not yet)."""
    motion = ObstacleMotion(scenario.obstacles)
    trig = np.asarray(trigger_times, dtype=float).reshape(-1)
    future = PrivilegedFuture(motion, trig, np.asarray(scenario.goal, float), plan_speed,
                              CONTROL_DT)
    p = np.asarray(pose[:2], dtype=float)
    heading = np.array([math.cos(pose[2]), math.sin(pose[2])])
    if not scenario.obstacles:
        geo = np.array([99.0, 0.0, speed, 0.0, 0.0, 99.0, 0.0])
        return FrameLabel(0.0, math.inf, float(speed), geo, math.inf, -1)
    risk = predictive_risk(p, t, future, robot.radius)
    m_now, m_min = predicted_clearances(p, t, future, robot.radius)
    near = np.clip(1.0 - m_min / PREDICT_CLEAR_M, 0.0, 1.0)
    closer = np.clip((m_now - m_min) / APPROACH_M, 0.0, 1.0)
    top = int(np.argmax(near * closer)) if risk > 0.0 else -1
    ahead = m_min < m_now - 1e-9
    m_min_ahead = float(np.min(m_min[ahead])) if ahead.any() else math.inf
    centers, velocities = motion.states(t, trig)
    radii = motion.radii
    h = barrier_values(pose, centers, radii + robot.radius + padding)
    d = centers - p
    dist = np.maximum(np.linalg.norm(d, axis=1), 1e-9)
    n = d / dist[:, None]
    clearance = dist - radii - robot.radius
    bearing = np.arccos(np.clip(n @ heading, -1.0, 1.0))
    j = int(np.argmin(clearance))
    closing = float(max(0.0, (speed * heading - velocities[j]) @ n[j]))
    cone = bearing <= math.radians(35.0)
    geo = np.array([
        clearance[j], bearing[j], speed, float(np.linalg.norm(velocities[j])), closing,
        float(np.min(clearance[cone])) if cone.any() else 99.0,
        geometric_risk(pose, speed * heading, centers, velocities, radii, robot.radius)])
    return FrameLabel(risk, float(np.min(h)), float(speed), geo, m_min_ahead, top, j)


def min_clearance(p, scenario: Scenario, t: float, robot_radius: float,
                  trigger_times=None) -> float:
    if not scenario.obstacles:
        return math.inf
    motion = ObstacleMotion(scenario.obstacles)
    centers, _ = motion.states(t, trigger_times)
    return float(np.min(np.linalg.norm(centers - np.asarray(p[:2]), axis=1) - motion.radii
                        - robot_radius))


def fired_along_straight_path(scenario: Scenario, p, t: float) -> np.ndarray:
    """Trigger times (+inf: not fired) after the robot drove straight from the start to ``p``,
    arriving at time t, the trigger rule checked every control step on the way."""
    motion = ObstacleMotion(scenario.obstacles)
    times = np.full(len(scenario.obstacles), np.inf)
    if not motion.has_triggered:
        return times
    steps = max(1, int(math.ceil(t / CONTROL_DT)))
    start = np.asarray(scenario.start[:2], dtype=float)
    frac = np.minimum(CONTROL_DT * np.arange(steps + 1) / max(t, 1e-9), 1.0)
    path = start + frac[:, None] * (np.asarray(p[:2], dtype=float) - start)
    ts, _, times = motion.future(0.0, CONTROL_DT, steps, path, times)
    times[times > t] = np.inf     # fired only once the robot is there
    return times


# ---------------------------------------------------------------- random layouts

_RADIUS = {"cylinder": (0.2, 0.6), "pallet": (0.4, 0.6), "crate": (0.3, 0.5),
           "column": (0.2, 0.35), "person": (0.25, 0.35), "cart": (0.35, 0.5),
           "forklift": (0.45, 0.6)}


def _random_obstacle(rng: np.random.Generator, j: int, length: float, v_max: float) -> Obstacle:
    """One obstacle of a random role: static kind, cylinder (static / sinusoidal / linear), or a
    moving kind that stands forever, is !Triggered to cross the aisle, or moves Linear."""
    role = rng.choice(["static_kind", "cylinder", "stand", "triggered", "linear"],
                      p=ROLE_PROBABILITIES)
    kind = {"static_kind": lambda: str(rng.choice(STATIC_KINDS)), "cylinder": lambda: "cylinder"
            }.get(role, lambda: str(rng.choice(MOVING_KINDS)))()
    radius = float(rng.uniform(*_RADIUS[kind]))
    x = float(rng.uniform(1.2, length - 0.8))
    side = 1.0 if rng.uniform() < 0.5 else -1.0
    motion = Static()
    yaw = None
    if role == "triggered":
        y = side * float(rng.uniform(0.9, 2.2))
        speed = float(rng.uniform(0.25, 1.0 * v_max))
        ang = -side * math.pi / 2 + rng.normal(0.0, 0.35)      # across the aisle
        vel = [speed * math.cos(ang), speed * math.sin(ang)]
        crossing = abs(y) / max(abs(vel[1]), 1e-3)
        motion = Triggered(trigger_distance=float(rng.uniform(1.2, 3.2)),
                           velocity=[float(v) for v in vel],
                           duration=float(crossing * rng.uniform(0.6, 1.8)))
        if kind == "forklift" and rng.uniform() < 0.5:
            yaw = math.atan2(-vel[1], -vel[0])                 # backing out
    elif role == "stand":
        y = side * float(rng.uniform(0.0, 2.2)) if rng.uniform() < 0.3 else \
            side * float(rng.uniform(0.9, 2.2))
        yaw = float(rng.uniform(-math.pi, math.pi))
    elif role == "linear":
        y = float(rng.uniform(-2.2, 2.2))
        speed = float(rng.uniform(0.1, 0.45))
        ang = math.pi + rng.normal(0.0, 0.7) if rng.uniform() < 0.6 else \
            -math.copysign(math.pi / 2, y) + rng.normal(0.0, 0.4)
        motion = Linear(velocity=[speed * math.cos(ang), speed * math.sin(ang)])
    elif role == "cylinder" and rng.uniform() < 0.4:
        y = float(rng.uniform(-0.5, 0.5))
        motion = SinusoidY(amplitude=float(rng.uniform(0.4, 1.6)),
                           omega=float(rng.uniform(0.3, 0.9)),
                           phase=float(rng.uniform(0.0, 2 * math.pi)))
    else:   # static kinds and static cylinders: in the aisle, or beside it where movers stand
        y = float(rng.uniform(-0.6, 0.6)) if rng.uniform() < 0.3 else \
            side * float(rng.uniform(0.9, 2.2))
    color = [float(c) for c in rng.uniform(0.05, 0.95, size=3)]
    return Obstacle(name=f"o{j}_{kind}", center=[x, y], radius=radius,
                    height=float(rng.uniform(0.4, 1.0)), color=color, motion=motion, kind=kind,
                    yaw=yaw)


def random_layout(rng: np.random.Generator, env: str, name: str,
                  robot: Optional[RobotParams] = None) -> Scenario:
    """A procedural training layout: start (0, 0, 0), goal (L, 0) with L in 8..11 m, 0-6
    non-overlapping obstacles of mixed kinds and behaviours (see the module docstring)."""
    robot = robot or RobotParams()
    length = float(rng.uniform(8.0, 11.0))
    n = int(rng.choice(7, p=[0.04, 0.16, 0.22, 0.22, 0.16, 0.12, 0.08]))
    ends = (np.zeros(2), np.array([length, 0.0]))
    obstacles: list[Obstacle] = []
    for j in range(n):
        for _ in range(50):
            ob = _random_obstacle(rng, j, length, robot.v_max)
            c = np.asarray(ob.center)
            if all(np.linalg.norm(c - np.asarray(o.center)) > ob.radius + o.radius + 0.1
                   for o in obstacles) and \
                    all(np.linalg.norm(c - e) > ob.radius + robot.radius + 0.3 for e in ends):
                obstacles.append(ob)
                break
    scenario = Scenario(name=name, description="procedural training layout",
                        start=[0.0, 0.0, 0.0], goal=[length, 0.0], obstacles=obstacles, env=env)
    return scenario.validate(robot_radius=robot.radius, v_max=robot.v_max, where=name)


def random_capture(rng: np.random.Generator, scenario: Scenario, robot_radius: float):
    """(pose, t, trigger_times) of a robot on the start-goal corridor that drove there straight
    from the start at a random mean speed; None when no pose clear of the obstacles was found."""
    start, goal = np.asarray(scenario.start[:2]), np.asarray(scenario.goal)
    for _ in range(30):
        s = float(rng.uniform(0.0, 0.97))
        lateral = float(np.clip(rng.normal(0.0, 0.5), -1.6, 1.6))
        p = start + s * (goal - start) + np.array([0.0, lateral])
        mean_speed = float(rng.uniform(0.2, 0.5))
        t = float(np.linalg.norm(p - start) / mean_speed)
        trig = fired_along_straight_path(scenario, p, t)
        if min_clearance(p, scenario, t, robot_radius, trig) < MIN_CLEARANCE:
            continue
        psi = math.atan2(goal[1] - p[1], goal[0] - p[0]) + rng.normal(0.0, 0.35)
        return np.array([p[0], p[1], math.remainder(psi, 2 * math.pi)]), t, trig
    return None


def random_speed(rng: np.random.Generator) -> float:
    return 0.0 if rng.uniform() < 0.1 else float(rng.uniform(0.05, 0.5))


# ---------------------------------------------------------------- writing

def labelled_captures(rng: np.random.Generator, scenario: Scenario, n: int, robot: RobotParams,
                      padding: float, plan_speed: float):
    """Up to ``n`` random captures of ``scenario`` as (pose, t, trigger_times, speed, label),
    from at most 50 n draws (fewer where free poses are rare)."""
    found = 0
    for _ in range(50 * n):
        if found == n:
            return
        capture = random_capture(rng, scenario, robot.radius)
        if capture is None:
            continue
        pose, t, trig = capture
        speed = random_speed(rng)
        found += 1
        yield pose, t, trig, speed, label_frame(pose, speed, scenario, t, trig, robot, padding,
                                                plan_speed)


def render_scene_frames(seed: int, scene_idx: int, n_frames: int, envs: Sequence[str],
                        factory: RendererFactory, robot: RobotParams, padding: float,
                        plan_speed: float) -> dict:
    """Exactly ``n_frames`` labelled frames of layout ``scene_idx`` of ``seed``, as columns."""
    rng = np.random.default_rng([seed, scene_idx, DATA_TAG])
    env = envs[scene_idx % len(envs)]
    scenario = random_layout(rng, env, f"rand_s{seed}_k{scene_idx}", robot)
    renderer = factory(scenario, env)
    rows = []
    for pose, t, trig, speed, label in labelled_captures(rng, scenario, n_frames, robot,
                                                         padding, plan_speed):
        image = np.asarray(renderer.render(pose, t=t, trigger_times=trig))[..., :3]
        top = label.top_obstacle
        top_ob = scenario.obstacles[top] if top >= 0 else None
        near_ob = scenario.obstacles[label.nearest] if label.nearest >= 0 else None
        rows.append({
            "images": image.astype(np.uint8), "risk": np.float32(label.risk),
            "h_min": np.float32(label.h_min), "speed": np.float32(speed),
            "pose": pose.astype(np.float32), "t": np.float32(t),
            "env": np.int8(ENVIRONMENTS.index(env)), "scene": np.int32(scene_idx),
            "geo": label.geo.astype(np.float32),
            "m_min_ahead": np.float32(min(label.m_min_ahead, 99.0)),
            "top_kind": np.int8(KINDS.index(top_ob.kind) if top_ob else -1),
            "top_motion": np.int8(_motion_index(top_ob.motion) if top_ob else -1),
            "near_kind": np.int8(KINDS.index(near_ob.kind) if near_ob else -1),
            "near_motion": np.int8(_motion_index(near_ob.motion) if near_ob else -1)})
    if len(rows) < n_frames:
        raise RuntimeError(f"scene {scene_idx} of seed {seed}: no free robot pose found")
    return {k: np.stack([r[k] for r in rows]) for k in rows[0]}


def _motion_index(motion) -> int:
    return MOTIONS.index({Static: "static", SinusoidY: "sinusoid", Linear: "linear",
                          Triggered: "triggered"}[type(motion)])


def _render_shard(seed: int, scenes: list[tuple[int, int]], envs: Sequence[str], out_file: str,
                  camera: dict, factory: Optional[RendererFactory] = None) -> list[float]:
    """Render (scene index, frame count) pairs into one compressed shard; returns the labels."""
    factory = factory or default_renderer_factory(CameraParams(**camera))
    robot, padding, plan_speed = RobotParams(), CbfParams().padding, NominalParams().v_max
    parts = [render_scene_frames(seed, k, n, envs, factory, robot, padding, plan_speed)
             for k, n in scenes]
    cols = {k: np.concatenate([p[k] for p in parts]) for k in parts[0]}
    np.savez_compressed(out_file, **cols)
    return cols["risk"].astype(float).tolist()


def make_risk_data(frames: int, seed: int, out_dir, *, poses_per_scene: int = POSES_PER_SCENE,
                   envs: Sequence[str] = ENVIRONMENTS, scenes_per_shard: int = SCENES_PER_SHARD,
                   workers: int = 1, renderer_factory: Optional[RendererFactory] = None,
                   camera: Optional[CameraParams] = None,
                   progress: Optional[Callable[[int, int], None]] = None) -> dict:
    """Render ``frames`` labelled frames of training layouts into ``out_dir``; returns the metadata.

    Scene k gets ``poses_per_scene`` frames (the last one fewer), so the data
    depend only on (frames, seed, poses_per_scene). Each shard is rendered in a
    fresh process (``workers`` at a time), which bounds memory whatever the
    renderer keeps; a ``renderer_factory`` (tests, fakes) renders in-process.
    """
    for name, v, low in (("frames", frames, 1), ("seed", seed, 0),
                         ("poses_per_scene", poses_per_scene, 1),
                         ("scenes_per_shard", scenes_per_shard, 1), ("workers", workers, 1)):
        if not isinstance(v, int) or isinstance(v, bool) or v < low:
            raise ValueError(f"{name} must be an int >= {low}, got {v!r}")
    bad = [e for e in envs if e not in ENVIRONMENTS]
    if bad or not envs:
        raise ValueError(f"envs must be a non-empty subset of {ENVIRONMENTS}, got {list(envs)}")
    out_dir = Path(out_dir)
    out_dir.mkdir(parents=True, exist_ok=True)
    if any(out_dir.glob("shard_*.npz")):
        raise ValueError(f"out dir {str(out_dir)!r} already holds shards; choose an empty folder")
    camera = (camera or CameraParams()).resolved(FRAME_SIZE)
    counts = [min(poses_per_scene, frames - k) for k in range(0, frames, poses_per_scene)]
    scenes = list(enumerate(counts))
    chunks = [scenes[i:i + scenes_per_shard] for i in range(0, len(scenes), scenes_per_shard)]
    names = [f"shard_{i:05d}.npz" for i in range(len(chunks))]
    jobs = [(seed, chunk, list(envs), str(out_dir / name), dc.asdict(camera))
            for chunk, name in zip(chunks, names, strict=True)]
    risks: list[float] = []
    if renderer_factory is not None:
        for job in jobs:
            risks += _render_shard(*job, factory=renderer_factory)
            if progress:
                progress(len(risks), frames)
    else:
        ctx = multiprocessing.get_context("spawn")
        with ProcessPoolExecutor(max_workers=workers, mp_context=ctx,
                                 max_tasks_per_child=1) as pool:
            for shard_risks in pool.map(_render_shard, *zip(*jobs, strict=True)):
                risks += shard_risks
                if progress:
                    progress(len(risks), frames)
    risks_arr = np.asarray(risks)
    meta = {
        "kind": "alphaadj-risk-data", "version": DATA_VERSION, "seed": seed, "frames": len(risks),
        "scenes": len(scenes), "poses_per_scene": poses_per_scene, "envs": list(envs),
        "shards": names, "image_shape": [camera.height, camera.width, 3],
        "camera": dc.asdict(camera), "robot_radius": RobotParams().radius,
        "cbf_padding": CbfParams().padding,
        "label": LABEL_DEFINITION, "plan_speed": NominalParams().v_max,
        "course_clearance_m": COURSE_CLEARANCE_M, "geo_features": list(GEO_FEATURES),
        "kinds": list(KINDS), "motions": list(MOTIONS), "context": "h_min (m^2, padded barrier of the closest "
        "obstacle, +inf without obstacles) and v (commanded forward speed, m/s)",
        "scene_rng": f"numpy default_rng([seed, scene_index, {DATA_TAG:#x}])",
        "layouts": "procedural (training.data.random_layout), never the evaluation scenes",
        "role_probabilities": list(ROLE_PROBABILITIES),
        "risk_stats": _risk_stats(risks_arr),
    }
    (out_dir / "metadata.json").write_text(json.dumps(meta, indent=2))
    return meta


def _risk_stats(risks: np.ndarray) -> dict:
    if not len(risks):
        return {}
    return {"mean": float(risks.mean()), "zero_fraction": float(np.mean(risks <= 1e-6)),
            "quantiles_10_50_90": [float(q) for q in np.quantile(risks, [0.1, 0.5, 0.9])]}


def read_metadata(data_dir) -> dict:
    """``metadata.json`` of a risk data folder; ValueError naming what is wrong and the fix."""
    meta_file = Path(data_dir) / "metadata.json"
    if not meta_file.is_file():
        raise ValueError(f"risk data folder {str(data_dir)!r} has no metadata.json; make one with "
                         "`alphaadj make-risk-data --frames N --seed S --out DIR`")
    meta = json.loads(meta_file.read_text())
    if meta.get("kind") != "alphaadj-risk-data" or meta.get("version") != DATA_VERSION:
        raise ValueError(f"{meta_file}: not risk data of version {DATA_VERSION}; regenerate it "
                         "with `alphaadj make-risk-data`")
    return meta


def load_risk_data(data_dir, transform_images: Optional[Callable] = None) -> dict:
    """All shards of ``data_dir`` as arrays, plus ``metadata``.

    ``transform_images`` (e.g. the model's downsampling) is applied shard by
    shard, so full-size frames never all sit in memory at once.
    """
    data_dir = Path(data_dir)
    meta = read_metadata(data_dir)
    parts: dict[str, list] = {}
    for name in meta["shards"]:
        try:
            with np.load(data_dir / name) as z:
                for k in z.files:
                    v = z[k]
                    if k == "images" and transform_images is not None:
                        v = transform_images(v)
                    parts.setdefault(k, []).append(v)
        except (OSError, ValueError, KeyError) as e:
            raise ValueError(f"risk data shard {str(data_dir / name)!r} is unreadable ({e}); "
                             "regenerate the folder with `alphaadj make-risk-data`") from None
    data = {k: np.concatenate(v) for k, v in parts.items()}
    data["metadata"] = meta
    return data


# ---------------------------------------------------------------- the paper's 8 pairs

def paper_pair_frames(scenario_name: str, env: str, *, offsets=(-0.6, -0.3, 0.0, 0.3, 0.6),
                      steps: int = 20, renderer_factory: Optional[RendererFactory] = None,
                      camera: Optional[CameraParams] = None) -> dict:
    """Labelled frames along straight paths from the start toward the goal of a built-in scenario
    (evaluation only: never training data).

    The robot is placed at ``steps`` points per lateral offset (m), heading for the goal, moving
    at PATH_SPEED; time t is the travel time to the point. Poses in contact are skipped.
    """
    if scenario_name not in BUILTIN_SCENARIOS:
        raise ValueError(f"scenario must be one of {BUILTIN_SCENARIOS}, got {scenario_name!r}")
    scenario = load_scenario(scenario_name)
    scenario.env = env
    factory = renderer_factory or default_renderer_factory((camera or CameraParams()).resolved(FRAME_SIZE))
    renderer = factory(scenario, env)
    robot, padding, plan_speed = RobotParams(), CbfParams().padding, NominalParams().v_max
    start, goal = np.asarray(scenario.start[:2]), np.asarray(scenario.goal)
    cols: dict[str, list] = {k: [] for k in ("images", "risk", "h_min", "speed", "pose", "t")}
    for offset in offsets:
        for s in np.linspace(0.0, 1.0, steps, endpoint=False):
            p = start + s * (goal - start) + np.array([0.0, offset])
            t = float(np.linalg.norm(p - start) / PATH_SPEED)
            trig = fired_along_straight_path(scenario, p, t)
            if min_clearance(p, scenario, t, robot.radius, trig) < MIN_CLEARANCE:
                continue
            psi = math.atan2(goal[1] - p[1], goal[0] - p[0])
            pose = np.array([p[0], p[1], psi])
            label = label_frame(pose, PATH_SPEED, scenario, t, trig, robot, padding, plan_speed)
            cols["images"].append(np.asarray(renderer.render(pose, t=t, trigger_times=trig))[..., :3])
            for k, v in (("risk", label.risk), ("h_min", label.h_min), ("speed", PATH_SPEED),
                         ("pose", pose), ("t", t)):
                cols[k].append(v)
    return {k: np.asarray(v, dtype=np.uint8 if k == "images" else np.float64)
            for k, v in cols.items()}
