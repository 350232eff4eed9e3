import matplotlib.pyplot as plt
import numpy as np
import pytest
from matplotlib.patches import Ellipse

from vkfpos_filter import InputError
from vkfpos_filter.datasets.simulation import handheld_trajectory, simulate_predictions
from vkfpos_filter.evaluation.plots import (
    Matched,
    auto_plane,
    plot_calibration,
    plot_error_cdf,
    plot_errors_over_time,
    plot_top_view,
    position_covariances,
    report_figure,
)
from vkfpos_filter.fusion.sequences import filter_sequence


@pytest.fixture(scope="module")
def filtered():
    t, T = handheld_trajectory(200, seed=0)
    return filter_sequence(simulate_predictions(t, T, seed=1)), T


def test_top_view_draws_paths_and_ellipses(filtered):
    tr, T = filtered
    fig, ax = plt.subplots()
    plot_top_view(ax, tr.poses, T, covs=tr.covs, every=10, plane="xz")
    assert len([line for line in ax.lines if len(line.get_xdata()) == len(T)]) == 2  # and the start/end marks
    ellipses = [p for p in ax.patches if isinstance(p, Ellipse)]
    assert len(ellipses) == 20
    # the ellipse size follows the covariance: 2-sigma diameter = 4 sqrt(largest eigenvalue) in the plane
    C = position_covariances(tr.poses, tr.covs)[0][np.ix_([0, 2], [0, 2])]
    assert max(ellipses[0].width, ellipses[0].height) == pytest.approx(4 * np.sqrt(np.linalg.eigvalsh(C)[-1]))
    assert ax.get_xlabel() == "x (m)" and ax.get_ylabel() == "z (m)"
    plt.close(fig)
    with pytest.raises(InputError, match="plane"):
        plot_top_view(plt.subplots()[1], tr.poses, plane="ab")


def test_error_plots_have_bands_and_curves(filtered):
    tr, T = filtered
    fig, axes = plt.subplots(3)
    errors = np.linalg.norm(tr.poses[:, :3, 3] - T[:, :3, 3], axis=1)
    plot_errors_over_time(axes[0], tr.timestamps, errors, sigma=np.full(200, 0.05))
    assert len(axes[0].lines) == 1 and len(axes[0].collections) == 2
    plot_error_cdf(axes[1], {"a": errors, "b": 2 * errors})
    assert len(axes[1].lines) == 2 and axes[1].lines[0].get_ydata()[-1] == 1.0
    plot_calibration(axes[2], np.random.default_rng(0).chisquare(6, 1000))
    observed = axes[2].lines[1].get_ydata()
    assert np.allclose(observed, axes[2].lines[1].get_xdata(), atol=0.06)
    plt.close(fig)


def test_report_figure_writes_png(tmp_path, filtered):
    tr, T = filtered
    path = tmp_path / "fig.png"
    fig = report_figure(path, T, [Matched("EKF", tr.timestamps, tr.poses, T, tr.covs)], title="test")
    data = path.read_bytes()
    assert data[:8] == b"\x89PNG\r\n\x1a\n" and len(data) > 20_000
    assert fig.axes[0].get_title().startswith("trajectory, plane xy")  # handheld_trajectory's z is vertical
    report_figure(tmp_path / "nocov.png", T, [Matched("EKF", tr.timestamps, tr.poses, T)])
    assert (tmp_path / "nocov.png").stat().st_size > 10_000


def test_several_estimates_one_line_each_ellipses_where_covariances(tmp_path, filtered):
    tr, T = filtered
    shifted = tr.poses.copy()
    shifted[:, 0, 3] += 0.05
    estimates = [Matched("EKF", tr.timestamps, tr.poses, T, tr.covs), Matched("APR", tr.timestamps, shifted, T)]
    fig = report_figure(tmp_path / "two.svg", T, estimates, plane="xz")
    top, over_time = fig.axes[0], fig.axes[1]
    paths = [line for line in top.lines if len(line.get_xdata()) == len(T)]
    assert [line.get_label() for line in paths] == ["ground truth", "EKF", "APR"]
    ellipse_colors = {tuple(p.get_edgecolor()[:3]) for p in top.patches if isinstance(p, Ellipse)}
    assert len(ellipse_colors) == 1  # only the estimate with covariances has ellipses
    assert sum(1 for line in over_time.lines if line.get_label() in ("EKF", "APR")) == 2
    assert {line.get_label() for line in top.lines} >= {"start", "end"}
    assert (tmp_path / "two.svg").read_bytes().lstrip().startswith(b"<?xml")
    # the error panels' one legend lies outside both of them, naming each estimate once
    from matplotlib.backends.backend_agg import FigureCanvasAgg

    renderer = FigureCanvasAgg(fig).get_renderer()
    (legend,) = fig.legends
    box = legend.get_window_extent(renderer)
    for ax in (fig.axes[1], fig.axes[2]):
        assert ax.get_legend() is None and not box.overlaps(ax.get_window_extent(renderer))
    assert [text.get_text() for text in legend.get_texts()].count("APR") == 1


def test_auto_plane_looks_down_the_cameras_vertical_or_the_least_spread():
    from vkfpos_filter.datasets.synthetic import DATASET_FROM_SCENE, Scene, scene_trajectory
    from vkfpos_filter.lie import se3

    _, T = scene_trajectory(Scene.demo(), 300, seed=3)
    assert auto_plane(DATASET_FROM_SCENE @ T) == "xz"  # the demo's dataset frame: y down
    assert auto_plane(T) == "xy"  # the scene frame: z up
    rng = np.random.default_rng(0)
    tumbling = se3.exp(np.column_stack((rng.normal(size=(200, 3)) * [2.0, 1.5, 0.1], rng.normal(size=(200, 3)) * 3)))
    assert auto_plane(tumbling) == "xy"  # no agreed vertical: orthogonal to the least spread (z)


def test_early_ellipses_wider_than_the_path_are_left_out(filtered):
    tr, T = filtered
    covs = tr.covs.copy()
    covs[:20, :3, :3] *= 1e6  # a vague start
    fig, ax = plt.subplots()
    plot_top_view(ax, tr.poses, T, covs=covs, every=10, plane="xz")
    assert len([p for p in ax.patches if isinstance(p, Ellipse)]) == 18
    plt.close(fig)
