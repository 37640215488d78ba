"""The embedded RGB risk model: shipped weights, vision behaviour, training, bad weights files."""

from __future__ import annotations

import math

import numpy as np
import pytest
import torch
from safetensors.torch import load_file, save_file

from alphaadj_drake.models import embedded as emb
from alphaadj_drake.models.base import RiskQuery, safe_estimate
from alphaadj_drake.models.registry import make_risk_model
from alphaadj_drake.params import CbfParams, RobotParams
from alphaadj_drake.scenarios.schema import ENVIRONMENTS, Obstacle, Scenario


@pytest.fixture(scope="module")
def shipped():
    return emb.EmbeddedRiskModel.load()


def _query(image, h_min=5.0, speed=0.4):
    return RiskQuery(image=image, h_min=h_min, speed=speed, t_capture=0.0)


def _h_min(pose, obstacles) -> float:
    if not obstacles:
        return math.inf
    r = RobotParams().radius + CbfParams().padding
    return min(float(np.sum((np.asarray(o.center) - pose[:2]) ** 2)) - (o.radius + r) ** 2
               for o in obstacles)


# ---------------------------------------------------------------- shipped weights

def test_shipped_weights_load_and_give_a_risk_in_unit_interval(shipped):
    rng = np.random.default_rng(3)
    for image in (np.zeros((240, 320, 3), np.uint8), rng.integers(0, 256, (240, 320, 3), np.uint8),
                  rng.integers(0, 256, (480, 640, 4), np.uint8)):
        result = shipped.estimate(_query(image))
        assert result.valid, result.error
        assert 0.0 <= result.risk <= 1.0
        assert result.latency_ms["total"] > 0.0
    assert shipped.needs_image
    assert emb.DEFAULT_WEIGHTS.stat().st_size < 2_000_000


@pytest.mark.parametrize("size", [(144, 192), (240, 320), (216, 288), (150, 200), (72, 96)])
def test_preprocess_is_the_area_resize_at_every_frame_size(size):
    # Integer factors take avg_pool2d, others interpolate: both must be the area mean.
    rng = np.random.default_rng(size[0])
    images = rng.integers(0, 256, (2,) + size + (3,), dtype=np.uint8)
    x = torch.from_numpy(images).permute(0, 3, 1, 2).float()
    expected = torch.nn.functional.interpolate(x, size=(emb.INPUT_H, emb.INPUT_W), mode="area")
    assert torch.equal(emb.preprocess_images(images),
                       expected.round_().clamp_(0, 255).to(torch.uint8))


def test_registry_builds_the_embedded_model_by_default_name():
    model = make_risk_model("embedded")
    assert isinstance(model, emb.EmbeddedRiskModel)
    assert model.path == emb.DEFAULT_WEIGHTS


def test_estimate_is_deterministic(shipped):
    image = np.random.default_rng(5).integers(0, 256, (240, 320, 3), np.uint8)
    a, b = shipped.estimate(_query(image)), shipped.estimate(_query(image))
    assert a.risk == b.risk


def test_bad_queries_give_invalid_results_not_exceptions(shipped):
    cases = [None, np.zeros((240, 320), np.uint8), np.zeros((240, 320, 3), np.float32),
             np.zeros((4, 4, 3), np.uint8), "not an image"]
    for image in cases:
        result = safe_estimate(shipped, _query(image))
        assert not result.valid and result.risk is None
        assert "image" in result.error
    result = shipped.estimate(RiskQuery(image=np.zeros((240, 320, 3), np.uint8), h_min="x",
                                        speed=0.1, t_capture=0.0))
    assert not result.valid and "h_min" in result.error


def test_context_without_obstacles_or_unknown_is_accepted(shipped):
    image = np.full((240, 320, 3), 128, np.uint8)
    for h in (math.inf, math.nan, -1e9, 1e9):
        result = shipped.estimate(_query(image, h_min=h, speed=math.nan))
        assert result.valid and 0.0 <= result.risk <= 1.0


# ---------------------------------------------------------------- vision behaviour

@pytest.mark.parametrize("env", ENVIRONMENTS)
def test_obstacle_close_ahead_scores_higher_than_open_floor_or_behind(shipped, env):
    from alphaadj_drake.diagrams.scene import FrameRenderer

    pose = np.array([0.0, 0.0, 0.0])
    ahead = [Obstacle(name="a", center=[1.3, 0.05], radius=0.4, color=[0.85, 0.33, 0.1])]
    behind = [Obstacle(name="b", center=[-1.3, 0.05], radius=0.4, color=[0.85, 0.33, 0.1])]
    risks = {}
    for label, obstacles in (("ahead", ahead), ("open", []), ("behind", behind)):
        scenario = Scenario(name=label, obstacles=obstacles, env=env)
        image = FrameRenderer(scenario, env).render(pose, t=0.0)
        result = shipped.estimate(_query(image, h_min=_h_min(pose, obstacles), speed=0.4))
        assert result.valid, result.error
        risks[label] = result.risk
    # Behind the robot: the same h_min as ahead, so only the image tells them apart.
    assert risks["ahead"] > risks["open"] + 0.2, risks
    assert risks["ahead"] > risks["behind"] + 0.2, risks


# ---------------------------------------------------------------- training end to end

@pytest.fixture(scope="module")
def tiny_data(tmp_path_factory):
    from alphaadj_drake.training.data import make_risk_data

    out = tmp_path_factory.mktemp("risk_data")
    meta = make_risk_data(40, 7, out, poses_per_scene=10)
    assert meta["frames"] == 40 and len(meta["shards"]) >= 1
    return out


def test_make_risk_data_writes_labelled_frames_from_both_environments(tiny_data):
    from alphaadj_drake.training.data import GEO_FEATURES, load_risk_data

    d = load_risk_data(tiny_data)
    # At the model's input size, so the loop's frames need no resize.
    assert d["images"].shape == (40, emb.INPUT_H, emb.INPUT_W, 3) and d["images"].dtype == np.uint8
    assert set(d["env"].tolist()) == {0, 1}
    assert np.all((d["risk"] >= 0.0) & (d["risk"] <= 1.0))
    assert np.all(d["speed"] >= 0.0) and np.all(d["speed"] <= 0.5)
    assert d["metadata"]["seed"] == 7 and "predictive_risk" in d["metadata"]["label"]
    assert len(np.unique(d["scene"])) == 4
    assert d["geo"].shape == (40, len(GEO_FEATURES)) and np.all(np.isfinite(d["geo"]))
    # A frame on a collision course (predicted clearance < 0.1 m) is a risky one.
    course = d["m_min_ahead"] < d["metadata"]["course_clearance_m"]
    assert np.all(d["risk"][course] > 0.0)


def _layouts(n):
    from alphaadj_drake.training.data import random_layout

    return [random_layout(np.random.default_rng([k, 3]), ENVIRONMENTS[k % 2], f"l{k}")
            for k in range(n)]


def test_random_layouts_mix_kinds_and_behaviours_and_are_valid_scenes():
    from alphaadj_drake.scenarios.schema import MOVING_KINDS, STATIC_KINDS, Static, Triggered

    layouts = _layouts(60)
    obs = [o for s in layouts for o in s.obstacles]
    for s in layouts:
        s.validate(robot_radius=RobotParams().radius, v_max=RobotParams().v_max)
        assert s.start == [0.0, 0.0, 0.0] and 8.0 <= s.goal[0] <= 11.0 and s.goal[1] == 0.0
    kinds = {o.kind for o in obs}
    assert set(STATIC_KINDS) | set(MOVING_KINDS) | {"cylinder"} <= kinds
    moving = [o for o in obs if o.kind in MOVING_KINDS]
    assert any(isinstance(o.motion, Triggered) for o in moving)
    assert any(isinstance(o.motion, Static) for o in moving)        # stands forever
    assert all(isinstance(o.motion, Static) for o in obs if o.kind in STATIC_KINDS)
    # !Triggered ones stand beside the aisle and step across it.
    for o in moving:
        if isinstance(o.motion, Triggered):
            assert abs(o.center[1]) >= 0.9 and o.center[1] * o.motion.velocity[1] < 0.0
    # Seeded: the same stream gives the same layout.
    assert _layouts(3)[2] == layouts[2]


def test_labelled_captures_yields_n_free_labelled_poses_from_the_seeded_stream():
    from alphaadj_drake.params import NominalParams
    from alphaadj_drake.training import data as td

    robot, padding, plan = RobotParams(), CbfParams().padding, NominalParams().v_max
    scene = _layouts(1)[0]

    def draw(n):
        return list(td.labelled_captures(np.random.default_rng(7), scene, n, robot, padding,
                                         plan))

    five = draw(5)
    assert len(five) == 5
    for pose, t, trig, speed, label in five:
        assert 0.0 <= label.risk <= 1.0 and speed >= 0.0 and t >= 0.0
        again = td.label_frame(pose, speed, scene, t, trig, robot, padding, plan)
        assert (label.risk, label.top_obstacle) == (again.risk, again.top_obstacle)
        assert np.array_equal(label.geo, again.geo)
        for ob in scene.obstacles:   # a free pose: the robot's circle clears every footprint
            assert np.hypot(*(pose[:2] - np.asarray(ob.center))) > ob.radius + robot.radius \
                or ob.is_moving
    # The loop it replaced in render_scene_frames: the same captures, and the stream left in
    # the same state.
    for seed in (7, 8, 9):
        rng_old, rng_new = np.random.default_rng(seed), np.random.default_rng(seed)
        old = []
        for _ in range(50 * 4):
            if len(old) == 4:
                break
            capture = td.random_capture(rng_old, scene, robot.radius)
            if capture is None:
                continue
            old.append((*capture, td.random_speed(rng_old)))
        new = list(td.labelled_captures(rng_new, scene, 4, robot, padding, plan))
        assert len(new) == len(old) == 4
        for (pose, t, trig, speed), got in zip(old, new, strict=True):
            assert np.array_equal(pose, got[0]) and np.array_equal(trig, got[2])
            assert (t, speed) == (got[1], got[3])
        assert rng_old.uniform() == rng_new.uniform()
    boxed = Scenario(name="b", goal=[9.0, 0.0], obstacles=[
        Obstacle(center=[x, y], radius=0.6) for x in np.arange(-1.0, 10.5, 1.0)
        for y in np.arange(-2.0, 2.5, 1.0)])
    calls = []
    real = td.random_capture

    def counted(*args):
        calls.append(1)
        return real(*args)

    td.random_capture = counted
    try:
        none = list(td.labelled_captures(np.random.default_rng(0), boxed, 3, robot, padding,
                                         plan))
    finally:
        td.random_capture = real
    assert none == [] and len(calls) == 150    # no free pose: it gives up after 50 n draws


def _person(motion):
    return Obstacle(name="p", kind="person", center=[4.0, 1.3], radius=0.3, motion=motion)


def test_triggers_fire_where_the_straight_path_from_the_start_reaches_them():
    from alphaadj_drake.scenarios.schema import Triggered
    from alphaadj_drake.training.data import fired_along_straight_path

    s = Scenario(name="t", goal=[9.0, 0.0], obstacles=[
        _person(Triggered(trigger_distance=1.5, velocity=[0.0, -0.4], duration=3.0))])
    # Gap to the person's circle: |p - c| - 0.3 <= 1.5 first at x = 4 - sqrt(1.8^2 - 1.3^2).
    x_fire = 4.0 - math.sqrt(1.8 ** 2 - 1.3 ** 2)
    assert np.isinf(fired_along_straight_path(s, [x_fire - 0.1, 0.0], 10.0)).all()
    t = fired_along_straight_path(s, [x_fire + 0.5, 0.0], 10.0)[0]
    # Fired at the step the path reached x_fire, driven at constant speed over 10 s.
    assert t == pytest.approx(10.0 * x_fire / (x_fire + 0.5), abs=0.06)


def test_label_a_person_about_to_step_out_outscores_one_who_never_moves():
    from alphaadj_drake.scenarios.schema import Static, Triggered
    from alphaadj_drake.training.data import label_frame

    robot, padding = RobotParams(), CbfParams().padding
    pose, inf = np.array([2.5, 0.0, 0.0]), np.array([np.inf])
    labels = {}
    for name, motion in (("steps_out", Triggered(trigger_distance=1.5, velocity=[0.0, -0.45],
                                                 duration=4.0)), ("stands", Static())):
        s = Scenario(name=name, goal=[9.0, 0.0], obstacles=[_person(motion)])
        labels[name] = label_frame(pose, 0.4, s, 3.0, inf, robot, padding, 0.5)
    # Passing a standing person 0.7 m clear, beyond PREDICT_CLEAR_M (0.6 m): near = 0.
    assert labels["steps_out"].risk > 0.9 and labels["stands"].risk == 0.0
    assert labels["steps_out"].m_min_ahead < 0.1 < labels["stands"].m_min_ahead
    # The present geometry is the same: a baseline on it cannot tell them apart.
    np.testing.assert_array_equal(labels["steps_out"].geo, labels["stands"].geo)
    margin = math.hypot(1.5, 1.3) - 0.6
    assert labels["stands"].geo[0] == pytest.approx(margin)
    assert labels["stands"].geo[1] == pytest.approx(math.atan2(1.3, 1.5))          # bearing
    assert labels["stands"].geo[4] == pytest.approx(0.4 * 1.5 / math.hypot(1.5, 1.3))  # closing
    # A crate behind the robot scores 0 however close.
    behind = Scenario(name="b", goal=[9.0, 0.0], obstacles=[
        Obstacle(name="c", kind="crate", center=[1.6, 0.0], radius=0.3)])
    assert label_frame(pose, 0.4, behind, 0.0, inf, robot, padding, 0.5).risk == 0.0


def test_frames_show_fired_obstacles_where_they_are():
    from alphaadj_drake.diagrams.scene import FrameRenderer
    from alphaadj_drake.params import CameraParams
    from alphaadj_drake.scenarios.schema import Triggered

    s = Scenario(name="t", goal=[9.0, 0.0], obstacles=[
        _person(Triggered(trigger_distance=1.5, velocity=[0.0, -0.4], duration=3.0))])
    r = FrameRenderer(s, "toy", camera_params=CameraParams(width=96, height=72))
    pose = np.array([1.5, 0.0, 0.0])
    standing = r.render(pose, t=5.0, trigger_times=[np.inf])
    crossed = r.render(pose, t=5.0, trigger_times=[1.0])
    assert not np.array_equal(standing, crossed)


# ---------------------------------------------------------------- the geometry baseline

def test_auroc_matches_the_mann_whitney_statistic():
    from scipy.stats import mannwhitneyu

    from alphaadj_drake.training.baseline import auroc

    rng = np.random.default_rng(0)
    y = rng.uniform(size=300) < 0.3
    score = rng.normal(size=300) + y + np.round(rng.uniform(size=300), 1)   # with ties
    u = mannwhitneyu(score[y], score[~y]).statistic
    assert auroc(score, y) == pytest.approx(u / (y.sum() * (~y).sum()))
    assert auroc(y.astype(float), y) == 1.0 and auroc(-y.astype(float), y) == 0.0
    assert math.isnan(auroc(score, np.zeros(300, bool)))


def test_logistic_fit_recovers_a_known_model():
    from scipy.special import expit

    from alphaadj_drake.training.baseline import auroc, fit_logistic

    rng = np.random.default_rng(1)
    x = rng.normal(size=(4000, 2))
    p_true = expit(2.0 * x[:, 0] - 1.0)
    y = rng.uniform(size=4000) < p_true
    fit = fit_logistic(x, y, l2=0.0)
    w = fit.coef[1:] / fit.scale
    assert w[0] == pytest.approx(2.0, abs=0.25) and abs(w[1]) < 0.15
    assert np.mean(np.abs(fit.predict(x) - p_true)) < 0.03
    assert auroc(fit.predict(x), y) > 0.8
    with pytest.raises(ValueError, match="fit_logistic"):
        fit_logistic(x[:1], y[:1])


def test_make_risk_data_rejects_bad_arguments(tmp_path, tiny_data):
    from alphaadj_drake.training.data import make_risk_data

    with pytest.raises(ValueError, match="frames"):
        make_risk_data(0, 1, tmp_path)
    with pytest.raises(ValueError, match="seed"):
        make_risk_data(5, -1, tmp_path)
    with pytest.raises(ValueError, match="already holds shards"):
        make_risk_data(5, 1, tiny_data)


def test_training_on_a_tiny_dataset_runs_and_its_loss_decreases(tiny_data, tmp_path):
    from alphaadj_drake.training.train import evaluate, train

    out = tmp_path / "tiny.safetensors"
    summary = train(tiny_data, out, epochs=12, seed=0, batch_size=16, threads=1,
                    val_fraction=0.25, heldout_dir=tiny_data, log=lambda _: None)
    course = summary["collision_course"]["all"]
    assert course["n"] == 40 and {"embedded r", "geometric_risk alone",
                                  "logistic on validation frames: all geometry + logit r"} <= set(course)
    losses = [row["train_loss"] for row in summary["history"]]
    assert len(losses) == 12
    assert np.mean(losses[-3:]) < losses[0]
    assert out.is_file() and out.with_suffix(".md").is_file() and out.with_suffix(".json").is_file()
    card = out.with_suffix(".md").read_text()
    assert "Spearman" in card and "predictive" in card and "AUROC" in card
    assert "kind_probe" not in summary and "--kind-probe" not in card   # only when asked
    model = emb.EmbeddedRiskModel.load(out)
    assert model.estimate(_query(np.zeros((240, 320, 3), np.uint8))).valid
    m = evaluate(out, tiny_data)
    assert m["n"] == 40 and 0.0 <= m["mae"] <= 1.0
    # Seeded: the same seed gives the same weights (the header's metadata order may vary).
    again = tmp_path / "again.safetensors"
    probed = train(tiny_data, again, epochs=12, seed=0, batch_size=16, threads=1,
                   val_fraction=0.25, probe_kinds=True, log=lambda _: None)
    assert set(probed["kind_probe"]) == {"toy", "warehouse"}
    assert "--kind-probe" in again.with_suffix(".md").read_text()
    first, second = load_file(str(out)), load_file(str(again))
    assert first.keys() == second.keys()
    assert all(torch.equal(first[k], second[k]) for k in first)


# ---------------------------------------------------------------- bad weights files

def test_missing_weights_give_file_not_found_naming_the_file(tmp_path):
    path = tmp_path / "nope.safetensors"
    with pytest.raises(FileNotFoundError, match="nope.safetensors.*train-risk"):
        emb.EmbeddedRiskModel.load(path)
    with pytest.raises(FileNotFoundError, match="nope.safetensors"):
        make_risk_model(f"embedded:{path}")


def test_truncated_or_garbage_weights_give_value_error(tmp_path):
    data = emb.DEFAULT_WEIGHTS.read_bytes()
    for name, content in (("truncated", data[: len(data) // 2]), ("header_only", data[:40]),
                          ("garbage", b"\x00not a weights file" * 10), ("empty", b"")):
        path = tmp_path / f"{name}.safetensors"
        path.write_bytes(content)
        with pytest.raises(ValueError, match=f"{name}.safetensors.*(truncated|safetensors)"):
            emb.EmbeddedRiskModel.load(path)


def test_incompatible_weights_give_value_error(tmp_path):
    net = emb.RiskNet()
    state = {k: v for k, v in net.state_dict().items() if v.is_floating_point()}
    wrong_version = tmp_path / "old.safetensors"
    save_file(state, str(wrong_version), metadata={**emb.weights_metadata(), "arch_version": "0"})
    with pytest.raises(ValueError, match="old.safetensors.*incompatible.*arch_version"):
        emb.EmbeddedRiskModel.load(wrong_version)
    no_metadata = tmp_path / "bare.safetensors"
    save_file(state, str(no_metadata))
    with pytest.raises(ValueError, match="bare.safetensors.*incompatible"):
        emb.EmbeddedRiskModel.load(no_metadata)
    wrong_shapes = tmp_path / "shapes.safetensors"
    bad = dict(state)
    bad["embed.weight"] = torch.zeros(3, 3)
    save_file(bad, str(wrong_shapes), metadata=emb.weights_metadata())
    with pytest.raises(ValueError, match="shapes.safetensors.*do not fit"):
        emb.EmbeddedRiskModel.load(wrong_shapes)
    missing = tmp_path / "missing_tensor.safetensors"
    save_file({k: v for k, v in state.items() if k != "head.2.bias"}, str(missing),
              metadata=emb.weights_metadata())
    with pytest.raises(ValueError, match="missing_tensor.safetensors.*head.2.bias"):
        emb.EmbeddedRiskModel.load(missing)
    nan = tmp_path / "nan.safetensors"
    save_file({**state, "head.2.bias": torch.full_like(state["head.2.bias"], float("nan"))},
              str(nan),
              metadata=emb.weights_metadata())
    with pytest.raises(ValueError, match="nan.safetensors.*NaN"):
        emb.EmbeddedRiskModel.load(nan)


# ---------------------------------------------------------------- CLI

def _parse(configure, argv):
    import argparse

    parser = argparse.ArgumentParser()
    configure(parser)
    return parser.parse_args(argv)


def test_eval_cli_prints_mae_and_spearman(tiny_data, capsys):
    from alphaadj_drake.cli import eval_risk

    args = _parse(eval_risk.configure_parser, ["--data", str(tiny_data), "--no-paper-pairs"])
    assert eval_risk.run(args) == 0
    out = capsys.readouterr().out
    assert "MAE" in out and "Spearman rho" in out and "toy" in out and "warehouse" in out


def test_cli_reports_bad_inputs_clearly(tmp_path, capsys):
    from alphaadj_drake.cli import eval_risk, make_risk_data, train_risk

    args = _parse(eval_risk.configure_parser, ["--data", str(tmp_path), "--no-paper-pairs"])
    assert eval_risk.run(args) == 2
    assert "metadata.json" in capsys.readouterr().err
    args = _parse(eval_risk.configure_parser, ["--weights", str(tmp_path / "w.safetensors"),
                                               "--data", str(tmp_path), "--no-paper-pairs"])
    assert eval_risk.run(args) == 2
    assert "w.safetensors" in capsys.readouterr().err
    args = _parse(train_risk.configure_parser, ["--data", str(tmp_path), "--out", "w.bin"])
    assert train_risk.run(args) == 2
    assert ".safetensors" in capsys.readouterr().err
    with pytest.raises(SystemExit):
        _parse(make_risk_data.configure_parser, ["--frames", "0", "--seed", "1", "--out", "x"])
