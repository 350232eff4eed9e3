"""Localization errors: the papers' per-frame errors and their summaries."""

import numpy as np

from . import se3, so3

__all__ = ["translation_errors", "rotation_errors", "nees"]


def translation_errors(T_est, T_true):
    """||t_est - t_true|| in metres; (..., 4, 4) pairs -> (...)."""
    T_est, T_true = se3._as_pose(T_est, "T_est"), se3._as_pose(T_true, "T_true")
    return np.linalg.norm(T_est[..., :3, 3] - T_true[..., :3, 3], axis=-1)


def rotation_errors(T_est, T_true):
    """Angle of R_est^T R_true in degrees (= 2 arccos|<q_est, q_true>|); -> (...)."""
    T_est, T_true = se3._as_pose(T_est, "T_est"), se3._as_pose(T_true, "T_true")
    R = np.swapaxes(T_est[..., :3, :3], -1, -2) @ T_true[..., :3, :3]
    return np.rad2deg(so3.angle(R))


def nees(T_est, covs, T_true):
    """Normalized estimation error squared of each pose: e^T P^-1 e, e = Log(T_est^-1 T_true).

    Parameters
    ----------
    T_est : ndarray of shape (..., 4, 4)
    covs : ndarray of shape (..., 6, 6)
        Covariances in the right tangent at ``T_est`` (rho, theta).
    T_true : ndarray of shape (..., 4, 4)

    Returns
    -------
    ndarray of shape (...)
        Chi-square with 6 dof for a consistent estimator.
    """
    e = se3.minus(T_true, T_est)
    return np.einsum("...i,...i->...", e, np.linalg.solve(covs, e[..., None])[..., 0])
