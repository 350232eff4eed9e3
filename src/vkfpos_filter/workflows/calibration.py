"""Variance scale factors fitted against ground truth (``vkfpos calibrate``)."""

from __future__ import annotations

from dataclasses import dataclass
from typing import TYPE_CHECKING, NamedTuple

import numpy as np

from ..errors import InputError
from ..filtering.forward import DEFAULT_GATE
from ..lie import _se3
from ..lie.gaussian import pose_vector_covariance, scale_blocks, tangent_covariance

if TYPE_CHECKING:
    from .._typing import FloatArray
    from ..data.predictions import Predictions

__all__ = [
    "calibrate",
    "chained_errors",
    "search_rpr_scale",
    "VarianceCalibration",
    "ScaleScore",
    "CHI2_MEDIAN",
    "DEFAULT_HORIZON",
    "SEARCH_TRANSLATION",
    "SEARCH_ROTATION",
]

#: Median of the chi-square distribution with 6 and 3 degrees of freedom.
CHI2_MEDIAN = {6: 5.348120627447122, 3: 2.3659738843753377}
#: Frames the RPR is chained over for its fit (about a second at 30 fps, the span between corrections
#: that matters once APR errors persist).
DEFAULT_HORIZON = 30
#: Median errors may grow by this fraction (noise) for the fitted scales still to count as helping.
ERROR_TOLERANCE = 0.01
#: Factors on the RPR's translation and rotation variances that :func:`search_rpr_scale` tries.
SEARCH_TRANSLATION = (0.1, 0.3, 1.0, 3.0, 10.0, 30.0, 100.0, 300.0, 1000.0)
SEARCH_ROTATION = (0.1, 0.3, 1.0, 3.0, 10.0, 30.0)


@dataclass(frozen=True)
class VarianceCalibration:
    """Variance scale factors fitted against ground truth, and what they do to the EKF.

    ``*_scale`` multiply the predicted variances (one number, or (translation, rotation) when fitted per
    block). NEES values are means over frames (6 is ideal for a consistent 6-dof estimate); errors are
    the EKF's median translation (m) and rotation (deg) errors. ``horizon`` is the number of frames the RPR
    was chained over for its fit.
    """

    apr_scale: object
    rpr_scale: object
    horizon: int
    apr_nees_before: float
    apr_nees_after: float
    rpr_nees_before: float
    rpr_nees_after: float
    filter_nees_before: float
    filter_nees_after: float
    filter_error_before: tuple
    filter_error_after: tuple

    @property
    def nees_closer(self):
        """The fitted scales bring the EKF's mean NEES closer to 6 (on the log scale)."""
        return bool(abs(np.log(self.filter_nees_after / 6.0)) <= abs(np.log(self.filter_nees_before / 6.0)))

    @property
    def error_kept(self):
        """No median error of the EKF grows by more than ``ERROR_TOLERANCE`` with the fitted scales."""
        pairs = zip(self.filter_error_after, self.filter_error_before, strict=True)
        return all(after <= before * (1.0 + ERROR_TOLERANCE) for after, before in pairs)

    @property
    def helps(self):
        """The fitted scales bring the EKF's mean NEES closer to 6 without a median error 1 % larger."""
        return self.nees_closer and self.error_kept

    def as_dict(self) -> dict:
        def plain(value):
            return np.asarray(value).tolist()

        values = {key: plain(value) for key, value in self.__dict__.items()}
        values["helps"] = self.helps
        return values


def _nees(errors, covs):
    return np.einsum("...i,...i->...", errors, np.linalg.solve(covs, errors[..., None])[..., 0])


def _fit_scale(errors, covs, per_block, source, network):
    """Median-based variance scale: robust to the gross errors learned regressors make. An InputError
    where the errors are all but zero (a network that matches the ground truth leaves no factor to fit)."""
    if not per_block:
        scales = (float(np.median(_nees(errors, covs)) / CHI2_MEDIAN[6]),)
    else:
        blocks = (slice(0, 3), slice(3, 6))
        scales = tuple(float(np.median(_nees(errors[:, s], covs[:, s, s])) / CHI2_MEDIAN[3]) for s in blocks)
    if not all(np.isfinite(scales)) or min(scales) <= 1e-12:  # errors at rounding level
        raise InputError(f"{source}: the {network} matches `gt_pose` exactly on most frames; its variances cannot "
                         "be fitted against it")  # fmt: skip
    return scales[0] if not per_block else scales


def chained_errors(U: FloatArray, Q: FloatArray, gt: FloatArray, horizon: int) -> tuple[FloatArray, FloatArray]:
    """Errors and covariances of the RPR chained over ``horizon`` frames, for every start frame k.

    The chain ``C_k = U_k ... U_{k+H-1}`` has the covariance of a prediction from an exact start,
    ``S <- Ad(U_j^-1) S Ad(U_j^-1)^T + Q_j`` over its steps, and its error is
    ``Log(C_k^-1 T_k^-1 T_{k+H})``: (N - H, 6) and (N - H, 6, 6).
    """
    n = len(gt) - horizon
    chain, S = np.broadcast_to(np.eye(4), (n, 4, 4)).copy(), np.zeros((n, 6, 6))
    for j in range(horizon):
        U_j = U[j : j + n]
        F = _se3.adjoint(_se3.inverse(U_j))
        S = F @ S @ np.swapaxes(F, -1, -2) + Q[j : j + n]
        chain = chain @ U_j
    truth = _se3.inverse(gt[:n]) @ gt[horizon:]
    return _se3.log(_se3.inverse(chain) @ truth), S


def calibrate(
    predictions: Predictions, *, per_block: bool = False, horizon: int = DEFAULT_HORIZON, gate: float = DEFAULT_GATE
) -> VarianceCalibration:
    """Fit APR and RPR variance scales against ``gt_pose`` and report what they do to the EKF.

    The APR error of frame k is ``Log(Z_k^-1 T_k)`` in the tangent at ``Z_k``; the RPR is fitted on its
    chain over ``horizon`` frames (:func:`chained_errors`), as the filter uses it between APR corrections:
    fitted frame by frame (``horizon=1``), an RPR whose errors persist from frame to frame comes out
    overconfident once chained. Each scale is the median NEES over the frames divided by the chi-square
    median, which ignores the gross errors that a mean would chase. The EKF (noise fixed) then runs with
    the original and the fitted scales; :attr:`VarianceCalibration.helps` says whether the fit improved it.

    Parameters
    ----------
    predictions : Predictions
        With ``gt_pose`` and both log-variances.
    per_block : bool
        Fit (translation, rotation) scales separately.
    horizon : int
        Frames the RPR is chained over (shortened to the sequence).

    Returns
    -------
    VarianceCalibration
    """
    from ..evaluation.metrics import rotation_errors, translation_errors
    from ..fusion.sequences import filter_sequence  # (here: the command line reads this module's defaults at start-up)

    p = predictions
    if p.gt_pose is None:
        raise InputError(f"{p.source}: calibration needs `gt_pose`, which this predictions file lacks")
    rpr_pose, apr_log_var, rpr_log_var = p.rpr_pose, p.apr_log_var, p.rpr_log_var
    if rpr_pose is None:
        raise InputError(f"{p.source}: calibration fits the APR and the RPR; this file has no `rpr_pose`")
    if apr_log_var is None or rpr_log_var is None:
        raise InputError(f"{p.source}: calibration fits factors on the networks' log-variances, which it lacks")
    if int(horizon) < 1:
        raise InputError(f"`horizon` must be >= 1, got {horizon}")
    if not p.all_rpr_valid:
        missing = int((~np.asarray(p.rpr_valid)).sum())
        raise InputError(f"{p.source}: {missing} steps have no relative pose (rpr_valid False); calibration fits "
                         "the RPR on its chain over every step")  # fmt: skip
    if len(p) < 2:
        raise InputError(f"{p.source}: {len(p)} frame; calibration needs at least 2 (the RPR's motion between them)")
    horizon = max(1, min(int(horizon), len(p) - 1))
    gt = p.gt_T
    valid = p.apr_valid
    Z = _se3.from_pose_vector(p.apr_pose[valid])
    R = tangent_covariance(p.apr_pose[valid], pose_vector_covariance(apr_log_var[valid]))
    apr_errors = _se3.log(_se3.inverse(Z) @ gt[valid])
    apr_scale = _fit_scale(apr_errors, R, per_block, p.source, "APR")
    Q = tangent_covariance(rpr_pose, pose_vector_covariance(rpr_log_var))
    rpr_errors, S = chained_errors(p.rpr_T, Q, gt, horizon)
    rpr_scale = _fit_scale(rpr_errors, S, per_block, p.source, "RPR")
    rpr_before = float(np.mean(_nees(rpr_errors, S)))
    rpr_after = float(np.mean(_nees(rpr_errors, scale_blocks(S, rpr_scale))))

    def filtered(a, r):
        trajectory = filter_sequence(p, gate=gate, apr_scale=a, rpr_scale=r, noise="fixed")
        nees = float(np.mean(_nees(_se3.log(_se3.inverse(trajectory.poses) @ gt), trajectory.covs)))
        errors = (
            float(np.median(translation_errors(trajectory.poses, gt))),
            float(np.median(rotation_errors(trajectory.poses, gt))),
        )
        return nees, errors

    (nees_before, error_before), (nees_after, error_after) = filtered(1.0, 1.0), filtered(apr_scale, rpr_scale)
    return VarianceCalibration(
        apr_scale=apr_scale,
        rpr_scale=rpr_scale,
        horizon=horizon,
        apr_nees_before=float(np.mean(_nees(apr_errors, R))),
        apr_nees_after=float(np.mean(_nees(apr_errors, scale_blocks(R, apr_scale)))),
        rpr_nees_before=rpr_before,
        rpr_nees_after=rpr_after,
        filter_nees_before=nees_before,
        filter_nees_after=nees_after,
        filter_error_before=error_before,
        filter_error_after=error_after,
    )


class ScaleScore(NamedTuple):
    """How one pair of RPR variance factors does over a set of sequences (:func:`search_rpr_scale`).

    ``score`` is the mean over the sequences of the worse of the two log ratios of the filter's median
    errors (translation, rotation) to the APR alone's (negative: ahead of the APR in both); ``ahead``
    counts the sequences where both are below the APR's; ``largest`` holds the largest ratios.
    """

    rpr_scale: tuple[float, float]
    score: float
    ahead: int
    largest: tuple[float, float]


def search_rpr_scale(
    predictions: Predictions | list[Predictions], *, translation: tuple = SEARCH_TRANSLATION,
    rotation: tuple = SEARCH_ROTATION, smooth: bool = False, gate: float = DEFAULT_GATE,
) -> list[ScaleScore]:  # fmt: skip
    """Factors on the RPR's (translation, rotation) variances chosen by the filter's error against
    ``gt_pose``, best first.

    Fitting each network's variances to its own errors (:func:`calibrate`) can leave a causal filter
    behind the APR alone: an RPR whose errors persist and lean towards its prior drifts between APR
    corrections, however consistent its chain. Here every pair of ``translation`` x ``rotation`` factors
    runs the filter (or with ``smooth`` the smoother; noise fixed, the APR's variances as given) on each
    sequence, scored as :class:`ScaleScore` says. Choose on validation sequences and judge on others: on
    the sequences it was chosen on, the best pair's score is optimistic.
    """
    from ..evaluation.metrics import rotation_errors, translation_errors
    from ..fusion.sequences import filter_sequence, single_shot, smooth_sequence

    batch = [predictions] if not isinstance(predictions, list) else predictions
    for p in batch:
        if p.gt_pose is None:
            raise InputError(f"{p.source}: the search needs `gt_pose`, which this predictions file lacks")
        if p.rpr_pose is None or p.apr_log_var is None or p.rpr_log_var is None:
            raise InputError(f"{p.source}: the search scales the RPR's variances against the APR's; it needs both")

    def medians(trajectory, gt):
        return np.median(translation_errors(trajectory.poses, gt)), np.median(rotation_errors(trajectory.poses, gt))

    run = smooth_sequence if smooth else filter_sequence
    apr = [medians(single_shot(p), p.gt_T[p.apr_valid]) for p in batch]
    scores = []
    for t in translation:
        for r in rotation:
            ratios = np.log([np.divide(medians(run(p, gate=gate, rpr_scale=(t, r), noise="fixed"), p.gt_T), a)
                             for p, a in zip(batch, apr, strict=True)])  # fmt: skip
            worse = ratios.max(axis=1)
            largest = np.exp(ratios.max(axis=0))
            scores.append(ScaleScore((float(t), float(r)), float(worse.mean()), int(np.sum(worse < 0)),
                                     (float(largest[0]), float(largest[1]))))  # fmt: skip
    return sorted(scores, key=lambda s: s.score)
