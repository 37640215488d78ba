"""Training and evaluation frames for the embedded risk model.

``make_risk_data`` renders egocentric frames of randomised scenes (not the
paper's scenarios): 0-5 cylinders of radius 0.2-0.6 m, random heights,
colours, positions and motions (static, sinusoidal in y, linear), in both
environments, seen from several robot poses and speeds per scene. Each frame
is labelled with :func:`geometric_risk` (the oracle's hazard) and carries the
controller's context (h_min, v), as the VLM prompt has it.

On disk: ``shard_NNNNN.npz`` (compressed; ``images`` (N, H, W, 3) uint8 and
per-frame ``risk``, ``h_min``, ``speed``, ``pose``, ``t``, ``env``, ``scene``)
plus ``metadata.json``. Scene k of seed s draws from
``default_rng([s, k, DATA_TAG])``, so different seeds never share a scene.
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

from alphaadj_drake.models.oracle import D_CLEAR, FADE, HALF_FOV, T_HORIZON, geometric_risk
from alphaadj_drake.params import CameraParams, CbfParams, RobotParams
from alphaadj_drake.scenarios.schema import (
    BUILTIN_SCENARIOS,
    ENVIRONMENTS,
    Linear,
    Obstacle,
    Scenario,
    SinusoidY,
    Static,
    load_scenario,
    obstacle_states,
)
from alphaadj_drake.systems.safety_geometry import barrier_values

DATA_VERSION = 1
DATA_TAG = 0x8154
SCENES_PER_SHARD = 20       # one shard per worker process
POSES_PER_SCENE = 10
MIN_CLEARANCE = 0.02        # m: poses closer than this (camera inside a body) are redrawn
PATH_SPEED = 0.4            # m/s: assumed travel speed along the paper-pair paths
LABEL_DEFINITION = (
    "r = max_j w_j r_j (0 without obstacles), the near-term collision hazard of "
    "alphaadj_drake.models.oracle.geometric_risk: clearance m_j = ||c_j - p|| - R_R - R_j, "
    "closing speed s_j = max(0, (v_robot - c_dot_j) . n_j), "
    f"r_clear = clip(1 - m_j / {D_CLEAR}, 0, 1)^2, "
    f"r_ttc = clip(1 - (m_j / s_j) / {T_HORIZON}, 0, 1) (0 when s_j = 0), "
    "r_j = 1 - (1 - r_clear)(1 - r_ttc), w_j = 1 within "
    f"+-{math.degrees(HALF_FOV):.0f} deg of the heading fading to 0 at "
    f"+-{math.degrees(FADE):.0f} deg (1 when overlapping); v_robot = v [cos psi, sin psi]")

# (scenario, env) -> a renderer with .render(pose, t) -> (H, W, 3) uint8
RendererFactory = Callable[[Scenario, str], object]


def default_renderer_factory(camera: Optional[CameraParams] = None) -> RendererFactory:
    from alphaadj_drake.diagrams.scene import FrameRenderer

    return lambda scenario, env: FrameRenderer(scenario, env, camera_params=camera)


@dc.dataclass
class FrameLabel:
    """What a frame is labelled with: the oracle risk and the controller's context."""

    risk: float
    h_min: float
    speed: float


def label_frame(pose, speed: float, scenario: Scenario, t: float,
                robot: RobotParams, padding: float) -> FrameLabel:
    """The oracle label and (h_min, v) context of the robot at ``pose`` moving forward at ``speed``."""
    centers, velocities = obstacle_states(scenario.obstacles, t)
    radii = np.array([ob.radius for ob in scenario.obstacles], dtype=float)
    heading = np.array([math.cos(pose[2]), math.sin(pose[2])])
    risk = geometric_risk(pose, speed * heading, centers, velocities, radii, robot.radius)
    h = barrier_values(pose, centers, radii + robot.radius + padding)
    return FrameLabel(risk, float(np.min(h)) if len(h) else math.inf, float(speed))


def min_clearance(p, scenario: Scenario, t: float, robot_radius: float) -> float:
    centers, _ = obstacle_states(scenario.obstacles, t)
    if not len(centers):
        return math.inf
    radii = np.array([ob.radius for ob in scenario.obstacles])
    return float(np.min(np.linalg.norm(centers - np.asarray(p[:2]), axis=1) - radii - robot_radius))


# ---------------------------------------------------------------- random scenes

def random_scene(rng: np.random.Generator, env: str, name: str,
                 robot_radius: float = 0.3) -> Scenario:
    """0-5 non-overlapping cylinders with random size, colour, position and motion."""
    n = int(rng.integers(0, 6))
    obstacles: list[Obstacle] = []
    for j in range(n):
        for _ in range(50):
            radius = float(rng.uniform(0.2, 0.6))
            c = np.array([rng.uniform(0.5, 10.0), rng.uniform(-2.5, 2.5)])
            clear_of_others = all(np.linalg.norm(c - np.asarray(o.center)) > radius + o.radius + 0.1
                                  for o in obstacles)
            clear_of_ends = all(np.linalg.norm(c - e) > radius + robot_radius + 0.05
                                for e in (np.zeros(2), np.array([10.0, 0.0])))
            if clear_of_others and clear_of_ends:
                break
        else:
            continue
        kind = rng.uniform()
        if kind < 0.5:
            motion = Static()
        elif kind < 0.75:
            motion = SinusoidY(amplitude=float(rng.uniform(0.3, 1.6)),
                               omega=float(rng.uniform(0.3, 1.0)),
                               phase=float(rng.uniform(0.0, 2 * math.pi)))
        else:
            direction = math.pi + rng.normal(0.0, 0.8)      # mostly toward the start
            speed = rng.uniform(0.1, 0.5)
            motion = Linear(velocity=[float(speed * math.cos(direction)),
                                      float(speed * math.sin(direction))])
        obstacles.append(Obstacle(
            name=f"o{j}", center=[float(c[0]), float(c[1])], radius=radius,
            height=float(rng.uniform(0.4, 1.0)),
            color=[float(x) for x in rng.uniform(0.05, 0.95, size=3)], motion=motion))
    return Scenario(name=name, description="randomised training scene", start=[0.0, 0.0, 0.0],
                    goal=[10.0, 0.0], obstacles=obstacles, env=env)


def random_pose(rng: np.random.Generator, scenario: Scenario, t: float,
                robot_radius: float) -> Optional[np.ndarray]:
    """A robot pose: often facing an obstacle at a random clearance and bearing, else wandering.

    None when no pose clear of the obstacles was found.
    """
    centers, _ = obstacle_states(scenario.obstacles, t)
    for _ in range(30):
        if len(centers) and rng.uniform() < 0.6:
            j = int(rng.integers(len(centers)))
            gap = MIN_CLEARANCE + 3.5 * rng.uniform() ** 1.5
            approach = rng.uniform(-math.pi, math.pi) * 0.5          # direction robot -> obstacle
            dist = scenario.obstacles[j].radius + robot_radius + gap
            p = centers[j] - dist * np.array([math.cos(approach), math.sin(approach)])
            psi = approach - rng.uniform(-1.0, 1.0) * math.radians(75.0)
        else:
            p = np.array([rng.uniform(-0.5, 9.5), rng.uniform(-2.0, 2.0)])
            psi = rng.uniform(-math.pi, math.pi) if rng.uniform() < 0.2 else rng.normal(0.0, 0.6)
        if min_clearance(p, scenario, t, robot_radius) >= MIN_CLEARANCE:
            return np.array([p[0], p[1], math.remainder(psi, 2 * math.pi)])
    return None


def random_speed(rng: np.random.Generator) -> float:
    return 0.0 if rng.uniform() < 0.15 else float(rng.uniform(0.05, 0.5))


# ---------------------------------------------------------------- writing

def render_scene_frames(seed: int, scene_idx: int, n_frames: int, envs: Sequence[str],
                        factory: RendererFactory, robot: RobotParams, padding: float) -> dict:
    """Exactly ``n_frames`` labelled frames of random scene ``scene_idx`` of ``seed``, as columns."""
    rng = np.random.default_rng([seed, scene_idx, DATA_TAG])
    env = envs[scene_idx % len(envs)]
    scenario = random_scene(rng, env, f"rand_s{seed}_k{scene_idx}", robot.radius)
    renderer = factory(scenario, env)
    rows = []
    for _ in range(50 * n_frames):
        if len(rows) == n_frames:
            break
        t = float(rng.uniform(0.0, 15.0))
        pose = random_pose(rng, scenario, t, robot.radius)
        if pose is None:
            continue
        speed = random_speed(rng)
        label = label_frame(pose, speed, scenario, t, robot, padding)
        image = np.asarray(renderer.render(pose, t=t))[..., :3].astype(np.uint8)
        rows.append({"images": image, "risk": np.float32(label.risk),
                     "h_min": np.float32(label.h_min), "speed": np.float32(speed),
                     "pose": pose.astype(np.float32), "t": np.float32(t),
                     "env": np.int8(ENVIRONMENTS.index(env)), "scene": np.int32(scene_idx)})
    if len(rows) < n_frames:
        raise RuntimeError(f"scene {scene_idx} of seed {seed}: no free robot pose found")
    return {k: np.stack([r[k] for r in rows]) for k in rows[0]}


def _render_shard(seed: int, scenes: list[tuple[int, int]], envs: Sequence[str], out_file: str,
                  camera: dict, factory: Optional[RendererFactory] = None) -> list[float]:
    """Render (scene index, frame count) pairs into one compressed shard; returns the labels."""
    factory = factory or default_renderer_factory(CameraParams(**camera))
    robot, padding = RobotParams(), CbfParams().padding
    parts = [render_scene_frames(seed, k, n, envs, factory, robot, padding) for k, n in scenes]
    cols = {k: np.concatenate([p[k] for p in parts]) for k in parts[0]}
    np.savez_compressed(out_file, **cols)
    return cols["risk"].astype(float).tolist()


def make_risk_data(frames: int, seed: int, out_dir, *, poses_per_scene: int = POSES_PER_SCENE,
                   envs: Sequence[str] = ENVIRONMENTS, scenes_per_shard: int = SCENES_PER_SHARD,
                   workers: int = 1, renderer_factory: Optional[RendererFactory] = None,
                   camera: Optional[CameraParams] = None,
                   progress: Optional[Callable[[int, int], None]] = None) -> dict:
    """Render ``frames`` labelled frames of randomised scenes into ``out_dir``; returns the metadata.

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
    camera = (camera or CameraParams()).resolved()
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
        "label": LABEL_DEFINITION, "context": "h_min (m^2, padded barrier of the closest "
        "obstacle, +inf without obstacles) and v (commanded forward speed, m/s)",
        "scene_rng": f"numpy default_rng([seed, scene_index, {DATA_TAG:#x}])",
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
    """Labelled frames along straight paths from the start toward the goal of a built-in scenario.

    The robot is placed at ``steps`` points per lateral offset (m), heading for the goal, moving
    at PATH_SPEED; time t is the travel time to the point. Poses in contact are skipped.
    """
    if scenario_name not in BUILTIN_SCENARIOS:
        raise ValueError(f"scenario must be one of {BUILTIN_SCENARIOS}, got {scenario_name!r}")
    scenario = load_scenario(scenario_name)
    scenario.env = env
    factory = renderer_factory or default_renderer_factory(camera or CameraParams())
    renderer = factory(scenario, env)
    robot, padding = RobotParams(), CbfParams().padding
    start, goal = np.asarray(scenario.start[:2]), np.asarray(scenario.goal)
    cols: dict[str, list] = {k: [] for k in ("images", "risk", "h_min", "speed", "pose", "t")}
    for offset in offsets:
        for s in np.linspace(0.0, 1.0, steps, endpoint=False):
            p = start + s * (goal - start) + np.array([0.0, offset])
            t = float(np.linalg.norm(p - start) / PATH_SPEED)
            if min_clearance(p, scenario, t, robot.radius) < MIN_CLEARANCE:
                continue
            psi = math.atan2(goal[1] - p[1], goal[0] - p[0])
            pose = np.array([p[0], p[1], psi])
            label = label_frame(pose, PATH_SPEED, scenario, t, robot, padding)
            cols["images"].append(np.asarray(renderer.render(pose, t=t))[..., :3])
            for k, v in (("risk", label.risk), ("h_min", label.h_min), ("speed", PATH_SPEED),
                         ("pose", pose), ("t", t)):
                cols[k].append(v)
    return {k: np.asarray(v, dtype=np.uint8 if k == "images" else np.float64)
            for k, v in cols.items()}
