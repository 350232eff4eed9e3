"""The rigid-motion group SE(3) on plain numpy arrays.

Conventions
-----------
- A pose is a 4x4 homogeneous matrix ``T = [[R, t], [0, 1]]``, batches
  ``(..., 4, 4)``. In this library a camera pose is ``T_wc`` (camera to world):
  ``t`` is the camera centre in the world frame, in metres.
- A tangent vector ``tau = (rho, theta)`` has shape ``(..., 6)``: translation
  part first (m), rotation part second (rad), the order of manif and of the
  networks' outputs.
- Plus and minus are right-sided: ``plus(X, tau) = X Exp(tau)`` and
  ``minus(Y, X) = Log(X^-1 Y)``. A covariance of a pose lives in the tangent
  space at that pose, in the same (rho, theta) order.
- The networks' **pose vector** ``p = (t, phi)`` is the translation of the pose
  and the rotation vector of its rotation. It is *not* ``log(T)`` (whose first
  block is ``Jl(theta)^-1 t``): convert with :func:`from_pose_vector`,
  :func:`to_pose_vector` and carry covariances with
  :func:`pose_vector_to_tangent_jacobian`.
- Jacobians follow Sola, Deray, Atchuthan 2018 (arXiv 1812.01537):
  ``Exp(tau + d) = Exp(tau) Exp(Jr(tau) d)`` to first order.
"""

from __future__ import annotations

import numpy as np

from .._typing import ArrayLike, FloatArray
from ..errors import InputError
from . import _se3, _so3, so3
from ._arrays import as_float_array, as_pose, as_rotation, map_chunks

__all__ = [
    "identity",
    "exp",
    "log",
    "inverse",
    "compose",
    "act",
    "adjoint",
    "right_jacobian",
    "left_jacobian",
    "right_jacobian_inv",
    "left_jacobian_inv",
    "plus",
    "minus",
    "from_pose_vector",
    "to_pose_vector",
    "pose_vector_to_tangent_jacobian",
    "tangent_to_pose_vector_jacobian",
    "from_quaternion",
    "to_quaternion",
    "from_rotation_translation",
    "interpolate",
    "mean",
    "is_valid",
]


# -- public API --------------------------------------------------------------------------


def identity(shape: tuple[int, ...] = ()) -> FloatArray:
    """Identity poses of batch shape ``shape``: ndarray of shape (*shape, 4, 4)."""
    return np.broadcast_to(np.eye(4), tuple(shape) + (4, 4)).copy()


def exp(tau: ArrayLike) -> FloatArray:
    """Exponential map from the tangent (rho, theta) to SE(3).

    Parameters
    ----------
    tau : array_like of shape (..., 6)
        (rho [m], theta [rad]).

    Returns
    -------
    ndarray of shape (..., 4, 4)
        ``[[Exp(theta), Jl(theta) rho], [0, 1]]`` (Sola 2018, Eq. (172)).
    """
    return map_chunks(_se3.exp, as_float_array(tau, "tau", (6,)), (6,), (4, 4))


def log(T: ArrayLike) -> FloatArray:
    """Logarithmic map from SE(3) to the tangent (rho, theta), |theta| in [0, pi].

    Parameters
    ----------
    T : array_like of shape (..., 4, 4)

    Returns
    -------
    ndarray of shape (..., 6)
        ``(Jl(theta)^-1 t, Log(R))`` (Sola 2018, Eq. (173)).

    Raises
    ------
    InputError
        If ``T`` is not a rigid transform.
    """
    return map_chunks(_se3.log, as_pose(T), (4, 4), (6,))


def inverse(T: ArrayLike) -> FloatArray:
    """Inverse transform ``[[R^T, -R^T t], [0, 1]]``: (..., 4, 4) -> (..., 4, 4)."""
    return _se3.inverse(as_pose(T))


def compose(X: ArrayLike, Y: ArrayLike) -> FloatArray:
    """Product ``X Y`` of transforms, broadcast over leading axes: (..., 4, 4)."""
    return as_pose(X, "X") @ as_pose(Y, "Y")


def act(T: ArrayLike, points: ArrayLike) -> FloatArray:
    """Transform points: ``R p + t``.

    Parameters
    ----------
    T : array_like of shape (..., 4, 4)
    points : array_like of shape (..., 3)
        Broadcast against ``T``'s leading axes.

    Returns
    -------
    ndarray of shape (..., 3)
    """
    T = as_pose(T)
    points = as_float_array(points, "points", (3,))
    return np.einsum("...ij,...j->...i", T[..., :3, :3], points) + T[..., :3, 3]


def adjoint(T: ArrayLike) -> FloatArray:
    """Adjoint matrix ``Ad(T) = [[R, [t]x R], [0, R]]`` in (rho, theta) order.

    ``T Exp(tau) T^-1 = Exp(Ad(T) tau)`` (Sola 2018, Eq. (174)).

    Parameters
    ----------
    T : array_like of shape (..., 4, 4)

    Returns
    -------
    ndarray of shape (..., 6, 6)
    """
    return _se3.adjoint(as_pose(T))


def right_jacobian(tau: ArrayLike) -> FloatArray:
    """Right Jacobian: ``Exp(tau + d) = Exp(tau) Exp(Jr(tau) d)`` to first order.

    Parameters
    ----------
    tau : array_like of shape (..., 6)

    Returns
    -------
    ndarray of shape (..., 6, 6)
        ``Jr(tau) = Jl(-tau) = [[Jr(theta), Q(-rho, -theta)], [0, Jr(theta)]]``
        (Sola 2018, Eqs. (179)-(180)).
    """
    return _se3.jr(as_float_array(tau, "tau", (6,)))


def left_jacobian(tau: ArrayLike) -> FloatArray:
    """Left Jacobian: ``Exp(tau + d) = Exp(Jl(tau) d) Exp(tau)``; (..., 6) -> (..., 6, 6)."""
    return _se3.jl(as_float_array(tau, "tau", (6,)))


def right_jacobian_inv(tau: ArrayLike) -> FloatArray:
    """Inverse right Jacobian: ``Log(Exp(tau) Exp(d)) = tau + Jr^-1 d``; (..., 6) -> (..., 6, 6)."""
    return _se3.jr_inv(as_float_array(tau, "tau", (6,)))


def left_jacobian_inv(tau: ArrayLike) -> FloatArray:
    """Inverse left Jacobian: ``Log(Exp(d) Exp(tau)) = tau + Jl^-1 d``; (..., 6) -> (..., 6, 6)."""
    return _se3.jl_inv(as_float_array(tau, "tau", (6,)))


def plus(X: ArrayLike, tau: ArrayLike) -> FloatArray:
    """Right plus: ``X Exp(tau)``; X (..., 4, 4), tau (..., 6) -> (..., 4, 4)."""
    return as_pose(X, "X") @ exp(tau)


def minus(Y: ArrayLike, X: ArrayLike) -> FloatArray:
    """Right minus: ``Log(X^-1 Y)``, the tangent at X that leads to Y; -> (..., 6)."""
    return _se3.log(_se3.inverse(as_pose(X, "X")) @ as_pose(Y, "Y"))


def from_rotation_translation(R: ArrayLike, t: ArrayLike) -> FloatArray:
    """Pose from a rotation (..., 3, 3) and a translation (..., 3) -> (..., 4, 4)."""
    return _se3.assemble(as_rotation(R), as_float_array(t, "t", (3,)))


def from_pose_vector(p: ArrayLike) -> FloatArray:
    """Pose from the networks' pose vector ``p = (t, phi)``.

    Parameters
    ----------
    p : array_like of shape (..., 6)
        Translation (m) and rotation vector (rad) of the pose.

    Returns
    -------
    ndarray of shape (..., 4, 4)
        ``[[Exp(phi), t], [0, 1]]``.
    """
    p = as_float_array(p, "p", (6,))
    return _se3.from_pose_vector(p)


def to_pose_vector(T: ArrayLike) -> FloatArray:
    """The pose vector ``(t, Log(R))`` of poses: (..., 4, 4) -> (..., 6)."""
    T = as_pose(T)
    return np.concatenate((T[..., :3, 3], _so3.log(T[..., :3, :3])), axis=-1)


def pose_vector_to_tangent_jacobian(p: ArrayLike) -> FloatArray:
    """Jacobian G of the right tangent of ``T(p)`` with respect to the pose vector p.

    To first order ``T(p)^-1 T(p + n) = Exp(G n)`` with
    ``G = blockdiag(R^T, Jr_SO3(phi))``, so a covariance ``Sigma_p`` of the pose
    vector becomes ``G Sigma_p G^T`` in the tangent space at ``T(p)``.

    Parameters
    ----------
    p : array_like of shape (..., 6)

    Returns
    -------
    ndarray of shape (..., 6, 6)
    """
    p = as_float_array(p, "p", (6,))
    return _se3.pose_vector_jacobian(p)


def tangent_to_pose_vector_jacobian(p: ArrayLike) -> FloatArray:
    """Inverse of :func:`pose_vector_to_tangent_jacobian`: ``blockdiag(R, Jr_SO3(phi)^-1)``.

    Parameters
    ----------
    p : array_like of shape (..., 6)
        Pose vectors with |phi| < 2 pi.

    Returns
    -------
    ndarray of shape (..., 6, 6)
    """
    p = as_float_array(p, "p", (6,))
    G_inv = np.zeros(p.shape[:-1] + (6, 6))
    G_inv[..., :3, :3] = _so3.exp(p[..., 3:])
    G_inv[..., 3:, 3:] = _so3.jr_inv(p[..., 3:])
    return G_inv


def from_quaternion(t: ArrayLike, q: ArrayLike, *, order: str) -> FloatArray:
    """Pose from a translation (..., 3) and a unit quaternion (..., 4) in the named order."""
    return _se3.assemble(so3.from_quaternion(q, order=order), as_float_array(t, "t", (3,)))


def to_quaternion(T: ArrayLike, *, order: str) -> tuple[FloatArray, FloatArray]:
    """Translation (..., 3) and canonical unit quaternion (..., 4) in the named order."""
    T = as_pose(T)
    return T[..., :3, 3].copy(), so3.to_quaternion(T[..., :3, :3], order=order)


def interpolate(X: ArrayLike, Y: ArrayLike, s: ArrayLike) -> FloatArray:
    """Geodesic interpolation ``X Exp(s Log(X^-1 Y))``: s = 0 gives X, s = 1 gives Y.

    Parameters
    ----------
    X, Y : array_like of shape (..., 4, 4)
    s : float or array_like of shape (...)

    Returns
    -------
    ndarray of shape (..., 4, 4)
    """
    X = as_pose(X, "X")
    s = np.asarray(s, dtype=np.float64)
    return X @ _se3.exp(s[..., None] * minus(Y, X))


def mean(
    Xs: ArrayLike, weights: ArrayLike | None = None, *, max_iterations: int = 50, tol: float = 1e-12
) -> FloatArray:
    """Weighted Frechet mean on SE(3) by Gauss-Newton in the right tangent.

    Iterates ``M <- M Exp(sum_i w_i Log(M^-1 X_i))`` from the first pose.

    Parameters
    ----------
    Xs : array_like of shape (K, ..., 4, 4)
        Poses to average over the first axis.
    weights : array_like of shape (K,), optional
        Non-negative, not all zero; normalized to sum 1. Equal by default.
    max_iterations : int
    tol : float
        Stop when the update's norm is below this.

    Returns
    -------
    ndarray of shape (..., 4, 4)
    """
    Xs = as_pose(Xs, "Xs")
    if Xs.ndim < 3:
        raise InputError(f"expected `Xs` to have shape (K, ..., 4, 4), got {Xs.shape}")
    K = Xs.shape[0]
    w = np.full(K, 1.0 / K) if weights is None else np.asarray(weights, dtype=np.float64)
    if w.shape != (K,) or np.any(~np.isfinite(w)) or np.any(w < 0) or w.sum() <= 0:
        raise InputError(f"`weights` must be {K} non-negative finite numbers, not all zero")
    w = w / w.sum()
    M = Xs[0].copy()
    for _ in range(max_iterations):
        delta = np.einsum("k,k...i->...i", w, _se3.log(_se3.inverse(M)[None] @ Xs))
        M = M @ _se3.exp(delta)
        if np.max(np.abs(delta), initial=0.0) < tol:
            break
    return M


def is_valid(T: ArrayLike, tol: float = _so3.ROTATION_TOL) -> np.ndarray:
    """Whether matrices (..., 4, 4) are rigid transforms (bool array of shape (...))."""
    T = np.asarray(T, dtype=np.float64)
    if T.shape[-2:] != (4, 4):
        raise InputError(f"expected `T` to have shape (..., 4, 4), got {T.shape}")
    return _se3.is_pose(T, tol)
