"""The top-down scene plot."""

import numpy as np
import pytest
from matplotlib.collections import LineCollection
from matplotlib.figure import Figure
from PIL import Image

from alphaadj_drake.scenarios.schema import load_scenario
from alphaadj_drake.viz import plot_topdown, save_topdown, swept_mask


def straight(n=50):
    x = np.linspace(0.0, 9.0, n)
    return np.column_stack([x, 0.5 * np.sin(x / 9.0 * np.pi)])


def test_swept_area_spans_the_oscillation():
    ob = load_scenario("dynamic").obstacles[0]  # amplitude 1.2, r 0.35, at x = 5
    X, Y, mask = swept_mask(ob, 30.0)
    ys, xs = Y[mask], X[mask]
    reach = ob.motion.amplitude + ob.radius
    assert ys.max() == pytest.approx(reach, abs=0.05)
    assert ys.min() == pytest.approx(-reach, abs=0.05)
    assert xs.min() == pytest.approx(5.0 - ob.radius, abs=0.05)
    assert xs.max() == pytest.approx(5.0 + ob.radius, abs=0.05)


def test_swept_area_of_a_linear_mover_grows_with_time():
    ob = load_scenario("dynamic_frontal").obstacles[0]
    short = swept_mask(ob, 2.0)[2].sum()
    long = swept_mask(ob, 10.0)[2].sum()
    assert long > 2 * short


def test_coloured_trajectory_gets_a_colorbar():
    fig = Figure()
    ax = fig.add_subplot()
    xy = straight()
    bar = plot_topdown(ax, load_scenario("cluttered"), xy, color_values=np.linspace(0, 1, 50))
    assert bar is not None and bar.ax.get_ylabel() == "alpha_final"
    (lines,) = [c for c in ax.collections if isinstance(c, LineCollection)]
    assert len(lines.get_segments()) == len(xy) - 1


def test_several_trajectories_with_labels_and_collision_marks():
    fig = Figure()
    ax = fig.add_subplot()
    xy = straight()
    runs = {"a": {"x": xy[:, 0], "y": xy[:, 1], "t": np.linspace(0, 12, 50)}, "b": -xy}
    plot_topdown(ax, load_scenario("dynamic"), runs, labels={"a": "AlphaAdj"},
                 colors={"a": "C0", "b": "C3"}, outcomes={"b": "collision"})
    labels = [line.get_label() for line in ax.get_lines()]
    assert "AlphaAdj" in labels and "b" in labels
    crosses = [line for line in ax.get_lines() if line.get_marker() == "x"]
    assert len(crosses) == 1 and crosses[0].get_xdata()[0] == pytest.approx(-xy[-1, 0])


def test_color_values_must_match_the_trajectory():
    fig = Figure()
    with pytest.raises(ValueError, match="one per point"):
        plot_topdown(fig.add_subplot(), load_scenario("frontal"), straight(),
                     color_values=np.ones(3))


def test_save_topdown_writes_an_image(tmp_path):
    path = save_topdown(tmp_path / "sub" / "top.png", load_scenario("dynamic"), straight(),
                        np.linspace(0.1, 0.6, 50), "dynamic / toy")
    image = np.asarray(Image.open(path))
    assert image.ndim == 3 and image.shape[0] > 100 and image.std() > 5
