"""The methods the project compares, under one vocabulary: ``filter``, ``run`` and ``demo`` print and
write them with these keys and labels.

====================  ============================  =========================================
key                   label                         what
====================  ============================  =========================================
``single_shot``       single-shot (APR)             the APR alone (:func:`~.fusion.single_shot`)
``rpr_only``          RPR dead-reckoning            the RPR chained (:func:`~.fusion.dead_reckoning`)
``ekf``               temporal (EKF)                the causal filter (:func:`~.fusion.filter_sequence`)
``smoother``          smoother (RTS)                the offline smoother (:func:`~.fusion.smooth_sequence`)
====================  ============================  =========================================

With ``estimator="ukf"`` the filter's label is "temporal (UKF)". Each method, and the ground truth, has one
colour (:func:`colour`), in the matplotlib figures and in Rerun recordings alike.
"""

from __future__ import annotations

from typing import TYPE_CHECKING

from ..fusion.options import FilterOptions
from ..fusion.sequences import dead_reckoning, filter_sequence, single_shot, smooth_sequence

if TYPE_CHECKING:
    from ..data.predictions import Predictions
    from ..data.trajectory import Trajectory

__all__ = ["METHODS", "COLOURS", "label", "colour", "run_methods", "comparison"]

METHODS = ("single_shot", "rpr_only", "ekf", "smoother")
_LABELS = {
    "single_shot": "single-shot (APR)",
    "rpr_only": "RPR dead-reckoning",
    "ekf": "temporal (EKF)",
    "smoother": "smoother (RTS)",
    "rpr_only_geometric": "geometric RPR dead-reckoning",
    "ekf_geometric": "EKF, APR + geometric RPR",
    "smoother_geometric": "smoother, APR + geometric RPR",
}
#: The colour (r, g, b) of each method key, and of the ground truth.
COLOURS = {
    "ground_truth": (40, 40, 40),
    "single_shot": (31, 119, 180),
    "rpr_only": (255, 127, 14),
    "ekf": (214, 39, 40),
    "smoother": (44, 160, 44),
    "rpr_only_geometric": (148, 103, 189),
    "ekf_geometric": (140, 86, 75),
    "smoother_geometric": (227, 119, 194),
}
#: Colours of other names (estimates read from files), by their order.
_OTHERS = ((23, 190, 207), (188, 189, 34), (127, 127, 127), (255, 187, 120), (152, 223, 138), (197, 176, 213))
_RUN = {"single_shot": single_shot, "rpr_only": dead_reckoning, "ekf": filter_sequence, "smoother": smooth_sequence}


def label(method: str, options: FilterOptions | None = None) -> str:
    """The printed name of a method key (the filter's names its estimator)."""
    if method == "ekf" and options is not None and options.estimator == "ukf":
        return "temporal (UKF)"
    return _LABELS[method]


def colour(name: str, index: int = 0) -> tuple[int, int, int]:
    """The colour (r, g, b), 0-255, of a method key or label ("ekf", "temporal (EKF)"), or of the
    ``index``-th other name."""
    key = next((k for k, text in _LABELS.items() if text == name), name)
    if key == "temporal (UKF)":
        key = "ekf"
    return COLOURS.get(key, _OTHERS[index % len(_OTHERS)])


def run_methods(
    predictions: Predictions, options: FilterOptions | None = None, methods: tuple[str, ...] = METHODS
) -> dict[str, Trajectory]:
    """Trajectories of the named methods on one Predictions: dict key -> Trajectory (in ``methods`` order)."""
    options = FilterOptions() if options is None else options
    return {name: _RUN[name](predictions, options) for name in methods}


def comparison(
    trajectories: dict[str, Trajectory], gt: Trajectory, options: FilterOptions | None = None
) -> dict[str, dict]:
    """:func:`~vkfpos_filter.evaluation.reports.evaluate` of each trajectory against ``gt`` (a Trajectory on the
    same timestamps): dict label -> result, ready for :func:`~vkfpos_filter.evaluation.reports.paper_table`."""
    from .reports import evaluate

    return {label(name, options): evaluate(t, gt, max_diff=1e-6) for name, t in trajectories.items()}
