import matplotlib.pyplot as plt
import numpy as np
import pytest
from matplotlib.patches import Ellipse

from vkfpos_filter import InputError
from vkfpos_filter.fusion import filter_sequence
from vkfpos_filter.plots import (
    plot_calibration,
    plot_error_cdf,
    plot_errors_over_time,
    plot_top_view,
    position_covariances,
    report_figure,
)
from vkfpos_filter.simulation import handheld_trajectory, simulate_predictions


@pytest.fixture(scope="module")
def filtered():
    t, T = handheld_trajectory(200, seed=0)
    return filter_sequence(simulate_predictions(t, T, seed=1)), T


def test_top_view_draws_paths_and_ellipses(filtered):
    tr, T = filtered
    fig, ax = plt.subplots()
    plot_top_view(ax, tr.poses, T, covs=tr.covs, every=10, plane="xz")
    assert len(ax.lines) == 2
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
    report_figure(path, tr.timestamps, tr.poses, T, covs=tr.covs, title="test")
    data = path.read_bytes()
    assert data[:8] == b"\x89PNG\r\n\x1a\n" and len(data) > 20_000
    report_figure(tmp_path / "nocov.png", tr.timestamps, tr.poses, T)
    assert (tmp_path / "nocov.png").stat().st_size > 10_000
