"""Figures: top view with covariance ellipses, errors over time, error CDF, calibration.

Every plotting function takes the matplotlib ``Axes`` first and returns it;
:func:`report_figure` lays the four out and writes a PNG. matplotlib is
imported with the Agg backend, so no display is needed.
"""

from pathlib import Path

import matplotlib

matplotlib.use("Agg")

import matplotlib.pyplot as plt  # noqa: E402
import numpy as np  # noqa: E402
from matplotlib.patches import Ellipse  # noqa: E402

from . import _chi2  # noqa: E402
from ._files import atomic_savefig  # noqa: E402
from .errors import InputError  # noqa: E402

__all__ = ["plot_top_view", "plot_errors_over_time", "plot_error_cdf", "plot_calibration", "report_figure", "PLANES"]

PLANES = {"xy": (0, 1), "xz": (0, 2), "yz": (1, 2)}


#: The figure formats (file extensions) matplotlib's Agg canvas writes.
FIGURE_FORMATS = ("png", "pdf", "svg", "svgz", "eps", "ps", "jpg", "jpeg", "tif", "tiff", "webp")


def check_figure_path(path):
    """Raise InputError unless ``path`` names a figure file in one of FIGURE_FORMATS."""
    suffix = Path(path).suffix.lstrip(".").lower()
    if suffix not in FIGURE_FORMATS:
        raise InputError(f"{path}: a figure needs one of the extensions {', '.join('.' + f for f in FIGURE_FORMATS)}")


def _plane(plane):
    if plane not in PLANES:
        raise InputError(f"plane must be one of {', '.join(PLANES)}, got {plane!r}")
    return PLANES[plane]


def position_covariances(poses, covs):
    """World-frame covariance (N, 3, 3) of the camera centre: R P_rho R^T (first order)."""
    R = poses[:, :3, :3]
    return R @ covs[:, :3, :3] @ np.swapaxes(R, -1, -2)


def plot_top_view(ax, estimate, reference=None, *, plane="xy", covs=None, every=None, label="estimate"):
    """Path of the estimate (and the reference) projected on a plane.

    Parameters
    ----------
    ax : matplotlib Axes
    estimate : ndarray of shape (N, 4, 4)
    reference : ndarray of shape (M, 4, 4), optional
    plane : {"xy", "xz", "yz"}
    covs : ndarray of shape (N, 6, 6), optional
        Tangent covariances of the estimate; 2-sigma ellipses (Mahalanobis
        distance 2 in the plane) of the position are drawn every ``every``
        frames (default: about 20 ellipses).
    """
    a, b = _plane(plane)
    if reference is not None:
        ax.plot(reference[:, a, 3], reference[:, b, 3], "k--", lw=1.0, label="ground truth")
    ax.plot(estimate[:, a, 3], estimate[:, b, 3], lw=1.2, label=label)
    if covs is not None:
        every = every or max(1, len(estimate) // 20)
        C = position_covariances(estimate, covs)[:, [a, b]][:, :, [a, b]]
        for k in range(0, len(estimate), every):
            values, vectors = np.linalg.eigh(C[k])
            minor, major = 2 * 2 * np.sqrt(np.maximum(values, 0.0))  # diameters at Mahalanobis distance 2
            angle = np.degrees(np.arctan2(vectors[1, 1], vectors[0, 1]))  # of the major axis
            centre = (estimate[k, a, 3], estimate[k, b, 3])
            ellipse = Ellipse(centre, major, minor, angle=angle, fill=False, lw=0.8, alpha=0.7)
            ax.add_patch(ellipse)
    ax.set_xlabel(f"{plane[0]} (m)")
    ax.set_ylabel(f"{plane[1]} (m)")
    ax.set_aspect("equal", adjustable="datalim")
    ax.legend(loc="best", fontsize="small")
    ax.set_title("trajectory" + (" with 2-sigma ellipses" if covs is not None else ""))
    return ax


def plot_errors_over_time(ax, timestamps, errors, *, sigma=None, ylabel="error", label="error"):
    """An error over time, with the predicted standard error as a shaded band.

    ``sigma`` (N,) is drawn from 0 to sigma and 2 sigma, e.g. sqrt(trace) of
    the translation block of the covariance.
    """
    t = np.asarray(timestamps) - timestamps[0]
    if sigma is not None:
        ax.fill_between(t, 0, 2 * sigma, alpha=0.15, color="C1", lw=0, label="predicted 2 sigma")
        ax.fill_between(t, 0, sigma, alpha=0.3, color="C1", lw=0, label="predicted 1 sigma")
    ax.plot(t, errors, lw=1.0, color="C0", label=label)
    ax.set_xlabel("time (s)")
    ax.set_ylabel(ylabel)
    ax.set_ylim(bottom=0)
    ax.legend(loc="upper right", fontsize="small")
    return ax


def plot_error_cdf(ax, errors, *, xlabel="error"):
    """Cumulative distribution of errors; ``errors`` maps a name to an array."""
    for name, values in errors.items():
        values = np.sort(np.asarray(values))
        ax.plot(values, np.arange(1, len(values) + 1) / len(values), label=name)
    ax.set_xlabel(xlabel)
    ax.set_ylabel("fraction of frames")
    ax.set_ylim(0, 1)
    ax.grid(alpha=0.3)
    ax.legend(loc="lower right", fontsize="small")
    return ax


def plot_calibration(ax, nees_values, *, dof=6):
    """Observed share of frames inside each confidence region against the ideal.

    For each probability p the observed share is the fraction of NEES values
    below the chi-square quantile of p; a consistent estimator lies on the
    diagonal, an overconfident one below it.
    """
    p = np.linspace(0.01, 0.99, 99)
    observed = np.mean(np.asarray(nees_values)[:, None] <= _chi2.ppf(p, dof)[None, :], axis=0)
    ax.plot([0, 1], [0, 1], "k--", lw=1.0, label="ideal")
    ax.plot(p, observed, lw=1.5, label="observed")
    ax.set_xlabel("confidence level")
    ax.set_ylabel("share of frames inside")
    ax.set_xlim(0, 1)
    ax.set_ylim(0, 1)
    ax.set_aspect("equal")
    ax.legend(loc="upper left", fontsize="small")
    ax.set_title(f"calibration (mean NEES {np.mean(nees_values):.2f}, ideal {dof})")
    return ax


def report_figure(path, timestamps, estimate, reference, *, covs=None, plane="xy", title=None):
    """Write a 2x2 PNG: top view, translation and rotation errors over time, and calibration or CDF.

    Parameters
    ----------
    path : str or Path
    timestamps : ndarray of shape (N,)
    estimate, reference : ndarray of shape (N, 4, 4)
        Associated frame by frame.
    covs : ndarray of shape (N, 6, 6), optional

    Returns
    -------
    matplotlib Figure
    """
    check_figure_path(path)
    from .metrics import nees, rotation_errors, translation_errors

    t_err = translation_errors(estimate, reference)
    r_err = rotation_errors(estimate, reference)
    fig, axes = plt.subplots(2, 2, figsize=(12, 9))
    plot_top_view(axes[0, 0], estimate, reference, plane=plane, covs=covs)
    sigma_t = sigma_r = None
    if covs is not None:
        sigma_t = np.sqrt(np.trace(position_covariances(estimate, covs), axis1=1, axis2=2))
        sigma_r = np.degrees(np.sqrt(np.trace(covs[:, 3:, 3:], axis1=1, axis2=2)))
    plot_errors_over_time(axes[0, 1], timestamps, t_err, sigma=sigma_t, ylabel="translation error (m)")
    plot_errors_over_time(axes[1, 0], timestamps, r_err, sigma=sigma_r, ylabel="rotation error (deg)")
    if covs is not None:
        plot_calibration(axes[1, 1], nees(estimate, covs, reference))
    else:
        plot_error_cdf(axes[1, 1], {"translation": t_err}, xlabel="translation error (m)")
    if title:
        fig.suptitle(title)
    fig.tight_layout()
    atomic_savefig(fig, path, dpi=110)
    plt.close(fig)
    return fig
