"""Figures: top view with covariance ellipses, errors over time, error CDF, calibration.

Every plotting function takes the matplotlib ``Axes`` first and returns it;
:func:`report_figure` lays the four out for one or several estimates and writes the figure. matplotlib is
imported with the Agg backend, so no display is needed.
"""

from __future__ import annotations

from pathlib import Path
from typing import TYPE_CHECKING, Any, NamedTuple

import matplotlib

matplotlib.use("Agg")

import matplotlib.pyplot as plt  # noqa: E402
import numpy as np  # noqa: E402
from matplotlib.patches import Ellipse  # noqa: E402

from .. import _chi2  # noqa: E402
from .._files import atomic_savefig  # noqa: E402
from ..errors import InputError  # noqa: E402
from ..lie.gaussian import world_covariance  # noqa: E402
from .labels import colour  # noqa: E402

if TYPE_CHECKING:
    from matplotlib.axes import Axes
    from matplotlib.figure import Figure

    from .._typing import PathLike

__all__ = [
    "plot_top_view",
    "plot_errors_over_time",
    "plot_error_cdf",
    "plot_calibration",
    "report_figure",
    "auto_plane",
    "Matched",
    "error_distributions_figure",
    "PLANES",
]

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
    return world_covariance(poses, covs)[:, :3, :3]


def auto_plane(poses: np.ndarray) -> str:
    """The axis-aligned plane ("xy", "xz" or "yz") seen from above for camera poses T_wc (N, 4, 4).

    "Down" is the cameras' mean image y axis (second column of R_wc: x right, y down, as 7-Scenes,
    TUM, Cambridge and KITTI cameras) where the cameras agree on it (mean length above 0.5, the camera
    held upright), else the direction of least spread of the positions; the plane is the one
    orthogonal to the world axis nearest to it.
    """
    poses = np.asarray(poses, float)
    down = poses[:, :3, 1].mean(axis=0)
    if np.linalg.norm(down) < 0.5 and len(poses) >= 3:
        down = np.linalg.eigh(np.cov(poses[:, :3, 3].T))[1][:, 0]
    normal = int(np.argmax(np.abs(down)))
    return {0: "yz", 1: "xz", 2: "xy"}[normal]


def _ellipses(ax, poses, covs, a, b, every, extent, color):
    """2-sigma ellipses of the position every ``every`` frames; those wider than half the path's extent
    (the first frames, before the filter settles) are left out so that they do not swamp the view."""
    C = position_covariances(poses, covs)[:, [a, b]][:, :, [a, b]]
    drawn = 0
    for k in range(0, len(poses), every):
        values, vectors = np.linalg.eigh(C[k])
        minor, major = 2 * 2 * np.sqrt(np.maximum(values, 0.0))  # diameters at Mahalanobis distance 2
        if extent > 0 and major > 0.5 * extent:
            continue
        angle = np.degrees(np.arctan2(vectors[1, 1], vectors[0, 1]))  # of the major axis
        centre = (poses[k, a, 3], poses[k, b, 3])
        ax.add_patch(Ellipse(centre, major, minor, angle=angle, fill=False, lw=0.8, alpha=0.7, color=color))
        drawn += 1
    return drawn


def plot_top_view(
    ax: Axes, estimate: np.ndarray, reference: np.ndarray | None = None, *, plane: str = "xy",
    covs: np.ndarray | None = None, every: int | None = None, label: str = "estimate", color: str | None = None,
    errors: np.ndarray | None = None,
) -> Axes:  # fmt: skip
    """Path of the estimate (and the reference) projected on a plane, with start (o) and end (s) markers.

    Parameters
    ----------
    ax : matplotlib Axes
    estimate : ndarray of shape (N, 4, 4)
    reference : ndarray of shape (M, 4, 4), optional
        Drawn dashed, once (pass it with the first of several estimates).
    plane : {"xy", "xz", "yz", "auto"}
        "auto": :func:`auto_plane` of the reference (else the estimate).
    covs : ndarray of shape (N, 6, 6), optional
        Tangent covariances of the estimate; 2-sigma ellipses (Mahalanobis
        distance 2 in the plane) of the position are drawn every ``every``
        frames (default: about 20 ellipses), except those wider than half the path.
    errors : ndarray of shape (N,), optional
        Colour the path by these (e.g. translation errors, m), with a colour bar.
    """
    if plane == "auto":
        plane = auto_plane(estimate if reference is None else reference)
    a, b = _plane(plane)
    if reference is not None:
        ax.plot(reference[:, a, 3], reference[:, b, 3], "k--", lw=1.0, label="ground truth")
        ax.plot(reference[0, a, 3], reference[0, b, 3], "ko", ms=6, mfc="none", label="start")
        ax.plot(reference[-1, a, 3], reference[-1, b, 3], "ks", ms=6, mfc="none", label="end")
    x, y = estimate[:, a, 3], estimate[:, b, 3]
    if errors is not None:
        from matplotlib.collections import LineCollection

        segments = np.stack([np.column_stack((x[:-1], y[:-1])), np.column_stack((x[1:], y[1:]))], axis=1)
        lines = LineCollection(list(segments), array=np.asarray(errors)[:-1], cmap="viridis", lw=2.0, label=label)
        ax.add_collection(lines)
        ax.figure.colorbar(lines, ax=ax, label=f"{label}: translation error (m)")
        ax.autoscale_view()
        drawn: Any = color or "C0"
    else:
        (line,) = ax.plot(x, y, lw=1.2, label=label, color=color)
        drawn = line.get_color()
    ax.plot(x[0], y[0], "o", ms=4, color=drawn)
    ax.plot(x[-1], y[-1], "s", ms=4, color=drawn)
    if covs is not None:
        path = reference if reference is not None else estimate
        extent = float(np.ptp(path[:, [a, b], 3], axis=0).max())
        _ellipses(ax, estimate, covs, a, b, every or max(1, len(estimate) // 20), extent, drawn)
    ax.set_xlabel(f"{plane[0]} (m)")
    ax.set_ylabel(f"{plane[1]} (m)")
    ax.set_aspect("equal", adjustable="datalim")
    ax.legend(loc="best", fontsize="small")
    ax.set_title(f"trajectory, plane {plane}" + (" with 2-sigma ellipses" if covs is not None else ""))
    return ax


def plot_errors_over_time(
    ax: Axes, timestamps: np.ndarray, errors: np.ndarray, *, sigma: np.ndarray | None = None, ylabel: str = "error",
    label: str = "error", color: str = "C0", start: float | None = None, legend: bool = True,
) -> Axes:  # fmt: skip
    """An error over time, with the predicted standard error as a shaded band.

    ``sigma`` (N,) is drawn from 0 to sigma and 2 sigma, e.g. sqrt(trace) of
    the translation block of the covariance. Time counts from ``start`` (default the first timestamp).
    ``legend=False`` leaves the legend to the caller (:func:`report_figure` draws one for both panels,
    outside them).
    """
    t = np.asarray(timestamps) - (timestamps[0] if start is None else start)
    if sigma is not None:
        ax.fill_between(t, 0, 2 * sigma, alpha=0.12, color=color, lw=0, label=f"{label}: predicted 2 sigma")
        ax.fill_between(t, 0, sigma, alpha=0.25, color=color, lw=0, label=f"{label}: predicted 1 sigma")
    ax.plot(t, errors, lw=1.0, color=color, label=label)
    ax.set_xlabel("time (s)")
    ax.set_ylabel(ylabel)
    ax.set_ylim(bottom=0)
    if legend:
        ax.legend(loc="upper right", fontsize="small")
    return ax


def plot_error_cdf(
    ax: Axes, errors: dict[str, np.ndarray], *, xlabel: str = "error", colors: dict[str, str] | None = None
) -> Axes:
    """Cumulative distribution of errors; ``errors`` maps a name to an array (``colors`` a name to its colour)."""
    for name, values in errors.items():
        values = np.sort(np.asarray(values))
        ax.plot(values, np.arange(1, len(values) + 1) / len(values), label=name, color=(colors or {}).get(name))
    ax.set_xlabel(xlabel)
    ax.set_ylabel("fraction of frames")
    ax.set_ylim(0, 1)
    ax.grid(alpha=0.3)
    ax.legend(loc="lower right", fontsize="small")
    return ax


def plot_calibration(
    ax: Axes, nees_values: np.ndarray, *, dof: int = 6, label: str = "observed", color: str | None = None
) -> Axes:
    """Observed share of frames inside each confidence region against the ideal.

    For each probability p the observed share is the fraction of NEES values
    below the chi-square quantile of p; a consistent estimator lies on the
    diagonal, an overconfident one below it.
    """
    p = np.linspace(0.01, 0.99, 99)
    observed = np.mean(np.asarray(nees_values)[:, None] <= _chi2.ppf(p, dof)[None, :], axis=0)
    if not any(line.get_label() == "ideal" for line in ax.lines):
        ax.plot([0, 1], [0, 1], "k--", lw=1.0, label="ideal")
    ax.plot(p, observed, lw=1.5, label=f"{label} (mean NEES {np.mean(nees_values):.2f})", color=color)
    ax.set_xlabel("confidence level")
    ax.set_ylabel("share of frames inside")
    ax.set_xlim(0, 1)
    ax.set_ylim(0, 1)
    ax.set_aspect("equal")
    ax.legend(loc="upper left", fontsize="small")
    ax.set_title(f"calibration (ideal mean NEES {dof})")
    return ax


class Matched(NamedTuple):
    """One estimate for :func:`report_figure`, associated with the ground truth frame by frame."""

    name: str
    timestamps: np.ndarray  # (N,) s
    poses: np.ndarray  # (N, 4, 4) T_wc, aligned as wanted
    reference: np.ndarray  # (N, 4, 4) the matched ground-truth poses
    covs: np.ndarray | None = None  # (N, 6, 6) right-tangent covariances, or None


def report_figure(
    path: PathLike, reference: np.ndarray, estimates: list[Matched], *, plane: str = "auto", color_error: bool = False,
    title: str | None = None,
) -> Figure:  # fmt: skip
    """Write a 2x2 figure of one or several estimates against the ground truth: top view (start and end
    marked, 2-sigma ellipses where an estimate has covariances), translation and rotation errors over
    time for each, and the calibration curves of those with covariances (else the error CDFs).

    Parameters
    ----------
    path : str or Path
        A file in one of FIGURE_FORMATS.
    reference : ndarray of shape (M, 4, 4)
        The ground-truth path.
    estimates : list of Matched
    plane : {"auto", "xy", "xz", "yz"}
    color_error : bool
        Colour the first estimate's path by its translation error.

    Returns
    -------
    matplotlib Figure
    """
    check_figure_path(path)
    from .metrics import nees, rotation_errors, translation_errors

    if plane == "auto":
        plane = auto_plane(reference)
    start = min(e.timestamps[0] for e in estimates)
    fig, axes = plt.subplots(2, 2, figsize=(12, 9))
    calibrated = {}
    colors = {e.name: "#{:02x}{:02x}{:02x}".format(*colour(e.name, k)) for k, e in enumerate(estimates)}
    for k, e in enumerate(estimates):
        color = colors[e.name]
        t_err = translation_errors(e.poses, e.reference)
        r_err = rotation_errors(e.poses, e.reference)
        plot_top_view(
            axes[0, 0], e.poses, reference if k == 0 else None, plane=plane, covs=e.covs, label=e.name,
            color=color, errors=t_err if color_error and k == 0 else None,
        )  # fmt: skip
        sigma_t = sigma_r = None
        if e.covs is not None:
            sigma_t = np.sqrt(np.trace(position_covariances(e.poses, e.covs), axis1=1, axis2=2))
            sigma_r = np.degrees(np.sqrt(np.trace(e.covs[:, 3:, 3:], axis1=1, axis2=2)))
            calibrated[e.name] = nees(e.poses, e.covs, e.reference)
        common = {"label": e.name, "color": color, "start": start, "legend": False}
        plot_errors_over_time(axes[0, 1], e.timestamps, t_err, sigma=sigma_t, ylabel="translation error (m)", **common)
        plot_errors_over_time(axes[1, 0], e.timestamps, r_err, sigma=sigma_r, ylabel="rotation error (deg)", **common)
    if calibrated:
        for name, values in calibrated.items():
            plot_calibration(axes[1, 1], values, label=name, color=colors[name])
    else:
        cdf = {e.name: translation_errors(e.poses, e.reference) for e in estimates}
        plot_error_cdf(axes[1, 1], cdf, xlabel="translation error (m)", colors=colors)
    if title:
        fig.suptitle(title)
    # one legend for both error panels, below the figure: over them it would hide the errors it names
    handles, labels = axes[0, 1].get_legend_handles_labels()
    rows = 1 + (len(labels) - 1) // 3
    fig.legend(handles, labels, loc="lower center", ncol=min(3, len(labels)), fontsize="small", frameon=False)
    fig.tight_layout(rect=(0.0, 0.025 * rows + 0.01, 1.0, 1.0))
    atomic_savefig(fig, path, dpi=110)
    plt.close(fig)
    return fig


def error_distributions_figure(path: PathLike, results: dict[str, dict]) -> Figure:
    """Box plots of the translation and rotation errors of named results side by side (as evo_res), from
    :func:`~vkfpos_filter.evaluation.reports.evaluate` results with ``per_frame`` (or loaded saved results)."""
    check_figure_path(path)
    names = list(results)
    fig, axes = plt.subplots(1, 2, figsize=(max(8, 1.6 * len(names) + 4), 4.5))
    for ax, key, unit in (
        (axes[0], "translation_m", "translation error (m)"),
        (axes[1], "rotation_deg", "rotation error (deg)"),
    ):
        ax.boxplot([results[n]["per_frame"][key] for n in names], showfliers=False)
        ax.set_xticks(range(1, len(names) + 1), names, rotation=20)
        ax.set_ylabel(unit)
        ax.grid(alpha=0.3, axis="y")
    fig.tight_layout()
    atomic_savefig(fig, path, dpi=110)
    plt.close(fig)
    return fig
