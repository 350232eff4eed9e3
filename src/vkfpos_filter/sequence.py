"""Filter, smooth or dead-reckon a whole sequence of predictions.

The functions here take :class:`~vkfpos_filter.predictions.Predictions` (one, or
a list of equally long ones that then run as one batch), convert the network
covariances into the tangent space once for the whole sequence, and run the
SE(3) EKF (:mod:`vkfpos_filter.ekf`) forward and, for smoothing, the RTS pass
(:mod:`vkfpos_filter.smoother`) backward.

The filter starts at the first frame with an absolute measurement; frames
before it are dead-reckoned backwards from there through the RPR.
"""

from dataclasses import dataclass
from typing import NamedTuple

import numpy as np

from . import se3
from .ekf import DEFAULT_GATE, DEFAULT_REINIT_AFTER, gate_threshold
from .errors import InputError
from .gaussian import pose_vector_covariance, tangent_covariance, variance_scale
from .predictions import Predictions
from .smoother import rts_smooth
from .trajectory import Trajectory

__all__ = [
    "Trajectory",
    "filter_sequence",
    "smooth_sequence",
    "dead_reckoning",
    "single_shot",
    "calibrate",
    "Calibration",
    "ESTIMATORS",
]

ESTIMATORS = ("ekf", "ukf")
#: Median of the chi-square distribution with 6 and 3 degrees of freedom.
_CHI2_MEDIAN = {6: 5.348120627447122, 3: 2.3659738843753377}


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


class _Inputs(NamedTuple):
    """Batch-major pose vectors (B, M, 6) and their scaled block or per-axis variances (B, M, 2 | 6): what
    the kernels take for the APR (M = N) or the RPR (M = N - 1)."""

    pose: np.ndarray
    var: np.ndarray


def _vector_inputs(batch, apr_scale, rpr_scale):
    """The APR's and the RPR's _Inputs and valid (B, N); frames without an APR get placeholders (zero pose,
    unit variances)."""
    valid = np.array([p.apr_valid for p in batch])
    apr = _Inputs(_stack(p.apr_pose for p in batch), _variances([p.apr_log_var for p in batch], apr_scale))
    if not valid.all():
        apr.pose[~valid] = 0.0
        apr.var[~valid] = 1.0
    rpr = _Inputs(_stack(p.rpr_pose for p in batch), _variances([p.rpr_log_var for p in batch], rpr_scale))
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


def _forward(apr, valid, rpr, *, gate, reinit_after, iterations, keep_priors):
    """EKF over batch-major inputs (compiled kernel, same equations as vkfpos_filter.ekf).

    Returns X, P, nis, accepted, X_prior, P_prior, batch-major ((B, N, ...)),
    and the first APR frame of each sequence (frames before it wait there; they
    are back-filled later).
    """
    from numba import get_num_threads

    from ._kernels import ekf_forward

    for name, value in (("reinit_after", reinit_after), ("iterations", iterations)):
        if value is not None and int(value) < 1:
            raise InputError(f"`{name}` must be >= 1, got {value}")
    X, P, nis, accepted, X_prior, P_prior, start = ekf_forward(
        *apr,
        valid,
        *rpr,
        gate_threshold(gate),
        -1 if reinit_after is None else int(reinit_after),
        int(iterations),
        keep_priors,
        8 * get_num_threads(),
    )
    return X, P, nis, accepted, (X_prior if keep_priors else None), (P_prior if keep_priors else None), start


def _backfill(X, P, rpr, start):
    """Dead-reckon frames before each sequence's first APR backwards: X_k = X_{k+1} U_k^-1."""
    from ._kernels import pose_inputs

    for b in np.flatnonzero(start > 0):
        U, Q = pose_inputs(rpr.pose[b : b + 1, : start[b]], rpr.var[b : b + 1, : start[b]])
        for k in range(start[b] - 1, -1, -1):
            Ad = se3._adjoint(U[0, k])
            X[b, k] = X[b, k + 1] @ se3._inverse(U[0, k])
            P[b, k] = Ad @ (P[b, k + 1] + Q[0, k]) @ Ad.T  # X_k Exp(Ad(U)(e - w)) to first order


def _T(a):
    """Swap the time and batch axes (a view)."""
    return a.swapaxes(0, 1)


def _trajectories(batch, is_batch, X, P, nis, accepted):
    """Trajectories of batch-major results (B, N, ...), each a contiguous block of its own."""
    X, P, nis, accepted = (np.ascontiguousarray(a) for a in (X, P, nis, accepted))
    times = np.stack([p.timestamps for p in batch])
    out = [Trajectory(times[b], X[b], P[b], nis[b], accepted[b]) for b in range(len(batch))]
    return out if is_batch else out[0]


def _check_estimator(estimator):
    if estimator not in ESTIMATORS:
        raise InputError(f"unknown estimator {estimator!r}; choose one of {', '.join(ESTIMATORS)}")


def _run(predictions, *, smooth, gate, apr_scale, rpr_scale, reinit_after, iterations, estimator):
    from ._kernels import adjoint_inverse, pose_inputs

    _check_estimator(estimator)
    batch, is_batch = _as_batch(predictions)
    apr, valid, rpr = _vector_inputs(batch, apr_scale, rpr_scale)
    U, Q = pose_inputs(*rpr) if smooth or estimator == "ukf" else (None, None)
    if estimator == "ukf":
        from .ukf import ukf_forward

        Z, R = pose_inputs(*apr)
        X, P, nis, accepted, X_prior, P_prior, start = ukf_forward(
            _T(Z), _T(R), _T(valid), _T(U), _T(Q), gate=gate, reinit_after=reinit_after
        )
        X, P, nis, accepted, X_prior, P_prior = (_T(a) for a in (X, P, nis, accepted, X_prior, P_prior))
    else:
        X, P, nis, accepted, X_prior, P_prior, start = _forward(
            apr,
            valid,
            rpr,
            gate=gate,
            reinit_after=reinit_after,
            iterations=iterations,
            keep_priors=smooth,
        )
    if smooth:
        F = adjoint_inverse(U)
        F_padded = np.concatenate((np.broadcast_to(np.eye(6), (F.shape[0], 1, 6, 6)), F), axis=1)
        Xs, Ps = rts_smooth(_T(X), _T(P), _T(X_prior), _T(P_prior), _T(F_padded))
        X, P = _T(Xs), _T(Ps)
    _backfill(X, P, rpr, start)
    return _trajectories(batch, is_batch, X, P, nis, accepted)


def filter_sequence(
    predictions,
    *,
    gate=DEFAULT_GATE,
    apr_scale=1.0,
    rpr_scale=1.0,
    reinit_after=DEFAULT_REINIT_AFTER,
    iterations=1,
    estimator="ekf",
):
    """Causal filtering (the paper's "temporal" result) of one sequence or a batch.

    Parameters
    ----------
    predictions : Predictions or list of Predictions
        A list runs as one batch (all sequences of one length).
    gate : float or None
        Chi-square gate probability on the APR updates; None disables it.
    apr_scale, rpr_scale : float or (float, float)
        Factors on the predicted variances (see :func:`calibrate`); two
        values scale the translation and rotation blocks separately.
    reinit_after : int or None
        Re-initialize from the APR after this many consecutive rejections.
    iterations : int
        Update iterations (1: EKF, more: iterated EKF).
    estimator : {"ekf", "ukf"}
        "ukf" runs the unscented filter built on filterpy (:mod:`vkfpos_filter.ukf`).

    Returns
    -------
    Trajectory or list of Trajectory
    """
    return _run(
        predictions,
        smooth=False,
        gate=gate,
        apr_scale=apr_scale,
        rpr_scale=rpr_scale,
        reinit_after=reinit_after,
        iterations=iterations,
        estimator=estimator,
    )


def smooth_sequence(
    predictions,
    *,
    gate=DEFAULT_GATE,
    apr_scale=1.0,
    rpr_scale=1.0,
    reinit_after=DEFAULT_REINIT_AFTER,
    iterations=1,
    estimator="ekf",
):
    """Offline smoothing: the forward filter, then the SE(3) RTS pass backwards.

    Same parameters and return type as :func:`filter_sequence`; ``nis`` and
    ``accepted`` are those of the forward pass.
    """
    return _run(
        predictions,
        smooth=True,
        gate=gate,
        apr_scale=apr_scale,
        rpr_scale=rpr_scale,
        reinit_after=reinit_after,
        iterations=iterations,
        estimator=estimator,
    )


def dead_reckoning(predictions, *, rpr_scale=1.0):
    """RPR alone: chain the relative poses from the first APR pose, with covariances.

    Returns
    -------
    Trajectory or list of Trajectory
    """
    batch, is_batch = _as_batch(predictions)
    apr, valid, rpr = _vector_inputs(batch, 1.0, rpr_scale)
    first_only = np.zeros_like(valid)
    first_only[np.arange(valid.shape[0]), np.argmax(valid, axis=1)] = True
    X, P, nis, accepted, _, _, start = _forward(
        apr, first_only, rpr, gate=None, reinit_after=None, iterations=1, keep_priors=False
    )
    _backfill(X, P, rpr, start)
    return _trajectories(batch, is_batch, X, P, nis, accepted)


def single_shot(predictions, *, apr_scale=1.0):
    """APR alone (the paper's "single-shot" result) on the frames that have one."""
    p = predictions
    keep = p.apr_valid
    poses = se3.from_pose_vector(p.apr_pose[keep])
    covs = tangent_covariance(p.apr_pose[keep], pose_vector_covariance(p.apr_log_var[keep], apr_scale))
    return Trajectory(p.timestamps[keep].copy(), poses, covs, np.full(keep.sum(), np.nan), np.ones(keep.sum(), bool))


@dataclass(frozen=True)
class Calibration:
    """Variance scale factors fitted against ground truth, and the NEES they give.

    ``*_scale`` multiply the predicted variances (one number, or (translation,
    rotation) when fitted per block). NEES values are means over frames (6 is
    ideal for a consistent 6-dof estimate).
    """

    apr_scale: object
    rpr_scale: object
    apr_nees_before: float
    apr_nees_after: float
    rpr_nees_before: float
    rpr_nees_after: float
    filter_nees_before: float
    filter_nees_after: float

    def as_dict(self):
        def plain(value):
            return np.asarray(value).tolist()

        return {key: plain(value) for key, value in self.__dict__.items()}


def _nees(errors, covs):
    return np.einsum("...i,...i->...", errors, np.linalg.solve(covs, errors[..., None])[..., 0])


def _fit_scale(errors, covs, per_block):
    """Median-based variance scale: robust to the gross errors learned regressors make."""
    if not per_block:
        return float(np.median(_nees(errors, covs)) / _CHI2_MEDIAN[6])
    blocks = (slice(0, 3), slice(3, 6))
    return tuple(float(np.median(_nees(errors[:, s], covs[:, s, s])) / _CHI2_MEDIAN[3]) for s in blocks)


def _scaled(covs, scale):
    scale = np.asarray(scale, dtype=np.float64)
    if scale.ndim == 0:
        return covs * scale
    root = np.sqrt(np.repeat(scale, 3))
    return covs * root[:, None] * root[None, :]


def calibrate(predictions, *, per_block=False, gate=DEFAULT_GATE):
    """Fit APR and RPR variance scales against ``gt_pose`` and report NEES before and after.

    The APR error of frame k is ``Log(Z_k^-1 T_k)`` in the tangent at ``Z_k``
    and the RPR error ``Log(U_k^-1 T_{k-1}^-1 T_k)``; each scale is the median
    NEES over the frames divided by the chi-square median, which ignores the
    gross errors that a mean would chase. ``filter_nees_*`` is the mean NEES of
    the EKF trajectory against the ground truth with the original and the
    fitted scales.

    Parameters
    ----------
    predictions : Predictions
        With ``gt_pose``.
    per_block : bool
        Fit (translation, rotation) scales separately.

    Returns
    -------
    Calibration
    """
    p = predictions
    if p.gt_pose is None:
        raise InputError(f"{p.source}: calibration needs `gt_pose`, which this predictions file lacks")
    gt = p.gt_T
    valid = p.apr_valid
    Z = se3.from_pose_vector(p.apr_pose[valid])
    R = tangent_covariance(p.apr_pose[valid], pose_vector_covariance(p.apr_log_var[valid]))
    apr_errors = se3._log(se3._inverse(Z) @ gt[valid])
    U = p.rpr_T
    Q = tangent_covariance(p.rpr_pose, pose_vector_covariance(p.rpr_log_var))
    rpr_errors = se3._log(se3._inverse(U) @ se3._inverse(gt[:-1]) @ gt[1:])
    apr_scale = _fit_scale(apr_errors, R, per_block)
    rpr_scale = _fit_scale(rpr_errors, Q, per_block) if len(p) > 1 else 1.0

    def filter_nees(a, r):
        trajectory = filter_sequence(p, gate=gate, apr_scale=a, rpr_scale=r)
        return float(np.mean(_nees(se3._log(se3._inverse(trajectory.poses) @ gt), trajectory.covs)))

    return Calibration(
        apr_scale=apr_scale,
        rpr_scale=rpr_scale,
        apr_nees_before=float(np.mean(_nees(apr_errors, R))),
        apr_nees_after=float(np.mean(_nees(apr_errors, _scaled(R, apr_scale)))),
        rpr_nees_before=float(np.mean(_nees(rpr_errors, Q))) if len(p) > 1 else float("nan"),
        rpr_nees_after=float(np.mean(_nees(rpr_errors, _scaled(Q, rpr_scale)))) if len(p) > 1 else float("nan"),
        filter_nees_before=filter_nees(1.0, 1.0),
        filter_nees_after=filter_nees(apr_scale, rpr_scale),
    )
