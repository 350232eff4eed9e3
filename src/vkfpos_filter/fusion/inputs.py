"""Predictions turned into the filter's inputs: the user's objects checked, and batch-major arrays made.

Internal API shared by :mod:`vkfpos_filter.fusion.sequences`, :mod:`vkfpos_filter.fusion.adaptive` and
:mod:`vkfpos_filter.localization`: the functions here take inputs their callers have checked and check
nothing themselves, except where they meet the user's objects (:func:`as_batch`, :func:`resolve_options`,
:func:`require_variances`).

The kernels take batch-major pose vectors and their variances (:class:`Inputs`); the networks'
covariances are converted into the tangent space inside the compiled step
(:mod:`vkfpos_filter.lie.gaussian` is the reference). Steps without a relative pose are bridged
(:mod:`vkfpos_filter.fusion.bridging`); the passes over these inputs are :mod:`vkfpos_filter.fusion.passes`.
"""

from __future__ import annotations

from typing import TYPE_CHECKING, NamedTuple

import numpy as np

from ..data.predictions import Predictions
from ..errors import InputError
from ..lie.gaussian import column_factors, scaled_variances
from .bridging import bridged_motion
from .options import FilterOptions

if TYPE_CHECKING:
    from ..data.predictions import PredictionsBatch

__all__ = ["Inputs", "as_batch", "apr_inputs", "resolve_options", "require_variances", "vector_inputs", "rescaled",
           "prefix", "rows"]  # fmt: skip


class Inputs(NamedTuple):
    """Batch-major pose vectors (B, M, 6) and their scaled block or per-axis variances (B, M, 2 | 6): what
    the kernels take for the APR (M = N) or the RPR (M = N - 1)."""

    pose: np.ndarray
    var: np.ndarray


def as_batch(predictions: PredictionsBatch) -> tuple[list[Predictions], bool]:
    """The sequences of one Predictions or a list of equally long ones, and whether a list was given."""
    if isinstance(predictions, Predictions):
        return [predictions], False
    if predictions is None or isinstance(predictions, str | bytes) or not hasattr(predictions, "__iter__"):
        raise InputError(f"`predictions` must be a Predictions or a non-empty list of Predictions, got "
                         f"{type(predictions).__name__}")  # fmt: skip
    batch = list(predictions)
    if not batch or not all(isinstance(p, Predictions) for p in batch):
        raise InputError("`predictions` must be a Predictions or a non-empty list of Predictions")
    lengths = {len(p) for p in batch}
    if len(lengths) > 1:
        raise InputError(f"a batch of sequences must have one length, got lengths {sorted(lengths)}")
    return batch, True


def resolve_options(options: FilterOptions | None, changes: dict) -> FilterOptions:
    """``options`` (the defaults where None) with ``changes``; an InputError for anything else."""
    if options is None:
        options = FilterOptions()
    elif not isinstance(options, FilterOptions):
        raise InputError(f"`options` must be a FilterOptions, got {type(options).__name__}")
    return options.with_changes(**changes)


def require_variances(batch: list[Predictions], options: FilterOptions, networks: tuple = ("apr", "rpr")) -> None:
    """A fixed noise model needs the networks' variances: an InputError naming the first file without."""
    if options.noise == "adaptive":
        return
    for p in batch:
        for network in networks:
            if getattr(p, f"{network}_log_var") is None:
                raise InputError(
                    f"{p.source}: no `{network}_log_var`; with the noise fixed the filter needs the networks' "
                    "variances: learn them instead with noise='adaptive' (--noise adaptive)"
                )


def apr_inputs(batch: list[Predictions], apr_scale: float | tuple) -> tuple[Inputs, np.ndarray]:
    """The APR's Inputs and valid (B, N); frames without an APR get placeholders (zero pose, unit
    variances)."""
    valid = np.array([p.apr_valid for p in batch])
    apr = Inputs(_stack(p.apr_pose for p in batch), _variances([p.log_var("apr") for p in batch], apr_scale))
    if not valid.all():
        apr.pose[~valid] = 0.0
        apr.var[~valid] = 1.0
    return apr, valid


def vector_inputs(
    batch: list[Predictions], apr_scale: float | tuple, rpr_scale: float | tuple
) -> tuple[Inputs, np.ndarray, Inputs]:
    """The APR's Inputs and valid (B, N) as :func:`apr_inputs`, and the RPR's Inputs, steps without a
    relative pose bridged (:func:`bridged_motion`, on the networks' variances before ``rpr_scale``; the
    variances then per axis)."""
    apr, valid = apr_inputs(batch, apr_scale)
    if all(p.all_rpr_valid for p in batch):
        rpr = Inputs(_stack(p.rpr_pose for p in batch), _variances([p.log_var("rpr") for p in batch], rpr_scale))
        return apr, valid, rpr
    rpr = Inputs(_stack(p.rpr_pose for p in batch), _variances([p.log_var("rpr") for p in batch], 1.0))
    var = np.repeat(rpr.var, 3, axis=-1) if rpr.var.shape[-1] == 2 else rpr.var
    pose = rpr.pose.copy()
    for b, p in enumerate(batch):
        if not p.all_rpr_valid:
            pose[b], var[b] = bridged_motion(rpr.pose[b], var[b], np.asarray(p.rpr_valid))
    return apr, valid, Inputs(pose, var * column_factors(rpr_scale, 6))  # bridged on the networks' variances


def _stack(arrays):
    """One float64 array (B, ...) of equally shaped arrays."""
    return np.array(list(arrays), dtype=np.float64)


def _variances(log_vars, scale):
    """Scaled variances (B, M, 2 | 6) of the sequences' block or per-axis log-variances (a batch that mixes
    the two is expanded per axis); see gaussian.pose_vector_covariance."""
    if len({v.shape[-1] for v in log_vars}) > 1:
        log_vars = [np.repeat(v, 3, axis=-1) if v.shape[-1] == 2 else v for v in log_vars]
    return scaled_variances(_stack(log_vars), scale)


def rescaled(inputs: Inputs, scale: float | tuple) -> Inputs:
    """Inputs with the variances multiplied by a number or (translation, rotation) factors."""
    return inputs._replace(var=inputs.var * column_factors(scale, inputs.var.shape[-1]))


def prefix(inputs: Inputs, n: int) -> Inputs:
    """The first n rows of each sequence's inputs, contiguous (as the kernels take them)."""
    return Inputs(np.ascontiguousarray(inputs.pose[:, :n]), np.ascontiguousarray(inputs.var[:, :n]))


def rows(inputs: Inputs, lo: int, hi: int) -> Inputs:
    """Rows lo .. hi - 1 of each sequence's inputs, contiguous."""
    return Inputs(np.ascontiguousarray(inputs.pose[:, lo:hi]), np.ascontiguousarray(inputs.var[:, lo:hi]))
