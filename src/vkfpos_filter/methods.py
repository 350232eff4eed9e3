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

With ``estimator="ukf"`` the filter's label is "temporal (UKF)".
"""

from __future__ import annotations

from typing import TYPE_CHECKING

from .fusion import dead_reckoning, filter_sequence, single_shot, smooth_sequence
from .options import FilterOptions

if TYPE_CHECKING:
    from .predictions import Predictions
    from .trajectory import Trajectory

__all__ = ["METHODS", "label", "run_methods", "comparison"]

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
_RUN = {"single_shot": single_shot, "rpr_only": dead_reckoning, "ekf": filter_sequence, "smoother": smooth_sequence}


def label(method: str, options: FilterOptions | None = None) -> str:
    """The printed name of a method key (the filter's names its estimator)."""
    if method == "ekf" and options is not None and options.estimator == "ukf":
        return "temporal (UKF)"
    return _LABELS[method]


def run_methods(
    predictions: Predictions, options: FilterOptions | None = None, methods: tuple[str, ...] = METHODS
) -> dict[str, Trajectory]:
    """Trajectories of the named methods on one Predictions: dict key -> Trajectory (in ``methods`` order)."""
    options = FilterOptions() if options is None else options
    return {name: _RUN[name](predictions, options) for name in methods}


def comparison(
    trajectories: dict[str, Trajectory], gt: Trajectory, options: FilterOptions | None = None
) -> dict[str, dict]:
    """:func:`~vkfpos_filter.evaluation.evaluate` of each trajectory against ``gt`` (a Trajectory on the
    same timestamps): dict label -> result, ready for :func:`~vkfpos_filter.evaluation.paper_table`."""
    from .evaluation import evaluate

    return {label(name, options): evaluate(t, gt, max_diff=1e-6) for name, t in trajectories.items()}
