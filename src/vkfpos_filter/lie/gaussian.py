"""Pose covariances: from network log-variances to the tangent space of a pose.

A network predicts a pose vector ``p = (t, phi)`` and log-variances, either per
block (translation, rotation) of shape (..., 2) or per axis (..., 6). The
variances form a diagonal covariance ``Sigma_p`` on the pose vector; the filter
needs the covariance of the right tangent at ``T(p)``, which to first order is
``C = G Sigma_p G^T`` with ``G = blockdiag(R^T, Jr_SO3(phi))``
(:func:`vkfpos_filter.lie.se3.pose_vector_to_tangent_jacobian`). For an isotropic
translation block ``R^T sigma^2 I R = sigma^2 I``, but the rotation block is not
unchanged unless phi is small.
"""

from __future__ import annotations

import numpy as np

from .._typing import ArrayLike, FloatArray
from ..errors import InputError
from . import se3
from ._arrays import as_float_array

__all__ = [
    "world_covariance",
    "variances_from_log_var",
    "column_factors",
    "block_ratios",
    "scale_blocks",
    "CHI2_3_MEDIAN_OVER_MEAN",
    "pose_vector_covariance",
    "tangent_covariance",
    "pose_vector_covariance_from_tangent",
    "scaled_variances",
]


def variances_from_log_var(log_var: ArrayLike) -> FloatArray:
    """Per-axis variances (..., 6) from block (..., 2) or per-axis (..., 6) log-variances.

    Parameters
    ----------
    log_var : array_like of shape (..., 2) or (..., 6)
        Natural log of the variances: (translation [m^2], rotation [rad^2]) per
        block, or (tx, ty, tz, phi_x, phi_y, phi_z) per axis.

    Returns
    -------
    ndarray of shape (..., 6)
    """
    log_var = np.asarray(log_var, dtype=np.float64)
    if log_var.ndim == 0 or log_var.shape[-1] not in (2, 6):
        raise InputError(f"expected `log_var` of shape (..., 2) or (..., 6), got {log_var.shape}")
    if log_var.shape[-1] == 2:
        log_var = np.repeat(log_var, 3, axis=-1)
    return np.exp(log_var)


def pose_vector_covariance(log_var: ArrayLike, scale: float | tuple[float, float] = 1.0) -> FloatArray:
    """Diagonal covariance (..., 6, 6) of the pose vector from log-variances.

    Parameters
    ----------
    log_var : array_like of shape (..., 2) or (..., 6)
    scale : float or array_like of shape (2,)
        Multiplies the variances (a calibration factor); two values scale the
        translation and rotation blocks separately.
    """
    return (variances_from_log_var(log_var) * variance_scale(scale))[..., :, None] * np.eye(6)


def variance_scale(scale: float | tuple[float, float] | ArrayLike, name: str = "scale") -> FloatArray:
    """Per-axis factors (6,) from a number or (translation, rotation) factors; checked positive and finite
    (an InputError naming ``name`` otherwise)."""
    try:
        scale = np.asarray(scale, dtype=np.float64)
    except (TypeError, ValueError) as error:
        raise InputError(f"`{name}` must be a number or two numbers (translation, rotation), got {scale!r}") from error
    if scale.shape == (2,):
        scale = np.repeat(scale, 3)
    elif scale.shape != ():
        raise InputError(f"`{name}` must be a number or two numbers (translation, rotation), got shape {scale.shape}")
    if np.any(~np.isfinite(scale)) or np.any(scale <= 0):
        raise InputError(f"`{name}` must be positive and finite, got {scale}")
    return np.broadcast_to(scale, (6,))


#: Median of the chi-square distribution with 3 degrees of freedom, over its mean.
CHI2_3_MEDIAN_OVER_MEAN = 2.3659738843753377 / 3.0
_BLOCKS = (slice(0, 3), slice(3, 6))


def block_ratios(E: FloatArray, C: FloatArray) -> FloatArray:
    """tr(C_bb^-1 E_bb) / 3 per block b (translation, rotation): (..., 2) of (..., 6, 6); 1 on average
    where E is a second moment of errors of covariance C."""
    return np.stack([np.einsum("...ii->...", np.linalg.solve(C[..., s, s], E[..., s, s])) / 3.0 for s in _BLOCKS], -1)


def column_factors(scale: float | tuple[float, float] | ArrayLike, columns: int) -> FloatArray:
    """The factors of ``scale`` (:func:`variance_scale`) on variance columns: (2,) per block (translation,
    rotation) where ``columns`` is 2, (6,) per axis otherwise."""
    per_axis = variance_scale(scale)
    return per_axis[[0, 3]] if columns == 2 else per_axis


def scaled_variances(log_var: ArrayLike, scale: float | tuple[float, float] | ArrayLike = 1.0) -> FloatArray:
    """The variances ``exp(log_var) * factors`` (..., 2 | 6) of block (..., 2) or per-axis (..., 6)
    log-variances, scaled by ``scale`` (:func:`column_factors`): in the columns they came in."""
    var = np.exp(np.asarray(log_var, dtype=np.float64))
    return var * column_factors(scale, var.shape[-1])


def tangent_covariance(p: ArrayLike, Sigma_p: ArrayLike) -> FloatArray:
    """Covariance in the right tangent at ``T(p)`` of a covariance on the pose vector.

    Parameters
    ----------
    p : array_like of shape (..., 6)
        Pose vectors (t [m], phi [rad]).
    Sigma_p : array_like of shape (..., 6, 6)
        Covariance of the pose vector.

    Returns
    -------
    ndarray of shape (..., 6, 6)
        ``G Sigma_p G^T`` with ``G = blockdiag(R^T, Jr_SO3(phi))``, exact to first
        order (``T(p)^-1 T(p + n) = Exp(G n)``).
    """
    G = se3.pose_vector_to_tangent_jacobian(p)
    Sigma_p = as_float_array(Sigma_p, "Sigma_p", (6, 6))
    return G @ Sigma_p @ np.swapaxes(G, -1, -2)


def pose_vector_covariance_from_tangent(p: ArrayLike, C: ArrayLike) -> FloatArray:
    """Inverse of :func:`tangent_covariance`: ``G^-1 C G^-T``; shapes (..., 6) and (..., 6, 6)."""
    G_inv = se3.tangent_to_pose_vector_jacobian(p)
    C = as_float_array(C, "C", (6, 6))
    return G_inv @ C @ np.swapaxes(G_inv, -1, -2)


def scale_blocks(C: FloatArray, scale: ArrayLike) -> FloatArray:
    """Covariances (..., 6, 6) with their translation and rotation blocks times ``scale`` (t, r), or all
    times one number; the pose-vector covariances are block diagonal, so this is how variance factors act
    on them."""
    scale = np.asarray(scale, dtype=np.float64)
    if scale.ndim == 0:
        return C * scale
    root = np.sqrt(np.repeat(scale, 3))
    return C * root[:, None] * root[None, :]


def world_covariance(poses: ArrayLike, covs: ArrayLike) -> FloatArray:
    """The covariances (N, 6, 6) of poses T_wc (N, 4, 4) with right-tangent covariances (N, 6, 6), (rho, theta),
    as the position and the rotation about the world's fixed axes (ROS's PoseWithCovariance order: x, y,
    z, then the rotations about x, y and z): J C J^T with J = blockdiag(R, R), to first order."""
    R = np.asarray(poses, dtype=np.float64)[:, :3, :3]
    J = np.zeros((len(R), 6, 6))
    J[:, :3, :3] = J[:, 3:, 3:] = R
    return J @ np.asarray(covs, dtype=np.float64) @ np.swapaxes(J, -1, -2)
