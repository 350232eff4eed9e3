"""Predictions turned into filter inputs, and a forward pass turned back into trajectories.

Internal API shared by :mod:`vkfpos_filter.fusion.sequences`, :mod:`vkfpos_filter.fusion.adaptive` and
:mod:`vkfpos_filter.localization.localizer`: the functions here take inputs their callers have checked and check
nothing themselves, except where they meet the user's objects (:func:`as_batch`, :func:`resolve_options`,
:func:`require_variances`).

The kernels take batch-major pose vectors and their variances (:class:`Inputs`); the networks'
covariances are converted into the tangent space inside the compiled step
(:mod:`vkfpos_filter.lie.gaussian` is the reference). Memory, measured per sequence-step (``tracemalloc``,
200-frame sequences): the results take about 440 B (pose, covariance, NIS); the fixed-noise filter peaks
at about 0.6 KB and the smoother at about 2.7 KB (:data:`WORKING_BYTES_PER_STEP`), and a fixed-noise
batch is run in chunks of sequences that keep the working arrays under :data:`WORKING_MEMORY`.
"""

from __future__ import annotations

from typing import TYPE_CHECKING, NamedTuple

import numpy as np

from ..data.predictions import Predictions
from ..data.trajectory import Trajectory
from ..errors import InputError
from ..filtering.forward import CVPass, ForwardPass, forward_pass, without_restarted_motions
from ..lie import _se3
from ..lie.gaussian import column_factors, scaled_variances
from .options import FilterOptions

if TYPE_CHECKING:
    from ..data.predictions import PredictionsBatch
    from ..noise.em import NoiseScales
    from .backends import Backend

__all__ = [
    "Inputs", "as_batch", "chunk_size", "apr_inputs", "resolve_options", "require_variances", "vector_inputs",
    "rescaled", "prefix", "rows", "bridged_motion", "run_forward", "motion_terms", "smoothed", "backfill",
    "trajectories", "joined", "WORKING_MEMORY", "WORKING_BYTES_PER_STEP", "VAGUE_MOTION_VAR",
]  # fmt: skip

#: Bytes of working arrays a fixed-noise batch may take at once (about 2.7 KB a sequence-step smoothed).
WORKING_MEMORY = 512 * 2**20
#: Peak working bytes a sequence-step, filtered (False) or smoothed (True).
WORKING_BYTES_PER_STEP = {False: 600, True: 2700}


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


def chunk_size(frames: int, smooth: bool) -> int:
    """How many fixed-noise sequences of ``frames`` frames run at once within :data:`WORKING_MEMORY`."""
    return max(1, WORKING_MEMORY // (WORKING_BYTES_PER_STEP[smooth] * frames))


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


#: Per-axis variances (m^2, rad^2) of a step bridged before any relative pose was seen: vague, so that the
#: APR carries those frames.
VAGUE_MOTION_VAR = 1.0
#: Consecutive valid steps a bridge needs before it estimates how fast the motion changes.
MIN_BRIDGE_PAIRS = 5
#: The least share of the steps' spread of change taken as true change (bridged_motion).
MIN_CHANGE_SHARE = 0.25
_CHI2_1_MEDIAN = 0.45493642311957283


def bridged_motion(pose: np.ndarray, var: np.ndarray, valid: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """The motions of one sequence with each step that has no relative pose bridged.

    The RPR filter has no velocity state, so a missing step k takes the motion a constant-velocity prior
    gives from the steps before it. Per axis of the pose vector, let the per-step motion be a random walk,
    ``u_{i+1} = u_i + a_i`` with ``a_i ~ N(0, D)``; from the last valid step j (motion u_j, variance V_j)::

        u_k ~ N(u_j, V_j + (k - j) D)

    D is estimated on the valid consecutive steps before k, robustly, net of the steps' own noise:
    ``D = max(s - median(V_i + V_{i+1}), MIN_CHANGE_SHARE s)``, ``s = median((u_{i+1} - u_i)^2) / chi2_1
    median`` (the floor keeps a bridge from trusting the last motion where the steps' noise hides the
    change). Before any valid
    step (or with fewer than MIN_BRIDGE_PAIRS pairs to estimate D) the step is zero motion with
    VAGUE_MOTION_VAR. Every bridged step depends on earlier steps only (the causal filter stays causal).

    Parameters
    ----------
    pose : ndarray of shape (M, 6)
        Pose vectors of the steps (any value where not valid).
    var : ndarray of shape (M, 6)
        Their per-axis variances (scaled).
    valid : ndarray of bool, shape (M,)

    Returns
    -------
    pose, var : ndarray of shape (M, 6)
    """
    pose, var = pose.copy(), var.copy()
    pairs = valid[:-1] & valid[1:]
    change = np.diff(pose, axis=0) ** 2
    noise = var[:-1] + var[1:]
    last = -1
    for k in range(len(valid)):
        if valid[k]:
            last = k
            continue
        before = np.flatnonzero(pairs[: max(last, 0)])
        if last < 0 or len(before) < MIN_BRIDGE_PAIRS:
            pose[k], var[k] = 0.0, VAGUE_MOTION_VAR
            continue
        spread = np.median(change[before], axis=0) / _CHI2_1_MEDIAN  # of (u_{i+1} - u_i), noise included
        D = np.maximum(spread - np.median(noise[before], axis=0), MIN_CHANGE_SHARE * spread)
        pose[k] = pose[last]
        var[k] = var[last] + (k - last) * D
    return pose, var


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


def run_forward(
    apr: Inputs, valid: np.ndarray, rpr: Inputs, options: FilterOptions, keep_priors: bool, backend: Backend
) -> ForwardPass:
    """The forward pass of ``options.estimator`` over batch-major inputs: a ForwardPass."""
    if options.estimator == "ekf":
        return backend.vector_forward(apr, valid, rpr, options, keep_priors)
    from ..filtering.ukf import UnscentedSE3Filter

    def make_filter():
        return UnscentedSE3Filter(gate=options.gate, reinit_after=options.reinit_after)

    Z, R = backend.pose_inputs(*apr)
    U, Q = backend.pose_inputs(*rpr)
    return forward_pass(make_filter, Z, R, valid, U, Q)


def motion_terms(rpr: Inputs, backend: Backend) -> tuple[np.ndarray, np.ndarray]:
    """F_k = Ad(U_k^-1) and the motions' covariances Q_k, (B, N, 6, 6) each, as the smoother indexes them
    (index 0 unused)."""
    U, Q = backend.pose_inputs(*rpr)
    first = np.broadcast_to(np.eye(6), (U.shape[0], 1, 6, 6))
    return np.concatenate((first, backend.adjoint_inverse(U)), axis=1), np.concatenate((first, Q), axis=1)


def smoothed(forward: ForwardPass, rpr: Inputs, backend: Backend, *, breaks: bool = True) -> ForwardPass:
    """The forward pass with X, P replaced by the RTS smoother's, its chain broken where the pass restarted
    (``breaks``; EM's E-step smooths it whole, as its cross-covariances take it)."""
    F, Q = motion_terms(rpr, backend)
    assert forward.X_prior is not None  # a pass to be smoothed keeps its priors
    if breaks:
        F = without_restarted_motions(F, forward.accepted, forward.X, forward.X_prior)
    Xs, Ps = backend.rts_smooth(forward.X, forward.P, forward.X_prior, forward.P_prior, F, Q)
    return forward._replace(X=Xs, P=Ps)


def backfill(forward: ForwardPass, rpr: Inputs, backend: Backend) -> None:
    """Dead-reckon frames before each sequence's first APR backwards: X_k = X_{k+1} U_k^-1, in place."""
    X, P, start = forward.X, forward.P, forward.start
    for b in np.flatnonzero(start > 0):
        U, Q = backend.pose_inputs(rpr.pose[b : b + 1, : start[b]], rpr.var[b : b + 1, : start[b]])
        for k in range(start[b] - 1, -1, -1):
            Ad = _se3.adjoint(U[0, k])
            X[b, k] = X[b, k + 1] @ _se3.inverse(U[0, k])
            P[b, k] = Ad @ (P[b, k + 1] + Q[0, k]) @ Ad.T  # X_k Exp(Ad(U)(e - w)) to first order


def trajectories(batch: list[Predictions], forward: ForwardPass, noise: NoiseScales | None = None) -> list[Trajectory]:
    """Trajectories of a batch-major pass, each a contiguous block of its own."""
    X, P, nis, accepted = (np.ascontiguousarray(a) for a in forward[:4])
    times = np.stack([p.timestamps for p in batch])
    return [Trajectory(times[b], X[b], P[b], nis[b], accepted[b], noise) for b in range(len(batch))]


def joined(pieces: list, bounds: list[int]) -> CVPass:
    """One pass of causal pieces: frames bounds[i] .. bounds[i+1] - 1 from pieces[i] (passes of one type)."""
    spans = list(zip(pieces, bounds[:-1], bounds[1:], strict=True))
    keys = ("X", "P", "nis", "accepted")
    return pieces[-1]._replace(**{k: np.concatenate([getattr(p, k)[:, lo:hi] for p, lo, hi in spans], 1) for k in keys})
