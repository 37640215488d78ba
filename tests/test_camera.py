"""The egocentric camera: mounting, intrinsics, and that it looks where the robot heads."""

import math

import numpy as np
import pytest

from alphaadj_drake.diagrams.scene import FrameRenderer
from alphaadj_drake.params import CameraParams
from alphaadj_drake.scenarios.schema import Linear, Obstacle, Scenario
from alphaadj_drake.systems.egocentric_camera import camera_pose_in_robot

OBSTACLE_RGB = (0.9, 0.1, 0.1)


def one_obstacle(x, y, *, radius=0.4, motion=None) -> Scenario:
    ob = Obstacle(name="target", center=[x, y], radius=radius, height=0.6,
                  color=list(OBSTACLE_RGB))
    if motion is not None:
        ob.motion = motion
    return Scenario(name="one", obstacles=[ob])


def obstacle_mask(image, empty, threshold=40):
    """Pixels that differ from the empty scene: where the obstacle is."""
    return np.abs(image.astype(int) - empty.astype(int)).sum(axis=2) > threshold


def column_centroid(mask) -> float:
    cols = np.nonzero(mask)[1]
    assert cols.size > 0, "the obstacle is not in the image"
    return float(cols.mean())


@pytest.fixture(scope="module")
def empty_toy():
    return FrameRenderer(Scenario(name="empty"), "toy")


@pytest.fixture(scope="module")
def target_toy():
    return FrameRenderer(one_obstacle(3.0, 0.0), "toy")


def test_camera_pose_points_forward_and_pitches_down():
    params = CameraParams(mount_height=0.5, mount_forward=0.2, pitch_down_deg=10.0)
    X_PB = camera_pose_in_robot(params)
    R = X_PB.rotation().matrix()
    p = math.radians(10.0)
    np.testing.assert_allclose(R[:, 2], [math.cos(p), 0.0, -math.sin(p)], atol=1e-12)  # optical
    np.testing.assert_allclose(R[:, 0], [0.0, -1.0, 0.0], atol=1e-12)  # image right = robot -y
    assert R[2, 1] < 0.0  # image down points down
    np.testing.assert_allclose(X_PB.translation(), [0.2, 0.0, 0.5])


@pytest.mark.parametrize("pitch_deg", [0.0, 8.0, 15.0])
def test_horizon_row_matches_pitch_and_field_of_view(pitch_deg):
    params = CameraParams(width=160, height=120, fov_y_deg=60.0, pitch_down_deg=pitch_deg)
    image = FrameRenderer(Scenario(name="empty"), "toy", params).render([0.0, 0.0, 0.0])
    column = image[:, 80].astype(int)
    sky = column[0]
    ground_rows = np.nonzero(np.abs(column - sky).sum(axis=1) > 30)[0]
    horizon = ground_rows[0]
    focal = 0.5 * params.height / math.tan(math.radians(params.fov_y_deg) / 2)
    # The ground plane ends 50 m ahead, a hair below the true horizon.
    dip = math.atan2(params.mount_height, 50.0)
    expected = 0.5 * params.height - focal * math.tan(math.radians(pitch_deg) - dip)
    assert abs(horizon - expected) <= 3.0


def test_resolution_follows_params():
    params = CameraParams(width=64, height=48)
    image = FrameRenderer(Scenario(name="empty"), "toy", params).render([0.0, 0.0, 0.0])
    assert image.shape == (48, 64, 3) and image.dtype == np.uint8


def test_turning_moves_the_obstacle_across_the_image(target_toy, empty_toy):
    width = target_toy.camera_params.width
    centroids = {}
    for psi in (-0.3, 0.0, 0.3):
        pose = [0.0, 0.0, psi]
        centroids[psi] = column_centroid(
            obstacle_mask(target_toy.render(pose), empty_toy.render(pose)))
    assert abs(centroids[0.0] - width / 2) < 0.05 * width
    # Turning left (psi > 0) puts the obstacle on the right of the image, and vice versa.
    assert centroids[0.3] > width / 2 + 0.2 * width
    assert centroids[-0.3] < width / 2 - 0.2 * width


def test_obstacle_on_the_left_appears_on_the_left(empty_toy):
    renderer = FrameRenderer(one_obstacle(3.0, 0.8), "toy")
    pose = [0.0, 0.0, 0.0]
    centroid = column_centroid(obstacle_mask(renderer.render(pose), empty_toy.render(pose)))
    assert centroid < renderer.camera_params.width / 2 - 20


def test_moving_obstacle_follows_time(empty_toy):
    # Crosses from the robot's right (y = -1) to its left (y = +1) in 2 s.
    renderer = FrameRenderer(one_obstacle(3.0, -1.0, motion=Linear(velocity=[0.0, 1.0])), "toy")
    pose = [0.0, 0.0, 0.0]
    empty = empty_toy.render(pose)
    at_0 = column_centroid(obstacle_mask(renderer.render(pose, t=0.0), empty))
    at_1 = column_centroid(obstacle_mask(renderer.render(pose, t=1.0), empty))
    at_2 = column_centroid(obstacle_mask(renderer.render(pose, t=2.0), empty))
    assert at_0 > at_1 + 30 > at_2 + 60
    assert abs(at_1 - renderer.camera_params.width / 2) < 10


def test_renderer_rejects_bad_pose(target_toy):
    with pytest.raises(ValueError, match="pose"):
        target_toy.render([0.0, 0.0])
    with pytest.raises(ValueError, match="pose"):
        target_toy.render([0.0, float("nan"), 0.0])


class _FrameSize:
    """Records the size of the frames a backend is sent."""

    def __init__(self, image_size):
        from alphaadj_drake.models.base import RiskModel, RiskResult

        class Backend(RiskModel):
            name, needs_image = "frame-size", True

            def estimate(inner, query):
                self.shapes.append(query.image.shape)
                return RiskResult.ok(0.1)

        Backend.image_size = image_size
        self.shapes, self.backend = [], Backend()


@pytest.mark.parametrize("preferred, camera, expected", [
    ((192, 144), CameraParams(), (144, 192, 3)),                    # the backend's size
    (None, CameraParams(), (240, 320, 3)),                          # the default size
    ((192, 144), CameraParams(width=160, height=120), (120, 160, 3)),  # the user's size wins
])
def test_camera_renders_at_the_backend_size_unless_set(preferred, camera, expected):
    from alphaadj_drake.diagrams.rollout import RolloutConfig, run_rollout
    from alphaadj_drake.params import AlphaAdjParams
    from alphaadj_drake.scenarios.schema import load_scenario

    sized = _FrameSize(preferred)
    scenario = load_scenario("frontal")
    scenario.max_steps = 70
    run_rollout(RolloutConfig(scenario=scenario, params=AlphaAdjParams(camera=camera)),
                risk_model=sized.backend)
    assert sized.shapes and set(sized.shapes) == {expected}


def test_embedded_backend_reads_its_input_size():
    from alphaadj_drake.models.embedded import INPUT_H, INPUT_W, EmbeddedRiskModel
    assert EmbeddedRiskModel.image_size == (INPUT_W, INPUT_H)
    assert CameraParams().resolved(EmbeddedRiskModel.image_size).width == INPUT_W


@pytest.mark.parametrize("width, height, message", [
    (320, None, "set both or neither"), (None, 240, "set both or neither"),
    (8, 240, "camera.width must be an int"), (320, 2.5, "camera.height must be an int"),
])
def test_camera_size_validation_names_the_field(width, height, message):
    with pytest.raises(ValueError, match=message):
        CameraParams(width=width, height=height).validate()


def test_a_half_set_camera_size_is_an_error_not_ignored():
    with pytest.raises(ValueError, match="set both or neither"):
        CameraParams(height=120).resolved((192, 144))
    with pytest.raises(ValueError, match="set both or neither"):
        FrameRenderer(Scenario(name="empty"), "toy", CameraParams(width=200))


def test_horizontal_field_of_view_follows_the_frame_aspect():
    # tan(h / 2) = tan(v / 2) * width / height; a square frame has h = v.
    c = CameraParams(width=96, height=72, fov_y_deg=60.0)
    assert math.tan(c.horizontal_fov_rad() / 2) == pytest.approx(math.tan(math.pi / 6) * 4 / 3)
    assert CameraParams(width=64, height=64, fov_y_deg=50.0).horizontal_fov_rad() == \
        pytest.approx(math.radians(50.0))
    assert CameraParams().horizontal_fov_rad() == CameraParams().resolved().horizontal_fov_rad()
