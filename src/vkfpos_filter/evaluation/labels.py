"""The methods' keys, their printed labels and their colours: one vocabulary for the tables, the figures
and the Rerun recordings. This module imports nothing of the filter, so that a figure or a recording
does not pull in the filter stack.
"""

from __future__ import annotations

from typing import TYPE_CHECKING

if TYPE_CHECKING:
    from ..fusion.options import FilterOptions

__all__ = ["METHODS", "COLOURS", "label", "colour"]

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
