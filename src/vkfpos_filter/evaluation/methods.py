"""The methods the project compares, run on one set of predictions: ``filter``, ``run`` and ``demo`` print
and write them with these keys and the labels of :mod:`vkfpos_filter.evaluation.labels`.

====================  ============================  =========================================
key                   label                         what
====================  ============================  =========================================
``single_shot``       single-shot (APR)             the APR alone (``fusion.sequences.single_shot``)
``rpr_only``          RPR dead-reckoning            the RPR chained (``fusion.sequences.dead_reckoning``)
``ekf``               temporal (EKF)                the causal filter (``fusion.sequences.filter_sequence``)
``smoother``          smoother (RTS)                the offline smoother (``fusion.sequences.smooth_sequence``)
====================  ============================  =========================================

With ``estimator="ukf"`` the filter's label is "temporal (UKF)". Each method, and the ground truth, has one
colour (:func:`vkfpos_filter.evaluation.labels.colour`), in the matplotlib figures and in Rerun recordings
alike.
"""

from __future__ import annotations

from typing import TYPE_CHECKING

from ..fusion.options import FilterOptions
from ..fusion.sequences import dead_reckoning, filter_sequence, single_shot, smooth_sequence
from .labels import METHODS, label

if TYPE_CHECKING:
    from ..data.predictions import Predictions
    from ..data.trajectory import Trajectory

__all__ = ["run_methods", "comparison"]

_RUN = {"single_shot": single_shot, "rpr_only": dead_reckoning, "ekf": filter_sequence, "smoother": smooth_sequence}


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
