"""Train and evaluate the embedded risk model on frames from :mod:`alphaadj_drake.training.data`.

``train`` is seeded: the same data, seed and thread count give the same
weights. It holds out a fraction of the training folder's scenes for model
selection, and can score a second folder made with another seed (scenes that
training never saw) and the paper's 8 (scenario, environment) pairs; all of
it goes into the model card written next to the weights.
"""

from __future__ import annotations

import copy
import json
import math
import os
import time
from collections.abc import Callable
from pathlib import Path

import numpy as np
import torch
import torch.nn.functional as F
from scipy.stats import spearmanr

from alphaadj_drake.models import embedded as emb
from alphaadj_drake.models.oracle import PREDICT_HORIZON_S
from alphaadj_drake.params import CameraParams
from alphaadj_drake.scenarios.schema import (
    BUILTIN_SCENARIOS,
    ENVIRONMENTS,
    KINDS,
    MOVING_KINDS,
    STATIC_KINDS,
)
from alphaadj_drake.training.baseline import auroc, course_comparison
from alphaadj_drake.training.data import (
    COURSE_CLEARANCE_M,
    GEO_FEATURES,
    LABEL_DEFINITION,
    ROLE_PROBABILITIES,
    load_risk_data,
    paper_pair_frames,
    read_metadata,
)

EVAL_BATCH = 256
POSITIVE = 1e-4            # a label above this counts as "some hazard" for the gate
KIND_LOSS_WEIGHT = 0.5     # the auxiliary kind loss (cross-entropy) beside the risk loss


def _downsample(images: np.ndarray) -> np.ndarray:
    return emb.preprocess_images(images).numpy()


def load_training_arrays(data_dir) -> dict:
    """A risk data folder as model-ready tensors: x (N,3,h,w) uint8, ctx (N,3), y (N,), scene,
    env, and the baseline's geometry ``geo`` and ``course`` (on a collision course)."""
    d = load_risk_data(data_dir, transform_images=_downsample)
    course_m = d["metadata"].get("course_clearance_m", COURSE_CLEARANCE_M)
    return {"x": torch.from_numpy(d["images"]),
            "ctx": emb.context_features(d["h_min"], d["speed"]),
            "y": torch.from_numpy(d["risk"].astype(np.float32)),
            "scene": d["scene"], "env": d["env"], "metadata": d["metadata"],
            "geo": d["geo"].astype(np.float64), "course": d["m_min_ahead"] < course_m,
            "top_motion": d["top_motion"], "top_kind": d["top_kind"],
            "near_kind": d.get("near_kind", np.full(len(d["risk"]), -1, np.int8))}


def metrics(pred: np.ndarray, label: np.ndarray) -> dict:
    """MAE and Spearman rho (NaN when either side is constant)."""
    pred, label = np.asarray(pred, float), np.asarray(label, float)
    if not len(pred):
        return {"n": 0, "mae": math.nan, "spearman": math.nan}
    constant = np.ptp(pred) == 0 or np.ptp(label) == 0
    rho = math.nan if constant else float(spearmanr(pred, label).statistic)
    return {"n": int(len(pred)), "mae": float(np.mean(np.abs(pred - label))), "spearman": rho}


def predict(net: emb.RiskNet, x: torch.Tensor, ctx: torch.Tensor) -> np.ndarray:
    net.eval()
    out = []
    with torch.inference_mode():
        for i in range(0, len(x), EVAL_BATCH):
            out.append(net(x[i:i + EVAL_BATCH], ctx[i:i + EVAL_BATCH]))
    return torch.cat(out).numpy() if out else np.zeros(0)


def _augment(x: torch.Tensor, gen: torch.Generator) -> torch.Tensor:
    """Mirror half the frames left-right (the label is symmetric) and jitter brightness."""
    flip = torch.rand(len(x), generator=gen) < 0.5
    x = torch.where(flip[:, None, None, None], x.flip(3), x)
    gain = 0.85 + 0.3 * torch.rand(len(x), 1, 1, 1, generator=gen)
    return (x.float() * gain).round_().clamp_(0, 255).to(torch.uint8)


def risk_loss(logits: torch.Tensor, y: torch.Tensor) -> torch.Tensor:
    """BCE of r = sigmoid(a) sigmoid(b) against the soft label, plus BCE of the gate b against
    label > POSITIVE."""
    log_r = F.logsigmoid(logits[:, 0]) + F.logsigmoid(logits[:, 1])
    log_1mr = torch.log1p(-torch.exp(log_r).clamp(max=1.0 - 1e-6))
    value = -(y * log_r + (1.0 - y) * log_1mr).mean()
    gate = F.binary_cross_entropy_with_logits(logits[:, 1], (y > POSITIVE).float())
    return value + gate


def split_by_scene(scene: np.ndarray, val_fraction: float, seed: int):
    """Train / validation indices with whole scenes on one side."""
    scenes = np.unique(scene)
    rng = np.random.default_rng([seed, 0xC0DE])
    n_val = int(round(val_fraction * len(scenes))) if len(scenes) > 1 else 0
    val_scenes = set(rng.permutation(scenes)[:n_val].tolist())
    is_val = np.array([s in val_scenes for s in scene])
    return np.flatnonzero(~is_val), np.flatnonzero(is_val)


def train(data_dir, out_file, *, epochs: int = 30, seed: int = 0, batch_size: int = 128,
          lr: float = 3e-3, weight_decay: float = 1e-4, val_fraction: float = 0.15,
          heldout_dir=None, paper_pairs: bool = False, probe_kinds: bool = False,
          threads: int = 2, log: Callable[[str], None] = print) -> dict:
    """Train on ``data_dir``; write ``out_file`` (.safetensors), a model card (.md) and a .json.
    ``paper_pairs`` and ``probe_kinds`` also score the paper's pairs and the kind probe
    (kind_probe: ~42 frames rendered) into the card.

    Returns the summary (history, metrics, files) that also goes into the card.
    """
    for name, v, low in (("epochs", epochs, 1), ("batch_size", batch_size, 2), ("threads", threads, 1)):
        if not isinstance(v, int) or v < low:
            raise ValueError(f"{name} must be an int >= {low}, got {v!r}")
    if not isinstance(seed, int) or seed < 0:
        raise ValueError(f"seed must be an int >= 0, got {seed!r}")
    if not 0.0 <= val_fraction < 1.0:
        raise ValueError(f"val_fraction must be in [0, 1), got {val_fraction!r}")
    out_file = Path(out_file)
    if out_file.suffix != ".safetensors":
        raise ValueError(f"out file must end in .safetensors, got {str(out_file)!r}")
    out_file.parent.mkdir(parents=True, exist_ok=True)
    t_start = time.perf_counter()
    threads_before = torch.get_num_threads()
    torch.set_num_threads(threads)
    torch.manual_seed(seed)
    gen = torch.Generator().manual_seed(seed)

    data = load_training_arrays(data_dir)
    tr, va = split_by_scene(data["scene"], val_fraction, seed)
    if len(tr) < batch_size:
        batch_size = max(2, len(tr))
    log(f"data {data_dir}: {len(data['y'])} frames, train {len(tr)}, val {len(va)} "
        f"(scene-held-out), loaded in {time.perf_counter() - t_start:.1f} s")

    net = emb.RiskNet()
    # Training only (not saved): the kind of the nearest obstacle from the image embedding, so the
    # features must tell a person from a crate; the risk head then learns what the kind implies.
    kind_head = torch.nn.Linear(emb.HIDDEN, len(KINDS) + 1)
    kind_target = torch.from_numpy(data["near_kind"].astype(np.int64) + 1)
    opt = torch.optim.AdamW([*net.parameters(), *kind_head.parameters()], lr=lr,
                            weight_decay=weight_decay)
    steps_per_epoch = max(1, len(tr) // batch_size)
    sched = torch.optim.lr_scheduler.OneCycleLR(opt, max_lr=lr, total_steps=epochs * steps_per_epoch,
                                                pct_start=0.15)
    x, ctx, y = data["x"], data["ctx"], data["y"]
    history, best, best_state, best_epoch = [], None, None, 0
    for epoch in range(epochs):
        net.train()
        order = torch.from_numpy(tr)[torch.randperm(len(tr), generator=gen)]
        losses = []
        for b in range(steps_per_epoch):
            idx = order[b * batch_size:(b + 1) * batch_size]
            embedding = net.embedding(_augment(x[idx], gen))
            loss = risk_loss(net.head_logits(embedding, ctx[idx]), y[idx]) + \
                KIND_LOSS_WEIGHT * F.cross_entropy(kind_head(embedding), kind_target[idx])
            opt.zero_grad(set_to_none=True)
            loss.backward()
            opt.step()
            sched.step()
            losses.append(loss.item())
        row = {"epoch": epoch + 1, "train_loss": float(np.mean(losses))}
        if len(va):
            m = metrics(predict(net, x[va], ctx[va]), y[va].numpy())
            row.update(val_mae=m["mae"], val_spearman=m["spearman"])
        history.append(row)
        log("  ".join(f"{k} {v:.4f}" if isinstance(v, float) else f"{k} {v}" for k, v in row.items()))
        # The best validation Spearman rho (then MAE); without a validation split, the last epoch.
        score = (row["val_spearman"], -row["val_mae"]) if len(va) else (epoch, 0.0)
        if not all(math.isfinite(v) for v in score):
            score = (-math.inf, -math.inf)
        if best is None or score >= best:
            best, best_state, best_epoch = score, copy.deepcopy(net.state_dict()), epoch + 1
    net.load_state_dict(best_state)
    net.eval()
    train_s = time.perf_counter() - t_start

    summary = {
        "data": {k: data["metadata"].get(k) for k in ("seed", "frames", "scenes", "envs",
                                                       "risk_stats", "poses_per_scene")},
        "data_dir": str(data_dir),
        "training": {"epochs": epochs, "seed": seed, "batch_size": batch_size, "lr": lr,
                     "weight_decay": weight_decay, "threads": threads, "loss": "BCE of r on the soft label + BCE of the gate on label > 1e-4 + "
                     f"{KIND_LOSS_WEIGHT} x cross-entropy of an auxiliary head (training only) "
                     "that reads the nearest obstacle's kind (or none) from the image embedding",
                     "augmentation": "left-right mirror, brightness x U(0.85, 1.15), dropout "
                                     f"{emb.DROPOUT} on the flattened map",
                     "selection": "epoch with the highest validation Spearman rho",
                     "selected_epoch": best_epoch, "seconds": round(train_s, 1)},
        "history": history,
        "metrics": {},
    }
    if len(va):
        summary["metrics"]["validation (held-out scenes of the training seed; selects the epoch)"] = metrics(
            predict(net, x[va], ctx[va]), y[va].numpy())
    emb.save_weights(net, out_file, {"train_seed": seed, "data_seed": data["metadata"].get("seed"),
                                     "epochs": epochs})
    torch.set_num_threads(threads_before)
    if heldout_dir is not None:
        summary["heldout_dir"] = str(heldout_dir)
        held = read_metadata(heldout_dir)
        summary["heldout_data"] = {k: held.get(k) for k in ("seed", "frames", "scenes",
                                                            "poses_per_scene", "risk_stats")}
        if held.get("seed") == data["metadata"].get("seed"):
            log(f"warning: held-out folder {heldout_dir} has the training seed; its scenes are "
                "the training scenes")
        fused = None
        if len(va):
            fused = (data["geo"][va], data["course"][va], predict(net, x[va], ctx[va]))
        held_m = evaluate(out_file, heldout_dir,
                          baseline_train=(data["geo"][tr], data["course"][tr]), fused_fit=fused)
        summary["collision_course"] = held_m.pop("collision_course")
        summary["metrics"]["held-out seed"] = held_m
    if paper_pairs:
        summary["paper_pairs"] = evaluate_paper_pairs(out_file)
    if probe_kinds:
        summary["kind_probe"] = kind_probe(out_file)
    summary["weights_bytes"] = os.path.getsize(out_file)
    summary["latency_ms_1_thread"] = measure_latency(out_file, size=emb.EmbeddedRiskModel.image_size)
    summary["latency_ms_1_thread_320x240"] = measure_latency(out_file)
    write_model_card(out_file, summary)
    log(f"wrote {out_file} ({summary['weights_bytes']} bytes) and its model card in "
        f"{time.perf_counter() - t_start:.1f} s")
    return summary


def evaluate(weights, data_dir, *, baseline_train: tuple | None = None,
             fused_fit: tuple | None = None) -> dict:
    """MAE and Spearman rho of ``weights`` (None: the shipped ones) on a risk data folder, overall
    and per environment, and the AUROC of r for "on a collision course".

    ``baseline_train`` (geo, course) of training frames: also fit the geometry-only logistic
    baselines there and score them on this folder (``collision_course``); ``fused_fit``
    (geo, course, r) of frames the model did not train on: also geometry + r fitted there.
    """
    net, _ = emb.load_net(weights)
    data = load_training_arrays(data_dir)
    pred = predict(net, data["x"], data["ctx"])
    y = data["y"].numpy()
    out = metrics(pred, y)
    out["data_seed"] = data["metadata"].get("seed")
    out["by_env"] = {env: metrics(pred[data["env"] == i], y[data["env"] == i])
                     for i, env in enumerate(ENVIRONMENTS) if np.any(data["env"] == i)}
    out["course_auroc"] = auroc(pred, data["course"])
    if baseline_train is not None:
        geo = data["geo"]
        standing = geo[:, GEO_FEATURES.index("obstacle_speed")] < 1e-6
        may_move = np.isin(data["near_kind"], [KINDS.index(k) for k in MOVING_KINDS])
        subsets = {"nearest obstacle standing still": standing,
                   "nearest: a standing person / cart / forklift": standing & may_move,
                   "nearest: a standing static kind or cylinder": standing & ~may_move
                   & (data["near_kind"] >= 0),
                   **{env: data["env"] == i for i, env in enumerate(ENVIRONMENTS)}}
        out["collision_course"] = course_comparison(*baseline_train, geo, data["course"], pred,
                                                    subsets, fused_fit=fused_fit)
    return out


def evaluate_paper_pairs(weights, *, renderer_factory=None, steps: int = 20) -> dict:
    """Metrics on straight-path frames of the paper's 4 scenarios x 2 environments, and pooled."""
    net, _ = emb.load_net(weights)
    pairs, all_pred, all_y = {}, [], []
    for name in BUILTIN_SCENARIOS:
        for env in ENVIRONMENTS:
            f = paper_pair_frames(name, env, steps=steps, renderer_factory=renderer_factory)
            pred = predict(net, emb.preprocess_images(f["images"]),
                           emb.context_features(f["h_min"], f["speed"]))
            pairs[f"{name}/{env}"] = metrics(pred, f["risk"])
            all_pred.append(pred)
            all_y.append(f["risk"])
    pairs["pooled"] = metrics(np.concatenate(all_pred), np.concatenate(all_y))
    return pairs


# The kind probe: one standing obstacle at each place (robot at the origin heading for a goal at
# (10, 0), v = 0.4 m/s), drawn as each kind with the same footprint, so only the look differs.
PROBE_PLACES = ((2.5, 1.2), (3.5, 1.0), (2.0, 0.9))
PROBE_GROUPS = ((0.35, ("cylinder", "column", "crate", "person", "cart")),
                (0.5, ("pallet", "forklift")))


def kind_probe(weights, *, renderer_factory=None) -> dict:
    """{env: {"x,y r=R": {kind: r}}} and, per env, the mean r of the kinds that may move minus
    that of the static kinds (pallet, crate, column) at the same places
    (``may_move_minus_static``)."""
    from alphaadj_drake.params import CbfParams, RobotParams
    from alphaadj_drake.scenarios.schema import Obstacle, Scenario
    from alphaadj_drake.systems.safety_geometry import barrier_values
    from alphaadj_drake.training.data import FRAME_SIZE, default_renderer_factory

    model = emb.EmbeddedRiskModel.load(weights, num_threads=1)
    factory = renderer_factory or default_renderer_factory(CameraParams().resolved(FRAME_SIZE))
    pose = np.zeros(3)
    grown = RobotParams().radius + CbfParams().padding
    out: dict = {}
    for env in ENVIRONMENTS:
        rows, gaps = {}, []
        for radius, kinds in PROBE_GROUPS:
            for x, y in PROBE_PLACES:
                h = float(barrier_values(pose, np.array([[x, y]]), np.array([radius + grown]))[0])
                row = {}
                for kind in kinds:
                    scene = Scenario(name="probe", goal=[10.0, 0.0], env=env, obstacles=[
                        Obstacle(name="o", center=[x, y], radius=radius, kind=kind)])
                    image = np.asarray(factory(scene, env).render(
                        pose, t=0.0, trigger_times=np.array([np.inf])))[..., :3]
                    row[kind] = float(model.predict(image, h, 0.4)[0])
                rows[f"{x:g},{y:g} r={radius:g}"] = row
                moving = [v for k, v in row.items() if k in MOVING_KINDS]
                # The plain cylinder is neither: in training it stands or moves (sinusoid).
                static = [v for k, v in row.items() if k in STATIC_KINDS]
                gaps.append(float(np.mean(moving) - np.mean(static)))
        out[env] = {"places": rows, "may_move_minus_static": float(np.mean(gaps))}
    return out


def measure_latency(weights, repeats: int = 200, size: tuple = (320, 240)) -> dict:
    """Median and p95 of EmbeddedRiskModel.estimate on a ``size`` (width, height) frame, one
    thread (a figure, not a test)."""
    from alphaadj_drake.models.base import RiskQuery

    threads_before = torch.get_num_threads()
    model = emb.EmbeddedRiskModel.load(weights, num_threads=1)
    rng = np.random.default_rng(0)
    q = RiskQuery(image=rng.integers(0, 256, (size[1], size[0], 3), dtype=np.uint8), h_min=2.0,
                  speed=0.4, t_capture=0.0)
    for _ in range(20):
        model.estimate(q)
    ms = [model.estimate(q).latency_ms["total"] for _ in range(repeats)]
    torch.set_num_threads(threads_before)
    return {"median": float(np.median(ms)), "p95": float(np.percentile(ms, 95))}


def camera_half_fov_deg(camera: CameraParams | None = None) -> float:
    """Horizontal half field of view of the default camera, degrees."""
    return math.degrees((camera or CameraParams()).horizontal_fov_rad() / 2.0)


def _fmt(m: dict) -> str:
    return f"| {m['n']} | {m['mae']:.3f} | {m['spearman']:.3f} |"


def _course_table(course: dict) -> list[str]:
    """Rows: the scores; columns: the held-out subsets (n frames, of which on course)."""
    subsets = list(course)
    names = [k for k in course[subsets[0]] if k not in ("n", "positives")]
    lines = ["| AUROC | " + " | ".join(f"{sub} (n {course[sub]['n']}, on course "
                                       f"{course[sub]['positives']})" for sub in subsets) + " |",
             "| --- " * (len(subsets) + 1) + "|"]
    for name in names:
        lines.append(f"| {name} | " + " | ".join(f"{course[sub][name]:.3f}" for sub in subsets)
                     + " |")
    return lines


def write_model_card(out_file: Path, summary: dict) -> None:
    """``<out>.md`` (the card) and ``<out>.json`` (the same figures, machine-readable)."""
    out_file = Path(out_file)
    out_file.with_suffix(".json").write_text(json.dumps(summary, indent=2, default=float))
    d, tr = summary["data"], summary["training"]
    lat, lat_big = summary["latency_ms_1_thread"], summary.get("latency_ms_1_thread_320x240")
    w, h = emb.EmbeddedRiskModel.image_size
    roles = ROLE_PROBABILITIES
    lines = [
        f"# Embedded RGB risk model ({emb.ARCH} v{emb.ARCH_VERSION})",
        "",
        "The default `--risk embedded` estimator of alphaadj-drake: a small CNN that reads the "
        "robot's egocentric RGB frame and the controller's context (h_min, v) and returns a "
        "collision risk r in [0, 1]. It is trained to predict a privileged, future-aware label "
        "(the predictive oracle, which knows how every obstacle will move); it is not the "
        "paper's VLM, and is the baseline a VLM must beat.",
        "",
        "## Model",
        f"- Input: the frame, area-downsampled inside the model to {emb.INPUT_W}x{emb.INPUT_H} "
        "(the loop renders that size, so no resize); context tanh(h_min/2), tanh(h_min/10) "
        f"(h_min in m^2; inf/NaN read as {emb.H_FAR}) and v/{emb.V_REF} clipped to [0, 2]. "
        "One frame: motion is not seen, the obstacle's kind (its look) is the cue.",
        f"- Network: 4 conv3x3 stride-2 blocks {list(emb.WIDTHS)} + BatchNorm + ReLU, "
        f"flattened map -> {emb.HIDDEN}, concatenated with the context -> {emb.HIDDEN} -> "
        "two logits (a, b), r = sigmoid(a) sigmoid(b): b is a gate trained on label > 0.",
        f"- Weights: `{out_file.name}`, {summary['weights_bytes']} bytes (float32 safetensors).",
        f"- Inference, one CPU thread: {w}x{h} frame median {lat['median']:.2f} ms, p95 "
        f"{lat['p95']:.2f} ms"
        + (f"; 320x240 frame median {lat_big['median']:.2f} ms, p95 {lat_big['p95']:.2f} ms"
           if lat_big else "")
        + " (measured at training time; `python benchmarks/bench_embedded.py` re-measures).",
        "",
        "## Label",
        LABEL_DEFINITION + ". Robot radius 0.3 m; the same quantity `--risk oracle_predictive` "
        "gives in the loop.",
        "",
        "## Data",
        f"- Training folder `{summary['data_dir']}`: seed {d['seed']}, {d['frames']} frames "
        f"({w}x{h}) of {d['scenes']} procedural layouts ({d['poses_per_scene']} robot poses "
        f"each) in {', '.join(d['envs'] or [])}; risk stats {d['risk_stats']}.",
        "- Layouts (`training.data.random_layout`, never the evaluation scenes of scenarios/ "
        "or scenarios/semantic/): an aisle from (0, 0) to (L, 0), L 8-11 m, 0-6 obstacles, each "
        "one of (`training.data.ROLE_PROBABILITIES`): a static kind (pallet, crate, column; in "
        f"the aisle 30%, or 0.9-2.2 m beside it, where the movers stand) {roles[0]:.0%}; a plain cylinder, static or sinusoidal in y, "
        f"{roles[1]:.0%}; a person, cart or forklift that stands forever {roles[2]:.0%}; one that "
        "is !Triggered (trigger distance 1.2-3.2 m) to cross the aisle from its edge at "
        f"0.25-0.5 m/s {roles[3]:.0%}; one moving Linear at 0.1-0.45 m/s {roles[4]:.0%}.",
        "- Robot poses on the corridor: 0-97% of the way, lateral N(0, 0.5) m clipped to "
        "+-1.6 m, heading to the goal + N(0, 0.35) rad, speed 0-0.5 m/s; the robot drove "
        "there straight from the start at a mean 0.2-0.5 m/s, and every !Triggered obstacle "
        "fired where that path reached it (checked each control step), so the frame shows it "
        "where it is.",
        "- Context as the VLM prompt has it: h_min (padded barrier, padding 0.1 m) and v.",
        "",
        "## Training",
        f"- {tr['epochs']} epochs, seed {tr['seed']}, batch {tr['batch_size']}, AdamW lr "
        f"{tr['lr']} one-cycle, weight decay {tr['weight_decay']}, {tr['loss']}, "
        f"augmentation: {tr['augmentation']}; {tr['selection']} (epoch {tr['selected_epoch']}); "
        f"{tr['threads']} threads, {tr['seconds']} s.",
        "",
        "## Metrics",
        "| frames | n | MAE | Spearman rho |",
        "| --- | --- | --- | --- |",
    ]
    for name, m in summary["metrics"].items():
        lines.append(f"| {name} " + _fmt(m))
        for env, me in m.get("by_env", {}).items():
            lines.append(f"| {name}, {env} " + _fmt(me))
    for name, m in summary.get("paper_pairs", {}).items():
        lines.append(f"| paper pair {name} " + _fmt(m))
    lines += [
        "",
        "Held-out seed: a folder made by `alphaadj make-risk-data` with another seed "
        "(layout RNG streams disjoint from training's). Paper pairs: straight paths from the "
        "start toward the goal at lateral offsets -0.6..0.6 m, heading for the goal, "
        "v = 0.4 m/s, t = travel time, labelled with the same predictive label; Spearman rho "
        "is undefined (nan) where a pair's labels are constant.",
    ]
    if "collision_course" in summary:
        lines += [
            "",
            "## Does vision add information? (collision course AUROC)",
            f"A held-out frame is *on a collision course* when the predicted least clearance of "
            f"an obstacle the plan nears, over the next {PREDICT_HORIZON_S:.0f} s, is below "
            f"{COURSE_CLEARANCE_M} m. AUROC of each score for it, on the held-out seed. The "
            "logistic baselines are fitted on the training split's frames "
            "(`training.baseline`): *nearest* reads the nearest obstacle's margin (and "
            "log(0.05 + margin)), bearing (and its cos, sin), the robot's speed, the obstacle's "
            "speed and the closing speed; *all geometry* adds the least margin within +-35 deg "
            "of the heading and the geometric oracle's risk. The *validation frames* fits use "
            "the training seed's held-out scenes (which the model never trained on): all "
            "geometry refitted there, and all geometry plus logit(r). Vision adds information "
            "only where the embedded r beats the baselines, or where geometry + r beats "
            "geometry alone.",
            "",
            *_course_table(summary["collision_course"]),
        ]
    if "kind_probe" in summary:
        lines += ["", "## Does the look matter? A kind probe",
                  "One standing obstacle at each place (robot at the origin heading for (10, 0), "
                  "v = 0.4 m/s, the same footprint radius R in a row), drawn as each kind "
                  "(`training.train.kind_probe`). A model that reads the kind scores a person, "
                  "cart or forklift above a column, crate or pallet at the same place.", ""]
        for env, probe in summary["kind_probe"].items():
            for place, row in probe["places"].items():
                lines.append(f"- {env}, ({place}): " + ", ".join(f"{k} {v:.2f}"
                                                               for k, v in row.items()))
            lines.append(f"- {env}: mean r of the kinds that may move minus the static kinds "
                         "(pallet, crate, column) "
                         f"at the same places: {probe['may_move_minus_static']:+.2f}")
    lines += [
        "",
        "## Reproduce",
        "```",
        f"alphaadj make-risk-data --frames {d['frames']} --seed {d['seed']} "
        f"--poses-per-scene {d['poses_per_scene']} --out data/train",
        *([f"alphaadj make-risk-data --frames {summary['heldout_data']['frames']} --seed "
           f"{summary['heldout_data']['seed']} --poses-per-scene "
           f"{summary['heldout_data']['poses_per_scene']} --out data/heldout"]
          if "heldout_data" in summary else []),
        f"alphaadj train-risk --data data/train --out {out_file.name} --epochs {tr['epochs']} "
        f"--seed {tr['seed']} --threads {tr['threads']}"
        + (" --heldout data/heldout" if "heldout_data" in summary else "")
        + (" --paper-pairs" if "paper_pairs" in summary else "")
        + (" --kind-probe" if "kind_probe" in summary else ""),
        f"alphaadj eval-risk --weights {out_file.name}"
        + (" --data data/heldout" if "heldout_data" in summary else ""),
        "```",
        "",
        "## Limits",
        "- One frame shows no motion: whether a standing person will step out is guessed from "
        "its kind and place (the label is the training mix's expectation), and an obstacle's "
        "own velocity reaches the model only through h_min over time (it is not fed).",
        "- The label assumes the nominal plan (straight to the goal at v_max); the frame does "
        "not show the goal, so the model infers the plan from the heading.",
        "- Trained on the project's synthetic renders only; other scenes, lighting or cameras "
        "are out of distribution.",
        "- Obstacles out of the camera's view (beside or behind: the camera sees "
        f"+-{camera_half_fov_deg():.1f} deg across) reach the model only through h_min.",
    ]
    out_file.with_suffix(".md").write_text("\n".join(lines) + "\n")
