"""Filter, smooth or dead-reckon whole sequences of predictions.

The functions here take :class:`~vkfpos_filter.data.predictions.Predictions` (one, or a list of equally long
ones that then run as one batch) and :class:`~vkfpos_filter.fusion.options.FilterOptions`, run the forward pass
(:mod:`vkfpos_filter.filtering.forward`: the EKF, compiled or its numpy reference as
:mod:`vkfpos_filter.fusion.backends`
chooses, or the UKF) and, for smoothing, the RTS pass (:mod:`vkfpos_filter.filtering.smoother`) backward. With
``noise="adaptive"`` the factors on the networks' covariances are learned as :mod:`vkfpos_filter.fusion.adaptive`
says; :mod:`vkfpos_filter.fusion.inputs` turns the predictions into the filter's inputs.

Each sequence starts at its first frame with an absolute measurement; frames before it are
dead-reckoned backwards from there through the RPR.

Memory: a fixed-noise batch runs in chunks of sequences (:data:`vkfpos_filter.fusion.passes.WORKING_MEMORY`). The
adaptive filter and smoother peak at about 5.6 KB a sequence-step: their factors are shared by the whole
batch, so it runs at once.
"""

from __future__ import annotations

from collections.abc import Sequence
from typing import TYPE_CHECKING, overload

import numpy as np

from ..data.predictions import Predictions
from ..data.trajectory import Trajectory
from ..errors import InputError
from ..filtering.constant_velocity import cv_smooth
from ..filtering.forward import without_restarted_motions
from ..lie import _se3
from ..lie.gaussian import pose_vector_covariance, scale_blocks, tangent_covariance
from ..noise.motion import MotionNoise
from .adaptive import adaptive_forward, learned_motion, learned_scales, with_persistent_apr
from .backends import choose
from .inputs import apr_inputs, as_batch, require_variances, rescaled, resolve_options, vector_inputs
from .options import FilterOptions
from .passes import backfill, chunk_size, joined, run_forward, smoothed, trajectories  # fmt: skip
from .refit_schedule import scheduled_fits

if TYPE_CHECKING:
    from ..data.predictions import PredictionsBatch

__all__ = ["filter_sequence", "smooth_sequence", "dead_reckoning", "single_shot"]


def _run(predictions, options, *, smooth):
    batch, is_batch = as_batch(predictions)
    if not all(p.has_rpr for p in batch):
        return _run_motion_prior(batch, is_batch, options, smooth=smooth)
    require_variances(batch, options)
    chunk = chunk_size(len(batch[0]), smooth)
    if options.noise == "fixed" and len(batch) > chunk:  # independent sequences: in chunks
        return [tr for i in range(0, len(batch), chunk) for tr in _run(batch[i : i + chunk], options, smooth=smooth)]
    scales, backend = None, choose(len(batch) * len(batch[0]))
    if options.noise == "fixed":
        apr, valid, rpr = vector_inputs(batch, options.apr_scale, options.rpr_scale)
        forward = run_forward(apr, valid, rpr, options, smooth, backend)
    else:
        apr, valid, rpr = vector_inputs(batch, 1.0, 1.0)
        if smooth:
            scales = learned_scales(apr, valid, rpr, options, backend)
            apr, rpr = rescaled(apr, scales.apr), rescaled(rpr, scales.rpr)
            learned = options.with_changes(apr_scale=scales.apr, rpr_scale=scales.rpr)
            forward = run_forward(apr, valid, rpr, learned, True, backend)
        else:
            forward, scales = adaptive_forward(apr, valid, rpr, options, backend)
            rpr = rescaled(rpr, options.rpr_scale if scales is None else scales.rpr)  # for the back-fill
    if smooth:
        forward = smoothed(forward, rpr, backend)
        if scales is not None and not scales.identified:
            forward = with_persistent_apr(forward, apr, valid, backend)
    backfill(forward, rpr, backend)
    out = trajectories(batch, forward, scales)
    return out if is_batch else out[0]


def _run_motion_prior(batch, is_batch, options, *, smooth):
    """An APR alone: the constant-velocity prior of :mod:`vkfpos_filter.filtering.constant_velocity` for the RPR."""
    if any(p.has_rpr for p in batch):
        raise InputError("a batch mixes sequences with and without RPR predictions; run them apart")
    if options.estimator != "ekf" or options.iterations != 1:
        raise InputError("without an RPR the constant-velocity prior runs the EKF: estimator='ekf', iterations=1")
    require_variances(batch, options, networks=("apr",))
    backend = choose()
    apr, valid = apr_inputs(batch, options.apr_scale)
    Z, R = backend.pose_inputs(*apr)
    dt = np.diff(np.stack([p.timestamps for p in batch]), axis=1)
    run = {"threshold": options.threshold, "reinit_after": options.reinit_after}

    def learned(n):  # on frames 0 .. n - 1; the factors then apply to every frame
        fit, _ = learned_motion(Z[:, :n], R[:, :n], valid[:, :n], dt[:, : n - 1], options, backend)
        return fit, scale_blocks(R, fit.apr)

    noise = MotionNoise(tuple(options.acceleration), (1.0, 1.0), False)
    if options.noise == "fixed":
        forward = backend.cv_forward(Z, R, valid, dt, noise.acceleration, **run)
    elif smooth:
        noise, R_learned = learned(valid.shape[1])
        forward = backend.cv_forward(Z, R_learned, valid, dt, noise.acceleration, **run)
    else:  # causal: frames from each take-up on use what the frames before its refit gave
        fits, pieces = scheduled_fits(valid, lambda c, _: learned(c), (noise, R)), []
        for _, hi, (noise, R_now) in fits:
            pieces.append(
                backend.cv_forward(Z[:, :hi], R_now[:, :hi], valid[:, :hi], dt[:, : hi - 1], noise.acceleration, **run)
            )
        forward = joined(pieces, [lo for lo, _, _ in fits] + [fits[-1][1]])
    if smooth:
        X, _, P = cv_smooth(forward._replace(F=without_restarted_motions(forward.F, forward.accepted, forward.X,
                                                                         forward.X_prior)))  # fmt: skip
    else:
        X, P = forward.X, forward.P
    times = np.stack([p.timestamps for p in batch])
    out = [
        Trajectory(times[b], np.ascontiguousarray(X[b]), np.ascontiguousarray(P[b, :, :6, :6]), forward.nis[b],
                   forward.accepted[b], noise)
        for b in range(len(batch))
    ]  # fmt: skip
    return out if is_batch else out[0]


@overload
def filter_sequence(predictions: Predictions, options: FilterOptions | None = None, **changes) -> Trajectory: ...
@overload
def filter_sequence(
    predictions: Sequence[Predictions], options: FilterOptions | None = None, **changes
) -> list[Trajectory]: ...
def filter_sequence(
    predictions: PredictionsBatch, options: FilterOptions | None = None, **changes
) -> Trajectory | list[Trajectory]:
    """Causal filtering (the paper's "temporal" result) of one sequence or a batch.

    Parameters
    ----------
    predictions : Predictions or list of Predictions
        A list runs as one batch (all sequences of one length).
    options : FilterOptions, optional
        The defaults when omitted.
    **changes
        Fields of :class:`~vkfpos_filter.fusion.options.FilterOptions` to change (``gate=None``,
        ``apr_scale=2.0``, ...).

    Returns
    -------
    Trajectory or list of Trajectory
    """
    return _run(predictions, resolve_options(options, changes), smooth=False)


@overload
def smooth_sequence(predictions: Predictions, options: FilterOptions | None = None, **changes) -> Trajectory: ...
@overload
def smooth_sequence(
    predictions: Sequence[Predictions], options: FilterOptions | None = None, **changes
) -> list[Trajectory]: ...
def smooth_sequence(
    predictions: PredictionsBatch, options: FilterOptions | None = None, **changes
) -> Trajectory | list[Trajectory]:
    """Offline smoothing: the forward filter, then the SE(3) RTS pass backwards.

    Same parameters and return type as :func:`filter_sequence`; ``nis`` and ``accepted`` are those of
    the forward pass.
    """
    return _run(predictions, resolve_options(options, changes), smooth=True)


@overload
def dead_reckoning(predictions: Predictions, options: FilterOptions | None = None, **changes) -> Trajectory: ...
@overload
def dead_reckoning(
    predictions: Sequence[Predictions], options: FilterOptions | None = None, **changes
) -> list[Trajectory]: ...
def dead_reckoning(
    predictions: PredictionsBatch, options: FilterOptions | None = None, **changes
) -> Trajectory | list[Trajectory]:
    """RPR alone: chain the relative poses from the first APR pose, with covariances (None for a
    sequence whose networks report no variances).

    Only ``rpr_scale`` of the options matters.

    Returns
    -------
    Trajectory or list of Trajectory
    """
    options = resolve_options(options, changes)
    batch, is_batch = as_batch(predictions)
    without = next((p for p in batch if not p.has_rpr), None)
    if without is not None:
        raise InputError(f"{without.source}: no `rpr_pose`: RPR dead-reckoning needs relative poses")
    apr, valid, rpr = vector_inputs(batch, 1.0, options.rpr_scale)
    first_only = np.zeros_like(valid)
    first_only[np.arange(valid.shape[0]), np.argmax(valid, axis=1)] = True
    backend = choose()
    forward = run_forward(apr, first_only, rpr, FilterOptions(gate=None, reinit_after=None), False, backend)
    backfill(forward, rpr, backend)
    chained = trajectories(batch, forward)
    for p, trajectory in zip(batch, chained, strict=True):
        if not p.has_variances:
            trajectory.covs = None
    return chained if is_batch else chained[0]


def single_shot(predictions: Predictions, options: FilterOptions | None = None, **changes) -> Trajectory:
    """APR alone (the paper's "single-shot" result) on the frames that have one, with covariances (None
    where the APR reports no variances).

    Only ``apr_scale`` of the options matters.
    """
    options = resolve_options(options, changes)
    if not isinstance(predictions, Predictions):
        raise InputError(f"`predictions` must be a Predictions, got {type(predictions).__name__}")
    p = predictions
    keep = np.asarray(p.apr_valid)
    poses = _se3.from_pose_vector(p.apr_pose[keep])
    covs = None
    if p.apr_log_var is not None:
        covs = tangent_covariance(p.apr_pose[keep], pose_vector_covariance(p.apr_log_var[keep], options.apr_scale))
    return Trajectory(p.timestamps[keep].copy(), poses, covs, np.full(keep.sum(), np.nan), np.ones(keep.sum(), bool))
