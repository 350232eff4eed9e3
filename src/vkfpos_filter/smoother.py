"""Rauch-Tung-Striebel smoother on SE(3) over a forward EKF pass.

Index convention (shared with :mod:`vkfpos_filter.ekf`): ``X[k], P[k]`` are the
filtered pose and covariance at frame k, ``X_prior[k], P_prior[k]`` the
prediction of frame k from frame k-1, and ``F[k] = Ad(U_k^-1)`` the Jacobian of
that prediction (index 0 of ``X_prior``, ``P_prior`` and ``F`` is unused).

Backwards from the last frame, with ``Xs, Ps`` the smoothed estimate::

    G_k   = P_k F_{k+1}^T (P^-_{k+1})^-1
    Delta = Log((X^-_{k+1})^-1 Xs_{k+1})           # smoothed correction at k+1
    d_k   = G_k Delta
    Xs_k  = X_k Exp(d_k)
    Ps_k  = Jr(d_k) [P_k + G_k (Jr^-1(Delta) Ps_{k+1} Jr^-1(Delta)^T - P^-_{k+1}) G_k^T] Jr(d_k)^T

The Jacobians carry each covariance into the chart where it is used:
``Jr^-1(Delta)`` takes ``Ps_{k+1}`` (tangent at ``Xs_{k+1}``) to the tangent at
``X^-_{k+1}``, and ``Jr(d_k)`` takes the result from the tangent at ``X_k`` to
the tangent at ``Xs_k``. The gains depend only on the forward pass, so they
are computed for every frame at once; only the mean and the covariance
recursions run frame by frame, in a compiled kernel (:mod:`vkfpos_filter._kernels`).
"""

import numpy as np

from . import se3
from ._kernels import rts_backward

__all__ = ["rts_smooth"]


def _T(A):
    return np.swapaxes(A, -1, -2)


def rts_smooth(X, P, X_prior, P_prior, F):
    """Smooth a forward pass.

    Parameters
    ----------
    X : ndarray of shape (N, ..., 4, 4)
        Filtered poses, time first; further leading axes batch sequences.
    P : ndarray of shape (N, ..., 6, 6)
        Filtered covariances (right tangent, (rho, theta)).
    X_prior : ndarray of shape (N, ..., 4, 4)
        Predicted poses (index 0 unused).
    P_prior : ndarray of shape (N, ..., 6, 6)
        Predicted covariances (index 0 unused).
    F : ndarray of shape (N, ..., 6, 6)
        ``F[k] = Ad(U_k^-1)`` (index 0 unused).

    Returns
    -------
    Xs : ndarray of shape (N, ..., 4, 4)
    Ps : ndarray of shape (N, ..., 6, 6)
    """
    N = X.shape[0]
    if N < 2:
        return X.copy(), P.copy()
    # G_k = P_k F_{k+1}^T (P^-_{k+1})^-1 for k = 0..N-2, as (P^-)^-1 F P transposed
    G = _T(np.linalg.solve(P_prior[1:], F[1:] @ P[:-1]))
    batch = X.shape[1:-2]
    flat = (N, int(np.prod(batch, dtype=int)))
    Xs, Ps = rts_backward(
        np.ascontiguousarray(X.reshape(flat + (4, 4))),
        np.ascontiguousarray(P.reshape(flat + (6, 6))),
        np.ascontiguousarray(se3._inverse(X_prior[1:]).reshape((N - 1,) + flat[1:] + (4, 4))),
        np.ascontiguousarray(P_prior.reshape(flat + (6, 6))),
        np.ascontiguousarray(G.reshape((N - 1,) + flat[1:] + (6, 6))),
    )
    Xs, Ps = Xs.reshape(X.shape), Ps.reshape(P.shape)
    return Xs, Ps
    # G_k = P_k F_{k+1}^T (P^-_{k+1})^-1 for k = 0..N-2, as (P^-)^-1 F P transposed
    G = _T(np.linalg.solve(P_prior[1:], F[1:] @ P[:-1]))
    X_prior_inv = se3._inverse(X_prior[1:])
    d = np.zeros(X.shape[:-2] + (6,))
    Delta = np.zeros_like(d)
    for k in range(N - 2, -1, -1):
        Delta[k] = se3._log(X_prior_inv[k] @ Xs[k + 1])
        d[k] = np.einsum("...ij,...j->...i", G[k], Delta[k])
        Xs[k] = X[k] @ se3._exp(d[k])
    Jr_d = se3._jacobian(d[:-1], -1.0)
    A = Jr_d @ G @ se3._jacobian_inv(Delta[:-1], -1.0)  # Jr(d_k) G_k Jr^-1(Delta)
    B = Jr_d @ (P[:-1] - G @ P_prior[1:] @ _T(G)) @ _T(Jr_d)
    for k in range(N - 2, -1, -1):
        Ps[k] = A[k] @ Ps[k + 1] @ _T(A[k]) + B[k]
        Ps[k] = 0.5 * (Ps[k] + _T(Ps[k]))
    return Xs, Ps
