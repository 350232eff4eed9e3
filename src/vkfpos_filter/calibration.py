"""Variance scale factors fitted against ground truth (``vkfpos calibrate``)."""

from dataclasses import dataclass

import numpy as np

from . import _se3
from .ekf import DEFAULT_GATE
from .errors import InputError
from .fusion import filter_sequence
from .gaussian import pose_vector_covariance, tangent_covariance

__all__ = ["calibrate", "Calibration", "CHI2_MEDIAN"]

#: Median of the chi-square distribution with 6 and 3 degrees of freedom.
CHI2_MEDIAN = {6: 5.348120627447122, 3: 2.3659738843753377}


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
        return float(np.median(_nees(errors, covs)) / CHI2_MEDIAN[6])
    blocks = (slice(0, 3), slice(3, 6))
    return tuple(float(np.median(_nees(errors[:, s], covs[:, s, s])) / CHI2_MEDIAN[3]) for s in blocks)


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
    Z = _se3.from_pose_vector(p.apr_pose[valid])
    R = tangent_covariance(p.apr_pose[valid], pose_vector_covariance(p.apr_log_var[valid]))
    apr_errors = _se3.log(_se3.inverse(Z) @ gt[valid])
    U = p.rpr_T
    Q = tangent_covariance(p.rpr_pose, pose_vector_covariance(p.rpr_log_var))
    rpr_errors = _se3.log(_se3.inverse(U) @ _se3.inverse(gt[:-1]) @ gt[1:])
    apr_scale = _fit_scale(apr_errors, R, per_block)
    rpr_scale = _fit_scale(rpr_errors, Q, per_block) if len(p) > 1 else 1.0

    def filter_nees(a, r):
        trajectory = filter_sequence(p, gate=gate, apr_scale=a, rpr_scale=r)
        return float(np.mean(_nees(_se3.log(_se3.inverse(trajectory.poses) @ gt), trajectory.covs)))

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
