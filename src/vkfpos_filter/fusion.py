"""Filter, smooth or dead-reckon whole sequences of predictions.

The functions here take :class:`~vkfpos_filter.predictions.Predictions` (one, or a list of equally long
ones that then run as one batch) and :class:`~vkfpos_filter.options.FilterOptions`, run the forward pass
(:mod:`vkfpos_filter.forward`: the EKF, compiled or its numpy reference as :mod:`vkfpos_filter._backends`
chooses, or the UKF) and, for smoothing, the RTS pass (:mod:`vkfpos_filter.smoother`) backward. The
network covariances are converted into the tangent space inside the compiled step
(:mod:`vkfpos_filter.gaussian` is the reference).

Each sequence starts at its first frame with an absolute measurement; frames before it are
dead-reckoned backwards from there through the RPR.

Memory, measured per sequence-step (``tracemalloc``, 200-frame sequences): the results take about
440 B (pose, covariance, NIS); the fixed-noise filter peaks at about 0.6 KB and the smoother at
about 2.7 KB, and a fixed-noise batch is run in chunks of sequences that keep the working arrays
under WORKING_MEMORY. The adaptive filter and smoother peak at about 5.6 KB: their factors are
shared by the whole batch, so it runs at once.
"""

from __future__ import annotations

from collections.abc import Sequence
from itertools import groupby
from typing import TYPE_CHECKING, NamedTuple, overload

import numpy as np

from . import _se3
from ._backends import choose
from .errors import InputError
from .forward import ForwardPass, forward_pass
from .gaussian import pose_vector_covariance, tangent_covariance, variance_scale
from .options import FilterOptions
from .predictions import Predictions
from .trajectory import Trajectory

if TYPE_CHECKING:
    from ._typing import PredictionsBatch
    from .noise import NoiseScales

__all__ = ["filter_sequence", "smooth_sequence", "dead_reckoning", "single_shot", "learn_noise", "FIRST_REFIT"]

#: Bytes of working arrays a fixed-noise batch may take at once (about 2.7 KB a sequence-step smoothed).
WORKING_MEMORY = 512 * 2**20
_WORKING_BYTES_PER_STEP = {False: 600, True: 2700}

#: The causal adaptive filter first learns its noise factors after this many frames (then at 2x, 4x, ...).
FIRST_REFIT = 40


def _as_batch(predictions):
    if isinstance(predictions, Predictions):
        return [predictions], False
    batch = list(predictions)
    if not batch or not all(isinstance(p, Predictions) for p in batch):
        raise InputError("expected a Predictions or a non-empty list of Predictions")
    lengths = {len(p) for p in batch}
    if len(lengths) > 1:
        raise InputError(f"a batch of sequences must have one length, got lengths {sorted(lengths)}")
    return batch, True


def _options(options, changes):
    if options is None:
        options = FilterOptions()
    elif not isinstance(options, FilterOptions):
        raise InputError(f"`options` must be a FilterOptions, got {type(options).__name__}")
    return options.with_changes(**changes)


def _require_variances(batch, options, networks=("apr", "rpr")):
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


class _Inputs(NamedTuple):
    """Batch-major pose vectors (B, M, 6) and their scaled block or per-axis variances (B, M, 2 | 6): what
    the kernels take for the APR (M = N) or the RPR (M = N - 1)."""

    pose: np.ndarray
    var: np.ndarray


def _vector_inputs(batch, apr_scale, rpr_scale):
    """The APR's and the RPR's _Inputs and valid (B, N); frames without an APR get placeholders (zero pose,
    unit variances). ``rpr_scale`` None: no RPR inputs (None)."""
    valid = np.array([p.apr_valid for p in batch])
    apr = _Inputs(_stack(p.apr_pose for p in batch), _variances([p.log_var("apr") for p in batch], apr_scale))
    if not valid.all():
        apr.pose[~valid] = 0.0
        apr.var[~valid] = 1.0
    if rpr_scale is None:  # an APR alone
        return apr, valid, None
    rpr = _Inputs(_stack(p.rpr_pose for p in batch), _variances([p.log_var("rpr") for p in batch], rpr_scale))
    return apr, valid, rpr


def _stack(arrays):
    """One float64 array (B, ...) of equally shaped arrays."""
    return np.array(list(arrays), dtype=np.float64)


def _variances(log_vars, scale):
    """Scaled variances (B, M, 2 | 6) of the sequences' block or per-axis log-variances (a batch that mixes
    the two is expanded per axis); see gaussian.pose_vector_covariance."""
    if len({v.shape[-1] for v in log_vars}) > 1:
        log_vars = [np.repeat(v, 3, axis=-1) if v.shape[-1] == 2 else v for v in log_vars]
    var = np.exp(_stack(log_vars))
    per_axis = variance_scale(scale)
    var *= per_axis[[0, 3]] if var.shape[-1] == 2 else per_axis
    return var


def _rescaled(inputs, scale):
    """_Inputs with the variances multiplied by a number or (translation, rotation) factors."""
    per_axis = variance_scale(scale)
    return inputs._replace(var=inputs.var * (per_axis[[0, 3]] if inputs.var.shape[-1] == 2 else per_axis))


def _forward(apr, valid, rpr, options, keep_priors, backend):
    """The forward pass of ``options.estimator`` over batch-major inputs: a ForwardPass."""
    if options.estimator == "ekf":
        return backend.vector_forward(apr, valid, rpr, options, keep_priors)
    from .ukf import UnscentedSE3Filter

    def make_filter():
        return UnscentedSE3Filter(gate=options.gate, reinit_after=options.reinit_after)

    return forward_pass(make_filter, *backend.pose_inputs(*apr), valid, *backend.pose_inputs(*rpr))


def _prediction_jacobians(rpr, backend):
    """F_k = Ad(U_k^-1) (B, N, 6, 6) as the smoother indexes them (F[:, 0] unused)."""
    return _motion_terms(rpr, backend)[0]


def _motion_terms(rpr, backend):
    """F_k = Ad(U_k^-1) and the motions' covariances Q_k, (B, N, 6, 6) each, as the smoother indexes them
    (index 0 unused)."""
    U, Q = backend.pose_inputs(*rpr)
    first = np.broadcast_to(np.eye(6), (U.shape[0], 1, 6, 6))
    return np.concatenate((first, backend.adjoint_inverse(U)), axis=1), np.concatenate((first, Q), axis=1)


def _smoothed(forward, rpr, backend):
    """The forward pass with X, P replaced by the RTS smoother's."""
    F, Q = _motion_terms(rpr, backend)
    Xs, Ps = backend.rts_smooth(forward.X, forward.P, forward.X_prior, forward.P_prior, F, Q)
    return forward._replace(X=Xs, P=Ps)


def _backfill(forward, rpr, backend):
    """Dead-reckon frames before each sequence's first APR backwards: X_k = X_{k+1} U_k^-1, in place."""
    X, P, start = forward.X, forward.P, forward.start
    for b in np.flatnonzero(start > 0):
        U, Q = backend.pose_inputs(rpr.pose[b : b + 1, : start[b]], rpr.var[b : b + 1, : start[b]])
        for k in range(start[b] - 1, -1, -1):
            Ad = _se3.adjoint(U[0, k])
            X[b, k] = X[b, k + 1] @ _se3.inverse(U[0, k])
            P[b, k] = Ad @ (P[b, k + 1] + Q[0, k]) @ Ad.T  # X_k Exp(Ad(U)(e - w)) to first order


def _trajectories(batch, is_batch, forward: ForwardPass, noise=None):
    """Trajectories of a batch-major pass, each a contiguous block of its own."""
    X, P, nis, accepted = (np.ascontiguousarray(a) for a in forward[:4])
    times = np.stack([p.timestamps for p in batch])
    out = [Trajectory(times[b], X[b], P[b], nis[b], accepted[b], noise) for b in range(len(batch))]
    return out if is_batch else out[0]


def _learned_scales(apr, valid, rpr, options, backend, prior_ratio=(1.0, 1.0), previous=None):
    """EM (vkfpos_filter.noise.estimate_scales) on unscaled batch-major inputs, from options' factors."""

    def forward(apr_scale, rpr_scale, run_options):
        return _forward(_rescaled(apr, apr_scale), valid, _rescaled(rpr, rpr_scale), run_options, True, backend)

    def smoothed(passed, rpr_scale):
        return _smoothed(passed, _rescaled(rpr, rpr_scale), backend)

    inputs = (*backend.pose_inputs(*apr), valid, *backend.pose_inputs(*rpr))
    F = _prediction_jacobians(rpr, backend)
    return _em_scales(forward, smoothed, inputs, F, options, prior_ratio, previous, backend)


def _learned_tangent_scales(Z, R, valid, U, Q, options, backend, prior_ratio=(1.0, 1.0), previous=None):
    """:func:`_learned_scales` on unscaled tangent inputs (B, N, ...) of any covariance structure, as
    :class:`vkfpos_filter.ekf.EKF` takes them (sequences that start at their first frame)."""
    from .noise import scale_blocks

    first = np.broadcast_to(np.eye(6), (U.shape[0], 1, 6, 6))
    F = np.concatenate((first, backend.adjoint_inverse(U)), axis=1)
    Q_padded = np.concatenate((first, Q), axis=1)

    def forward(apr_scale, rpr_scale, run_options):
        return backend.tangent_forward(Z, scale_blocks(R, apr_scale), valid, U, scale_blocks(Q, rpr_scale), run_options)

    def smoothed(passed, rpr_scale):
        Q_scaled = scale_blocks(Q_padded, rpr_scale)
        Xs, Ps = backend.rts_smooth(passed.X, passed.P, passed.X_prior, passed.P_prior, F, Q_scaled)
        return passed._replace(X=Xs, P=Ps)

    return _em_scales(forward, smoothed, (Z, R, valid, U, Q), F, options, prior_ratio, previous, backend)


def _em_scales(forward, smoothed, inputs, F, options, prior_ratio, previous, backend):
    """vkfpos_filter.noise.learn_scales over ``forward(apr_scale, rpr_scale, options)`` (a ForwardPass with
    priors) and ``smoothed(passed, rpr_scale)`` (that pass with the smoothed states), for the tangent
    ``inputs`` (Z, R, valid, U, Q) and prediction Jacobians F (B, N, 6, 6), with the E-step of ``backend``."""
    from .noise import learn_scales

    def run_smoother(apr_scale, rpr_scale, gated):
        run_options = options.with_changes(apr_scale=apr_scale, rpr_scale=rpr_scale, estimator="ekf")
        if not gated:
            run_options = run_options.with_changes(gate=None, reinit_after=None)
        passed = forward(apr_scale, rpr_scale, run_options)
        smooth = smoothed(passed, rpr_scale)
        C = backend.cross_covariances(passed.X, smooth.X, smooth.P, passed.X_prior, passed.P, passed.P_prior, F)
        return passed, smooth.X, smooth.P, C

    start = np.argmax(inputs[2], axis=1)
    fallback = (options.apr_scale, options.rpr_scale)
    return learn_scales(
        run_smoother, inputs, start, options.threshold, prior_ratio=prior_ratio, fallback=fallback,
        previous=previous, iterations=options.em_iterations, ratios=backend.residual_ratios,
        likelihood=backend.log_likelihood,
    )  # fmt: skip


def learn_noise(predictions: PredictionsBatch, options: FilterOptions | None = None, **changes) -> NoiseScales:
    """Learn the factors on the networks' covariances from the predictions alone (EM on the smoother).

    Parameters
    ----------
    predictions : Predictions or list of Predictions
        A list is one batch: the factors are shared by all its sequences (one network, one scene).
    options, **changes
        As :func:`filter_sequence`; the gate is used and the scales are the fallback (see
        :func:`vkfpos_filter.noise.learn_scales`). EM runs on the EKF and the RTS smoother whatever the
        estimator.

    Returns
    -------
    vkfpos_filter.noise.NoiseScales
        Factors (translation, rotation) to pass as ``apr_scale`` and ``rpr_scale``.
    """
    options = _options(options, changes)
    batch, _ = _as_batch(predictions)
    apr, valid, rpr = _vector_inputs(batch, 1.0, 1.0)
    return _learned_scales(apr, valid, rpr, options, choose())


def _refit_frames(N):
    """The frames at which the causal adaptive filter learns its factors anew: 40, 80, 160, ... < N."""
    frames = []
    while (frames[-1] * 2 if frames else FIRST_REFIT) < N:
        frames.append(frames[-1] * 2 if frames else FIRST_REFIT)
    return frames


def _prefix(inputs, n):
    """The first n rows of each sequence's inputs, contiguous (as the kernels take them)."""
    return _Inputs(np.ascontiguousarray(inputs.pose[:, :n]), np.ascontiguousarray(inputs.var[:, :n]))


def _refit_scales(apr, valid, rpr, options, backend, current, scales):
    """One refit of the causal adaptive filter on the frames before it (unscaled inputs)."""
    return _learned_scales(apr, valid, rpr, options, backend, *_refit_priors(current, scales))


def _refit_priors(current: tuple, scales: NoiseScales | None) -> tuple[tuple, NoiseScales | None]:
    """What a causal refit starts from: it keeps the RPR-to-APR ratio of the ``current`` (apr_scale,
    rpr_scale) unless the data reject it, and starts EM from the last fit ``scales`` where that was
    identified. Returns (prior_ratio, previous) for :func:`_learned_scales`."""
    apr_scale, rpr_scale = current
    ratio = tuple(variance_scale(rpr_scale)[[0, 3]] / variance_scale(apr_scale)[[0, 3]])
    return ratio, scales if scales is not None and scales.identified else None


def _learned_motion(Z, R, valid, dt, options):
    """The constant-velocity prior's noise learned on these frames (MotionNoise) and R (..., 6, 6) with its
    blocks scaled by the learned APR factors."""
    from .constant_velocity import learn_motion_noise

    fit = learn_motion_noise(Z, R, valid, dt, options.acceleration, threshold=options.threshold)
    return fit, _scaled_blocks(R, fit.apr)


def _adaptive_forward(apr, valid, rpr, options, backend):
    """The causal adaptive filter on unscaled inputs: (ForwardPass, NoiseScales or None).

    Frames before the first refit frame use ``options``' factors; frames from refit frame c on (to the
    next) are filtered with the factors that :func:`learn_noise` finds on frames 0 .. c - 1 (keeping the
    RPR-to-APR ratio of the factors before unless the data reject it), so every estimate depends on
    earlier frames only; where that refit leaves the APR's persistence unresolved, their covariances
    allow for it (:func:`vkfpos_filter.noise.persistent_covariance`). Refitting at doubling frame counts
    keeps the total work at about twice one fit on the whole sequence. A refit is skipped while a sequence
    has no APR yet. The refits read the inputs only, so they all run first; the filter then runs one pass
    for each stretch of consecutive refits that found the same factors (it is causal: a pass to a later
    frame agrees with a shorter one on the frames they share).
    """
    N = valid.shape[1]
    factors, scales = (options.apr_scale, options.rpr_scale), None
    bounds = [0] + _refit_frames(N) + [N]
    schedule = []  # (lo, hi, factors, persistent): frames lo .. hi - 1 and how they are filtered
    for lo, hi in zip(bounds[:-1], bounds[1:], strict=False):
        if lo > 0 and valid[:, :lo].any(axis=1).all():
            scales = _refit_scales(_prefix(apr, lo), valid[:, :lo], _prefix(rpr, lo - 1), options, backend,
                                   factors, scales)  # fmt: skip
            factors = (scales.apr, scales.rpr)
        schedule.append((lo, hi, factors, scales is not None and not scales.identified))
    pieces = []
    for stretch in _stretches(schedule):
        (apr_scale, rpr_scale), end = stretch[0][2], stretch[-1][1]
        run_options = options.with_changes(apr_scale=apr_scale, rpr_scale=rpr_scale)
        scaled = _rescaled(_prefix(apr, end), apr_scale)
        forward = _forward(
            scaled, valid[:, :end], _rescaled(_prefix(rpr, end - 1), rpr_scale), run_options, False, backend
        )
        if any(persistent for *_, persistent in stretch):
            allowing = _with_persistent_apr(forward, scaled, valid[:, :end], backend)
        for lo, hi, _, persistent in stretch:
            pieces.append([a[:, lo:hi] for a in (allowing if persistent else forward)[:4]])
    X, P, nis, accepted = (np.concatenate(parts, axis=1) for parts in zip(*pieces, strict=True))
    return ForwardPass(X, P, nis, accepted, None, None, np.argmax(valid, axis=1)), scales


def _stretches(schedule: list) -> list[list]:
    """The pieces (lo, hi, factors, persistent) of a schedule in runs of consecutive ones whose factors
    (apr_scale, rpr_scale) scale the networks' variances alike."""

    def per_axis(piece):
        return tuple(tuple(np.broadcast_to(variance_scale(f), 6)) for f in piece[2])

    return [list(run) for _, run in groupby(schedule, key=per_axis)]


def _run(predictions, options, *, smooth):
    batch, is_batch = _as_batch(predictions)
    if not all(p.has_rpr for p in batch):
        return _run_motion_prior(batch, is_batch, options, smooth=smooth)
    _require_variances(batch, options)
    chunk = max(1, WORKING_MEMORY // (_WORKING_BYTES_PER_STEP[smooth] * len(batch[0])))
    if options.noise == "fixed" and len(batch) > chunk:  # independent sequences: in chunks
        return [tr for i in range(0, len(batch), chunk) for tr in _run(batch[i : i + chunk], options, smooth=smooth)]
    scales, backend = None, choose()
    if options.noise == "fixed":
        apr, valid, rpr = _vector_inputs(batch, options.apr_scale, options.rpr_scale)
        forward = _forward(apr, valid, rpr, options, smooth, backend)
    else:
        apr, valid, rpr = _vector_inputs(batch, 1.0, 1.0)
        if smooth:
            scales = _learned_scales(apr, valid, rpr, options, backend)
            apr, rpr = _rescaled(apr, scales.apr), _rescaled(rpr, scales.rpr)
            learned = options.with_changes(apr_scale=scales.apr, rpr_scale=scales.rpr)
            forward = _forward(apr, valid, rpr, learned, True, backend)
        else:
            forward, scales = _adaptive_forward(apr, valid, rpr, options, backend)
            rpr = _rescaled(rpr, options.rpr_scale if scales is None else scales.rpr)  # for the back-fill
    if smooth:
        forward = _smoothed(forward, rpr, backend)
        if scales is not None and not scales.identified:
            forward = _with_persistent_apr(forward, apr, valid, backend)
    _backfill(forward, rpr, backend)
    return _trajectories(batch, is_batch, forward, scales)


def _with_persistent_apr(forward, apr, valid, backend):
    """The pass with covariances that allow for APR errors persisting unresolved
    (:func:`vkfpos_filter.noise.persistent_covariance`), for the scaled APR inputs it ran on."""
    from .noise import persistent_covariance

    R = backend.pose_inputs(*apr)[1]
    return forward._replace(P=persistent_covariance(forward.P, R, valid))


def _run_motion_prior(batch, is_batch, options, *, smooth):
    """An APR alone: the constant-velocity prior of :mod:`vkfpos_filter.constant_velocity` for the RPR."""
    from ._kernels.constant_velocity import cv_forward
    from ._kernels.lie import pose_inputs
    from .constant_velocity import MotionNoise, cv_smooth

    if any(p.has_rpr for p in batch):
        raise InputError("a batch mixes sequences with and without RPR predictions; run them apart")
    if options.estimator != "ekf" or options.iterations != 1:
        raise InputError("without an RPR the constant-velocity prior runs the EKF: estimator='ekf', iterations=1")
    _require_variances(batch, options, networks=("apr",))
    apr, valid, _ = _vector_inputs(batch, options.apr_scale, None)
    Z, R = pose_inputs(*apr)
    dt = np.diff(np.stack([p.timestamps for p in batch]), axis=1)
    run = {"threshold": options.threshold, "reinit_after": options.reinit_after}

    def learned(n):  # on frames 0 .. n - 1; the factors then apply to every frame
        fit, _ = _learned_motion(Z[:, :n], R[:, :n], valid[:, :n], dt[:, : n - 1], options)
        return fit, _scaled_blocks(R, fit.apr)

    noise = MotionNoise(tuple(options.acceleration), (1.0, 1.0), False)
    if options.noise == "fixed":
        forward = cv_forward(Z, R, valid, dt, noise.acceleration, **run)
    elif smooth:
        noise, R_learned = learned(valid.shape[1])
        forward = cv_forward(Z, R_learned, valid, dt, noise.acceleration, **run)
    else:  # causal: frames from each refit frame on use what the frames before it gave
        N = valid.shape[1]
        bounds = [0] + _refit_frames(N) + [N]
        pieces, R_now = [], R
        for lo, hi in zip(bounds[:-1], bounds[1:], strict=False):
            if lo > 0 and valid[:, :lo].any(axis=1).all():
                noise, R_now = learned(lo)
            pieces.append(
                cv_forward(Z[:, :hi], R_now[:, :hi], valid[:, :hi], dt[:, : hi - 1], noise.acceleration, **run)
            )
        forward = _joined(pieces, bounds)
    if smooth:
        X, _, P = cv_smooth(forward)
    else:
        X, P = forward.X, forward.P
    times = np.stack([p.timestamps for p in batch])
    out = [
        Trajectory(times[b], np.ascontiguousarray(X[b]), np.ascontiguousarray(P[b, :, :6, :6]), forward.nis[b],
                   forward.accepted[b], noise)
        for b in range(len(batch))
    ]  # fmt: skip
    return out if is_batch else out[0]


def _joined(pieces, bounds):
    """One pass of the causal pieces: frames bounds[i] .. bounds[i+1] - 1 from pieces[i]."""
    spans = list(zip(pieces, bounds[:-1], bounds[1:], strict=True))
    keys = ("X", "P", "nis", "accepted")
    return pieces[-1]._replace(**{k: np.concatenate([getattr(p, k)[:, lo:hi] for p, lo, hi in spans], 1) for k in keys})


def _scaled_blocks(R, factors):
    """Tangent covariances (..., 6, 6) with the translation and rotation blocks scaled by (a_t, a_r)."""
    d = np.sqrt(np.repeat(np.asarray(factors, float), 3))
    return R * d[:, None] * d[None, :]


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
        Fields of :class:`~vkfpos_filter.options.FilterOptions` to change (``gate=None``,
        ``apr_scale=2.0``, ...).

    Returns
    -------
    Trajectory or list of Trajectory
    """
    return _run(predictions, _options(options, changes), smooth=False)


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
    return _run(predictions, _options(options, changes), smooth=True)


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
    options = _options(options, changes)
    batch, is_batch = _as_batch(predictions)
    without = next((p for p in batch if not p.has_rpr), None)
    if without is not None:
        raise InputError(f"{without.source}: no `rpr_pose`: RPR dead-reckoning needs relative poses")
    apr, valid, rpr = _vector_inputs(batch, 1.0, options.rpr_scale)
    first_only = np.zeros_like(valid)
    first_only[np.arange(valid.shape[0]), np.argmax(valid, axis=1)] = True
    backend = choose()
    forward = _forward(apr, first_only, rpr, FilterOptions(gate=None, reinit_after=None), False, backend)
    _backfill(forward, rpr, backend)
    trajectories = _trajectories(batch, True, forward)
    for p, trajectory in zip(batch, trajectories, strict=True):
        if not p.has_variances:
            trajectory.covs = None
    return trajectories if is_batch else trajectories[0]


def single_shot(predictions: Predictions, options: FilterOptions | None = None, **changes) -> Trajectory:
    """APR alone (the paper's "single-shot" result) on the frames that have one, with covariances (None
    where the APR reports no variances).

    Only ``apr_scale`` of the options matters.
    """
    options = _options(options, changes)
    p = predictions
    keep = np.asarray(p.apr_valid)
    poses = _se3.from_pose_vector(p.apr_pose[keep])
    covs = None
    if p.apr_log_var is not None:
        covs = tangent_covariance(p.apr_pose[keep], pose_vector_covariance(p.apr_log_var[keep], options.apr_scale))
    return Trajectory(p.timestamps[keep].copy(), poses, covs, np.full(keep.sum(), np.nan), np.ones(keep.sum(), bool))
