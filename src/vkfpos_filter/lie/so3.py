"""The rotation group SO(3) on plain numpy arrays.

Conventions
-----------
- A rotation is a 3x3 matrix; batches have shape ``(..., 3, 3)`` and every
  function broadcasts over the leading axes. Outputs are float64 whatever the
  input dtype.
- A tangent vector (rotation vector) ``theta`` has shape ``(..., 3)``: axis
  times angle, in radians. ``exp(theta)`` is the rotation, ``log(R)`` returns
  the rotation vector of norm in ``[0, pi]``.
- Jacobians follow Sola, Deray, Atchuthan, "A micro Lie theory for state
  estimation in robotics" (arXiv 1812.01537): to first order
  ``Exp(theta + d) = Exp(theta) Exp(Jr(theta) d) = Exp(Jl(theta) d) Exp(theta)``.
- Quaternions always name their order: ``order="wxyz"`` (scalar first) or
  ``order="xyzw"`` (scalar last, as scipy and TUM files). Quaternions returned
  are unit and canonical (``w >= 0``).

The closed forms switch to Taylor series below ``SMALL_ANGLE`` radians and the
logarithm goes through the quaternion (Shepperd's method and ``atan2``), which
stays accurate up to and at ``pi``.
"""

from __future__ import annotations

import numpy as np

from .._typing import ArrayLike, FloatArray
from ..errors import InputError
from . import _so3
from ._arrays import as_float_array, as_rotation, map_chunks
from ._so3 import ROTATION_TOL, SMALL_ANGLE

__all__ = [
    "hat",
    "vee",
    "exp",
    "log",
    "right_jacobian",
    "left_jacobian",
    "right_jacobian_inv",
    "left_jacobian_inv",
    "from_quaternion",
    "to_quaternion",
    "angle",
    "project",
    "is_valid",
    "ROTATION_TOL",
    "SMALL_ANGLE",
]

#: Largest deviation of a quaternion's norm from 1 that is accepted (then normalized).
QUATERNION_NORM_TOL = 1e-3

_ORDERS = ("wxyz", "xyzw")


def _check_order(order):
    if order not in _ORDERS:
        raise InputError(f"quaternion order must be 'wxyz' or 'xyzw', got {order!r}")


# -- public API --------------------------------------------------------------------------


def hat(theta: ArrayLike) -> FloatArray:
    """Skew-symmetric matrix [theta]x with [theta]x v = theta x v.

    Parameters
    ----------
    theta : array_like of shape (..., 3)

    Returns
    -------
    ndarray of shape (..., 3, 3)
    """
    return _so3.hat(as_float_array(theta, "theta", (3,)))


def vee(Omega: ArrayLike) -> FloatArray:
    """Inverse of :func:`hat`: the vector of a skew-symmetric matrix.

    Parameters
    ----------
    Omega : array_like of shape (..., 3, 3)
        Skew-symmetric up to 1e-9 (the antisymmetric part is read).

    Returns
    -------
    ndarray of shape (..., 3)
    """
    Omega = as_float_array(Omega, "Omega", (3, 3))
    asymmetry = np.abs(Omega + np.swapaxes(Omega, -1, -2)).max(initial=0.0)
    if asymmetry > 1e-9 * max(1.0, np.abs(Omega).max(initial=0.0)):
        raise InputError(f"`Omega` must be skew-symmetric, |Omega + Omega^T| reaches {asymmetry:.3g}")
    return 0.5 * np.stack(
        (Omega[..., 2, 1] - Omega[..., 1, 2], Omega[..., 0, 2] - Omega[..., 2, 0], Omega[..., 1, 0] - Omega[..., 0, 1]),
        axis=-1,
    )


def exp(theta: ArrayLike) -> FloatArray:
    """Exponential map: rotation vector (rad) to rotation matrix (Rodrigues).

    Parameters
    ----------
    theta : array_like of shape (..., 3)

    Returns
    -------
    ndarray of shape (..., 3, 3)

    Notes
    -----
    Sola 2018, Eq. (77). Any angle is accepted; ``exp(2 pi u)`` is the identity.
    """
    return map_chunks(_so3.exp, as_float_array(theta, "theta", (3,)), (3,), (3, 3))


def log(R: ArrayLike) -> FloatArray:
    """Logarithmic map: rotation matrix to rotation vector of norm in [0, pi].

    Parameters
    ----------
    R : array_like of shape (..., 3, 3)
        Rotation matrices (orthonormal to ``ROTATION_TOL``, det +1).

    Returns
    -------
    ndarray of shape (..., 3)

    Raises
    ------
    InputError
        If ``R`` is not a rotation matrix.

    Notes
    -----
    Computed through the unit quaternion (Shepperd's method) and
    ``2 atan2(|v|, w)``, accurate to machine precision at every angle including
    pi, where either of the two opposite rotation vectors of norm pi is returned.
    """
    return map_chunks(_so3.log, as_rotation(R), (3, 3), (3,))


def right_jacobian(theta: ArrayLike) -> FloatArray:
    """Right Jacobian Jr(theta): Exp(theta + d) = Exp(theta) Exp(Jr d) to first order.

    Parameters
    ----------
    theta : array_like of shape (..., 3)

    Returns
    -------
    ndarray of shape (..., 3, 3)

    Notes
    -----
    Sola 2018, Eq. (143): Jr = I - (1 - cos t)/t^2 [theta]x + (t - sin t)/t^3 [theta]x^2.
    """
    return _so3.jr(as_float_array(theta, "theta", (3,)))


def left_jacobian(theta: ArrayLike) -> FloatArray:
    """Left Jacobian Jl(theta) = Jr(-theta): Exp(theta + d) = Exp(Jl d) Exp(theta).

    Parameters
    ----------
    theta : array_like of shape (..., 3)

    Returns
    -------
    ndarray of shape (..., 3, 3)

    Notes
    -----
    Sola 2018, Eq. (145).
    """
    return _so3.jl(as_float_array(theta, "theta", (3,)))


def right_jacobian_inv(theta: ArrayLike) -> FloatArray:
    """Inverse of the right Jacobian: Log(Exp(theta) Exp(d)) = theta + Jr^-1 d.

    Parameters
    ----------
    theta : array_like of shape (..., 3)
        Rotation vectors with |theta| < 2 pi (the Jacobian is singular at 2 pi).

    Returns
    -------
    ndarray of shape (..., 3, 3)

    Notes
    -----
    Sola 2018, Eq. (144), with the coefficient written as
    (1 - (t/2) cot(t/2)) / t^2, which is smooth at t = pi.
    """
    return _so3.jr_inv(as_float_array(theta, "theta", (3,)))


def left_jacobian_inv(theta: ArrayLike) -> FloatArray:
    """Inverse of the left Jacobian (Sola 2018, Eq. (146)).

    Parameters
    ----------
    theta : array_like of shape (..., 3)
        Rotation vectors with |theta| < 2 pi.

    Returns
    -------
    ndarray of shape (..., 3, 3)
    """
    return _so3.jl_inv(as_float_array(theta, "theta", (3,)))


def from_quaternion(q: ArrayLike, *, order: str) -> FloatArray:
    """Rotation matrices from unit quaternions.

    Parameters
    ----------
    q : array_like of shape (..., 4)
        Quaternions in the named order. Their norm must be within
        ``QUATERNION_NORM_TOL`` of 1 (as written in text files); they are
        normalized before use. ``q`` and ``-q`` give the same rotation.
    order : {"wxyz", "xyzw"}
        Position of the scalar part.

    Returns
    -------
    ndarray of shape (..., 3, 3)

    Raises
    ------
    InputError
        On an unknown order, a wrong shape, NaN/inf or a non-unit quaternion.
    """
    _check_order(order)
    q = as_float_array(q, "q", (4,))
    norm = _so3.norm(q)
    off = np.abs(norm - 1.0) > QUATERNION_NORM_TOL
    if np.any(off):
        index = tuple(int(i) for i in np.argwhere(np.atleast_1d(off))[0]) if q.ndim > 1 else ()
        raise InputError(
            f"quaternion `q`{' at index ' + str(index) if index else ''} has norm "
            f"{np.atleast_1d(norm)[np.atleast_1d(off)][0]:.6g}, expected 1 (within {QUATERNION_NORM_TOL:g})"
        )
    unit = q / norm[..., None]
    if order == "wxyz":
        w, x, y, z = unit[..., 0], unit[..., 1], unit[..., 2], unit[..., 3]
    else:
        x, y, z, w = unit[..., 0], unit[..., 1], unit[..., 2], unit[..., 3]
    return np.stack(
        (
            np.stack((1 - 2 * (y * y + z * z), 2 * (x * y - w * z), 2 * (x * z + w * y)), axis=-1),
            np.stack((2 * (x * y + w * z), 1 - 2 * (x * x + z * z), 2 * (y * z - w * x)), axis=-1),
            np.stack((2 * (x * z - w * y), 2 * (y * z + w * x), 1 - 2 * (x * x + y * y)), axis=-1),
        ),
        axis=-2,
    )


def to_quaternion(R: ArrayLike, *, order: str) -> FloatArray:
    """Unit quaternions (canonical, w >= 0) of rotation matrices.

    Parameters
    ----------
    R : array_like of shape (..., 3, 3)
    order : {"wxyz", "xyzw"}

    Returns
    -------
    ndarray of shape (..., 4)
        At exactly pi (w = 0) the sign is the one Shepperd's method yields.
    """
    _check_order(order)
    q = _so3.quaternion_xyzw(as_rotation(R))
    return q if order == "xyzw" else np.concatenate((q[..., 3:], q[..., :3]), axis=-1)


def angle(R: ArrayLike) -> FloatArray:
    """Geodesic angle of rotations, in radians in [0, pi] (|log(R)|).

    Parameters
    ----------
    R : array_like of shape (..., 3, 3)

    Returns
    -------
    ndarray of shape (...)
        Equal to ``2 arccos |w|`` of the quaternion, computed with atan2 so that it
        is accurate for small angles too. The rotation error of an estimate is
        ``angle(R_est.T @ R_true)``.
    """
    q = _so3.quaternion_xyzw(as_rotation(R))
    return 2.0 * np.arctan2(_so3.norm(q[..., :3]), q[..., 3])


def project(M: ArrayLike) -> FloatArray:
    """Nearest rotation matrix in the Frobenius norm (SVD), to repair a matrix.

    Parameters
    ----------
    M : array_like of shape (..., 3, 3)

    Returns
    -------
    ndarray of shape (..., 3, 3)
    """
    M = as_float_array(M, "M", (3, 3))
    U, _, Vt = np.linalg.svd(M)
    d = np.sign(np.linalg.det(U @ Vt))
    d = np.where(d == 0.0, 1.0, d)
    return (U * np.stack((np.ones_like(d), np.ones_like(d), d), axis=-1)[..., None, :]) @ Vt


def is_valid(M: ArrayLike, tol: float = ROTATION_TOL) -> np.ndarray:
    """Whether matrices are rotations: finite, |M^T M - I| <= tol entrywise, det > 0.

    Parameters
    ----------
    M : array_like of shape (..., 3, 3)
    tol : float

    Returns
    -------
    ndarray of bool of shape (...)
    """
    M = np.asarray(M, dtype=np.float64)
    if M.shape[-2:] != (3, 3):
        raise InputError(f"expected `M` to have shape (..., 3, 3), got {M.shape}")
    return _so3.is_rotation(M, tol)
