"""Does seeing motion help the embedded risk model? One frame against two stacked frames.

    python3 benchmarks/motion_frames.py [--scenes 400] [--heldout-scenes 100] [--epochs 8]

Renders training layouts (``training.data.random_layout``; seed 11 for training, 12 held out,
streams disjoint from the shipped model's data) at random corridor poses, as
``make-risk-data`` does, and with each frame the frame ``--dt`` seconds earlier: the robot
back along its straight path from the start at its mean speed, every obstacle where it was then
(the same trigger times; only the current pose is checked to be clear of the obstacles, as in
``make-risk-data``). The label is the shipped one (the predictive oracle). Then it trains the
shipped architecture twice with the same seed, batches, epochs and augmentation (the 6-channel
first layer's initialisation draws from the same generator, so dropout masks differ):

- *one frame*: the current frame, 3 channels (the shipped input);
- *two frames*: the earlier and the current frame stacked, 6 channels.

It prints held-out MAE, Spearman rho and the AUROC of r for "on a collision course within the
label's horizon", over all frames and split by what the obstacle that sets the label does (it
moves in the frame pair, or it stands). The auxiliary kind head of ``train-risk`` is left out
of both, so the only difference is the input.
"""

from __future__ import annotations

import argparse
import math
import os
import time

os.environ.setdefault("HF_HUB_OFFLINE", "1")
os.environ.setdefault("OMP_NUM_THREADS", "1")

import numpy as np  # noqa: E402

TRAIN_SEED, HELDOUT_SEED = 11, 12
POSES_PER_SCENE = 20


def _previous_pose(scenario, pose, t: float, dt: float):
    """The pose ``dt`` earlier on the straight path from the start (random_capture's model)."""
    start = np.asarray(scenario.start[:2], float)
    p = np.asarray(pose[:2], float)
    run = np.linalg.norm(p - start)
    if run < 1e-9 or t <= 0.0:
        return np.array(pose, float)
    back = min(run, run / t * dt)
    q = p - back * (p - start) / run
    return np.array([q[0], q[1], pose[2]])


def render_scene(task):
    """Frame pairs and labels of layout ``k`` of ``seed`` (columns)."""
    from alphaadj_drake.params import CbfParams, NominalParams, RobotParams
    from alphaadj_drake.scenarios.schema import ENVIRONMENTS, ObstacleMotion
    from alphaadj_drake.training import data as td

    seed, k, dt = task
    rng = np.random.default_rng([seed, k, td.DATA_TAG])
    env = ENVIRONMENTS[k % len(ENVIRONMENTS)]
    robot = RobotParams()
    scenario = td.random_layout(rng, env, f"motion_s{seed}_k{k}", robot)
    renderer = td.default_renderer_factory(
        td.CameraParams().resolved(td.FRAME_SIZE))(scenario, env)
    motion = ObstacleMotion(scenario.obstacles) if scenario.obstacles else None
    rows = []
    for pose, t, trig, speed, label in td.labelled_captures(
            rng, scenario, POSES_PER_SCENE, robot, CbfParams().padding, NominalParams().v_max):
        t_prev = max(0.0, t - dt)
        image = np.asarray(renderer.render(pose, t=t, trigger_times=trig))[..., :3]
        prev = np.asarray(renderer.render(_previous_pose(scenario, pose, t, dt), t=t_prev,
                                          trigger_times=trig))[..., :3]
        moving = False
        if label.top_obstacle >= 0 and motion is not None:
            now, _ = motion.states(t, trig)
            then, _ = motion.states(t_prev, trig)
            moving = bool(np.linalg.norm(now[label.top_obstacle] - then[label.top_obstacle])
                          > 1e-3)
        rows.append({"image": image.astype(np.uint8), "prev": prev.astype(np.uint8),
                     "risk": np.float32(label.risk), "h_min": np.float32(label.h_min),
                     "speed": np.float32(speed), "scene": np.int32(k),
                     "course": bool(label.m_min_ahead < td.COURSE_CLEARANCE_M),
                     "top": np.int8(label.top_obstacle), "moving": moving})
    return {key: np.stack([r[key] for r in rows]) for key in rows[0]} if rows else None


def make_data(seed: int, scenes: int, dt: float, jobs: int) -> dict:
    from alphaadj_drake.experiments.pool import map_unordered

    parts = {}
    for item, out, error in map_unordered(render_scene, [(seed, k, dt) for k in range(scenes)],
                                          jobs=jobs, threads=1):
        if error is not None:
            raise error
        if out is not None:
            parts[item[1]] = out
    ordered = [parts[k] for k in sorted(parts)]
    return {key: np.concatenate([p[key] for p in ordered]) for key in ordered[0]}


def _inputs(d: dict, frames: int):
    import torch

    from alphaadj_drake.models import embedded as emb

    x = emb.preprocess_images(d["image"])
    if frames == 2:
        x = torch.cat([emb.preprocess_images(d["prev"]), x], dim=1)
    return x, emb.context_features(d["h_min"], d["speed"]), torch.from_numpy(d["risk"])


def make_net(frames: int):
    import torch

    from alphaadj_drake.models import embedded as emb

    net = emb.RiskNet()
    if frames == 2:
        first = net.features[0][0]
        net.features[0][0] = torch.nn.Conv2d(3 * frames, first.out_channels, 3, stride=2,
                                             padding=1, bias=False)
    return net


def train_and_score(train: dict, held: dict, frames: int, epochs: int, seed: int) -> dict:
    import torch

    from alphaadj_drake.training.baseline import auroc
    from alphaadj_drake.training.train import _augment, metrics, predict, risk_loss

    torch.manual_seed(seed)
    gen = torch.Generator().manual_seed(seed)
    x, ctx, y = _inputs(train, frames)
    net = make_net(frames)
    batch = 128
    steps = max(1, len(y) // batch)
    opt = torch.optim.AdamW(net.parameters(), lr=3e-3, weight_decay=1e-4)
    sched = torch.optim.lr_scheduler.OneCycleLR(opt, max_lr=3e-3, total_steps=epochs * steps,
                                                pct_start=0.15)
    started = time.perf_counter()
    for _ in range(epochs):
        net.train()
        order = torch.randperm(len(y), generator=gen)
        for b in range(steps):
            idx = order[b * batch:(b + 1) * batch]
            loss = risk_loss(net.logits(_augment(x[idx], gen), ctx[idx]), y[idx])
            opt.zero_grad(set_to_none=True)
            loss.backward()
            opt.step()
            sched.step()
    hx, hctx, hy = _inputs(held, frames)
    r = predict(net, hx, hctx)
    out = {"seconds": time.perf_counter() - started}
    groups = {"all": np.ones(len(hy), bool), "setter moves": held["moving"],
              "setter stands": (held["top"] >= 0) & ~held["moving"]}
    for name, mask in groups.items():
        m = metrics(r[mask], hy.numpy()[mask])
        course = held["course"][mask]
        m["auroc"] = auroc(r[mask], course) if 0 < course.sum() < len(course) else math.nan
        out[name] = m
    return out


def main(argv=None) -> int:
    import torch

    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--scenes", type=int, default=400, help="training layouts (20 poses each)")
    parser.add_argument("--heldout-scenes", type=int, default=100)
    parser.add_argument("--epochs", type=int, default=8)
    parser.add_argument("--dt", type=float, default=0.5, help="s between the two frames")
    parser.add_argument("--jobs", type=int, default=2)
    parser.add_argument("--train-seeds", default="0",
                        help="comma-separated training seeds; each trains both models")
    args = parser.parse_args(argv)
    for name in ("scenes", "heldout_scenes", "epochs", "jobs"):
        if getattr(args, name) < 1:
            parser.error(f"--{name.replace('_', '-')} must be >= 1")
    try:
        seeds = [int(s) for s in args.train_seeds.split(",") if s.strip()]
    except ValueError:
        parser.error(f"--train-seeds must be comma-separated ints, got {args.train_seeds!r}")
    if not seeds or min(seeds) < 0:
        parser.error("--train-seeds needs at least one seed >= 0")
    if not 0.0 < args.dt <= 2.0:
        parser.error("--dt must be in (0, 2] s")
    torch.set_num_threads(args.jobs)
    started = time.perf_counter()
    train = make_data(TRAIN_SEED, args.scenes, args.dt, args.jobs)
    held = make_data(HELDOUT_SEED, args.heldout_scenes, args.dt, args.jobs)
    print(f"data: {len(train['risk'])} training frame pairs, {len(held['risk'])} held out "
          f"({held['moving'].sum()} whose label-setting obstacle moves), dt {args.dt} s, "
          f"{time.perf_counter() - started:.0f} s")
    print("| input | training seed | frames | MAE | Spearman rho | AUROC (collision course) | "
          "train s |")
    print("| --- | --- | --- | --- | --- | --- | --- |")
    for seed in seeds:
        for f in (1, 2):
            res = train_and_score(train, held, f, args.epochs, seed)
            for group in ("all", "setter moves", "setter stands"):
                m = res[group]
                print(f"| {'one frame' if f == 1 else 'two frames'} | {seed} | {group} "
                      f"(n {m['n']}) | {m['mae']:.3f} | {m['spearman']:.3f} | "
                      f"{m['auroc']:.3f} | {res['seconds']:.0f} |", flush=True)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
